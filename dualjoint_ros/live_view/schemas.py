"""
ros2msg schemas: a message's .msg text followed by those of its dependencies, as ROS bridges send.

The text is the installed ``share/<package>/msg/<Type>.msg`` file unchanged; each dependency
follows a line of 80 ``=`` and ``MSG: <package>/<Type>``, depth first, each type once (the
concatenation rosbag2 and foxglove_bridge use, which the Foxglove app parses).  Pure Python:
the share directories come from the ament index or are given.
"""

import os
from pathlib import Path
import re

__all__ = ['SchemaError', 'dependencies', 'ros2msg_schema', 'schema_name']

SEPARATOR = '=' * 80
_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
_FIELD = re.compile(r'^\s*([A-Za-z_][\w/]*)(?:<=\d+)?(?:\[[^\]]*\])?\s+[A-Za-z_]\w*\s*(=)?')


class SchemaError(ValueError):
    """A message type whose definition cannot be found or read."""


def _split_type(type_name):
    """Return (package, Type) of 'pkg/msg/Type' or 'pkg/Type'."""
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise SchemaError(f'message type must be pkg/msg/Type or pkg/Type, got {type_name!r}')


def schema_name(type_name):
    """Return the schema name of a message type, 'pkg/msg/Type' (as foxglove_bridge names it)."""
    package, name = _split_type(type_name)
    return f'{package}/msg/{name}'


def _share_dirs():
    from ament_index_python.packages import get_packages_with_prefixes

    return {package: Path(prefix) / 'share' / package
            for package, prefix in get_packages_with_prefixes().items()}


def _read(package, name, shares):
    share = shares.get(package) if shares is not None else None
    if share is None:
        raise SchemaError(f'{package}/msg/{name}: package {package!r} not found')
    path = Path(share) / 'msg' / f'{name}.msg'
    try:
        return path.read_text()
    except OSError as error:
        raise SchemaError(f'{package}/msg/{name}: cannot read {path}: {error}') from None


def dependencies(text, package):
    """Return the (package, Type) of every non-primitive field type of a .msg text, in order."""
    found = []
    for line in text.splitlines():
        line = line.split('#', 1)[0]
        match = _FIELD.match(line)
        if not match or match.group(2):  # empty, comment or constant
            continue
        type_name = match.group(1)
        if type_name in _PRIMITIVES:
            continue
        if type_name == 'Header':
            dep = ('std_msgs', 'Header')
        elif '/' in type_name:
            dep = _split_type(type_name)
        else:
            dep = (package, type_name)
        if dep not in found:
            found.append(dep)
    return found


def ros2msg_schema(type_name, shares=None):
    """
    Return the ros2msg schema text of type_name ('pkg/msg/Type') with all its dependencies.

    shares maps package names to their share directories (default: the ament index).
    """
    shares = _share_dirs() if shares is None else {k: Path(v) for k, v in shares.items()}
    package, name = _split_type(type_name)
    root = _read(package, name, shares)
    parts, seen = [root.rstrip('\n')], {(package, name)}

    def visit(text, pkg):
        for dep in dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dep_text = _read(*dep, shares)
            parts.append(f'{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{dep_text.rstrip(os.linesep)}')
            visit(dep_text, dep[0])
    visit(root, package)
    return '\n'.join(parts) + '\n'
