"""dvc.yaml: the grid DVC expands is the grid `sgf sweep` runs, each stage depends on exactly the params it
reads and on the code it runs, nothing is made by two stages, the DAG is the one the README draws, and the
metrics DVC reads are numbers only (the stages' commands run in-process on tiny params); and end to end in a
temporary git repo on a tiny params file: `dvc repro` runs every stage once, a second runs nothing, `dvc exp
run -S train.n_demos=...` reruns exactly train and what follows, metrics and plots show, and the outputs
travel through a DVC remote to a fresh clone that is up to date."""

from __future__ import annotations

import ast
import dataclasses
import functools
import json
import math
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from sgf_cli import config
from stages.grid import expand
from stages.io import scores

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DVC = str(BIN / "dvc")
ENV = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "DVC_NO_ANALYTICS": "1",
       "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.com", "GIT_COMMITTER_NAME": "t",
       "GIT_COMMITTER_EMAIL": "t@example.com", "OMP_NUM_THREADS": "1"}
MAIN = ["train", "evaluate", "export", "deploy"]  # the one run, on the grid's team
TEAM = ["grid_expert@rendezvous-3", "grid_collect@rendezvous-3", "grid_augment@rendezvous-3"]
CELLS = ["grid@rendezvous-3-20-ma-gail-sad-0"]
CELL_ID = "rendezvous-n3-m20-ma-gail-sad-s0"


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
    for code in ("sgf_cli", "stages"):  # the stages' code deps (the sgf command itself is the installed one)
        shutil.copytree(ROOT / code, path / code, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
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
    teams, cells = expand(config.Params.read(p))
    cmds = sorted(s.cmd for s in stages.values() if s.cmd.startswith("sgf cell "))
    want = sorted(f"sgf cell --params params.yaml --root {c.root} --task {c.task} --n-agents {c.n_agents} --demos "
                  f"{c.demos} --algo {c.algo} --variant {c.variant} --seed {c.seed}" for c in cells)
    assert cmds == want
    for c in cells:  # and DVC tracks the outputs sweep writes
        outs = {str(o) for s in stages.values() if s.cmd.startswith("sgf cell ") and f"--root {c.root} " in s.cmd
                and f"--task {c.task} --n-agents {c.n_agents} --demos {c.demos} --algo {c.algo} --variant "
                f"{c.variant} --seed {c.seed}" in s.cmd for o in s.outs}
        assert outs == {str(c.model), str(c.eval), str(c.metrics), str(c.scores)}
    # Each team's expert, demos and D4 images are made by one stage each, and by none other: the one run
    # (train, evaluate, export, deploy) trains on a grid team and makes no expert or demos of its own.
    for command, product in (("train-expert", "expert"), ("collect", "demos"), ("augment", "demos_aug")):
        made = sorted(str(o) for s in stages.values() if s.cmd.split()[1] == command for o in s.outs)
        assert made == sorted(str(getattr(t, product)) for t in teams), command
    assert len(cells) == (540 + 12 if paper else 12)


def _outs(stages: dict) -> dict[str, str]:
    """Every output path -> the one stage that writes it."""
    by: dict[str, str] = {}
    for name, s in stages.items():
        for o in s.outs:
            assert str(o) not in by, f"{o}: written by {by[str(o)]} and {name}"
            by[str(o)] = name
    return by


def _edges(stages: dict) -> set[tuple[str, str]]:
    """(producer, consumer): a dep of the consumer is, holds or lies in an output of the producer."""
    by = _outs(stages)
    edges = set()
    for name, s in stages.items():
        for d in s.deps:
            if type(d).__name__ == "ParamsDependency" or _is_code(str(d)):
                continue
            makers = {m for o, m in by.items() if o == str(d) or o.startswith(f"{d}/") or str(d).startswith(f"{o}/")}
            assert makers, f"{name}: no stage makes its dependency {d}"
            edges |= {(m, name) for m in makers}
    return edges


@pytest.mark.parametrize("paper", [False, True])
def test_nothing_is_made_twice_and_the_dag_is_the_readmes(tmp_path, paper):
    """Every output has one stage; every data input is some stage's output; the one run hangs off the grid's
    team of the params' task (train -> evaluate, train -> export -> deploy -> report), as dvc.yaml's header
    and the README draw it."""
    params = project_params()
    if paper:
        params["paper"]["extent"] = ["full"]
    stages = _resolved(tmp_path, params)
    edges = _edges(stages)
    team = f"{params['task']['name']}-{params['task']['n_agents']}"
    one_run = {(a, b) for a, b in edges if {a, b} & set(MAIN)}
    reports = ["report", "paper_report@full"] if paper else ["report"]
    assert one_run == {(f"grid_collect@{team}", "train"), (f"grid_augment@{team}", "train"),
                       (f"grid_expert@{team}", "evaluate"), ("train", "evaluate"), ("train", "export"),
                       ("export", "deploy"), *(("deploy", r) for r in reports)}
    cells = {n for n in stages if n.startswith("grid@")}
    assert {a for a, b in edges if b == "report"} == cells | {"deploy"}
    # The chain lines of dvc.yaml's header are the README's.
    head = (ROOT / "dvc.yaml").read_text().split("\nstages:\n")[0]
    chain = textwrap.dedent("\n".join(line[1:] for line in head.splitlines() if "->" in line))
    assert chain.count("\n") == 3 and chain in (ROOT / "README.md").read_text(), chain


# --- the code each stage runs --------------------------------------------------------------------------

# Project files a stage runs that do not change what it computes, so no stage lists them (see dvc.yaml).
NOT_RESULTS = {"sgf_cli/__init__.py", "sgf_cli/cli.py", "sgf_cli/config.py", "sgf_cli/errors.py", "sgf_cli/logs.py",
               "sgf_cli/task_names.py", "stages/__init__.py", "stages/io.py"}


def _is_code(path: str) -> bool:
    return path.startswith(("sgf_cli/", "stages/")) or path in ("sgf_cli", "stages")


def _module_file(name: str) -> str | None:
    p = Path(*name.split("."))
    for f in (p / "__init__.py", p.with_suffix(".py")):
        if (ROOT / f).is_file():
            return f.as_posix()
    return None


@functools.cache
def _imports(path: str, top_level_only: bool) -> frozenset[str]:
    """The project files a module imports: at its top level only (what importing it runs), or anywhere."""
    tree = ast.parse((ROOT / path).read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    package = path.rsplit("/", 1)[0].replace("/", ".") if not path.endswith("__init__.py") else \
        path[: -len("/__init__.py")].replace("/", ".")
    names = set()
    for n in nodes:
        if isinstance(n, ast.Import):
            names |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            base = n.module or ""
            if n.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - n.level + 1] + ([n.module] if n.module else []))
            names.add(base)
            names |= {f"{base}.{a.name}" for a in n.names}  # the names that are submodules
    return frozenset(f for f in map(_module_file, names) if f is not None)


