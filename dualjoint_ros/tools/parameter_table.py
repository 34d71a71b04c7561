"""
parameter_table: the parameter tables of docs/nodes.md, from the nodes' own declarations.

``python -m dualjoint_ros.tools.parameter_table`` prints Markdown; ``--write docs/nodes.md``
replaces the part of that file between the ``parameters:begin`` / ``parameters:end`` markers
with it.  A test (test/nodes/test_parameters.py) keeps the file equal to the output.
"""

import argparse
import math
from pathlib import Path

from dualjoint_ros.nodes.system import NODE_CLASSES

DOCUMENT = Path('docs') / 'nodes.md'
"""The document holding the tables, relative to the checkout."""
BEGIN, END = '<!-- parameters:begin -->\n', '<!-- parameters:end -->'


def _default(value):
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f'{value:.6g}' if value != math.pi / 2 else '1.5708 (pi/2)'
    return str(value)


def documented_classes():
    """Return the node classes whose parameters docs/nodes.md lists: the loop, then the tools."""
    from dualjoint_ros.live_view.node import LiveViewNode

    return NODE_CLASSES + (LiveViewNode,)


def markdown():
    """Return one Markdown table per node: name, unit, allowed values, default, live."""
    parts = []
    for node_class in documented_classes():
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


def _split(text, path):
    if BEGIN not in text or END not in text.split(BEGIN, 1)[1]:
        raise ValueError(f'{path} has no {BEGIN.strip()} ... {END} markers')
    before, rest = text.split(BEGIN, 1)
    inside, after = rest.split(END, 1)
    return before, inside, after


def tables_in(path):
    """Return the text between the markers of path, stripped."""
    return _split(Path(path).read_text(), path)[1].strip()


def write(path):
    """Replace the tables between the markers of path with markdown(); return True if changed."""
    text = Path(path).read_text()
    before, _, after = _split(text, path)
    new = f'{before}{BEGIN}{markdown().strip()}\n{END}{after}'
    if new != text:
        Path(path).write_text(new)
    return new != text


def main(argv=None):
    """Print the tables, or write them into a document."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--write', type=Path, metavar='FILE',
                        help=f'replace the tables between the markers of FILE (e.g. {DOCUMENT})')
    args = parser.parse_args(argv)
    if args.write is None:
        print(markdown())
    else:
        changed = write(args.write)
        print(f'{args.write}: {"tables updated" if changed else "tables already current"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
