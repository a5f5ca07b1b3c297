"""The adversarial loop's cost per round, phase by phase (`sgf bench train`).

A round is `AdversarialTrainer.train_round` with a clock, which times its phases: collect (the MAPPO
rollout), the discriminator steps, the discriminator's reward of the rollout, the MAPPO update. The
clock is this process's CPU time (`time.process_time`): on a shared machine wall time measures the
neighbours as much as the code. The expert demonstrations are made in memory (the task's scripted law,
optionally under the SGDA group), so no files are needed; their content does not change a round's cost,
only their count does (memory, and for AIRL one actor pass over the whole expert set a round where it holds
fewer rows than the discriminator steps draw: minibatches are drawn by index).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch

from sgf_cli.data import augment, augmented_meta, collect
from sgf_cli.envs import Task
from sgf_cli.envs.rollout import scripted_policy
from sgf_cli.irl.batch import TransitionBatch
from sgf_cli.irl.trainer import AdversarialConfig, AdversarialTrainer
from sgf_cli.marl.mappo import MappoConfig
from sgf_cli.symmetry import DihedralGroup

PHASES = ("collect", "disc", "reward", "update")
CLOCK: Callable[[], float] = time.process_time


@dataclass(frozen=True)
class RoundCost:
    """CPU-seconds of one round: each phase, and the round as a whole (phases plus the glue between them)."""

    collect: float
    disc: float
    reward: float
    update: float
    total: float

    @property
    def phases(self) -> float:
        return self.collect + self.disc + self.reward + self.update


@dataclass(frozen=True)
class TrainCost:
    """One row of the table: the mean CPU-s per timed round of one task x N, and one cell's projection."""

    task: str
    n_agents: int
    rounds: int  # timed rounds (after the warm-up ones)
    iterations: int  # rounds in one cell (train.iterations): the projection's multiplier
    expert_rows: int  # discriminator samples on the expert side (M x |G| with SGDA)
    collect: float
    disc: float
    reward: float
    update: float
    total: float
    total_min: float
    total_max: float

    @property
    def cell(self) -> float:
        """CPU-s of one cell's training (rounds only: no expert, demos or evaluation)."""
        return self.total * self.iterations

    def as_dict(self) -> dict[str, float | int | str]:
        return {**asdict(self), "cell": self.cell}


def expert_batch(task: Task, n_demos: int, unit: str = "transitions", group: DihedralGroup | None = None,
                 seed: int = 1) -> TransitionBatch:
    """The first M transitions (or episodes) of the task's scripted law, with every image under `group`
    (None: the original rows), as the discriminator's expert side: what `sgf collect` + `sgf augment` +
    `sgf train` would read, without the files."""
    if unit not in ("transitions", "episodes"):
        raise ValueError(f"demo_unit: expected transitions or episodes, got {unit!r}")
    policy = scripted_policy(task, torch.Generator().manual_seed(seed + 1))
    episodes = n_demos if unit == "episodes" else math.ceil(n_demos / task.horizon)
    while True:  # episodes that end early (pursuit's captures) may leave fewer than M transitions
        demos, _ = collect(task, policy, episodes, seed, {"expert": "scripted"})
        if unit == "episodes" or len(demos) >= n_demos:
            break
        episodes *= 2
    if unit == "transitions":
        demos = demos.rows(slice(0, n_demos))
    if group is not None:
        demos = augment(demos, task, group, augmented_meta(demos.meta, group, task.is_exact_symmetry(group), "0" * 64))
    return TransitionBatch.from_demos(demos, task)


def timed_round(trainer: AdversarialTrainer) -> RoundCost:
    """One `train_round` of `trainer`, with the CPU time of each phase and of the whole."""
    t0 = CLOCK()
    s = trainer.train_round(clock=CLOCK)
    total = CLOCK() - t0
    # The loop times the reward as one phase; the discriminator's steps are its first part.
    return RoundCost(collect=s["collect_s"], disc=s["disc_s"], reward=s["reward_s"] - s["disc_s"],
                     update=s["update_s"], total=total)


def bench_train(task: Task, expert: TransitionBatch, mappo: MappoConfig, adv: AdversarialConfig, iterations: int,
                rounds: int = 3, warmup: int = 1, seed: int = 0) -> TrainCost:
    """`warmup` untimed rounds (first-call allocations), then the mean of `rounds` timed ones."""
    if rounds < 1 or warmup < 0 or iterations < 1:
        raise ValueError(f"rounds/warmup/iterations: need >= 1, >= 0, >= 1, got {rounds}, {warmup}, {iterations}")
    trainer = AdversarialTrainer(task, expert, mappo, adv, seed=seed)
    for _ in range(warmup):
        timed_round(trainer)
    costs = [timed_round(trainer) for _ in range(rounds)]
    mean = {k: sum(getattr(c, k) for c in costs) / rounds for k in (*PHASES, "total")}
    totals = [c.total for c in costs]
    return TrainCost(task.name, task.n_agents, rounds, iterations, len(expert), **mean,
                     total_min=min(totals), total_max=max(totals))
