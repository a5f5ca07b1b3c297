"""MAPPO on the batched vector env, with the reward left pluggable.

`train_iteration(reward_fn)` is the one training loop: `collect()`, then `reward_fn(rollout)`, then
`update(rollout, rewards)`, counted and logged in `history`. The expert trainer passes the task's true
reward (the default), the IRL trainer its learned one (which first trains the discriminator on the
rollout), retrain a frozen learned one:

    trainer = Mappo(task, MappoConfig(num_envs=64, rollout_steps=100), seed=0)
    stats = trainer.train_iteration(reward_fn)      # reward_fn(rollout) -> (rewards [T, B, N], its own stats)
    trainer.state_dict() / load_state_dict(...)     # everything to resume bit for bit

The details that matter (marlbenchmark/on-policy): shared actor, centralised per-agent critic,
GAE, value normalisation, clipped surrogate and clipped value loss, entropy bonus, Adam with
gradient-norm clipping, orthogonal init, observation normalisation. A time-limit truncation
bootstraps from the value of the final state (on-policy treats it as terminal: we don't).

Normalisers are updated after the PPO epochs, from the rollout just used: during collection and
the update the actor is one fixed function, so the first epoch's ratio is exactly 1.

`update` does not advance `iteration` (critic_warmup counts it): `train_iteration` does. Rollout.logp
is of the raw Gaussian sample `actions`; the env applied `applied_actions` (clipped).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from sgf_cli.envs import Task, VecEnv
from sgf_cli.envs.rollout import Policy
from sgf_cli.marl.blocks import in_blocks
from sgf_cli.marl.critic import CentralCritic
from sgf_cli.marl.gae import gae
from sgf_cli.marl.normalize import batch_stats
from sgf_cli.marl.policy import GaussianActor

CHECKPOINT_FORMAT = "sgf-mappo/1"


@dataclass(frozen=True)
class MappoConfig:
    num_envs: int = 64
    rollout_steps: int = 100
    epochs: int = 5
    minibatches: int = 4
    lr: float = 3e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    value_clip: float = 1.0  # in normalised value units (0: off); 0.2 there stalls the critic for many iterations
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (128, 128)
    log_std_init: float = -0.5
    critic_warmup: int = 0  # first iterations that train only the critic (after a warm start, say)
    freeze_actor_norm: bool = False  # keep the actor's observation statistics (e.g. those of a warm start)

    def __post_init__(self) -> None:
        for name in ("num_envs", "rollout_steps", "epochs", "minibatches"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}: must be at least 1, got {getattr(self, name)!r}")
        for name in ("lr", "critic_lr", "clip", "max_grad_norm"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)!r}")
        if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gamma/gae_lambda: must lie in (0, 1] and [0, 1], got {self.gamma}, {self.gae_lambda}")
        if self.entropy_coef < 0 or self.value_clip < 0 or self.critic_warmup < 0:
            raise ValueError("entropy_coef/value_clip/critic_warmup: must not be negative")
        if not self.hidden or not self.critic_hidden or min(self.hidden + self.critic_hidden) < 1:
            raise ValueError("hidden/critic_hidden: need at least one layer of positive width")


@dataclass(frozen=True)
class Rollout:
    """T steps of B worlds of N agents, time-major. `next_obs`/`next_global_state` are the true next
    ones: at an episode's end the final observation, never the one of the world that replaced it."""

    obs: torch.Tensor  # [T, B, N, obs_dim] raw observations
    next_obs: torch.Tensor  # [T, B, N, obs_dim]
    actions: torch.Tensor  # [T, B, N, act_dim] the raw Gaussian sample (what logp is of)
    applied_actions: torch.Tensor  # [T, B, N, act_dim] clipped to [-1, 1]: what the env applied
    logp: torch.Tensor  # [T, B, N] log pi(actions | obs) at collection
    values: torch.Tensor  # [T, B, N] V(global_state, obs) in return units
    next_values: torch.Tensor  # [T, B, N] V(next_global_state, next_obs): the bootstrap of every step
    global_state: torch.Tensor  # [T, B, state_dim]
    next_global_state: torch.Tensor  # [T, B, state_dim]
    reward: torch.Tensor  # [T, B, N] the task's true reward
    terminated: torch.Tensor  # [T, B] bool: ended by the task (no bootstrap)
    truncated: torch.Tensor  # [T, B] bool: the time limit (bootstraps from next_values)
    episode_returns: torch.Tensor  # [E] true return of each episode that ended in this rollout
    episode_terminated: torch.Tensor  # [E] bool

    @property
    def done(self) -> torch.Tensor:
        return self.terminated | self.truncated


