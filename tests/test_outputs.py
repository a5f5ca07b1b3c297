"""--out never destroys what sgf did not write: inputs, foreign folders, files, the working folder; one
run at a time per output. Each case is the user's command line, checked for a one-line error, a non-zero
exit, and every file it named still there, byte for byte."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

import pytest

from sgf_cli.config import AugmentConfig, CollectConfig, EvaluateConfig, ExportConfig, ReportConfig, TaskConfig
from sgf_cli.errors import SgfError
from stages import augment, collect, evaluate, export, report, train
from stages.io import MARKER, atomic_dir, check_out, claim
from tests.cli_support import run_cli
from tests.test_train import TINY

TASK = TaskConfig(name="rendezvous", n_agents=3, params={"max_steps": 30})


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """A user's folder: demos, their augmented copy, a trained model and its evaluation, all sgf's."""
    d = tmp_path_factory.mktemp("project")
    data = d / "data"
    collect.run(TASK, CollectConfig(expert="scripted", episodes=6, seed=1), data / "demos.parquet")
    augment.run(AugmentConfig(), data / "demos.parquet", data / "demos_aug.parquet", None)
    train.run(TASK, TINY, data / "demos_aug.parquet", data / "model")
    evaluate.run(None, EvaluateConfig(episodes=2, recovery_episodes=1), data / "model", data / "eval")
    return d


@pytest.fixture
def user(project, monkeypatch) -> Path:
    monkeypatch.chdir(project)
    return project


@pytest.mark.parametrize("args", [
    ["train", "--demos", "data/demos_aug.parquet", "--out", "data"],
    ["evaluate", "--model", "data/model", "--out", "data/model"],
    ["evaluate", "--model", "data/model", "--out", "data"],
    ["export", "--policy", "data/model", "--out", "data"],
    ["deploy", "--backend", "sim", "--policy", "data/model", "--out", "data/model"],
    ["report", "data/eval", "--out", "data"],
    ["augment", "--in", "data/demos.parquet", "--out", "data/demos.parquet"],
    ["collect", "--expert", "data/model", "--out", "data/model", "--episodes", "1"],
])
def test_an_output_that_is_or_holds_an_input_is_refused(user, monkeypatch, capsys, args):
    before = snapshot(user)
    forced = [] if args[0] in ("augment", "collect") else ["--force"]  # these write files: no --force
    code, out, err = run_cli(monkeypatch, capsys, *args, *forced)
    assert code != 0
    assert "input" in err and len(err.strip().splitlines()) == 1, err
    assert snapshot(user) == before


@pytest.mark.parametrize("stage_args", [
    ["train", "--demos", "data/demos_aug.parquet"],
    ["evaluate", "--model", "data/model"],
    ["export", "--policy", "data/model"],
    ["report", "data/eval"],
])
def test_a_folder_sgf_did_not_write_is_refused_unless_forced(user, monkeypatch, capsys, stage_args, tmp_path):
    mine = user / "mine"
    (mine / "notes").mkdir(parents=True, exist_ok=True)
    (mine / "notes" / "thesis.tex").write_text("three years of work\n")
    before = snapshot(user)
    code, _, err = run_cli(monkeypatch, capsys, *stage_args, "--out", "mine", "--set", "train.iterations=1")
    assert code != 0 and "did not write" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert snapshot(user) == before


def test_force_replaces_a_foreign_folder_and_a_rerun_replaces_its_own(user, monkeypatch, capsys):
    foreign = user / "foreign_eval"
    foreign.mkdir(exist_ok=True)
    (foreign / "old.txt").write_text("x")
    args = ["evaluate", "--model", "data/model", "--out", "foreign_eval", "--set", "evaluate.episodes=2",
            "--set", "evaluate.recovery_episodes=1"]
    assert run_cli(monkeypatch, capsys, *args)[0] != 0
    assert run_cli(monkeypatch, capsys, *args, "--force")[0] == 0
    assert not (foreign / "old.txt").exists() and (foreign / MARKER).is_file() and (foreign / "metrics.json").is_file()
    code, _, err = run_cli(monkeypatch, capsys, *args)  # its own folder now: replaced without --force
    assert code == 0, err


def test_an_empty_folder_is_taken(user, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_dir(empty) as d:
        (d / "a").write_text("a")
    assert (empty / "a").read_text() == "a" and (empty / MARKER).is_file()


def test_an_existing_file_is_refused_as_a_folder_output(user, monkeypatch, capsys):
    f = user / "results.txt"
    f.write_text("keep me\n")
    code, _, err = run_cli(monkeypatch, capsys, "evaluate", "--model", "data/model", "--out", "results.txt",
                           "--force")
    assert code != 0 and "is a file" in err and len(err.strip().splitlines()) == 1
    assert f.read_text() == "keep me\n"
    assert not list(user.glob(".results.txt*"))  # no hidden .old copy left behind


def test_a_folder_is_refused_as_a_file_output(user, monkeypatch, capsys):
    code, _, err = run_cli(monkeypatch, capsys, "augment", "--in", "data/demos.parquet", "--out", "data/eval")
    assert code != 0 and "is a folder" in err
    assert (user / "data" / "eval" / "metrics.json").is_file()


@pytest.mark.parametrize("out", [".", "..", "./"])
def test_the_working_folder_is_refused(user, monkeypatch, capsys, out):
    before = snapshot(user)
    code, _, err = run_cli(monkeypatch, capsys, "evaluate", "--model", "data/model", "--out", out, "--force")
    assert code != 0 and "folder this runs in" in err and len(err.strip().splitlines()) == 1
    assert snapshot(user) == before


def test_an_unwritable_output_is_one_line(tmp_path):
    # /proc refuses new entries even to root (the tests may run as root, for whom permissions are no bar).
    with pytest.raises(SgfError, match="cannot write"), claim(Path("/proc/sgf-no/out")):
        pass


def test_a_second_run_into_the_same_output_is_refused_while_the_first_holds_it(tmp_path):
    out = tmp_path / "run"
    with claim(out):
        lock = tmp_path / ".run.lock"
        assert lock.read_text().strip() == str(os.getpid())
        with pytest.raises(SgfError, match="being written by another sgf run"), claim(out):
            pass
        fd = os.open(lock, os.O_RDWR)  # what another process would see: the lock is held
        with pytest.raises(BlockingIOError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(fd)
    assert not lock.exists()
    with claim(out):  # free again once the first run ends
        pass


def test_a_stage_run_into_a_held_output_is_refused(user, tmp_path):
    out = tmp_path / "eval"
    with claim(out), pytest.raises(SgfError, match="another sgf run"):
        evaluate.run(None, EvaluateConfig(episodes=2, recovery_episodes=1), user / "data/model", out)
    assert not out.exists()


def test_report_refuses_to_overwrite_its_inputs_folder(user):
    before = snapshot(user)
    with pytest.raises(SgfError, match="input"):
        report.run(ReportConfig(), [user / "data" / "eval"], user / "data", force=True)
    assert snapshot(user) == before


def test_export_into_a_fresh_folder_still_works(user, tmp_path):
    res = export.run(ExportConfig(pairs=2), str(user / "data" / "model"), tmp_path / "exp")
    assert (tmp_path / "exp" / "policy.onnx").is_file() and res["task"] == "rendezvous"


def test_check_out_allows_an_output_beside_or_below_an_input(tmp_path):
    (tmp_path / "cell" / "model").mkdir(parents=True)
    check_out(tmp_path / "cell" / "eval", (tmp_path / "cell" / "model",))
    check_out(tmp_path / "cell" / "model" / "eval", (tmp_path / "cell" / "model",))


def test_a_symlinked_output_is_refused(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    with pytest.raises(SgfError, match="symbolic link"):
        check_out(tmp_path / "link")


def test_evaluate_never_writes_over_its_expert(user, tmp_path):
    from sgf_cli.config import TrainExpertConfig
    from stages import train_expert

    expert = tmp_path / "expert"
    train_expert.run(TASK, TrainExpertConfig(expert="scripted", eval_episodes=2), expert)
    before = snapshot(expert)
    with pytest.raises(SgfError, match="input"):
        evaluate.run(None, EvaluateConfig(episodes=2, recovery_episodes=1, expert=str(expert)), user / "data/model",
                     expert, force=True)
    assert snapshot(expert) == before
