"""The grid: teams and cells, where their files live, how the params expand into them (the small default
grid, the paper's and the study's), and the resolved configs and hash of each job.

A cell is (task, N, M, algo, variant, seed) under a grid root (data/grid for the small default, data/paper
for the paper's full grid, study.root for the study). Its team (task, N) has an expert, demos and augmented
demos:

    ROOT/teams/TASK-nN/{expert/, demos.parquet, demos_aug.parquet}
    ROOT/cells/TASK-nN-mM-ALGO-VARIANT-sSEED/{model/, eval/, scores.json, metrics.json}

A job's hash covers every config it runs with, so a cell made with other settings is stale and redone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from sgf_cli import __version__
from sgf_cli.config import (
    PAPER_TASKS,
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
from stages.io import SCORES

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
    for t in PAPER_TASKS:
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
        if m in study.demos[t] and study.extra_seeds:
            cells += _product(study.root, [t], study.agents, [m], study.algos, study.variants, study.extra_seeds,
                              sets)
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
    return [Team(root, t, n) for t in PAPER_TASKS for n in paper.agents] if paper.extent else []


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


# A cell that does not retrain ignores the retrain_ keys: held at their declared absent values, they leave its
# hash be whatever the params say.
NOT_RETRAINING = {k: TrainConfig.__dataclass_fields__[k].metadata["hash_absent"]
                  for k in ("retrain_reward", "retrain_snapshot", "retrain_restarts", "retrain_probe")}


def cell_job(cell: Cell, params: Params) -> CellJob:
    """The train and evaluate configs of a cell: the train section with the cell's algo, variant, M, seed."""
    sgda, sad = VARIANT_FLAGS[cell.variant]
    p = params.under(cell.sets)
    train = p.section(TrainConfig, algo=cell.algo, sgda=sgda, sad=sad, n_demos=cell.demos, seed=cell.seed,
                      **({} if cell.retrain else NOT_RETRAINING))
    if train.retrain_restarts == 1:  # one start has no probe
        train = replace(train, retrain_probe=NOT_RETRAINING["retrain_probe"])
    return CellJob(
        cell=cell,
        task=p.section(TaskConfig, name=cell.task, n_agents=cell.n_agents),
        train=train,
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
