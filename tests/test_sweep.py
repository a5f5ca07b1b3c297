"""`sgf sweep`: teams before cells, failures reported while the others go on, complete cells skipped and
half-written ones redone, and the local and Ray backends writing the same cells `sgf report` reads alike."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from typer.testing import CliRunner

from sgf_cli.cli import app
from sgf_cli.config import Params, SweepConfig
from stages import sweep
from stages.cell import team_complete
from stages.grid import Cell

ROOT = Path(__file__).resolve().parents[1]
GOOD = [Cell("data/grid", "rendezvous", 3, 20, "ma-gail", v, 0) for v in ("none", "sad")]
BAD = Cell("data/grid", "rendezvous", 3, 99999, "ma-gail", "sad", 0)  # more demos than the file holds


def tiny_params(path: Path, demos: list[int], variants: list[str]) -> Path:
    """The project's params.yaml with a budget of seconds: a 3-agent rendezvous of 20 steps."""
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["task"].update(name="rendezvous", n_agents=3, params={"max_steps": 20})
    p["train_expert"].update(iterations=2, num_envs=4, rollout_steps=20, epochs=1, minibatches=1, checkpoint_every=1,
                             eval_episodes=2, warm_start="none", critic_warmup=0)
    p["collect"].update(episodes=3, num_envs=3)
    p["train"].update(iterations=2, num_envs=4, rollout_steps=20, epochs=1, minibatches=1, disc_steps=1,
                      disc_batch=32, checkpoint_every=1)
    p["evaluate"].update(episodes=2, recovery_episodes=1)
    p["grid"].update(tasks=["rendezvous"], agents=[3], demos=demos, algos=["ma-gail"], variants=variants, seeds=[0])
    path.write_text(yaml.safe_dump(p, sort_keys=False))
    return path


def _metrics(project: Path, cell: Cell) -> dict:
    m = json.loads((project / cell.metrics).read_text())
    m["cell"] = {k: v for k, v in m["cell"].items() if not k.endswith("_s")}  # timings differ
    return {k: pytest.approx(v, rel=1e-5) if isinstance(v, float) else v for k, v in m.items()}


def _tensors(obj, prefix=""):
    """Every tensor in a saved object, as lists: the same weights, wherever they were trained."""
    if isinstance(obj, torch.Tensor):
        return {prefix: obj.tolist()}
    if isinstance(obj, dict):
        return {k: v for key, val in obj.items() for k, v in _tensors(val, f"{prefix}/{key}").items()}
    return {}


def test_sweep_failures_reruns_and_ray_alike(tmp_path, monkeypatch):
    """In order, in one test (under pytest-xdist the steps must share a worker): a local sweep with a failing
    cell, a rerun over a half-written cell, then the same cells on Ray."""
    project = tmp_path / "local"
    project.mkdir()
    params = tiny_params(project / "params.yaml", [20, 99999], ["sad"])
    monkeypatch.chdir(project)
    res = CliRunner().invoke(app, ["sweep", "--params", str(params), "-j", "2"])

    # A failing cell is reported with its error, and the others go on.
    assert res.exit_code == 1, res.output
    assert f"failed cell data/grid/cells/{BAD.id}" in res.output and "99999" in res.output
    assert "2 run, 0 already complete, 1 failed" in res.output  # the team and the good cell
    half, done = GOOD
    assert (project / done.metrics).is_file() and (project / done.model / "policy.pt").is_file()
    assert (project / done.scores).is_file()  # what dvc.yaml declares as the cell's metrics
    # the CPU kind it ran on: kernels, so bit-identity, differ between kinds
    record = json.loads((project / done.metrics).read_text())["cell"]
    assert record["cpu"] == torch.backends.cpu.get_cpu_capability()
    assert record["train_cpu_s"] > 0 and record["evaluate_cpu_s"] > 0  # the cost, which wall time is not under load
    assert not (project / BAD.metrics).exists()
    assert "Traceback" in (project / "data/grid/logs" / f"{BAD.id}.log").read_text()

    # A rerun skips the complete cell and redoes a half-written one.
    (project / half.model).mkdir(parents=True)  # a cell killed mid-way: a model folder, no metrics.json
    (project / half.model / "policy.pt").write_text("half-written")
    stamp = (project / done.metrics).stat().st_mtime_ns
    sets = ["grid.demos=[20]", "grid.variants=[none, sad]"]
    res = sweep.run(Params.read(params, sets), SweepConfig(jobs=1))
    assert res.skipped == [f"cell data/grid/cells/{done.id}"]
    assert res.done == [f"cell data/grid/cells/{half.id}"] and not res.failed
    assert (project / done.metrics).stat().st_mtime_ns == stamp
    assert (project / half.metrics).is_file() and (project / half.model / "policy.pt").stat().st_size > 100
    # Other training parameters make every cell stale: nothing would be skipped.
    _, todo, complete = sweep.plan(Params.read(params, [*sets, "train.iterations=3"]))
    assert len(todo) == 2 and not complete

    _ray_writes_what_local_wrote(project, tmp_path / "ray", monkeypatch)


