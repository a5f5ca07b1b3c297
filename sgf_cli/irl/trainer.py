"""The adversarial loop: MAPPO generates, the discriminator tells it from the expert, its logit is
the generator's reward (design: Algorithms, the paper's Algorithm 1).

Each round is one iteration of the generator's own loop (`Mappo.train_iteration`) on a learned reward:
collect a rollout with the current policy; take `disc_steps` discriminator steps on minibatches of expert
and generated transitions (with SAD, plus the same loss on fresh group images of both); reward the rollout
with the discriminator; one MAPPO update. The true reward is logged, never used to train.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from sgf_cli.envs import Task
from sgf_cli.irl.batch import TransitionBatch
from sgf_cli.irl.discriminator import Discriminator, DiscriminatorSpec, make_discriminator
from sgf_cli.marl.blocks import in_blocks
from sgf_cli.marl.mappo import Mappo, MappoConfig, Rollout

CHECKPOINT_FORMAT = "sgf-irl/2"  # /1 kept its own round count and log beside the generator's


@dataclass(frozen=True)
class AdversarialConfig:
    """sad's and the disc_* defaults are the train section's (TrainConfig): the library and `sgf train` agree."""

    disc: DiscriminatorSpec = field(default_factory=DiscriminatorSpec)
    sad: bool = True
    disc_steps: int = 8  # discriminator minibatch steps per round
    disc_batch: int = 512  # joint transitions per side per minibatch
    disc_lr: float = 1e-3

    def __post_init__(self) -> None:
        if self.disc_steps < 1 or self.disc_batch < 1 or not self.disc_lr > 0:
            raise ValueError("disc_steps/disc_batch/disc_lr: must be positive")


def rollout_transitions(rollout: Rollout) -> TransitionBatch:
    """The rollout's joint transitions, flattened over time and worlds; next observations are the
    true ones (an episode's final observation, never the next episode's first)."""
    f = lambda x: x.flatten(0, 1)  # noqa: E731
    return TransitionBatch(f(rollout.obs), f(rollout.applied_actions), f(rollout.next_obs), f(rollout.global_state),
                           f(rollout.next_global_state), f(rollout.terminated))


class AdversarialTrainer:
    """Owns the generator (Mappo), the discriminator and their random streams."""

    def __init__(self, task: Task, expert: TransitionBatch, mappo_cfg: MappoConfig, cfg: AdversarialConfig,
                 seed: int = 0, device: str | torch.device = "cpu"):
        if len(expert) == 0:
            raise ValueError("demos: no expert transitions to learn from")
        self.device = torch.device(device)
        self.task, self.expert, self.cfg, self.seed = task, expert.to(self.device), cfg, int(seed)
        self.mappo = Mappo(task, mappo_cfg, seed, self.device)
        self.generator = torch.Generator().manual_seed(self.seed + 7_777_777)
        init = torch.Generator().manual_seed(self.seed + 99)  # the stream torch.manual_seed(seed + 99) starts
        self.disc: Discriminator = make_discriminator(task, cfg.disc, init).to(self.device)
        self.opt = torch.optim.Adam(self.disc.parameters(), lr=cfg.disc_lr)

    @property
    def uses_logp(self) -> bool:
        return self.cfg.disc.algo == "ma-airl"

    def logp(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log pi(a|o) of the current policy, a constant for the discriminator."""
        with torch.no_grad():
            return self.mappo.actor.log_prob(obs, action)

    def train_discriminator(self, generated: TransitionBatch,
                            generated_logp: torch.Tensor | None = None) -> dict[str, float]:
        """disc_steps steps on minibatches of expert and `generated` transitions. AIRL's log pi of a minibatch is
        gathered from `generated_logp` [B, N] (every generated row's, where the caller has it) and, where the steps
        draw more expert rows than there are, from one pass over the expert's: the actor is fixed through the steps."""
        sums: dict[str, float] = {}
        logp_fn = self.logp if self.uses_logp else None
        expert_logp = None
        if self.uses_logp and len(self.expert) < self.cfg.disc_steps * self.cfg.disc_batch:
            expert_logp = in_blocks(self.logp, self.expert.obs, self.expert.action, rows_per_item=self.task.n_agents)
        pick = lambda x, i: None if x is None else x.index_select(0, i)  # noqa: E731
        for _ in range(self.cfg.disc_steps):
            ie = torch.randint(len(self.expert), (self.cfg.disc_batch,), generator=self.generator).to(self.device)
            ig = torch.randint(len(generated), (self.cfg.disc_batch,), generator=self.generator).to(self.device)
            loss, stats = self.disc.loss(self.expert.index(ie), generated.index(ig), logp_fn, self.cfg.sad,
                                         self.generator, pick(expert_logp, ie), pick(generated_logp, ig))
            if not math.isfinite(float(loss.detach())):
                raise FloatingPointError(f"discriminator loss is {float(loss.detach())} at round {self.round + 1}")
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            for k, v in stats.items():
                sums[k] = sums.get(k, 0.0) + v
        return {f"disc_{k}": v / self.cfg.disc_steps for k, v in sums.items()}

    def reward(self, rollout: Rollout, clock: Callable[[], float] = time.perf_counter
               ) -> tuple[torch.Tensor, dict[str, float]]:
        """The generator's reward of a round: the discriminator first trains on the rollout, then scores it.
        Its stats are the discriminator's, and `disc_s`, the training's part of the loop's `reward_s`."""
        generated, n = rollout_transitions(rollout), self.task.n_agents
        # The actor is one function until the update: each generated row's log pi once, for the steps and the reward.
        logp = in_blocks(self.logp, generated.obs, generated.action, rows_per_item=n) if self.uses_logp else None
        t0 = clock()
        stats = self.train_discriminator(generated, logp)
        stats["disc_s"] = clock() - t0
        with torch.no_grad():
            r = in_blocks(self.disc.policy_reward, *((generated,) if logp is None else (generated, logp)),
                          rows_per_item=n)
        r = r.reshape(rollout.reward.shape)
        if not bool(torch.isfinite(r).all()):
            raise FloatingPointError(f"discriminator reward is not finite at round {self.round + 1}")
        return r, stats

    @property
    def round(self) -> int:
        """Rounds trained: one MAPPO update each, so the generator's iteration count."""
        return self.mappo.iteration

    @property
    def history(self) -> list[dict[str, float]]:
        """The generator's log, a round per entry: the discriminator's stats among the generator's."""
        return self.mappo.history

    def train_round(self, clock: Callable[[], float] = time.perf_counter) -> dict[str, float]:
        """One round: the generator's iteration on the learned reward, its phases timed by `clock` (`sgf bench
        train` passes time.process_time)."""
        return self.mappo.train_iteration(functools.partial(self.reward, clock=clock), clock)

    # -- resuming ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The generator's state (its counters and log among it), the discriminator's, its optimiser's and stream."""
        return {"format": CHECKPOINT_FORMAT, "mappo": self.mappo.state_dict(), "disc": self.disc.state_dict(),
                "opt": self.opt.state_dict(), "rng": self.generator.get_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if d.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"format: expected {CHECKPOINT_FORMAT!r}, got {d.get('format')!r}")
        self.mappo.load_state_dict(d["mappo"])
        self.disc.load_state_dict(d["disc"])
        self.opt.load_state_dict(d["opt"])
        self.generator.set_state(d["rng"])
