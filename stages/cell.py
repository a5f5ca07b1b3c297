"""`sgf cell`: one cell of the paper's grid — train on its team's demos, evaluate, write metrics.json last.

A cell is (task, N, M, algo, variant, seed) under a grid root (data/grid for the small default, data/paper
for the paper's full grid). Its team (task, N) has an expert, demos and augmented demos, made by the
train_expert -> collect -> augment stages. DVC runs `sgf cell` per matrix entry; `sgf sweep` runs the
same `run_team` / `run_cell` in a process pool or on Ray, so both write the same artefacts:

    ROOT/teams/TASK-nN/{expert/, demos.parquet, demos_aug.parquet}
    ROOT/cells/TASK-nN-mM-ALGO-VARIANT-sSEED/{model/, eval/, scores.json, metrics.json}

metrics.json is the cell's record (its identity, the evaluation, the curve, hashes and timings: what sgf
report, sgf study and the sweep read); scores.json holds its numbers alone, what dvc.yaml declares as the
cell's metrics. A cell is complete when its metrics.json exists: it is written last and atomically, and
removed before a cell is redone, so a killed cell is never taken for a finished one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import typer

from sgf_cli import __version__
from sgf_cli.config import (
    VARIANTS,
    AugmentConfig,
    CollectConfig,
    EvaluateConfig,
    GridConfig,
    PaperConfig,
    Params,
    StudyConfig,
    TaskConfig,
    TrainConfig,
    TrainExpertConfig,
)
from sgf_cli.errors import SgfError
from sgf_cli.methods import ADVERSARIAL, ALGOS, VARIANT_FLAGS, has_variant
from sgf_cli.task_names import TASK_NAMES
from stages.io import SCORES, write_json, write_metrics

GRID_ROOT = "data/grid"
PAPER_ROOT = "data/paper"



@dataclass(frozen=True, order=True)
class Team:
    """The (task, N) whose expert and demos the cells of that task and N share."""

    root: str
    task: str
    n_agents: int
    sets: tuple[str, ...] = ()  # overrides of its grid (the study's), applied before the command line's

    @property
    def name(self) -> str:
        return f"{self.task}-n{self.n_agents}"

    @property
    def dir(self) -> Path:
        return Path(self.root) / "teams" / self.name

    @property
    def expert(self) -> Path:
        return self.dir / "expert"

    @property
    def demos(self) -> Path:
        return self.dir / "demos.parquet"

    @property
    def demos_aug(self) -> Path:
        return self.dir / "demos_aug.parquet"

    @property
    def stamp(self) -> Path:
        """team.json: the configs the team was made with, written after its last stage."""
        return self.dir / "team.json"

    def outputs(self) -> tuple[Path, ...]:
        return self.expert, self.demos, self.demos_aug


@dataclass(frozen=True, order=True)
class Cell:
    root: str
    task: str
    n_agents: int
    demos: int
    algo: str
    variant: str
    seed: int
    sets: tuple[str, ...] = ()  # as Team.sets
    # Also train a fresh policy on the learned reward and score it (sgf retrain) into metrics["retrained"].
    retrain: bool = field(default=False, metadata={"hash_absent": False})

    @property
    def id(self) -> str:
        return f"{self.task}-n{self.n_agents}-m{self.demos}-{self.algo}-{self.variant}-s{self.seed}"

    @property
    def team(self) -> Team:
        return Team(self.root, self.task, self.n_agents, self.sets)

    @property
    def dir(self) -> Path:
        return Path(self.root) / "cells" / self.id

    @property
    def model(self) -> Path:
        return self.dir / "model"

    @property
    def eval(self) -> Path:
        return self.dir / "eval"

    @property
    def metrics(self) -> Path:
        return self.dir / "metrics.json"

    @property
    def scores(self) -> Path:
        return self.dir / SCORES

    @property
    def retrained(self) -> Path:
        return self.dir / "retrained"

    @property
    def retrained_eval(self) -> Path:
        return self.dir / "retrained-eval"

    @property
    def demos_file(self) -> Path:
        """Augmented demos for SGDA (normal, sad), the original ones for the baseline."""
        return self.team.demos if self.variant == "none" else self.team.demos_aug

    def identity(self) -> dict[str, Any]:
        return {"task": self.task, "n_agents": self.n_agents, "demos": self.demos, "algo": self.algo,
                "variant": self.variant, "seed": self.seed}


# --- the grid, as dvc.yaml's matrix stages expand it -----------------------------------------------


def _product(root: str, tasks, agents, demos, algos, variants, seeds, sets: tuple[str, ...] = ()) -> list[Cell]:
    """Every combination of methods that exists (bc has no SAD)."""
    return [Cell(root, t, n, m, a, v, s, sets) for t in tasks for a in algos for v in variants for m in demos
            if has_variant(a, v)
            for n in agents for s in seeds]


def grid_cells(grid: GridConfig, root: str = GRID_ROOT) -> list[Cell]:
    """dvc.yaml stage `grid`: every combination of the grid section's lists."""
    return _product(root, grid.tasks, grid.agents, grid.demos, grid.algos, grid.variants, grid.seeds)


