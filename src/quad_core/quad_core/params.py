"""ROS parameters declared from a config dataclass: one spec, for YAML files and for nodes.

Each field of a flat config dataclass becomes a parameter with a descriptor: its unit and range
from :func:`quad_core.config.spec`, enforced by ROS both in a params file (the node fails naming
the parameter) and at run time (the set is refused). Fields listed in ``RUNTIME`` may be set
while the node runs; the others are read-only.
"""

from __future__ import annotations

import array
import dataclasses
import typing
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from quad_core.config import ConfigError, parse

T = TypeVar('T')


def _descriptor(f: dataclasses.Field, runtime: bool) -> ParameterDescriptor:
    meta = f.metadata
    unit = f" [{meta['unit']}]" if meta.get('unit') else ''
    choices = f" (one of {', '.join(meta['choices'])})" if meta.get('choices') else ''
    desc = ParameterDescriptor(description=f'{f.name}{unit}{choices}', read_only=not runtime)
    low, high = meta.get('low'), meta.get('high')
    if low is not None and high is not None and f.type in ('float', float):
        desc.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                        to_value=float(high))]
    elif low is not None and high is not None and f.type in ('int', int):
        desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    return desc


#: The ROS type of a required (default-less) parameter.
_TYPES = {str: Parameter.Type.STRING, float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER,
          bool: Parameter.Type.BOOL, tuple[str, ...]: Parameter.Type.STRING_ARRAY,
          tuple[float, ...]: Parameter.Type.DOUBLE_ARRAY}


def _default(f: dataclasses.Field) -> Any:
    value = f.default
    return list(value) if isinstance(value, tuple) else value


def _plain(value: Any) -> Any:
    """A parameter value as config parsing takes it: arrays as lists."""
    return list(value) if isinstance(value, (list, tuple, array.array)) else value


def _declare_fields(node: Node, cls: type, prefix: str, runtime: set[str]) -> dict[str, Any]:
    """Declare the fields of ``cls`` (nested dataclasses as dotted names); their values."""
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        if dataclasses.is_dataclass(hints[f.name]):
            values[f.name] = _declare_fields(node, hints[f.name], name + '.', runtime)
            continue
        f.type = hints[f.name]
        default = _default(f)
        if f.default is dataclasses.MISSING or default == []:  # ROS cannot infer the type
            default = _TYPES[hints[f.name]]
        param = node.declare_parameter(name, default, _descriptor(f, name in runtime))
        value = param.value
        if value is not None:  # a required parameter left unset is reported by parse()
            values[f.name] = _plain(value)
    return values


def declare(node: Node, cls: type[T], on_set: Callable[[T], None] | None = None) -> T:
    """Declare every field of ``cls`` on ``node`` and return the validated config.

    Raises ConfigError naming the parameter when a value is out of its range. A run-time set
    that validation refuses is refused; an accepted one calls ``on_set`` with the new config.
    """
    runtime = set(getattr(cls, 'RUNTIME', ()))
    config = parse(cls, _declare_fields(node, cls, '', runtime),
                   f'node {node.get_name()} parameters')
    node.add_on_set_parameters_callback(lambda ps: _on_set(node, cls, ps))
    if on_set is not None:
        node.add_post_set_parameters_callback(
            lambda _: on_set(parse(cls, _current(node, cls), 'set')))
    return config


def _current(node: Node, cls: type, prefix: str = '') -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        if dataclasses.is_dataclass(hints[f.name]):
            out[f.name] = _current(node, hints[f.name], name + '.')
        elif (value := node.get_parameter_or(name).value) is not None:
            out[f.name] = _plain(value)  # an unset one (an empty list) takes the default
    return out


def _names(cls: type, prefix: str = '') -> Iterator[str]:
    """The parameter names of ``cls``'s fields (nested dataclasses as dotted names)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _names(hints[f.name], f'{prefix}{f.name}.')
        else:
            yield prefix + f.name


def _on_set(node: Node, cls: type, changes: list) -> SetParametersResult:
    """Refuse a run-time set of one of ``cls``'s parameters that the config's own validation
    rejects (the node's other parameters are validated where they are declared)."""
    own = set(_names(cls))
    changes = [p for p in changes if p.name in own]
    values = _current(node, cls)
    for p in changes:
        *path, leaf = p.name.split('.')
        target = values
        for key in path:
            target = target.get(key, {})
        target[leaf] = _plain(p.value)
    try:
        parse(cls, values, 'set')
    except ConfigError as exc:
        return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)
