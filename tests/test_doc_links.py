"""Every relative link in the project's Markdown resolves to a file in the repository.

Results folders get replaced (a 20-seed run folded into a 50-seed one, an earlier executor's
tables superseded); a link left pointing at a removed folder is a dead end on GitHub.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARKDOWN = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")),
            *sorted((ROOT / "benchmarks").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def relative_links(text):
    """The targets of `[..](target)` links that name a path (no scheme, not a bare anchor)."""
    for target in LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue
        yield target.split("#", 1)[0]


def test_the_link_pattern_finds_relative_targets_and_skips_urls_and_anchors():
    text = "[a](docs/x.md) [b](https://e.org/y) [c](#here) [d](dir/z.png#frag) ![e](f.png)"
    assert list(relative_links(text)) == ["docs/x.md", "dir/z.png", "f.png"]


@pytest.mark.parametrize("page", MARKDOWN, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    missing = [t for t in relative_links(page.read_text()) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to missing files: {missing}"