def paper_cells(paper: PaperConfig, root: str = PAPER_ROOT) -> list[Cell]:
    """dvc.yaml stages `paper_TASK` (main figure and SAD ablation) and `paper_TASK_agents` (agent counts),
    present only while paper.extent is [full]."""
    if not paper.extent:
        return []
    cells = []
    for t in TASK_NAMES:
        cells += _product(root, [t], paper.main_agents, getattr(paper, f"{t}_demos"), paper.algos,
                          paper.main_variants, paper.seeds)
        cells += _product(root, [t], paper.count_agents, getattr(paper, f"{t}_count_demos"), paper.algos,
                          paper.count_variants, paper.seeds)
    return cells


def study_cells(study: StudyConfig) -> list[Cell]:
    """The sample-efficiency study's cells under study.root, present only while study.extent is [full]."""
    if not study.extent:
        return []
    cells = []
    for t in study.tasks:
        m = study.confirm.get(t)
        sets = tuple(study.sets.get(t, ()))
        cells += _product(study.root, [t], study.agents, study.demos[t], study.algos, study.variants, study.seeds,
                          sets)
        more = [s for s in study.confirm_seeds if s not in study.seeds]
        if m in study.demos[t] and more:
            cells += _product(study.root, [t], study.agents, [m], study.algos, study.variants, more, sets)
    return [replace(c, retrain=True) if retrains(study, c) else c for c in cells]


def retrains(study: StudyConfig, cell: Cell) -> bool:
    """The retraining target compares the S- method's learned reward with its baseline's, so only those retrain."""
    return (cell.algo in ADVERSARIAL and cell.variant in ("none", "sad") and cell.demos == study.confirm.get(cell.task)
            and cell.seed in study.retrain.get(cell.task, ()))


def study_teams(study: StudyConfig) -> list[Team]:
    if not study.extent:
        return []
    return [Team(study.root, t, n, tuple(study.sets.get(t, ()))) for t in study.tasks for n in study.agents]


def grid_teams(grid: GridConfig, root: str = GRID_ROOT) -> list[Team]:
    """dvc.yaml stages grid_expert/grid_collect/grid_augment: every task x agents of the grid."""
    return [Team(root, t, n) for t in grid.tasks for n in grid.agents]


def paper_teams(paper: PaperConfig, root: str = PAPER_ROOT) -> list[Team]:
    return [Team(root, t, n) for t in TASK_NAMES for n in paper.agents] if paper.extent else []


def expand(params: Params) -> tuple[list[Team], list[Cell]]:
    """Every team and cell the params ask for (the small grid, plus the paper's and the study's when switched
    on)."""
    grid, paper, study = params.section(GridConfig), params.section(PaperConfig), params.section(StudyConfig)
    return (grid_teams(grid) + paper_teams(paper) + study_teams(study),
            grid_cells(grid) + paper_cells(paper) + study_cells(study))


# --- resolved configs: what a worker needs, without the params file -------------------------------


@dataclass(frozen=True)
class TeamJob:
    team: Team
    task: TaskConfig
    train_expert: TrainExpertConfig
    collect: CollectConfig
    augment: AugmentConfig

    @property
    def hash(self) -> str:
        return _hash(self)


@dataclass(frozen=True)
class CellJob:
    cell: Cell
    task: TaskConfig
    train: TrainConfig
    evaluate: EvaluateConfig
    team_hash: str

    @property
    def hash(self) -> str:
        return _hash(self)


