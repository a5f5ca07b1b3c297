"""The dvclive logger writes its files and nothing else, wherever a user runs it."""

from __future__ import annotations

import subprocess

import pytest

from stages.tracking import Tracker


def git(cwd, *args: str) -> str:
    return subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=cwd, check=True,
                          capture_output=True, text=True).stdout


@pytest.mark.parametrize("commit", [False, True])
def test_tracker_in_a_plain_git_repo(tmp_path, monkeypatch, commit):
    """dvclive itself fails in a Git repo with no commit, and in one without DVC runs `dvc init`
    and stages .dvc/ in the user's index; ours does neither."""
    git(tmp_path, "init", "-q")
    if commit:
        (tmp_path / "a.txt").write_text("a")
        git(tmp_path, "add", "a.txt")
        git(tmp_path, "commit", "-qm", "a")
    monkeypatch.chdir(tmp_path)
    t = Tracker(tmp_path / "run" / "dvclive")
    t.log({"loss": 1.5, "nan": float("nan")})
    t.log({"loss": 0.5})
    t.close()
    assert (tmp_path / "run" / "dvclive" / "plots" / "metrics" / "loss.tsv").read_text().split() == [
        "step", "loss", "0", "1.5", "1", "0.5"]
    assert not (tmp_path / "run" / "dvclive" / "plots" / "metrics" / "nan.tsv").exists()
    assert not (tmp_path / ".dvc").exists() and not (tmp_path / ".dvcignore").exists()
    assert git(tmp_path, "status", "--porcelain") == "?? run/\n"