def _covered(path: str, deps: set[str]) -> bool:
    return any(path == d or path.startswith(f"{d}/") for d in deps)


def _code_deps(stage) -> set[str]:
    return {str(d) for d in stage.deps if type(d).__name__ != "ParamsDependency" and _is_code(str(d))}


@pytest.mark.parametrize("paper", [False, True])
def test_every_stage_lists_the_code_it_runs(tmp_path, paper):
    """Each stage's code deps exist; they hold its own module (stages/COMMAND.py) and every project file that
    importing it runs (its top-level imports, followed), less NOT_RESULTS; each one listed is something the
    module imports somewhere (no stale deps); and a cell lists the code of both train and evaluate."""
    params = project_params()
    if paper:
        params["paper"]["extent"] = ["full"]
    stages = _resolved(tmp_path, params)
    checked = set()
    for name, s in stages.items():
        deps = _code_deps(s)
        assert deps, f"{name} lists no code"
        if (s.cmd.split()[1], frozenset(deps)) in checked:  # the matrix's other entries: the same code
            continue
        checked.add((s.cmd.split()[1], frozenset(deps)))
        for d in deps:
            assert (ROOT / d).exists(), f"{name}: code dep {d} does not exist"
            assert d not in NOT_RESULTS, f"{name}: {d} does not change what a stage computes (see dvc.yaml)"
        module = f"stages/{s.cmd.split()[1].replace('-', '_')}.py"
        assert module in deps, f"{name} runs {module} but does not list it"
        # Everything importing the listed modules runs, followed through the project.
        todo = [module, *(d for d in deps if d.endswith(".py"))]
        seen: set[str] = set()
        while todo:
            f = todo.pop()
            if f in seen or f in NOT_RESULTS:
                continue
            seen.add(f)
            assert _covered(f, deps), f"{name}: runs {f} (imported on the way from {module}) but does not list it"
            todo += _imports(f, top_level_only=True)
        # Nothing listed that the stage never imports (anywhere in its functions, followed).
        todo, reach = [module], set()
        while todo:
            f = todo.pop()
            if f not in reach:
                reach.add(f)
                todo += _imports(f, top_level_only=False)
        for d in deps:
            if d.endswith(".py") or (ROOT / d).is_dir():
                assert any(_covered(f, {d}) for f in reach), f"{name}: lists {d}, which {module} never imports"
    code = {n: _code_deps(s) for n, s in stages.items()}
    for name in (n for n in stages if stages[n].cmd.startswith("sgf cell ")):
        assert all(_covered(d, code[name]) for d in code["train"] | code["evaluate"]), name


