"""The shared Gaussian actor and the policy file every stage reads (`policy.pt`).

One network acts for every agent from its own observation (homogeneous agents). The observation
normaliser lives inside as buffers, so the actor takes raw `task.observe` output: what training,
evaluation, export and deployment feed it is the same thing.

policy.pt is `torch.save` of a dict of plain types and tensors (loadable with weights_only=True):

    {"format": "sgf-policy/1", "task": {"name": ..., **task.params()}, "obs_dim": int,
     "act_dim": int, "hidden": [int, ...], "state_dict": actor.state_dict(), "meta": {...}}
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sgf_cli.errors import SgfError
from sgf_cli.marl.normalize import RunningNorm

POLICY_FORMAT = "sgf-policy/1"
_LOG_2PI = math.log(2.0 * math.pi)


def mlp(sizes: Sequence[int], out_gain: float, generator: torch.Generator | None = None) -> nn.Sequential:
    """tanh MLP with orthogonal init (hidden gain sqrt 2, output gain `out_gain`, zero biases)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, gain=out_gain if last else math.sqrt(2.0), generator=generator)
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class GaussianActor(nn.Module):
    """pi(a | o) = N(mu(o), diag(exp(log_std))²), with a state-independent log std.

    `forward` gives the mean action before clipping (what an exported policy computes); the task
    clips what is applied to [-1, 1]. Every method takes observations [..., obs_dim].
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (64, 64), log_std_init: float = 0.0,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(int(h) for h in hidden)
        self.obs_norm = RunningNorm(obs_dim)
        self.net = mlp((obs_dim, *self.hidden, act_dim), out_gain=0.01, generator=generator)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.obs_norm(obs))

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self(obs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def act(self, obs: torch.Tensor, deterministic: bool = True,
            generator: torch.Generator | None = None) -> torch.Tensor:
        """An action [..., act_dim] (unclipped): the mean, or a sample drawn with `generator`."""
        mean = self(obs)
        if deterministic:
            return mean
        return mean + self.log_std.exp() * torch.randn(mean.shape, generator=generator).to(mean.device)

    def log_prob_from_mean(self, mean: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        z = (action - mean) * torch.exp(-self.log_std)
        return (-0.5 * z * z - self.log_std - 0.5 * _LOG_2PI).sum(-1)

    def log_prob(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log pi(action | obs) [...], summed over action dimensions."""
        return self.log_prob_from_mean(self(obs), action)

    def entropy(self) -> torch.Tensor:
        """Entropy of one agent's action distribution (the same for every observation)."""
        return (self.log_std + 0.5 * (1.0 + _LOG_2PI)).sum()


# -- the policy file ---------------------------------------------------------------------------


def policy_payload(actor: GaussianActor, task: Any, meta: dict | None = None) -> dict:
    """The dict policy.pt holds (see the module docstring)."""
    return {
        "format": POLICY_FORMAT,
        "task": {"name": task.name, **task.params()},
        "obs_dim": actor.obs_dim,
        "act_dim": actor.act_dim,
        "hidden": list(actor.hidden),
        "state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()},
        "meta": dict(meta or {}),
    }


def write_torch_file(obj: Any, path: str | Path) -> None:
    """torch.save, byte-reproducible: saved to a file, torch names the archive's root after the file, and an
    atomic write's temporary name is random, so the same weights got another sha256 every run."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    Path(path).write_bytes(buf.getvalue())


def save_policy(path: str | Path, actor: GaussianActor, task: Any, meta: dict | None = None) -> None:
    """Write policy.pt at `path` (the caller makes it atomic: pass a temporary name)."""
    write_torch_file(policy_payload(actor, task, meta), path)


def actor_from_payload(payload: dict, source: str = "policy") -> GaussianActor:
    try:
        actor = GaussianActor(int(payload["obs_dim"]), int(payload["act_dim"]), [int(h) for h in payload["hidden"]])
        actor.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise SgfError(f"{source}: the actor in it does not load ({str(e).splitlines()[0]})") from None
    return actor.eval()


def load_policy_file(path: str | Path) -> tuple[GaussianActor, dict, dict]:
    """(actor in eval mode, task params with "name", meta) from a policy.pt, safely unpickled.
    Raises SgfError naming the file when it is not one."""
    path = Path(path)
    payload = read_torch_file(path, "policy")
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise SgfError(f"policy: {path} is not an sgf policy file (format {found!r}, expected {POLICY_FORMAT!r})")
    task = payload.get("task")
    if not isinstance(task, dict) or "name" not in task:
        raise SgfError(f"policy: {path} has no task in it")
    return actor_from_payload(payload, f"policy: {path}"), dict(task), dict(payload.get("meta") or {})


def read_torch_file(path: Path, what: str) -> Any:
    """torch.load with weights_only=True, every failure turned into one SgfError line."""
    if not path.is_file():
        raise SgfError(f"{what}: no such file {str(path)!r}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # any unpickling failure (KeyError, UnpicklingError, EOFError, ...) means unreadable
        msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise SgfError(f"{what}: {path} is not a readable torch file ({type(e).__name__}: {msg[:120]})") from None