def _ray_writes_what_local_wrote(project: Path, other: Path, monkeypatch) -> None:
    """Ray started here on 127.0.0.1 with 2 CPUs; the same cells, the same files, the same report."""
    try:
        import ray
    except ImportError:
        pytest.skip("ray is not installed (pip install 'sgf[ray]'): the Ray backend is not tested")
    other.mkdir()
    params = tiny_params(other / "params.yaml", [20], ["none", "sad"])
    team = GOOD[0].team
    shutil.copytree(project / team.dir, other / team.dir)  # the team is complete: the cells ship its files
    monkeypatch.chdir(other)
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        res = sweep.run(Params.read(params), SweepConfig(backend="ray", jobs=2))
    finally:
        ray.shutdown()
    assert sorted(res.done) == sorted(f"cell data/grid/cells/{c.id}" for c in GOOD) and not res.failed
    for c in GOOD:
        assert _metrics(other, c) == _metrics(project, c)
        assert (other / c.scores).is_file()  # the archive brought it back too
        mine, theirs = (torch.load(p / c.model / "policy.pt", weights_only=False) for p in (other, project))
        a, b = _tensors(mine), _tensors(theirs)
        assert a.keys() == b.keys() and all(torch.allclose(torch.tensor(a[k]), torch.tensor(b[k]), atol=1e-6)
                                            for k in a)
    reports = []
    for where in (project, other):
        out = other.parent / f"report-{where.name}"
        r = CliRunner().invoke(app, ["report", str(where / "data/grid/cells"), "--out", str(out),
                                     "--params", str(params)])
        assert r.exit_code == 0, r.output
        reports.append(json.loads((out / "report.json").read_text()))
    assert reports[0] == reports[1] and reports[0]["runs"] == 2


DRIVER = """
import os, sys, time
from stages.sweep import _Local
pool = _Local(1, 1)
pid = pool.pool.submit(os.getpid).result()
pool.pool.submit(time.sleep, 120)
print(pid, flush=True)
time.sleep(120)
"""


