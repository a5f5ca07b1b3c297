"""sgf -v / -q / --log-file: results on stdout, diagnostics (log records, progress bars) on stderr."""

from __future__ import annotations

import dataclasses
import logging
import re
import subprocess
import sys

import pytest
import torch
from cli_support import run_cli

from sgf_cli import logs
from sgf_cli.data import collect, write_demos
from sgf_cli.envs import get_task
from sgf_cli.envs.rollout import scripted_policy

# The cheapest command with a note: a scripted expert (vicsek's rule), evaluated on two short episodes.
EXPERT = ("train-expert", "--task", "vicsek", "--n-agents", "4", "--set", "train_expert.eval_episodes=2",
          "--set", "task.params.max_steps=10", "--out", "expert")
NOTE = "vicsek N=4: the expert is the task's scripted rule; evaluating it"
STAMP = r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}"


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no params.yaml of the checkout applies
    yield
    logs.shutdown()


@pytest.fixture
def demos_with_extra(tmp_path):
    """A small demo file with a column augment cannot transform: augment warns, and shows a progress bar."""
    task = get_task("rendezvous", n_agents=3, max_steps=10)
    d = collect(task, scripted_policy(task, torch.Generator().manual_seed(0)), 2, 0, {"expert": "scripted"},
                num_envs=2)[0]
    d = dataclasses.replace(d, extra={"command": torch.zeros(len(d), task.n_agents, 2)})
    write_demos(tmp_path / "d.parquet", d)
    return tmp_path / "d.parquet"


def test_diagnostics_go_to_stderr_and_results_to_stdout(monkeypatch, capsys):
    code, out, err = run_cli(monkeypatch, capsys, *EXPERT)
    assert code == 0, err
    assert "wrote expert" in out and NOTE not in out
    assert err.strip() == NOTE  # the note alone: no debug records without -v, no level prefix on INFO


def test_quiet_keeps_results_and_warnings_but_drops_notes_and_bars(monkeypatch, capsys, demos_with_extra):
    code, out, err = run_cli(monkeypatch, capsys, "-q", *EXPERT)
    assert code == 0 and "wrote expert" in out and err == ""
    args = ("augment", "--in", str(demos_with_extra), "--out", "aug.parquet", "--check", "5")
    code, out, err = run_cli(monkeypatch, capsys, *args)
    assert code == 0 and "augment D4" in err  # the bar, without -q
    code, out, err = run_cli(monkeypatch, capsys, "-q", *args)
    assert code == 0 and "wrote aug.parquet" in out and out.count("check:") == 1
    assert err == "warning: augment: extra columns command are not transformable and were left out\n"


def test_verbose_shows_debug_records(monkeypatch, capsys):
    code, out, err = run_cli(monkeypatch, capsys, "-v", *EXPERT)
    assert code == 0 and "wrote expert" in out
    lines = err.splitlines()
    assert any(ln.startswith("debug: sgf ") and "train-expert --task vicsek" in ln for ln in lines), err
    assert NOTE in lines and not any(ln.startswith("debug:") for ln in out.splitlines())


def test_log_file_gets_every_record_with_its_time(monkeypatch, capsys, tmp_path):
    code, out, err = run_cli(monkeypatch, capsys, "--log-file", "logs/sgf.log", *EXPERT)
    assert code == 0 and "wrote expert" in out and err.strip() == NOTE  # stderr as without --log-file
    text = (tmp_path / "logs" / "sgf.log").read_text()
    assert re.search(rf"^{STAMP} DEBUG +sgf_cli\.cli: sgf .* train-expert --task vicsek", text, re.M), text
    assert re.search(rf"^{STAMP} INFO +stages\.train_expert: {re.escape(NOTE)}$", text, re.M), text
    assert "wrote expert" not in text  # results are not log records
    # Appended; and the error that ends a run is there too, while stderr keeps its one line under -q.
    code, out, err = run_cli(monkeypatch, capsys, "-q", "--log-file", "logs/sgf.log", *EXPERT[:-1], "expert",
                             "--resume")
    assert code == 2 and err.count("\n") == 1 and err.startswith("error: resume:"), err
    text2 = (tmp_path / "logs" / "sgf.log").read_text()
    assert text2.startswith(text) and re.search(rf"^{STAMP} ERROR +sgf\.exit: error: resume:", text2, re.M), text2


def test_the_flags_as_a_shell_runs_sgf(tmp_path):
    """As its own process (`python -m sgf_cli.cli` runs the CLI module as __main__), debug records included."""
    p = subprocess.run([sys.executable, "-m", "sgf_cli.cli", "-v", *EXPERT], capture_output=True, text=True,
                       cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "wrote expert" in p.stdout and "wrote" not in p.stderr and NOTE not in p.stdout
    assert re.search(r"^debug: sgf \S+ in .*: -v train-expert", p.stderr, re.M) and NOTE in p.stderr.splitlines()


def test_verbose_and_quiet_conflict(monkeypatch, capsys):
    code, out, err = run_cli(monkeypatch, capsys, "-v", "-q", *EXPERT)
    assert code == 2 and err == "error: -v and -q: choose one\n" and out == ""


def test_a_log_line_under_a_progress_bar_is_a_line_of_its_own(capsys):
    logs.configure()
    with logs.progress(total=3, desc="work", mininterval=0) as bar:
        bar.update()
        logging.getLogger("stages.anything").info("a note")
        bar.update()
    err = capsys.readouterr().err
    line = next(ln for ln in err.split("\n") if "a note" in ln)
    assert line.split("\r")[-1] == "a note", repr(err)  # the bar was cleared first, then redrawn below


def test_quiet_hides_progress_bars_and_the_library_configures_nothing(capsys):
    root = logging.getLogger()
    before = list(root.handlers)
    import stages.sweep  # noqa: F401  (imports every stage it runs)

    assert root.handlers == before
    logs.configure(-1)
    with logs.progress(total=3, desc="work") as bar:
        bar.update(3)
    assert capsys.readouterr().err == ""
    logs.shutdown()
    assert root.handlers == before


def test_deploy_shows_a_live_status_line_unless_quiet(monkeypatch, capsys):
    args = ("deploy", "--backend", "sim", "--policy", "scripted", "--task", "rendezvous", "--n-agents", "3",
            "--duration", "2.5", "--out", "run")
    code, out, err = run_cli(monkeypatch, capsys, *args)
    assert code == 0, err
    assert re.search(r"deploy 1/3 s \|.*\| 20\.0 Hz, 3/3 robots ok, spread \d+\.\d\d m", err), repr(err)
    assert "robots ok" not in out and "wrote run/run.parquet" in out
    code, out, err = run_cli(monkeypatch, capsys, "-q", *args[:-1], "run2")
    assert code == 0 and err == "" and "wrote run2/run.parquet" in out
