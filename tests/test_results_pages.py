"""The committed study pages are what `sgf study` makes of the committed cells today: each page's own Remake
command, run again, writes the same Markdown and study.json. Pages left behind by a change to the study's
code, or cells harvested without remaking their pages, fail here rather than in a reader's hands."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest
from cli_support import run_cli

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["docs/results/sample-efficiency", "docs/results/sample-efficiency-pilot"]


def remake_args(pages: Path) -> list[str]:
    """The `sgf study ...` line of a task page's Remake block, as argv after `sgf`."""
    page = sorted(pages.glob("*-n*.md"))[0]
    line = next(ln for ln in page.read_text().splitlines() if ln.startswith("sgf study "))
    return shlex.split(line)[1:]


@pytest.mark.parametrize("pages", PAGES)
def test_committed_pages_are_what_their_remake_command_writes(pages, tmp_path, monkeypatch, capsys):
    args = remake_args(ROOT / pages)
    at = args.index("--out")
    assert args[at + 1] == pages, "the page's remake command writes somewhere else"
    out = tmp_path / "out"
    args[at + 1] = str(out)
    monkeypatch.chdir(ROOT)
    code, _, err = run_cli(monkeypatch, capsys, *args)
    assert code == 0, err
    committed = sorted(f for f in (ROOT / pages).iterdir() if f.suffix in (".md", ".json"))
    assert {f.name for f in committed} == {f.name for f in out.iterdir() if f.suffix in (".md", ".json")}
    stale = [f.name for f in committed if (out / f.name).read_text().replace(str(out), pages) != f.read_text()]
    assert not stale, f"{pages}: {stale} differ from what their remake command writes (run it and commit)"