# A rollout's rewards [T, B, N] and the reward's own stats for the iteration's log (a learned reward's
# discriminator losses, say; the true reward has none).
RewardFn = Callable[[Rollout], tuple[torch.Tensor, dict[str, float]]]


def true_reward(rollout: Rollout) -> tuple[torch.Tensor, dict[str, float]]:
    return rollout.reward, {}


class Mappo:
    """The trainer: owns the actor, critic, optimisers, vector env and every random stream.

    `seed` seeds the network init and action/minibatch sampling (self.generator) and, offset, the
    env. Nothing reads torch's global RNG, so two trainers in one process do not disturb each other.
    Networks, worlds and rollouts live on `device`; every random draw is made on the CPU and moved, so a
    seed starts the same run on any device.
    """

    def __init__(self, task: Task, cfg: MappoConfig = MappoConfig(), seed: int = 0, device: str | torch.device = "cpu"):
        self.task, self.cfg, self.seed, self.device = task, cfg, int(seed), torch.device(device)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.actor = GaussianActor(task.obs_dim, task.act_dim, cfg.hidden, cfg.log_std_init, self.generator)
        self.critic = CentralCritic(task.state_dim, task.obs_dim, cfg.critic_hidden, self.generator)
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr, eps=1e-5)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, eps=1e-5)
        self.env = VecEnv(task, cfg.num_envs, seed=self.seed + 1_000_003, device=self.device)
        self.obs = self.env.reset()
        self.iteration = 0
        self.env_steps = 0
        self.history: list[dict[str, float]] = []
        self._last_return = math.nan

    # -- one iteration ----------------------------------------------------------------------

    @torch.no_grad()
    def collect(self) -> Rollout:
        """Run the current stochastic policy for rollout_steps steps of every world."""
        T, env = self.cfg.rollout_steps, self.env
        obs_l, nobs_l, act_l, app_l, logp_l, gs_l, ngs_l, rew_l, term_l, trunc_l = ([] for _ in range(10))
        ep_ret, ep_term = [], []
        obs = self.obs
        gs = env.global_state()
        for _ in range(T):
            mean = self.actor(obs)
            action = mean + self.actor.log_std.exp() * self._randn(mean.shape)
            logp = self.actor.log_prob_from_mean(mean, action)
            applied = action.clamp(-1.0, 1.0)
            out = env.step(applied)
            obs_l.append(obs)
            nobs_l.append(out.final_obs)
            act_l.append(action)
            app_l.append(applied)
            logp_l.append(logp)
            gs_l.append(gs)
            ngs_l.append(out.final_global)
            rew_l.append(out.reward)
            term_l.append(out.terminated)
            trunc_l.append(out.truncated)
            done = out.terminated | out.truncated
            if bool(done.any()):
                ep_ret.append(out.episode_return[done])
                ep_term.append(out.terminated[done])
            obs = out.obs
            gs = env.global_state()
        self.obs = obs
        obs_all, gs_all = torch.stack(obs_l), torch.stack(gs_l)
        next_obs, next_gs = torch.stack(nobs_l), torch.stack(ngs_l)
        self.env_steps += T * self.cfg.num_envs
        empty = torch.zeros(0, device=self.device)
        rows = self.cfg.num_envs * self.task.n_agents  # the critic is fixed: one pass over the rollout, in blocks
        return Rollout(
            obs=obs_all, next_obs=next_obs, actions=torch.stack(act_l), applied_actions=torch.stack(app_l),
            logp=torch.stack(logp_l), values=in_blocks(self.critic.values, gs_all, obs_all, rows_per_item=rows),
            next_values=in_blocks(self.critic.values, next_gs, next_obs, rows_per_item=rows),
            global_state=gs_all, next_global_state=next_gs,
            reward=torch.stack(rew_l),
            terminated=torch.stack(term_l), truncated=torch.stack(trunc_l),
            episode_returns=torch.cat(ep_ret) if ep_ret else empty,
            episode_terminated=torch.cat(ep_term) if ep_term else empty.bool(),
        )

    def update(self, rollout: Rollout, rewards: torch.Tensor) -> dict[str, float]:
        """PPO epochs on `rollout` with `rewards` [T, B, N], then the normaliser updates."""
        cfg = self.cfg
        if rewards.shape != rollout.reward.shape:
            raise ValueError(f"rewards: expected shape {tuple(rollout.reward.shape)}, got {tuple(rewards.shape)}")
        rewards = rewards.detach().to(rollout.values.dtype)
        adv, ret = gae(rewards, rollout.values, rollout.next_values, rollout.terminated, rollout.truncated,
                       cfg.gamma, cfg.gae_lambda)
        self.critic.value_norm.update(ret.reshape(-1, 1))
        flat = lambda x, d: x.reshape(-1, d)  # noqa: E731
        obs = flat(rollout.obs, self.task.obs_dim)
        gs = flat(rollout.global_state.unsqueeze(-2).expand(*rollout.obs.shape[:-1], self.task.state_dim),
                  self.task.state_dim)
        # The normalisers stay fixed until the epochs end, so inputs are normalised once and gathered per minibatch.
        x_actor, x_critic = self.actor.obs_norm(obs), self.critic.inputs(gs, obs)
        act = flat(rollout.actions, self.task.act_dim)
        old_logp, adv, ret = rollout.logp.reshape(-1), adv.reshape(-1), ret.reshape(-1)
        old_v = rollout.values.reshape(-1)
        adv_n = (adv - adv.mean()) / (adv.std() + 1e-8)
        ret_n, old_vn = self.critic.normalize(ret), self.critic.normalize(old_v)
        m = obs.shape[0]
        mb = max(1, m // cfg.minibatches)
        sums = {k: 0.0 for k in ("policy_loss", "value_loss", "approx_kl", "clip_frac", "actor_grad", "critic_grad")}
        count = 0
        train_actor = self.iteration >= cfg.critic_warmup
        for _ in range(cfg.epochs):
            perm = torch.randperm(m, generator=self.generator).to(self.device)
            for start in range(0, m - mb + 1, mb):
                idx = perm[start:start + mb]
                self.actor_opt.zero_grad(set_to_none=True)
                self.critic_opt.zero_grad(set_to_none=True)
                pg, value_loss, kl, clipped = self._losses(idx, x_actor, x_critic, act, old_logp, adv_n, ret_n, old_vn)
                (pg + value_loss).backward()  # actor and critic share no parameter
                if cfg.entropy_coef:
                    (-cfg.entropy_coef * self.actor.entropy()).backward()
                ag = nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.max_grad_norm)
                if train_actor:
                    self.actor_opt.step()
                cg = nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                self.critic_opt.step()
                for k, v in (("policy_loss", float(pg.detach())), ("value_loss", float(value_loss.detach())),
                             ("approx_kl", kl), ("clip_frac", clipped), ("actor_grad", float(ag)),
                             ("critic_grad", float(cg))):
                    sums[k] += v
                count += 1
        with torch.no_grad():
            obs_stats = batch_stats(rollout.obs, self.task.obs_dim)  # one pass for both observation normalisers
            if not cfg.freeze_actor_norm:  # updating them changes the policy's function (a warm start drifts)
                self.actor.obs_norm.merge(obs_stats)
            self.critic.obs_norm.merge(obs_stats)
            self.critic.state_norm.update(rollout.global_state)
            var_ret = ret.var()
            explained = 1.0 - float((ret - old_v).var() / var_ret) if float(var_ret) > 0 else math.nan
        stats = {k: v / max(count, 1) for k, v in sums.items()}
        stats.update(entropy=float(self.actor.entropy().detach()) / self.task.act_dim,
                     action_std=float(self.actor.log_std.detach().exp().mean()), explained_variance=explained,
                     reward_mean=float(rewards.mean()), reward_std=float(rewards.std()))
        return stats

    def _randn(self, shape: torch.Size) -> torch.Tensor:
        return torch.randn(shape, generator=self.generator).to(self.device)

    def _losses(self, idx: torch.Tensor, x_actor: torch.Tensor, x_critic: torch.Tensor, act: torch.Tensor,
                old_logp: torch.Tensor, adv_n: torch.Tensor, ret_n: torch.Tensor,
                old_vn: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float, float]:
        """Clipped surrogate and (clipped) value loss of rows idx, with approx KL and clip fraction."""
        cfg = self.cfg
        pick = lambda x: x.index_select(0, idx)  # noqa: E731  (a plain x[idx] gather is ~5x slower)
        logp = self.actor.log_prob_from_mean(self.actor.net(pick(x_actor)), pick(act))
        log_ratio = logp - pick(old_logp)
        ratio = log_ratio.exp()
        a = pick(adv_n)
        pg = -torch.min(ratio * a, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a).mean()
        v = self.critic.net(pick(x_critic)).squeeze(-1)
        r_n, o_vn = pick(ret_n), pick(old_vn)
        err = (v - r_n).square()
        if cfg.value_clip > 0:
            v_clip = o_vn + (v - o_vn).clamp(-cfg.value_clip, cfg.value_clip)
            err = torch.max(err, (v_clip - r_n).square())
        with torch.no_grad():
            kl = float(((ratio - 1) - log_ratio).mean())
            clipped = float(((ratio - 1).abs() > cfg.clip).float().mean())
        return pg, 0.5 * err.mean(), kl, clipped

    def train_iteration(self, reward_fn: RewardFn = true_reward,
                        clock: Callable[[], float] = time.perf_counter) -> dict[str, float]:
        """One iteration on reward_fn's rewards; returns the stats (the reward's own among them, each phase
        timed by `clock`), also appended to `history`."""
        t0 = clock()
        rollout = self.collect()
        t1 = clock()
        rewards, reward_stats = reward_fn(rollout)
        t2 = clock()
        stats = self.update(rollout, rewards)
        t3 = clock()
        self.iteration += 1
        if rollout.episode_returns.numel():  # episodes may span rollouts: keep the latest finished ones
            self._last_return = float(rollout.episode_returns.mean())
        steps = self.cfg.rollout_steps * self.cfg.num_envs
        stats.update(reward_stats)
        stats.update(
            iteration=float(self.iteration), env_steps=float(self.env_steps),
            episode_return=self._last_return, episodes=float(rollout.episode_returns.numel()),
            capture_rate=float(rollout.episode_terminated.float().mean()) if rollout.episode_terminated.numel()
            else math.nan,
            true_reward_mean=float(rollout.reward.mean()),
            env_steps_per_s=steps / max(t3 - t0, 1e-9),
            agent_steps_per_s=steps * self.task.n_agents / max(t3 - t0, 1e-9),
            collect_s=t1 - t0, reward_s=t2 - t1, update_s=t3 - t2,
        )
        self.history.append(stats)
        return stats

    # -- acting -----------------------------------------------------------------------------

    def policy(self, deterministic: bool = True, generator: torch.Generator | None = None) -> Policy:
        """The actor as an evaluation Policy (state, obs) -> clipped action."""
        return actor_policy(self.actor, deterministic, generator)

    # -- resuming ---------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything to resume exactly: weights, optimisers, normalisers (buffers), both RNG
        streams, the worlds in flight, counters and the metrics history. Plain types and tensors."""
        return {
            "format": CHECKPOINT_FORMAT,
            "task": {"name": self.task.name, **self.task.params()},
            "config": config_to_dict(self.cfg),
            "seed": self.seed,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "rng": self.generator.get_state(),
            **{f"env_{k}": v for k, v in self.env.state_dict().items()},  # env_state, env_return, env_rng
            "obs": self.obs.cpu().clone(),
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "last_return": self._last_return,
            "history": [dict(h) for h in self.history],
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if d.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"format: expected {CHECKPOINT_FORMAT!r}, got {d.get('format')!r}")
        self.actor.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(d["critic_opt"])
        self.generator.set_state(d["rng"])
        self.env.load_state_dict({k: d[f"env_{k}"] for k in ("state", "return", "rng")})
        self.obs = d["obs"].clone().to(self.device)
        self.iteration, self.env_steps = int(d["iteration"]), int(d["env_steps"])
        self._last_return = float(d["last_return"])
        self.history = [dict(h) for h in d["history"]]

    @classmethod
    def from_state_dict(cls, task: Task, d: dict[str, Any], device: str | torch.device = "cpu") -> Mappo:
        """A trainer rebuilt from a checkpoint's own config and seed, then restored."""
        trainer = cls(task, config_from_dict(d["config"]), seed=int(d["seed"]), device=device)
        trainer.load_state_dict(d)
        return trainer


def actor_policy(actor: GaussianActor, deterministic: bool = True,
                 generator: torch.Generator | None = None) -> Policy:
    def act(state: Any, obs: torch.Tensor) -> torch.Tensor:  # rollouts run on the CPU, the actor maybe not
        with torch.no_grad():
            return actor.act(obs.to(actor.log_std.device), deterministic, generator).clamp(-1.0, 1.0).to(obs.device)

    return act


def config_to_dict(cfg: MappoConfig) -> dict[str, Any]:
    d = asdict(cfg)
    d["hidden"], d["critic_hidden"] = list(cfg.hidden), list(cfg.critic_hidden)
    return d


def config_from_dict(d: dict[str, Any]) -> MappoConfig:
    d = dict(d)
    d["hidden"], d["critic_hidden"] = tuple(d["hidden"]), tuple(d["critic_hidden"])
    return MappoConfig(**d)
