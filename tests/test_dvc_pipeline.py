"""dvc.yaml: the grid DVC expands is the grid `sgf sweep` runs, each stage depends on exactly the params it
reads, and end to end in a temporary git repo on a tiny params file: `dvc repro` runs every stage once, a
second runs nothing, `dvc exp run -S train.n_demos=...` reruns exactly train and what follows, metrics and
plots show, and the outputs travel through a DVC remote to a fresh clone that is up to date."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from sgf_cli import config
from stages.cell import expand

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DVC = str(BIN / "dvc")
ENV = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "DVC_NO_ANALYTICS": "1",
       "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.com", "GIT_COMMITTER_NAME": "t",
       "GIT_COMMITTER_EMAIL": "t@example.com", "OMP_NUM_THREADS": "1"}
MAIN = ["train_expert", "collect", "augment", "train", "evaluate", "export", "deploy"]
TEAM = ["grid_expert@rendezvous-3", "grid_collect@rendezvous-3", "grid_augment@rendezvous-3"]
CELLS = ["grid@rendezvous-3-20-ma-gail-sad-0"]


def sh(*args: str, cwd: Path, check: bool = True) -> str:
    res = subprocess.run(args, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=600)
    out = res.stdout + res.stderr
    if check and res.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({res.returncode}):\n{out[-4000:]}")
    return out


def ran(output: str) -> list[str]:
    return re.findall(r"Running stage '([^']+)'", output)


def new_repo(path: Path, params: dict) -> Path:
    path.mkdir(parents=True)
    shutil.copy(ROOT / "dvc.yaml", path / "dvc.yaml")
    shutil.copy(ROOT / ".gitignore", path / ".gitignore")
    (path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    sh("git", "init", "-q", "-b", "main", cwd=path)
    sh(DVC, "init", "-q", cwd=path)
    sh(DVC, "config", "core.analytics", "false", cwd=path)
    sh("git", "add", "-A", cwd=path)
    sh("git", "commit", "-qm", "init", cwd=path)
    return path


def project_params() -> dict:
    return yaml.safe_load((ROOT / "params.yaml").read_text())


def tiny_params() -> dict:
    """A budget of seconds per stage: a 3-agent rendezvous of 20 steps, one grid cell."""
    p = project_params()
    p["task"].update(name="rendezvous", n_agents=3, params={"max_steps": 20})
    p["train_expert"].update(iterations=2, num_envs=4, rollout_steps=20, epochs=1, minibatches=1, checkpoint_every=1,
                             eval_episodes=2, warm_start="none", critic_warmup=0)
    p["collect"].update(episodes=3, num_envs=3)
    p["train"].update(n_demos=20, iterations=2, num_envs=4, rollout_steps=20, epochs=1, minibatches=1, disc_steps=1,
                      disc_batch=32, checkpoint_every=1)
    p["evaluate"].update(episodes=2, recovery_episodes=1)
    p["export"].update(pairs=2)
    p["deploy"].update(backend="sim", duration=1.0, heading_test=False)
    p["grid"].update(tasks=["rendezvous"], agents=[3], demos=[20], algos=["ma-gail"], variants=["sad"], seeds=[0])
    return p


# --- dvc.yaml against the code (fast) ----------------------------------------------------------------


def _resolved(tmp_path: Path, params: dict) -> dict:
    repo = new_repo(tmp_path / "repo", params)
    sh(DVC, "stage", "list", cwd=repo)  # parses
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        return {s.name: s for s in r.index.stages}


@pytest.mark.parametrize("paper", [False, True])
def test_dvc_runs_the_cells_sweep_runs(tmp_path, paper):
    params = project_params()
    if paper:
        params["paper"]["extent"] = ["full"]
    stages = _resolved(tmp_path, params)
    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump(params))
    teams, cells = expand(p)
    cmds = sorted(s.cmd for s in stages.values() if s.cmd.startswith("sgf cell "))
    want = sorted(f"sgf cell --params params.yaml --root {c.root} --task {c.task} --n-agents {c.n_agents} --demos "
                  f"{c.demos} --algo {c.algo} --variant {c.variant} --seed {c.seed}" for c in cells)
    assert cmds == want
    for c in cells:  # and DVC tracks the outputs sweep writes
        outs = {str(o) for s in stages.values() if s.cmd.startswith("sgf cell ") and f"--root {c.root} " in s.cmd
                and f"--task {c.task} --n-agents {c.n_agents} --demos {c.demos} --algo {c.algo} --variant "
                f"{c.variant} --seed {c.seed}" in s.cmd for o in s.outs}
        assert outs == {str(c.model), str(c.eval), str(c.metrics)}
    experts = sorted(str(o) for s in stages.values() if s.cmd.startswith("sgf train-expert") for o in s.outs)
    assert experts == sorted(["data/expert", *(str(t.expert) for t in teams)])
    assert len(cells) == (540 + 12 if paper else 12)


def test_stage_params_are_exactly_what_each_stage_reads(tmp_path):
    stages = _resolved(tmp_path, project_params())

    def params_of(name: str) -> set[str]:
        return {k for dep in stages[name].deps if type(dep).__name__ == "ParamsDependency" for k in dep.params}

    def keys(section: str, but: tuple[str, ...] = ()) -> set[str]:
        return {f"{section}.{f.name}" for f in dataclasses.fields(config.SECTIONS[section]) if f.name not in but}

    cell = params_of("grid@rendezvous-5-100-ma-airl-sad-0")
    assert cell == {"task.params", "evaluate"} | keys("train", ("algo", "sgda", "sad", "n_demos", "seed"))
    assert params_of("grid_collect@rendezvous-5") == {"task.params"} | keys("collect", ("expert",))
    assert params_of("collect") == {"task"} | keys("collect", ("expert",))
    assert params_of("train") == {"task", "train"}
    for name in ("train_expert", "augment", "evaluate", "export", "deploy", "report"):
        assert name in {k.split(".")[0] for k in params_of(name)}


# --- end to end (real stages, tiny budget; about 18 `sgf` processes, most of their time importing) ----
# One test, in order: under pytest-xdist the steps must share one worker and one repository.


@pytest.mark.slow
def test_repro_exp_run_metrics_plots_and_remote_round_trip(tmp_path):
    repo = new_repo(tmp_path / "repo", tiny_params())

    # dvc repro runs every stage once; a second runs nothing.
    first = sh(DVC, "repro", cwd=repo)
    assert sorted(ran(first)) == sorted([*MAIN, *TEAM, *CELLS, "report"])
    assert ran(sh(DVC, "repro", cwd=repo)) == []
    sh("git", "add", "-A", cwd=repo)
    sh("git", "commit", "-qm", "first run", cwd=repo)

    # Changing train.n_demos (as an experiment) reruns train and what follows, nothing before, no grid cell.
    exp = sh(DVC, "exp", "run", "-S", "train.n_demos=30", cwd=repo)
    assert sorted(ran(exp)) == sorted(["train", "evaluate", "export", "deploy", "report"])
    assert yaml.safe_load((repo / "params.yaml").read_text())["train"]["n_demos"] == 30
    assert json.loads((repo / "data/eval/metrics.json").read_text())["demos"] == 30

    # Results in dvc metrics show/diff, curves in dvc plots show.
    shown = json.loads(sh(DVC, "metrics", "show", "--json", cwd=repo))
    files = {f for rev in shown.values() for f in rev.get("data", {})}
    assert {"data/eval/metrics.json", "data/deploy/metrics.json", "data/expert/metrics.json"} <= files
    assert any(f.startswith("data/grid/cells/") for f in files)
    diff = json.loads(sh(DVC, "metrics", "diff", "HEAD", "--json", cwd=repo))
    assert "data/eval/metrics.json" in diff  # n_demos 20 -> 30 changed the evaluation
    plots = json.loads(sh(DVC, "plots", "show", "--json", cwd=repo))
    names = " ".join(plots.get("data", plots))
    assert "dvclive/plots/metrics" in names and "main_figure.png" in names

    # The outputs travel through a remote to a fresh clone, which is up to date and reruns nothing.
    sh(DVC, "remote", "add", "-f", "-d", "store", str(tmp_path / "remote"), cwd=repo)
    sh("git", "add", "-A", cwd=repo)
    sh("git", "commit", "-qm", "n_demos 30, with a remote", cwd=repo)
    sh(DVC, "push", cwd=repo)
    clone = tmp_path / "clone"
    sh("git", "clone", "-q", str(repo), str(clone), cwd=tmp_path)
    assert not (clone / "data").exists()
    sh(DVC, "pull", cwd=clone)
    assert (clone / "data/eval/metrics.json").read_text() == (repo / "data/eval/metrics.json").read_text()
    status = sh(DVC, "status", cwd=clone)
    assert "up to date" in status, status
    assert ran(sh(DVC, "repro", cwd=clone)) == []
