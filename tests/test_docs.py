"""The README and the pages of docs/: every page linked from the README, every relative link and
picture found, the README a user's length."""

from __future__ import annotations

import re

import pytest
from hydra_helpers import REPO

PAGES = sorted((REPO / "docs").glob("*.md"))
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_every_docs_page_is_linked_from_the_readme():
    readme = (REPO / "README.md").read_text()
    assert PAGES, "docs/ has no page"
    assert [p.name for p in PAGES if f"](docs/{p.name})" not in readme] == []


def test_the_readme_is_a_users_length_with_its_two_commands_first():
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) <= 220
    first_block = re.search(r"```bash\n(.*?)```", readme, re.S).group(1)
    assert "python -m rnnpose.train +experiment=quickstart" in first_block and "python -m pytest" in first_block


@pytest.mark.parametrize("page", [REPO / "README.md", REPO / "sweeps" / "README.md", *PAGES], ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_and_pictures_exist(page):
    missing = [m.group(1) for m in LINK.finditer(page.read_text())
               if "://" not in m.group(1) and not (page.parent / m.group(1)).exists()]
    assert missing == []