def test_a_code_dep_can_fail():
    """The check above sees a missing module: train without sgf_cli/irl, whose trainer train.py imports."""
    imported = _imports("stages/train.py", top_level_only=True)
    assert "sgf_cli/irl/trainer.py" in imported
    assert not _covered("sgf_cli/irl/trainer.py", {"stages/train.py", "sgf_cli/marl"})


def test_stage_params_are_exactly_what_each_stage_reads(tmp_path):
    stages = _resolved(tmp_path, project_params())

    def params_of(name: str) -> set[str]:
        return {k for dep in stages[name].deps if type(dep).__name__ == "ParamsDependency" for k in dep.params}

    def keys(section: str, but: tuple[str, ...] = ()) -> set[str]:
        return {f"{section}.{f.name}" for f in dataclasses.fields(config.SECTIONS[section]) if f.name not in but}

    cell = params_of("grid@rendezvous-5-100-ma-airl-sad-0")
    # a grid cell never retrains: the retrain_ keys are not read (cell_job holds them at their absent values)
    assert cell == {"task.params", "evaluate"} | keys("train", (
        "algo", "sgda", "sad", "n_demos", "seed", "retrain_reward", "retrain_snapshot", "retrain_restarts",
        "retrain_probe"))
    assert params_of("grid_collect@rendezvous-5") == {"task.params"} | keys("collect", ("expert",))
    assert params_of("grid_expert@rendezvous-5") == {"task.params", "train_expert"}
    assert params_of("grid_augment@rendezvous-5") == {"task.params", "augment"}
    assert params_of("train") == {"task", "train"}
    for name in ("evaluate", "export", "deploy", "report"):
        assert name in {k.split(".")[0] for k in params_of(name)}


def test_dvc_plots_output_is_git_ignored():
    """`dvc plots show` writes dvc_plots/ where it runs: never something to commit."""
    for path in ("dvc_plots/index.html", "docs/dvc_plots/index.html"):
        assert subprocess.run(["git", "check-ignore", "-q", path], cwd=ROOT).returncode == 0, path


# --- metrics: numbers for DVC, the record beside them ------------------------------------------------


def test_scores_are_the_finite_numbers_of_a_record():
    """What DVC reads of a metrics record: its finite numbers, flattened; not its identity, paths, hashes,
    curves, flags or missing values (a NaN correlation of bc)."""
    record = {"task": "rendezvous", "algo": "bc", "demos": 10, "return_mean": -90.5, "reward_pearson_all": math.nan,
              "curve": [-170.0, -120.0], "expert": "data/grid/teams/rendezvous-n10/expert", "armed": True,
              "url": None, "tick_ms": {"p99": 8.5, "max": math.inf},
              "cell": {"id": "rendezvous-n10-m10-bc-none-s0", "config_hash": "fce14f0d", "train_s": 1.78},
              "eval": {"mappo": {"return_mean": -23.7, "episodes": 50}}}
    assert scores(record) == {"cell.train_s": 1.78, "demos": 10, "eval.mappo.episodes": 50,
                              "eval.mappo.return_mean": -23.7, "return_mean": -90.5, "tick_ms.p99": 8.5}
    import numpy as np
    import torch

    assert scores({"a": np.float32(0.5), "b": np.int64(3), "c": torch.tensor(2.0), "d": np.array([1.0, 2.0])}) == {
        "a": 0.5, "b": 3, "c": 2.0}