def test_workers_die_with_a_killed_driver(tmp_path):
    """kill -9 of the sweep's driver: its workers must not live on (they would hang, ~550 MB each)."""
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        worker = int(proc.stdout.readline())
        os.kill(worker, 0)  # alive
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 15
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)
            raise AssertionError("the worker outlived its killed driver")
    finally:
        proc.kill()


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper is dead)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def test_a_team_made_with_other_configs_is_remade(tmp_path, monkeypatch):
    """After --set collect.episodes=4 the team's demos are stale: the sweep remakes the team (as DVC reruns
    grid_collect), where it used to say '0 teams' and retrain the cells on the old demos."""
    project = tmp_path / "p"
    project.mkdir()
    params = tiny_params(project / "params.yaml", [20], ["none"])
    monkeypatch.chdir(project)
    assert not sweep.run(Params.read(params), SweepConfig(jobs=1)).failed
    teams, _, done = sweep.plan(Params.read(params))
    assert teams == [] and len(done) == 1
    teams, todo, _ = sweep.plan(Params.read(params, ["collect.episodes=4"]))
    assert [t.team.name for t in teams] == ["rendezvous-n3"] and len(todo) == 1
    job = teams[0]
    assert not team_complete(job) and team_complete(sweep.team_job(job.team, Params.read(params)))
    (project / "data/grid/teams/rendezvous-n3/team.json").unlink()  # made by hand or by DVC: not known
    assert not team_complete(sweep.team_job(job.team, Params.read(params)))
    (project / job.team.expert / ".sgf-output").unlink()  # and by an sgf older than the output markers
    res = sweep.run(Params.read(params, ["collect.episodes=4"]), SweepConfig(jobs=1))
    assert not res.failed and res.done == ["team data/grid/teams/rendezvous-n3", f"cell data/grid/cells/{_cell_id()}"]
    assert team_complete(job)


def test_a_fourth_task_runs_its_grid_cell_and_reports(tmp_path, monkeypatch):
    """A task that only joined the registry (formation) runs as a grid cell end to end, team and cell, and the
    report shows it: nothing beside its module names it."""
    project = tmp_path / "p"
    project.mkdir()
    params = tiny_params(project / "params.yaml", [20], ["sad"])
    monkeypatch.chdir(project)
    res = CliRunner().invoke(app, ["sweep", "--params", str(params), "-j", "1", "--set", "grid.tasks=[formation]"])
    assert res.exit_code == 0, res.output
    cell = Cell("data/grid", "formation", 3, 20, "ma-gail", "sad", 0)
    assert "2 run, 0 already complete, 0 failed" in res.output  # its team and its cell
    m = json.loads((project / cell.metrics).read_text())
    assert m["task"] == "formation" and m["n_agents"] == 3 and m["demos"] == 20
    r = CliRunner().invoke(app, ["report", "data/grid/cells", "--out", "report", "--params", str(params)])
    assert r.exit_code == 0, r.output
    assert json.loads((project / "report" / "report.json").read_text())["runs"] == 1
    assert "| formation | 3 | 20 |" in (project / "report" / "cells.md").read_text()


def _cell_id() -> str:
    return Cell("data/grid", "rendezvous", 3, 20, "ma-gail", "none", 0).id


def test_a_worker_pays_the_one_off_imports_before_its_first_cell():
    import subprocess
    import sys

    code = ("import sys; from stages.sweep import _init_worker; _init_worker(1, parent_watch=False); "
            "print(all(m in sys.modules for m in ('torch._dynamo', 'matplotlib.pyplot')))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.stdout.strip() == "True", p.stderr


def test_a_complete_cell_without_scores_gets_them(tmp_path, monkeypatch):
    """A cell made before cells wrote scores.json is complete (its metrics.json holds the job's hash), and the
    sweep, which has nothing to rerun, writes the scores DVC declares instead of leaving `dvc commit` to fail."""
    from stages.grid import Cell, cell_job

    monkeypatch.chdir(tmp_path)
    params = Params.read(tiny_params(tmp_path / "params.yaml", [20], ["sad"]))
    cell = Cell("grid", "rendezvous", 3, 20, "ma-airl", "sad", 0)
    cell.dir.mkdir(parents=True)
    record = {"return_mean": -50.5, "task": "rendezvous", "cell": {"config_hash": cell_job(cell, params).hash}}
    cell.metrics.write_text(json.dumps(record))
    res = sweep.run(params, SweepConfig(jobs=1), cells=[cell])
    assert len(res.skipped) == 1 and not res.failed
    assert json.loads((cell.dir / "scores.json").read_text()) == {"return_mean": -50.5}
    (cell.dir / "scores.json").unlink()
    assert len(sweep.run(params, SweepConfig(jobs=1), cells=[cell], dry_run=True).skipped) == 1
    assert not (cell.dir / "scores.json").exists()  # a dry run writes nothing
