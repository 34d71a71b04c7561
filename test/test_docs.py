"""The documentation: every relative link in README.md and docs/ resolves; the README is short."""

from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = sorted([ROOT / 'README.md', *(ROOT / 'docs').rglob('*.md')])
README_MAX_LINES = 200

_FENCE = re.compile(r'^```.*?^```', re.MULTILINE | re.DOTALL)
_LINK = re.compile(r'!?\[[^\]]*\]\(([^)\s]+)(?:\s+"[^"]*")?\)')
_EXTERNAL = re.compile(r'^[a-z][a-z0-9+.-]*:', re.IGNORECASE)


def links(text):
    """Return the targets of the Markdown links and images of text, outside fenced code."""
    return _LINK.findall(_FENCE.sub('', text))


def anchors(text):
    """Return the GitHub-style anchors of the headings of a Markdown text."""
    slugs = set()
    for heading in re.findall(r'^#{1,6}\s+(.+?)\s*$', _FENCE.sub('', text), re.MULTILINE):
        slug = re.sub(r'[^\w\- ]', '', heading.strip().lower()).replace(' ', '-')
        slugs.add(slug)
    return slugs


def broken_links(document):
    """Return (target, reason) for every relative link of document that does not resolve."""
    broken = []
    for target in links(document.read_text()):
        if _EXTERNAL.match(target):
            continue
        path, _, anchor = target.partition('#')
        resolved = (document.parent / path).resolve() if path else document
        if not resolved.exists():
            broken.append((target, 'no such file'))
        elif anchor and resolved.suffix == '.md' and anchor not in anchors(resolved.read_text()):
            broken.append((target, f'no heading #{anchor} in {resolved.name}'))
    return broken


@pytest.mark.parametrize('text, expected', [
    ('see [a](docs/a.md) and ![b](b.png "title")', ['docs/a.md', 'b.png']),
    ('[web](https://example.org) [anchor](#x)', ['https://example.org', '#x']),
    ('```\n[not](a link)\n[skipped](x.md)\n```\n[kept](y.md)', ['y.md']),
])
def test_links_are_found_outside_code(text, expected):
    assert links(text) == expected


def test_anchors_follow_github_slugs():
    text = '# Title\n## Nodes and topics at a glance\n### Fast DDS: shared memory (1 s)\n'
    assert anchors(text) == {'title', 'nodes-and-topics-at-a-glance',
                             'fast-dds-shared-memory-1-s'}


def test_broken_links_are_reported(tmp_path):
    (tmp_path / 'other.md').write_text('# Here\n')
    document = tmp_path / 'doc.md'
    document.write_text('[ok](other.md#here) [gone](missing.md) [bad](other.md#there) '
                        '[self](#nowhere) [web](https://example.org/missing.md)\n')
    assert broken_links(document) == [
        ('missing.md', 'no such file'),
        ('other.md#there', 'no heading #there in other.md'),
        ('#nowhere', 'no heading #nowhere in doc.md'),
    ]


@pytest.mark.parametrize('document', DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(document):
    assert broken_links(document) == []


def test_readme_is_a_short_first_read():
    lines = (ROOT / 'README.md').read_text().count('\n')
    assert lines <= README_MAX_LINES, (
        f'README.md has {lines} lines: move reference material into docs/')
