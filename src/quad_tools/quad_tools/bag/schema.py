"""Message definitions and type hashes as rosbag2 (Jazzy) stores them in an MCAP schema.

The full text follows rosbag2_cpp's ``LocalMessageDefinitionSource``: the root ``.msg`` file as
installed, then every dependency once, depth-first, each package's dependencies in sorted order,
as ``"\\n" + "=" * 80 + "\\nMSG: pkg/Type\\n" + text``. Dependencies are found with rosbag2's own
regular expression over the whole text, so the result is byte-identical to a ``ros2 bag record``
schema. Without a ``.msg`` file it falls back to ``.idl`` (encoding ``ros2idl``).
"""

from __future__ import annotations

import functools
import json
import re
import sys
from pathlib import Path

#: Schema encodings, as rosbag2 names them.
ROS2MSG, ROS2IDL, UNKNOWN = 'ros2msg', 'ros2idl', 'unknown'

_DELIMITER = b'=' * 80 + b'\n'
_MAX_DEPTH = 50
_NAME = '[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_RE = re.compile(f'^({_NAME})/(?:({_NAME})/)?({_NAME})$')
# rosbag2's MSG_FIELD_TYPE_REGEX and IDL_FIELD_TYPE_REGEX, on bytes (ASCII classes, like C++).
_MSG_FIELD_RE = re.compile(rb'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_IDL_INCLUDE_RE = re.compile(rb'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string'})


class DefinitionNotFoundError(LookupError):
    """No installed definition file for a type."""


def split_type(type_name: str) -> tuple[str, str, str]:
    """``'pkg/msg/Type'`` or ``'pkg/Type'`` -> ``('pkg', 'msg', 'Type')``."""
    match = _TYPE_RE.match(type_name)
    if not match:
        raise ValueError(f'not a ROS type name: {type_name!r}')
    package, namespace, name = match.groups()
    return package, namespace or 'msg', name


def share_directory(package: str) -> Path:
    """The package's share folder from the ament index, else ``<sys.prefix>/share/<package>``."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
        try:
            return Path(get_package_share_directory(package))
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    fallback = Path(sys.prefix) / 'share' / package
    if fallback.is_dir():
        return fallback
    raise DefinitionNotFoundError(f'package {package!r} not found (is AMENT_PREFIX_PATH set?)')


def definition_path(type_name: str, extension: str) -> Path:
    """Installed definition file of a type, e.g. ``share/nav_msgs/msg/Odometry.msg``."""
    package, namespace, name = split_type(type_name)
    path = share_directory(package) / namespace / f'{name}{extension}'
    if not path.is_file():
        raise DefinitionNotFoundError(f'{type_name}: no {path}')
    return path


@functools.cache
def _load(type_name: str, extension: str) -> tuple[bytes, tuple[str, ...]]:
    """File bytes and sorted dependency names of one definition."""
    text = definition_path(type_name, extension).read_bytes()
    if extension == '.msg':
        package = split_type(type_name)[0]
        found = {m.decode() for m in _MSG_FIELD_RE.findall(text)} - _PRIMITIVES
        deps = {t if '/' in t else f'{package}/{t}' for t in found}
    else:
        deps = {m.decode() for m in _IDL_INCLUDE_RE.findall(text)}
    return text, tuple(sorted(deps))


def _full_text(root: str, extension: str, header: bytes) -> bytes:
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> bytes:
        if depth <= 0:
            raise RecursionError(f'max depth resolving the definition of {root}')
        text, deps = _load(type_name, extension)
        parts = [text]
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                parts += [b'\n', _DELIMITER, header, dep.encode(), b'\n', append(dep, depth - 1)]
        return b''.join(parts)

    return append(root, _MAX_DEPTH)


@functools.cache
def message_definition(type_name: str) -> tuple[str, bytes]:
    """``(encoding, data)`` of the MCAP schema rosbag2 writes for ``type_name``.

    Raises ``DefinitionNotFoundError`` when neither ``.msg`` nor ``.idl`` files are installed.
    """
    try:
        return ROS2MSG, _full_text(type_name, '.msg', b'MSG: ')
    except DefinitionNotFoundError:
        root = _DELIMITER + b'IDL: ' + type_name.encode() + b'\n'
        return ROS2IDL, root + _full_text(type_name, '.idl', b'IDL: ')


@functools.cache
def type_description_hash(type_name: str) -> str:
    """``RIHS01_<sha256>`` of a type, from its installed ``<Type>.json`` type description."""
    package, namespace, name = split_type(type_name)
    path = definition_path(type_name, '.json')
    full_name = f'{package}/{namespace}/{name}'
    for entry in json.loads(path.read_text())['type_hashes']:
        if entry['type_name'] == full_name:
            return entry['hash_string']
    raise DefinitionNotFoundError(f'{path}: no type hash for {full_name}')