def _shown_metrics(repo: Path) -> dict[str, dict]:
    """`dvc metrics show --json` of the workspace: every declared file read, and nothing in it but finite
    numbers (a string, list or nested table would be columns of paths and hashes)."""
    shown = json.loads(sh(DVC, "metrics", "show", "--json", cwd=repo))
    files = {}
    for rev in shown.values():
        assert "error" not in rev, rev
        for f, entry in rev.get("data", {}).items():
            assert "error" not in entry and "data" in entry, f"{f}: {entry}"
            data = entry["data"]
            bad = {k: v for k, v in data.items() if isinstance(v, bool) or not isinstance(v, (int, float))
                   or not math.isfinite(v)}
            assert data and not bad, f"{f}: not numbers: {bad}"
            files[f] = data
    return files


def _argv(cmd: str) -> list[str]:
    """A stage's command as its shell splits it ($(...) and quotes included), less the leading `sgf`."""
    out = subprocess.run(["bash", "-c", f'printf "%s\\0" {cmd}'], capture_output=True, text=True, check=True).stdout
    argv = out.split("\0")[:-1]
    assert argv[0] == "sgf", argv
    return argv[1:]


def test_every_stage_writes_its_outs_and_numeric_metrics(tmp_path, monkeypatch):
    """Every stage's command, run in-process in the DAG's order on tiny params, writes the outputs its stage
    declares; the metrics files dvc.yaml declares (read by dvc metrics show) hold numbers only, and the
    metrics.json beside each is still the whole record, with the strings sgf report and sgf study read."""
    from typer.testing import CliRunner

    from sgf_cli.cli import app

    params = tiny_params()
    params["evaluate"]["clip"] = False  # seconds of GIF rendering this test does not look at
    stages = _resolved(tmp_path, params)
    repo = tmp_path / "repo"
    order = [*TEAM, *CELLS, *MAIN, "report"]
    assert sorted(order) == sorted(stages)
    monkeypatch.chdir(repo)
    for name in order:
        res = CliRunner().invoke(app, _argv(stages[name].cmd))
        assert res.exit_code == 0, f"{name}: {res.output}\n{res.exception!r}"
        for o in stages[name].outs:
            assert (repo / str(o)).exists(), f"{name} did not write {o}"
    files = _shown_metrics(repo)
    assert set(files) == {"data/eval/scores.json", "data/deploy/scores.json", "data/model/scores.json",
                          "data/grid/teams/rendezvous-n3/expert/scores.json", f"data/grid/cells/{CELL_ID}/scores.json"}
    assert len({k for shown in files.values() for k in shown}) < 100  # columns of `dvc metrics show`
    for f, shown in files.items():
        record = json.loads((repo / f).with_name("metrics.json").read_text())
        assert shown == pytest.approx(scores(record)), f
        assert isinstance(record["task"], str), f  # the identity stays in the record
    cell = json.loads((repo / "data/grid/cells" / CELL_ID / "metrics.json").read_text())
    assert (cell["algo"], cell["variant"], cell["cell"]["id"]) == ("ma-gail", "sad", CELL_ID)
    assert json.loads((repo / "data/report/report.json").read_text())["runs"] == 1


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

    # Results in dvc metrics show/diff (numbers only), curves in dvc plots show.
    files = _shown_metrics(repo)
    assert {"data/eval/scores.json", "data/deploy/scores.json", "data/model/scores.json",
            "data/grid/teams/rendezvous-n3/expert/scores.json", f"data/grid/cells/{CELL_ID}/scores.json"} == set(files)
    diff = json.loads(sh(DVC, "metrics", "diff", "HEAD", "--json", cwd=repo))
    assert "data/eval/scores.json" in diff  # n_demos 20 -> 30 changed the evaluation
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
