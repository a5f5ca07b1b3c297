"""The learned reward put to work: a fresh MAPPO policy trained on a frozen discriminator's reward.

This is the direct test of what IRL gives that imitation does not (the paper's Proposition 2): if the
recovered reward is the task's up to shaping, a policy trained on it from scratch, with no discriminator
update and no demonstration, reaches the expert's true return. The reward is the one the analysis reads
(`Discriminator.recovered_reward`: AIRL's g, GAIL's logit), never the true one, which is only logged.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch

from sgf_cli.envs import Task
from sgf_cli.irl.batch import TransitionBatch
from sgf_cli.irl.discriminator import Discriminator, DiscriminatorSpec
from sgf_cli.irl.trainer import rollout_transitions
from sgf_cli.marl.blocks import in_blocks
from sgf_cli.marl.mappo import Mappo, MappoConfig, RewardFn, Rollout
from sgf_cli.marl.policy import GaussianActor

REWARD_FORMS = ("g", "shaped", "soft")
PROBE_TAIL = 10  # a start is ranked on its mean learned reward per step over this many last probe rounds


def learned_reward(disc: Discriminator, form: str = "g", actor: GaussianActor | None = None) -> RewardFn:
    """The frozen reward of every step of a rollout, [T, B, N], in one of three forms:
    g: the recovered reward the analysis reads (AIRL's g; GAIL's logit);
    shaped: AIRL's f = g + gamma h(s') - h(s), the same optimal policy as g in theory (potential shaping);
    soft: the generator's own reward in the adversarial loop (AIRL: f - log pi(a|o), maximum-entropy RL on f),
    with log pi of the fresh `actor`."""
    if form not in REWARD_FORMS:
        raise ValueError(f"retrain_reward: expected one of {', '.join(REWARD_FORMS)}, got {form!r}")
    if form == "soft" and actor is None:
        raise ValueError("retrain_reward: soft needs the policy whose log pi it subtracts")
    disc = disc.eval()
    for p in disc.parameters():
        p.requires_grad_(False)

    def score(batch: TransitionBatch) -> torch.Tensor:
        if form == "soft":
            assert actor is not None  # checked above: soft needs the policy
            return disc.policy_reward(batch, actor.log_prob(batch.obs, batch.action))
        return disc.recovered_reward(batch, form == "shaped")

    def reward(rollout: Rollout) -> tuple[torch.Tensor, dict[str, float]]:
        with torch.no_grad():
            r = in_blocks(score, rollout_transitions(rollout), rows_per_item=disc.n)
        return r.reshape(rollout.reward.shape), {}

    return reward


def transfers_to(source: Task, spec: DiscriminatorSpec, target: Task) -> str | None:
    """None when a reward trained on `source` can score `target`'s transitions; else why not. A reward on
    agent i's own observation with one network for all agents scores any N whose observation has the same
    size; one on the global state, or one network per agent, is tied to the N it was trained at."""
    if target.name != source.name:
        return f"it is a reward of {source.name}, not {target.name}"
    if target.n_agents == source.n_agents:
        return None
    if spec.inputs != "obs":
        return f"it reads the global state of N = {source.n_agents} agents (train.disc_input=state)"
    if not spec.shared:
        return f"it has one network per agent, N = {source.n_agents} of them (train.shared_disc=false)"
    if target.obs_dim != source.obs_dim:
        return f"an observation has {target.obs_dim} numbers at N = {target.n_agents}, {source.obs_dim} at training"
    return None


def retrainer(task: Task, disc: Discriminator, cfg: MappoConfig, seed: int,
              device: str | torch.device = "cpu", form: str = "g") -> tuple[Mappo, RewardFn]:
    """A fresh generator and the frozen reward it trains on: `trainer.train_iteration(reward)` per round."""
    trainer = Mappo(task, cfg, seed, device)
    return trainer, learned_reward(disc.to(device), form, trainer.actor)


def best_start(task: Task, disc: Discriminator, cfg: MappoConfig, seeds: Sequence[int], probe: int,
               device: str | torch.device = "cpu", form: str = "g",
               on_round: Callable[[], object] | None = None) -> tuple[Mappo, RewardFn, list[float], int]:
    """Of one fresh generator per seed, each trained `probe` rounds on the frozen reward, the one earning
    the most of that reward per step over its last PROBE_TAIL rounds: it, its reward function, every start's
    score and the index of the one kept (a NaN score never wins). One seed is not probed: its generator
    comes back fresh, with no scores. Whether a fresh policy takes off on a frozen reward depends on its seed
    as much as on the reward (one rendezvous reward taught 0.80 and 0.84 from two seeds, 0.04 from a third),
    and the learned reward tells a take-off from a stall; the true reward is never read."""
    if len(seeds) == 1:
        return *retrainer(task, disc, cfg, seeds[0], device, form), [], 0
    best: tuple[Mappo, RewardFn] | None = None
    scores: list[float] = []
    kept = 0
    for i, seed in enumerate(seeds):
        trainer, reward = retrainer(task, disc, cfg, seed, device, form)
        for _ in range(probe):
            trainer.train_iteration(reward)
            if on_round is not None:
                on_round()
        scores.append(float(np.mean([h["reward_mean"] for h in trainer.history[-PROBE_TAIL:]])))
        if best is None or scores[i] > scores[kept] or math.isnan(scores[kept]):
            kept, best = i, (trainer, reward)
    if best is None:
        raise ValueError("best_start: no seeds")
    return *best, scores, kept
