"""The reference pages link only to files that exist (README.md and msg_docs/*.md), and
carry no dates: the history is msg_docs/journal.md's, today's figures are generated."""
import pathlib
import re

import pytest

REPO = pathlib.Path(__file__).resolve().parent.parent
PAGES = [REPO / 'README.md'] + sorted((REPO / 'msg_docs').glob('*.md'))
LINK = re.compile(r'\]\(([^)#\s]+)(?:#[^)]*)?\)')


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.name)
def test_every_relative_link_names_an_existing_file(page):
    for target in LINK.findall(page.read_text(encoding='utf-8')):
        if '://' in target or target.startswith('mailto:'):
            continue
        path = (page.parent / target).resolve()
        assert path.exists(), f'{page.name} links to {target}, which does not exist'


@pytest.mark.parametrize('page', [p for p in PAGES if p.name != 'journal.md'],
                         ids=lambda p: p.name)
def test_reference_pages_carry_no_dates(page):
    dates = re.findall(r'\b20\d\d-\d\d-\d\d\b', page.read_text(encoding='utf-8'))
    assert not dates, f'{page.name} names {dates}: history belongs in msg_docs/journal.md'
