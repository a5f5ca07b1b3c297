"""The robot-side policy: policy.onnx run by onnxruntime, checked against its policy.json before use.

No torch here. A policy is accepted only when the sidecar's hash matches the ONNX bytes, the sidecar's
recorded states give the recorded observations through this side's `observe`, and the ONNX model maps
those observations to the recorded actions.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from sgf_cli.deploy import observe as obs_fn

FORMAT = "sgf-policy/1"


class PolicyMismatch(ValueError):
    """The exported policy fails a check; the message says which."""


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class OnnxPolicy:
    """Raw observations [..., N, obs_dim] -> mean actions [..., N, act_dim], clipped to the action box."""

    def __init__(self, onnx_bytes: bytes, spec: dict[str, Any], threads: int = 1) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(onnx_bytes, sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            raise PolicyMismatch(f"policy.onnx: onnxruntime cannot load it ({str(e).splitlines()[0]})") from None
        self.spec = spec
        self.input = self.session.get_inputs()[0].name
        self.output = self.session.get_outputs()[0].name
        act = spec["action"]
        self.low, self.high = float(act["low"]), float(act["high"])

    def raw(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        lead = x.ndim == 2
        out = self.session.run([self.output], {self.input: x[None] if lead else x})[0]
        return out[0] if lead else out

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(self.raw(obs), self.low, self.high)


def verify(onnx_bytes: bytes, spec: dict[str, Any]) -> OnnxPolicy:
    """The runner for an export, after every check of the sidecar against the model and this side's code."""
    if spec.get("format") != FORMAT:
        raise PolicyMismatch(f"policy.json: format {spec.get('format')!r} is not {FORMAT!r}")
    digest = sha256(onnx_bytes)
    if spec["onnx"]["sha256"] != digest:
        raise PolicyMismatch(f"policy.json: does not match policy.onnx (sha256 {digest[:12]}..., the sidecar "
                             f"expects {str(spec['onnx']['sha256'])[:12]}...)")
    task = spec["task"]
    try:
        obs_fn.check_task(task)
    except obs_fn.TaskSpecError as e:
        raise PolicyMismatch(f"policy.json: {e}") from None
    pairs = spec["pairs"]
    state = np.asarray(pairs["state"], dtype=np.float64)
    obs = np.asarray(pairs["obs"], dtype=np.float32)
    action = np.asarray(pairs["action"], dtype=np.float32)
    n, od = int(task["n_agents"]), obs_fn.obs_dim(task)
    if state.ndim != 2 or len(state) == 0 or state.shape[1] != obs_fn.state_dim(task) or obs.shape != (
            len(state), n, od) or action.shape[:2] != (len(state), n):
        raise PolicyMismatch("policy.json: the recorded pairs do not have the task's shapes")
    recomputed = obs_fn.observe(task, state)
    err = float(np.abs(recomputed - obs).max())
    if err > float(pairs.get("obs_atol", 1e-4)):
        raise PolicyMismatch(f"policy.json: the recorded observations differ from this side's observe by {err:.2e} "
                             "(tampered pairs, or observe changed since the export)")
    runner = OnnxPolicy(onnx_bytes, spec)
    out = runner.raw(obs)
    if out.shape != action.shape:
        raise PolicyMismatch(f"policy.onnx: outputs {out.shape}, the recorded pairs {action.shape}")
    err = float(np.abs(out - action).max())
    if not err <= float(pairs["atol"]):
        raise PolicyMismatch(f"policy.json: recorded input/output pairs do not match policy.onnx (max error "
                             f"{err:.2e} > {pairs['atol']}): the pairs or the model were tampered with")
    return runner
