"""Typed, validated configuration loaded from YAML.

Every config file (airframe, controller preset, scenario) maps onto a frozen dataclass. Each field
declares its allowed range with :func:`spec`, so a bad file gets one error that names the file, the
key and the allowed values, e.g. ``airframe.yaml: mass_kg: must be in (0, 1000], got -2``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar('T')


class ConfigError(ValueError):
    """A config file is malformed; the message names the file, the key and what is allowed."""


def spec(default: Any = dataclasses.MISSING, *, low: float | None = None,
         high: float | None = None, low_open: bool = False, high_open: bool = False,
         choices: tuple[str, ...] | None = None, length: int | None = None,
         unit: str = '') -> Any:
    """Declare a config field with its allowed range (inclusive unless ``*_open``) and unit."""
    meta = {'low': low, 'high': high, 'low_open': low_open, 'high_open': high_open,
            'choices': choices, 'length': length, 'unit': unit}
    if isinstance(default, (list, dict)):
        raise TypeError('use a tuple or a default_factory for mutable defaults')
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    low, high = meta.get('low'), meta.get('high')
    left = '(' if meta.get('low_open') else '['
    right = ')' if meta.get('high_open') else ']'
    lo = '-inf' if low is None else f'{low:g}'
    hi = 'inf' if high is None else f'{high:g}'
    unit = f" {meta['unit']}" if meta.get('unit') else ''
    return f'{left}{lo}, {hi}{right}{unit}'


def _check_number(value: Any, meta: Mapping[str, Any], integer: bool, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            integer and not isinstance(value, int)):
        kind = 'an integer' if integer else 'a number'
        raise ConfigError(f'{where}: must be {kind} in {_range_text(meta)}, got {value!r}')
    low, high = meta.get('low'), meta.get('high')
    bad = not math.isfinite(value)
    if low is not None:
        bad |= value <= low if meta.get('low_open') else value < low
    if high is not None:
        bad |= value >= high if meta.get('high_open') else value > high
    if bad:
        raise ConfigError(f'{where}: must be in {_range_text(meta)}, got {value!r}')
    return value if integer else float(value)


def _convert(tp: Any, value: Any, meta: Mapping[str, Any], source: str, key: str) -> Any:
    where = f'{source}: {key}'
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, str) and hasattr(tp, 'SHORTHAND'):
            value = {tp.SHORTHAND: value}  # e.g. `sensing: ideal` for `sensing: {mode: ideal}`
        return parse(tp, value, source, key)
    if origin is typing.Union or origin is types.UnionType:
        return _convert_union(typing.get_args(tp), value, meta, source, key)
    if origin is tuple:
        return _convert_tuple(typing.get_args(tp)[0], value, meta, source, key)
    if tp is dict or origin is dict:  # passed through, for a consumer that validates it
        if not isinstance(value, Mapping):
            raise ConfigError(f'{where}: must be a mapping, got {value!r}')
        return dict(value)
    if tp is float or tp is int:
        return _check_number(value, meta, tp is int, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f'{where}: must be true or false, got {value!r}')
        return value
    if tp is str:
        choices = meta.get('choices')
        if not isinstance(value, str) or (choices and value not in choices):
            allowed = f"one of {', '.join(choices)}" if choices else 'a string'
            raise ConfigError(f'{where}: must be {allowed}, got {value!r}')
        return value
    raise TypeError(f'unsupported config type {tp!r} at {where}')


def _convert_tuple(item_type: Any, value: Any, meta: Mapping[str, Any], source: str,
                   key: str) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f'{source}: {key}: must be a list, got {value!r}')
    length = meta.get('length')
    if length is not None and len(value) != length:
        raise ConfigError(f'{source}: {key}: must be a list of {length} values, got {len(value)}')
    return tuple(_convert(item_type, v, meta, source, f'{key}[{i}]') for i, v in enumerate(value))


def _convert_union(args: tuple, value: Any, meta: Mapping[str, Any], source: str,
                   key: str) -> Any:
    """``X | None`` is optional; a union of dataclasses is tagged by the ``type`` key."""
    present = [a for a in args if a is not type(None)]
    if value is None and len(present) < len(args):
        return None
    if len(present) == 1:
        return _convert(present[0], value, meta, source, key)
    members = {a.KIND: a for a in present}
    kinds = ', '.join(members)
    if not isinstance(value, Mapping):
        raise ConfigError(f'{source}: {key}: must be a mapping with a type key ({kinds}), '
                          f'got {value!r}')
    tag = value.get('type')
    if not isinstance(tag, str) or tag not in members:
        raise ConfigError(f'{source}: {key}.type: must be one of {kinds}, got {tag!r}')
    body = {k: v for k, v in value.items() if k != 'type'}
    return parse(members[value['type']], body, source, key)


def parse(cls: type[T], data: Any, source: str, where: str = '') -> T:
    """Build dataclass ``cls`` from a mapping, validating every key against its spec."""
    prefix = f'{source}: {where}:' if where else f'{source}:'
    if not isinstance(data, Mapping):
        raise ConfigError(f'{prefix} must be a mapping, got {type(data).__name__}')
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        key = f'{where}.{unknown[0]}' if where else unknown[0]
        raise ConfigError(f"{source}: {key}: unknown key (allowed: {', '.join(fields)})")
    values = {}
    for name, f in fields.items():
        key = f'{where}.{name}' if where else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f'{source}: {key}: required key is missing')
            continue
        values[name] = _convert(hints[name], data[name], f.metadata, source, key)
    try:
        return cls(**values)
    except ConfigError:
        raise
    except ValueError as exc:  # cross-field checks raised in __post_init__
        raise ConfigError(f'{prefix} {exc}') from exc


class _Loader(yaml.SafeLoader):
    """YAML 1.1's safe loader, reading ``1e-3`` as the float users mean (YAML 1.2 does; 1.1
    wants a dot in the mantissa and makes it a string)."""


_Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'''^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                  |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                  |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                  |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN))$''', re.X),
    list('-+0123456789.'))


def load_yaml(path: Path) -> Any:
    """Read a YAML file, turning I/O, encoding and syntax problems into a ConfigError naming the
    file."""
    try:
        with open(path, encoding='utf-8') as f:
            return yaml.load(f, Loader=_Loader)
    except OSError as exc:
        raise ConfigError(f'{path}: cannot read: {exc.strerror}') from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f'{path}: not a UTF-8 text file (byte 0x{exc.object[exc.start]:02x} '
                          f'at offset {exc.start})') from exc
    except yaml.YAMLError as exc:
        problem = ' '.join(str(exc).split())  # one line: the message and where
        raise ConfigError(f'{path}: invalid YAML: {problem}') from exc


def load(cls: type[T], path: Path) -> T:
    """Load and validate one config file into ``cls``."""
    return parse(cls, load_yaml(path), str(path))


def config_root() -> Path:
    """The ``config/`` folder: ``$QUAD_CONFIG_DIR``, else ``./config``, else the installed one."""
    env = os.environ.get('QUAD_CONFIG_DIR')
    if env:
        return Path(env)
    local = Path.cwd() / 'config'
    if local.is_dir():
        return local
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory('quad_tools')) / 'config'


def resolve(name_or_path: str, kind: str) -> Path:
    """A path as given, or a bare name looked up as ``config/<kind>/<name>.yaml``."""
    path = Path(name_or_path)
    if path.suffix in ('.yaml', '.yml') or path.parent != Path('.'):
        if not path.is_file():
            raise ConfigError(f'{path}: no such file')
        return path
    found = config_root() / kind / f'{name_or_path}.yaml'
    if not found.is_file():
        raise ConfigError(f'{name_or_path}: no such {kind[:-1]} (looked for {found})')
    return found
