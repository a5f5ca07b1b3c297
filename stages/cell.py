"""`sgf cell`: one cell of the grid (stages.grid) — train on its team's demos, evaluate, write metrics.json last.

The team (task, N) is made by the train_expert -> collect -> augment stages. DVC runs `sgf cell` per matrix
entry; `sgf sweep` runs the same `run_team` / `run_cell` in a process pool or on Ray, so both write the same
artefacts. metrics.json is the cell's record (its identity, the evaluation, the curve, hashes and timings:
what sgf report, sgf study and the sweep read); scores.json holds its numbers alone, what dvc.yaml declares
as the cell's metrics. A cell is complete when its metrics.json exists: it is written last and atomically,
and removed before a cell is redone, so a killed cell is never taken for a finished one.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

import typer

from sgf_cli import __version__
from sgf_cli.config import Params
from sgf_cli.errors import SgfError
from stages.grid import GRID_ROOT, PAPER_ROOT, Cell, CellJob, Team, TeamJob, cell_job
from stages.io import write_json, write_metrics


def run(cell: Cell, params: Params) -> dict[str, Any]:
    """`sgf cell`: run one cell with the params' configs and say how it did."""
    m = run_cell(cell_job(cell, params))
    typer.echo(f"cell {cell.id}: return {m['return_mean']:.2f} ± {m['return_std']:.2f}, normalised score "
               f"{m['normalized_score']:.2f} -> {cell.metrics}")
    return m


# Paths are relative to the working directory, as in a DVC stage: the paths recorded in the artefacts
# (the expert a demo file came from, the demos a policy was trained on) are then the same however it ran.


def team_complete(job: TeamJob) -> bool:
    """Made by these configs: its outputs exist (each written atomically) and team.json, written after the
    last, holds the job's hash. A team made with other configs (collect.episodes changed, say) is remade, as
    DVC would rerun its stages."""
    team = job.team
    if not all(p.exists() for p in team.outputs()):
        return False
    try:
        return json.loads(team.stamp.read_text()).get("config_hash") == job.hash
    except (OSError, ValueError, AttributeError):
        return False


def cell_state(job: CellJob) -> str:
    """'complete' (metrics.json of these configs), 'stale' (of other configs), 'partial' or 'absent'."""
    m = job.cell.metrics
    if m.is_file():
        try:
            h = json.loads(m.read_text()).get("cell", {}).get("config_hash")
        except (ValueError, AttributeError):
            return "partial"
        return "complete" if h == job.hash else "stale"
    return "partial" if job.cell.dir.exists() else "absent"


def run_team(job: TeamJob) -> None:
    """train_expert -> collect -> augment for one team, each writing atomically."""
    from stages import augment, collect, train_expert

    team = job.team
    train_expert.run(job.task, job.train_expert, team.expert)
    collect.run(job.task, replace(job.collect, expert=str(team.expert)), team.demos)
    augment.run(job.augment, team.demos, team.demos_aug, job.task)
    write_json(team.stamp, {"team": team.name, "config_hash": job.hash, "sgf_version": __version__})


def run_cell(job: CellJob) -> dict[str, Any]:
    """Train on the cell's demos, evaluate, then write ROOT/cells/ID/metrics.json (the evaluation's
    metrics, the cell's identity and timings)."""
    from stages import evaluate, train

    cell = job.cell
    demos = cell.demos_file
    if not demos.is_file():
        # DVC names a matrix stage by its values joined by '-' (paper_*: the extent first), not by the team's folder
        stage = {GRID_ROOT: f"grid_augment@{cell.task}-{cell.n_agents}",
                 PAPER_ROOT: f"paper_augment@full-{cell.task}-{cell.n_agents}"}.get(cell.root)
        how = (f"`dvc repro {stage}`, or sgf train-expert, collect and augment into {cell.team.dir}/" if stage else
               f"`sgf sweep{' --study' if cell.root != GRID_ROOT else ''}`, which makes the team first")
        raise SgfError(f"cell {cell.id}: no demos {demos} (make its team first: {how})")
    cell.metrics.unlink(missing_ok=True)  # from here on the cell is not complete
    trained, train_time = _timed(lambda: train.run(job.task, job.train, demos, cell.model), "train")
    evaluation, evaluate_time = _timed(lambda: evaluate.run(job.task, job.evaluate, cell.model, cell.eval), "evaluate")
    metrics = dict(evaluation)
    if cell.retrain:
        metrics["retrained"] = _retrain(job)
    for k, v in cell.identity().items():
        if k in metrics and metrics[k] != v and k != "seed":
            raise SgfError(f"cell {cell.id}: the evaluation reports {k}={metrics[k]!r}, the cell is {v!r}")
    metrics.update(cell.identity())
    metrics.update(rounds_used=trained["rounds_used"], stopped_by=trained["stopped_by"])
    if "curve" in trained:
        metrics["curve"] = trained["curve"]  # the true return per round
    metrics["cell"] = {"id": cell.id, "root": cell.root, "config_hash": job.hash, "team_hash": job.team_hash,
                       **train_time, **evaluate_time, **host()}
    write_metrics(cell.dir, metrics)  # scores.json, then metrics.json: the cell is complete
    return metrics


def host() -> dict[str, str]:
    """What a cell's numbers depend on beyond its configs: the code, and torch's kernels, which differ between
    CPU kinds (AVX2 and AVX-512 round differently), so a cell, or a MAPPO expert, is remade bit for bit only
    on the same kind."""
    import torch

    return {"sgf_version": __version__, "torch": torch.__version__, "cpu": torch.backends.cpu.get_cpu_capability()}


def _retrain(job: CellJob) -> dict[str, Any]:
    """A fresh policy on the cell's frozen learned reward, with the cell's own budget, scored like the cell."""
    from stages import evaluate, retrain

    cell = job.cell
    trained, train_time = _timed(lambda: retrain.run(job.train, cell.model, cell.retrained), "train")
    m, evaluate_time = _timed(lambda: evaluate.run(job.task, job.evaluate, cell.retrained, cell.retrained_eval),
                              "evaluate")
    return {"normalized_score": m["normalized_score"], "return_mean": m["return_mean"],
            "return_std": m["return_std"], "rounds": trained["rounds"], "reward": trained["reward"],
            "curve": trained["curve"], **train_time, **evaluate_time}


T = TypeVar("T")


def _timed(fn: Callable[[], T], name: str) -> tuple[T, dict[str, float]]:
    """fn() and its {name_s: wall seconds, name_cpu_s: this process's CPU seconds, every thread's}. Wall time
    grows with the machine's load; CPU time is the cost, less load-dependent (a busy core still slows it).
    With torch.threads > 1 it is the CPU used, not threads x wall reserved."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, {f"{name}_s": round(time.perf_counter() - t0, 2), f"{name}_cpu_s": round(time.process_time() - c0, 2)}


def clear_cell(cell: Cell) -> None:
    """Remove a half-written or stale cell before it is redone."""
    shutil.rmtree(cell.dir, ignore_errors=True)


def clear_team(team: Team) -> None:
    """Remove a stale team before it is remade (its folders may predate the output markers)."""
    shutil.rmtree(team.dir, ignore_errors=True)
