"""
parameter_table: print the README's parameter tables from the nodes' own declarations.

``python -m dualjoint_ros.tools.parameter_table`` prints Markdown; the README holds its output
between the ``parameters:begin`` / ``parameters:end`` markers, and a test keeps them equal.
"""

import math

from dualjoint_ros.nodes.system import NODE_CLASSES


def _default(value):
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f'{value:.6g}' if value != math.pi / 2 else '1.5708 (pi/2)'
    return str(value)


def markdown():
    """Return one Markdown table per node: name, unit, allowed values, default, live."""
    parts = []
    for node_class in NODE_CLASSES:
        parts += [f'#### {node_class.NODE_NAME}', '',
                  '| parameter | unit | allowed | default | live | description |',
                  '|---|---|---|---|---|---|']
        for param in node_class.PARAMS:
            parts.append(
                f'| `{param.name}` | {param.unit or "-"} | {param.allowed()} | '
                f'{_default(param.default)} | {"no" if param.read_only else "yes"} | '
                f'{param.description} |')
        parts.append('')
    return '\n'.join(parts)


def main():
    """Print the tables."""
    print(markdown())


if __name__ == '__main__':
    main()
