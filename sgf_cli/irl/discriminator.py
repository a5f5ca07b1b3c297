"""Per-agent discriminators of MA-GAIL and MA-AIRL, and the SGF loss L + L_S (design: Algorithms).

A discriminator maps a TransitionBatch to logits [B, N] (positive: expert). The common base holds
the loss, the symmetry-aware term and the policy reward; GAIL and AIRL only say what a logit is.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from sgf_cli.envs import Task
from sgf_cli.irl.batch import TransitionBatch, random_elements, transform_batch
from sgf_cli.irl.ensemble import AgentNets

# log pi(a_i | o_i) of the current policy, [B, N]; AIRL needs it, GAIL ignores it.
LogProb = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class DiscriminatorSpec:
    algo: str = "ma-airl"  # ma-gail | ma-airl
    hidden: tuple[int, ...] = (64, 64)
    shared: bool = False  # one network for all agents instead of D_1..D_N
    inputs: str = "obs"  # obs: agent i's (o, a, o') | state: the global state with agent i's action
    gail_reward: str = "logit"  # logit: log D - log(1 - D) | neg_log: -log(1 - D)
    state_only: bool = False  # AIRL: g(o) instead of g(o, a)
    gamma: float = 0.99

    def __post_init__(self) -> None:
        if self.algo not in ("ma-gail", "ma-airl"):
            raise ValueError(f"algo: expected ma-gail or ma-airl, got {self.algo!r}")
        if self.inputs not in ("obs", "state"):
            raise ValueError(f"disc_input: expected obs or state, got {self.inputs!r}")
        if self.gail_reward not in ("logit", "neg_log"):
            raise ValueError(f"gail_reward: expected logit or neg_log, got {self.gail_reward!r}")


class Discriminator(nn.Module):
    def __init__(self, task: Task, spec: DiscriminatorSpec):
        super().__init__()
        self.task, self.spec = task, spec
        self.n = task.n_agents
        self.ctx_dim = task.obs_dim if spec.inputs == "obs" else task.state_dim

    def context(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """What agent i's network sees of the situation: its observation or the global state."""
        if self.spec.inputs == "obs":
            return obs
        return state[:, None, :].expand(-1, self.n, -1)

    def logits(self, batch: TransitionBatch, logp: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def policy_reward(self, batch: TransitionBatch, logp: torch.Tensor | None = None) -> torch.Tensor:
        return self.logits(batch, logp)

    def recovered_reward(self, batch: TransitionBatch, shaped: bool = False) -> torch.Tensor:
        """The learned reward used for analysis (AIRL: g, or with shaped its f = g + shaping; GAIL: the logit)."""
        return self.logits(batch, None)

    def loss(
        self, expert: TransitionBatch, generated: TransitionBatch, logp_fn: LogProb | None, sad: bool,
        generator: torch.Generator | None = None, expert_logp: torch.Tensor | None = None,
        generated_logp: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """L (+ L_S when sad): cross-entropy of expert-vs-generated on the samples and, for SAD, on
        fresh images of both under a non-identity group element drawn per sample. `expert_logp`/`generated_logp`:
        log pi of a side's samples where the caller has it already (else logp_fn computes it, as for the images)."""
        le = self._logits_with_logp(expert, logp_fn, expert_logp)
        lg = self._logits_with_logp(generated, logp_fn, generated_logp)
        base = _bce(le, lg)
        stats = {"loss": float(base.detach()), "acc_expert": float((le > 0).float().mean()),
                 "acc_generated": float((lg < 0).float().mean())}
        total = base
        if sad:
            order = self.task.group.order
            ge = random_elements(len(expert), order, generator)
            gg = random_elements(len(generated), order, generator)
            te, tg = transform_batch(expert, self.task, ge), transform_batch(generated, self.task, gg)
            ls = _bce(self._logits_with_logp(te, logp_fn), self._logits_with_logp(tg, logp_fn))
            total = total + ls
            stats["loss_sym"] = float(ls.detach())
        else:
            stats["loss_sym"] = 0.0
        return total, stats

    def _logits_with_logp(self, batch: TransitionBatch, logp_fn: LogProb | None,
                          logp: torch.Tensor | None = None) -> torch.Tensor:
        """The logits with `logp` where given, else with logp_fn's (None: GAIL's, which need none)."""
        if logp is None and logp_fn is not None:
            logp = logp_fn(batch.obs, batch.action)
        return self.logits(batch, logp)


class GailDiscriminator(Discriminator):
    """D(o, a) = sigmoid(logit(o, a))."""

    def __init__(self, task: Task, spec: DiscriminatorSpec, generator: torch.Generator | None = None):
        super().__init__(task, spec)
        self.net = AgentNets(self.n, self.ctx_dim + task.act_dim, spec.hidden, spec.shared, generator)

    def logits(self, batch: TransitionBatch, logp: torch.Tensor | None = None) -> torch.Tensor:
        return self.net(torch.cat([self.context(batch.obs, batch.state), batch.action], -1))

    def policy_reward(self, batch: TransitionBatch, logp: torch.Tensor | None = None) -> torch.Tensor:
        z = self.logits(batch)
        return z if self.spec.gail_reward == "logit" else F.softplus(z)  # softplus(z) = -log(1 - D)


class AirlDiscriminator(Discriminator):
    """f = g(o, a) + gamma (1 - done) h(o') - h(o); logit = f - log pi(a|o); g is the reward."""

    def __init__(self, task: Task, spec: DiscriminatorSpec, generator: torch.Generator | None = None):
        super().__init__(task, spec)
        g_in = self.ctx_dim + (0 if spec.state_only else task.act_dim)
        self.g = AgentNets(self.n, g_in, spec.hidden, spec.shared, generator)
        self.h = AgentNets(self.n, self.ctx_dim, spec.hidden, spec.shared, generator)

    def reward_g(self, batch: TransitionBatch) -> torch.Tensor:
        ctx = self.context(batch.obs, batch.state)
        return self.g(ctx if self.spec.state_only else torch.cat([ctx, batch.action], -1))

    def shaping(self, batch: TransitionBatch) -> torch.Tensor:
        """gamma (1 - done) h(o') - h(o): done is termination, never the time limit."""
        h0 = self.h(self.context(batch.obs, batch.state))
        h1 = self.h(self.context(batch.next_obs, batch.next_state))
        keep = (~batch.done).to(h1.dtype)[:, None]
        return self.spec.gamma * keep * h1 - h0

    def logits(self, batch: TransitionBatch, logp: torch.Tensor | None = None) -> torch.Tensor:
        f = self.reward_g(batch) + self.shaping(batch)
        return f if logp is None else f - logp

    def recovered_reward(self, batch: TransitionBatch, shaped: bool = False) -> torch.Tensor:
        return self.logits(batch, None) if shaped else self.reward_g(batch)


def make_discriminator(task: Task, spec: DiscriminatorSpec, generator: torch.Generator | None = None) -> Discriminator:
    """generator: the init's stream (None: torch's global one, for a discriminator about to be loaded)."""
    return (AirlDiscriminator if spec.algo == "ma-airl" else GailDiscriminator)(task, spec, generator)


def _bce(expert_logits: torch.Tensor, generated_logits: torch.Tensor) -> torch.Tensor:
    return (F.binary_cross_entropy_with_logits(expert_logits, torch.ones_like(expert_logits))
            + F.binary_cross_entropy_with_logits(generated_logits, torch.zeros_like(generated_logits)))


DISC_FORMAT = "sgf-disc/1"


def disc_payload(disc: Discriminator) -> dict:
    """What disc.pt holds: plain types and tensors (loadable with weights_only=True)."""
    spec = {k: (list(v) if isinstance(v, tuple) else v) for k, v in disc.spec.__dict__.items()}
    return {"format": DISC_FORMAT, "spec": spec, "task": {"name": disc.task.name, **disc.task.params()},
            "state_dict": {k: v.detach().cpu().clone() for k, v in disc.state_dict().items()}}


def spec_from_payload(payload: dict) -> DiscriminatorSpec:
    """The spec a disc.pt holds (lists back to tuples)."""
    if not isinstance(payload, dict) or payload.get("format") != DISC_FORMAT:
        raise ValueError(f"format: expected {DISC_FORMAT!r}")
    spec = dict(payload["spec"])
    spec["hidden"] = tuple(spec["hidden"])
    return DiscriminatorSpec(**spec)


def disc_from_payload(payload: dict, task: Task) -> Discriminator:
    disc = make_discriminator(task, spec_from_payload(payload))
    disc.load_state_dict(payload["state_dict"])
    return disc.eval()
