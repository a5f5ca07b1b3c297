"""Running the `sgf` entry point in-process, as a user's shell would (exit code, stdout, stderr)."""

from __future__ import annotations

import sys

import pytest

from sgf_cli.cli import main


def run_cli(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["sgf", *args])
    with pytest.raises(SystemExit) as e:
        main()
    out, err = capsys.readouterr()
    return int(e.value.code or 0), out, err
