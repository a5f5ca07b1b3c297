"""`sgf sweep`: teams before cells, failures reported while the others go on, complete cells skipped and
half-written ones redone, and the local and Ray backends writing the same cells `sgf report` reads alike."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from typer.testing import CliRunner

from sgf_cli.cli import app
from sgf_cli.config import SweepConfig
from stages import sweep
from stages.cell import Cell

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


@pytest.fixture(scope="module")
def local_project(tmp_path_factory):
    """A local sweep of a team and two cells, one of which fails."""
    project = tmp_path_factory.mktemp("local")
    params = tiny_params(project / "params.yaml", [20, 99999], ["sad"])
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(project)
        res = CliRunner().invoke(app, ["sweep", "--params", str(params), "-j", "2"])
    return project, params, res


def test_failing_cell_is_reported_and_the_others_go_on(local_project):
    project, _, res = local_project
    assert res.exit_code == 1, res.output
    assert f"failed cell data/grid/{BAD.id}" in res.output and "99999" in res.output
    assert "2 run, 0 already complete, 1 failed" in res.output  # the team and the good cell
    good = GOOD[1]
    assert (project / good.metrics).is_file() and (project / good.model / "policy.pt").is_file()
    assert not (project / BAD.metrics).exists()
    assert "Traceback" in (project / "data/grid/logs" / f"{BAD.id}.log").read_text()


def test_rerun_skips_complete_cells_and_redoes_half_written_ones(local_project, monkeypatch):
    project, params, _ = local_project
    half, done = GOOD
    (project / half.model).mkdir(parents=True)  # a cell killed mid-way: a model folder, no metrics.json
    (project / half.model / "policy.pt").write_text("half-written")
    stamp = (project / done.metrics).stat().st_mtime_ns
    monkeypatch.chdir(project)
    sets = ["grid.demos=[20]", "grid.variants=[none, sad]"]
    res = sweep.run(params, sets, SweepConfig(jobs=1))
    assert res.skipped == [f"cell data/grid/{done.id}"]
    assert res.done == [f"cell data/grid/{half.id}"] and not res.failed
    assert (project / done.metrics).stat().st_mtime_ns == stamp
    assert (project / half.metrics).is_file() and (project / half.model / "policy.pt").stat().st_size > 100
    # Other training parameters make every cell stale: nothing would be skipped.
    _, todo, complete = sweep.plan(params, [*sets, "train.iterations=3"])
    assert len(todo) == 2 and not complete


def test_ray_backend_writes_what_the_local_one_writes(local_project, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    project, _, _ = local_project
    other = tmp_path / "ray"
    other.mkdir()
    params = tiny_params(other / "params.yaml", [20], ["none", "sad"])
    team = GOOD[0].team
    shutil.copytree(project / team.dir, other / team.dir)  # the team is complete: the cells ship its files
    monkeypatch.chdir(other)
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        res = sweep.run(params, None, SweepConfig(backend="ray", jobs=2))
    finally:
        ray.shutdown()
    assert sorted(res.done) == sorted(f"cell data/grid/{c.id}" for c in GOOD) and not res.failed
    for c in GOOD:
        assert _metrics(other, c) == _metrics(project, c)
        mine, theirs = (torch.load(p / c.model / "policy.pt", weights_only=False) for p in (other, project))
        a, b = _tensors(mine), _tensors(theirs)
        assert a.keys() == b.keys() and all(torch.allclose(torch.tensor(a[k]), torch.tensor(b[k]), atol=1e-6)
                                            for k in a)
    reports = []
    for where in (project, other):
        out = tmp_path / f"report-{where.name}"
        r = CliRunner().invoke(app, ["report", str(where / "data/grid/cells"), "--out", str(out),
                                     "--params", str(params)])
        assert r.exit_code == 0, r.output
        reports.append(json.loads((out / "report.json").read_text()))
    assert reports[0] == reports[1] and reports[0]["runs"] == 2