def _hash(job: Any) -> str:
    blob = json.dumps({"sgf": __version__, **_hashed(job)}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _hashed(x: Any) -> Any:
    """dataclasses.asdict, less every field at its `hash_absent` value: a key added later hashes as if it did
    not exist while it keeps the behaviour from before, so the cells made before it stay complete."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _hashed(getattr(x, f.name)) for f in dataclasses.fields(x)
                if not ("hash_absent" in f.metadata and getattr(x, f.name) == f.metadata["hash_absent"])}
    if isinstance(x, (list, tuple)):
        return [_hashed(v) for v in x]
    if isinstance(x, dict):
        return {k: _hashed(v) for k, v in x.items()}
    return x


def team_job(team: Team, params: Params) -> TeamJob:
    """The configs `sgf train-expert/collect/augment --task T --n-agents N` get from the same params."""
    p = params.under(team.sets)
    return TeamJob(
        team=team,
        task=p.section(TaskConfig, name=team.task, n_agents=team.n_agents),
        train_expert=p.section(TrainExpertConfig),
        collect=p.section(CollectConfig, expert=str(team.expert)),
        augment=p.section(AugmentConfig),
    )


def cell_job(cell: Cell, params: Params) -> CellJob:
    """The train and evaluate configs of a cell: the train section with the cell's algo, variant, M, seed."""
    sgda, sad = VARIANT_FLAGS[cell.variant]
    p = params.under(cell.sets)
    return CellJob(
        cell=cell,
        task=p.section(TaskConfig, name=cell.task, n_agents=cell.n_agents),
        # A cell that does not retrain ignores train.retrain_reward: at its absent value it leaves the hash be.
        train=p.section(TrainConfig, algo=cell.algo, sgda=sgda, sad=sad, n_demos=cell.demos, seed=cell.seed,
                        **({} if cell.retrain else {"retrain_reward": "g"})),
        evaluate=p.section(EvaluateConfig),
        team_hash=team_job(cell.team, params).hash,
    )


def make_cell(root: str, task: str, n_agents: int, demos: int, algo: str, variant: str, seed: int) -> Cell:
    if algo not in ALGOS:
        raise SgfError(f"cell.algo: unknown {algo!r}; known: {', '.join(ALGOS)}")
    if variant not in VARIANTS:
        raise SgfError(f"cell.variant: unknown {variant!r}; known: {', '.join(VARIANTS)}")
    if demos < 1 or n_agents < 1 or seed < 0:
        raise SgfError(f"cell: demos and agents must be >= 1 and seed >= 0, got M={demos}, N={n_agents}, "
                       f"seed={seed}")
    return Cell(root, task, n_agents, demos, algo, variant, seed)


# --- running ---------------------------------------------------------------------------------------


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
    t0 = time.perf_counter()
    trained = train.run(job.task, job.train, demos, cell.model)
    t1 = time.perf_counter()
    metrics = dict(evaluate.run(job.task, job.evaluate, cell.model, cell.eval))
    t2 = time.perf_counter()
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
                       "train_s": round(t1 - t0, 2), "evaluate_s": round(t2 - t1, 2), "sgf_version": __version__}
    write_metrics(cell.dir, metrics)  # scores.json, then metrics.json: the cell is complete
    return metrics


def _retrain(job: CellJob) -> dict[str, Any]:
    """A fresh policy on the cell's frozen learned reward, with the cell's own budget, scored like the cell."""
    from stages import evaluate, retrain

    cell = job.cell
    t0 = time.perf_counter()
    trained = retrain.run(job.train, cell.model, cell.retrained)
    t1 = time.perf_counter()
    m = evaluate.run(job.task, job.evaluate, cell.retrained, cell.retrained_eval)
    return {"normalized_score": m["normalized_score"], "return_mean": m["return_mean"],
            "return_std": m["return_std"], "rounds": trained["rounds"], "reward": trained["reward"],
            "curve": trained["curve"], "train_s": round(t1 - t0, 2),
            "evaluate_s": round(time.perf_counter() - t1, 2)}


def clear_cell(cell: Cell) -> None:
    """Remove a half-written or stale cell before it is redone."""
    shutil.rmtree(cell.dir, ignore_errors=True)


def clear_team(team: Team) -> None:
    """Remove a stale team before it is remade (its folders may predate the output markers)."""
    shutil.rmtree(team.dir, ignore_errors=True)
