"""Export a trained actor to policy.onnx plus its policy.json sidecar (design: Deployment).

The ONNX graph takes raw observations [batch, agents, obs_dim] (the normaliser is inside the actor)
and returns mean actions [batch, agents, act_dim]; both leading axes are dynamic. The sidecar carries
everything the robot side needs without torch -- layouts, action box, dynamics, roles, arena, hashes
-- and input/output pairs recorded from the torch actor on real task states, which deploy re-checks.
"""

from __future__ import annotations

import io
import warnings
from typing import Any

import numpy as np
import torch

from sgf_cli import __version__
from sgf_cli.deploy.observe import TaskSpecError, check_task
from sgf_cli.deploy.runner import FORMAT, PolicyMismatch, sha256, verify
from sgf_cli.envs import Task
from sgf_cli.envs.kinds import PointMass

OPSET = 17  # onnxruntime 1.18+ runs it; the legacy exporter emits it without onnxscript


class _Mean(torch.nn.Module):
    """The actor's deterministic output, whatever else its forward returns."""

    def __init__(self, actor: torch.nn.Module) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.actor(obs)
        return out[0] if isinstance(out, (tuple, list)) else out


def to_onnx(actor: torch.nn.Module, obs_dim: int, opset: int = OPSET) -> bytes:
    model = _Mean(actor).eval()
    buf = io.BytesIO()
    example = torch.zeros(1, 2, obs_dim)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the legacy (TorchScript) exporter announces its deprecation
        torch.onnx.export(model, (example,), buf,  # type: ignore[arg-type]  # file objects work; torch types paths only
                          dynamo=False, opset_version=opset, input_names=["obs"], output_names=["action"],
                          dynamic_axes={"obs": {0: "batch", 1: "agents"}, "action": {0: "batch", 1: "agents"}})
    return buf.getvalue()


def recorded_states(task: Task, count: int, seed: int) -> Any:
    """States a deployed policy meets: starts, and points along noisy scripted runs (moving agents)."""
    gen = torch.Generator().manual_seed(seed)
    state = task.reset(gen, count)
    steps = torch.randint(0, 25, (count,), generator=gen)
    out = state
    for k in range(int(steps.max()) + 1):
        mask = steps == k
        if bool(mask.any()):
            out = _replace(out, state, mask)
        a = task.scripted_action(state, gen) + 0.3 * torch.randn(count, task.n_agents, task.act_dim, generator=gen)
        state = task.step(state, a.clamp(-1, 1))[0]
    return out


def _replace(old: Any, new: Any, mask: torch.Tensor) -> Any:
    from sgf_cli.envs.base import replace_where, select

    return replace_where(mask, old, select(new, mask))


def buffers(actor: torch.nn.Module) -> dict[str, list]:
    """The actor's buffers (the observation normaliser's statistics), for the sidecar."""
    return {name: b.detach().cpu().double().reshape(-1).tolist() for name, b in actor.named_buffers()
            if b.numel() <= 100_000 and b.dtype.is_floating_point}


def export_policy(actor: torch.nn.Module, task: Task, source_sha256: str, meta: dict[str, Any] | None = None,
                  pairs: int = 8, seed: int = 0, atol: float = 1e-4, opset: int = OPSET) -> tuple[bytes, dict]:
    """(policy.onnx bytes, policy.json dict). Refuses tasks no fleet can run, and checks the result with
    onnxruntime before returning it."""
    try:
        check_task({"name": task.name, **task.params()})
    except TaskSpecError as e:
        raise PolicyMismatch(str(e)) from None
    if pairs < 1:
        raise PolicyMismatch(f"pairs: need at least one recorded pair, got {pairs}")
    actor = actor.eval()
    onnx_bytes = to_onnx(actor, task.obs_dim, opset)
    state = recorded_states(task, pairs, seed)
    obs = task.observe(state)
    with torch.no_grad():
        action = _Mean(actor)(obs)
    if action.shape != (pairs, task.n_agents, task.act_dim):
        raise PolicyMismatch(f"policy: the actor returns {tuple(action.shape)} for observations {tuple(obs.shape)}; "
                             f"expected {(pairs, task.n_agents, task.act_dim)}")
    if not isinstance(task, PointMass):  # every deployable task is: the fleet drives point masses
        raise PolicyMismatch(f"task: {task.name} has no point-mass dynamics to deploy")
    evaders = task.n_uncontrolled
    spec = {
        "format": FORMAT,
        "sgf_version": __version__,
        "task": {"name": task.name, **task.params()},
        "n_agents": task.n_agents,
        "obs_dim": task.obs_dim,
        "act_dim": task.act_dim,
        "roles": {"agent": task.n_agents, "evader": evaders},
        "observation": {"layout": task.layouts.obs.to_json(), "input": "raw",
                        "normalisation": {"inside_onnx": True, "buffers": buffers(actor)}},
        "state": {"layout": task.layouts.state.to_json()},
        "action": {"layout": task.layouts.action.to_json(), "low": -1.0, "high": 1.0, "clip": True,
                   "meaning": "world-frame acceleration of a point mass, in units of a_max"},
        "dynamics": {"model": "point_mass", "dt": task.dt, "damping": task.damping, "a_max": task.a_max,
                     "v_max": task.v_max},
        "arena": {"size": task.arena, "half": task.arena / 2.0, "center": [0.0, 0.0]},
        "onnx": {"file": "policy.onnx", "sha256": sha256(onnx_bytes), "opset": opset, "input": "obs",
                 "output": "action", "input_shape": ["batch", "agents", task.obs_dim],
                 "output_shape": ["batch", "agents", task.act_dim]},
        "source": {"sha256": source_sha256, "meta": meta or {}},
        "pairs": {"atol": atol, "obs_atol": 1e-4, "seed": seed,
                  "state": task.global_state(state).double().tolist(),
                  "obs": obs.double().tolist(), "action": action.double().tolist()},
    }
    verify(onnx_bytes, spec)
    return onnx_bytes, spec


def parity(onnx_bytes: bytes, spec: dict, actor: torch.nn.Module, obs: torch.Tensor) -> float:
    """Largest difference between onnxruntime and torch on any observations (for tests and reports)."""
    from sgf_cli.deploy.runner import OnnxPolicy

    with torch.no_grad():
        ref = _Mean(actor.eval())(obs).numpy()
    return float(np.abs(OnnxPolicy(onnx_bytes, spec).raw(obs.numpy()) - ref).max())
