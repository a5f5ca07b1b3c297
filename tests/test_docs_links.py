"""The project's Markdown, read as a reader clicks it: every relative link (and image) names a file or folder
that exists in the repository, and none leaves it. Pages are moved and renamed as the study grows; a link
left behind is the first thing a new user meets."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^\s*```.*?^\s*```", re.S | re.M)


def markdown_files() -> list[Path]:
    """The tracked Markdown (git's list, so a scratch file in the checkout is not read)."""
    out = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.stdout.split()]


def broken_links(page: Path, root: Path = ROOT) -> list[str]:
    """The relative links of one page that do not resolve inside the repository `root`: 'TARGET (why)'."""
    bad = []
    for target in LINK.findall(FENCE.sub("", page.read_text())):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL or an anchor on the same page
        path = (page.parent / target.split("#")[0]).resolve()
        if not path.is_relative_to(root):
            bad.append(f"{target} (outside the repository)")
        elif not path.exists():
            bad.append(f"{target} (missing)")
    return bad


def test_every_relative_link_resolves():
    pages = markdown_files()
    assert any(p.name == "README.md" and p.parent == ROOT for p in pages)
    bad = {str(p.relative_to(ROOT)): b for p in pages if (b := broken_links(p))}
    assert not bad, bad


def test_a_missing_or_outside_target_is_found(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "there.md").write_text("x")
    page = tmp_path / "docs" / "page.md"
    page.write_text("[ok](there.md) [anchor](#a) [web](https://example.org) [gone](gone.md#x)\n"
                    "![up](../../elsewhere.png)\n```sh\n[not a link](in-code.md)\n```\n")
    assert broken_links(page, tmp_path) == ["gone.md#x (missing)", "../../elsewhere.png (outside the repository)"]
