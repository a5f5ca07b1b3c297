"""Helpers shared by the deploy, stand-in, export and record tests: policies with known behaviour,
and subprocesses of the `sgf` CLI on an ephemeral port (always ended by their own pid), run in the
test's temporary folder so that the checkout's params.yaml does not apply."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sgf_cli.envs import get_task

SGF = [sys.executable, "-m", "sgf_cli.cli"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


class LinearPD(torch.nn.Module):
    """The rendezvous PD law as a linear map of the observation (before the clip):
    a = 0.5 (mean_j p_j - p_i) - 0.2 v_i = 0.5 (r_c / N) sum_k nb_k.rel_pos - 0.2 v_max * obs.vel,
    since the neighbours' relative positions sum to N (centroid - p_i) in any order."""

    def __init__(self, task) -> None:
        super().__init__()
        n = task.n_agents
        self.lin = torch.nn.Linear(task.obs_dim, 2, bias=False)
        w = torch.zeros(2, task.obs_dim)
        w[:, 2:4] = -0.2 * task.v_max * torch.eye(2)
        for k in range(n - 1):
            w[:, 4 + 5 * k: 6 + 5 * k] = 0.5 * task.r_c / n * torch.eye(2)
        with torch.no_grad():
            self.lin.weight.copy_(w)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.lin(obs)


def export_dir(tmp: Path, actor: torch.nn.Module, task, pairs: int = 8) -> Path:
    """Write policy.onnx + policy.json for `actor` into tmp/export and return the folder."""
    from sgf_cli.deploy.export import export_policy

    onnx, spec = export_policy(actor, task, "0" * 64, {"algo": "test"}, pairs=pairs)
    out = tmp / "export"
    out.mkdir(parents=True, exist_ok=True)
    (out / "policy.onnx").write_bytes(onnx)
    (out / "policy.json").write_text(json.dumps(spec))
    return out


def rendezvous_export(tmp: Path, n: int = 5) -> Path:
    return export_dir(tmp, LinearPD(get_task("rendezvous", n_agents=n)), get_task("rendezvous", n_agents=n))


class Standin:
    """`sgf standin` on an ephemeral port; `stop()` sends SIGTERM and reads its ground truth."""

    def __init__(self, tmp: Path, *args: str, name: str = "standin") -> None:
        self.log = tmp / f"{name}.json"
        self.err = open(tmp / f"{name}.err", "w")  # noqa: SIM115
        self.proc = subprocess.Popen([*SGF, "standin", "--port", "0", "--log", str(self.log), *args],
                                     stdout=subprocess.PIPE, stderr=self.err, text=True, env=ENV, cwd=tmp)
        line = self.proc.stdout.readline()
        if not line.strip().isdigit():
            self.kill()
            raise RuntimeError(f"standin did not start: {line!r} {(tmp / f'{name}.err').read_text()}")
        self.port = int(line)
        self.url = f"ws://127.0.0.1:{self.port}"

    def stop(self, timeout: float = 20.0) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout)
        self.err.close()
        return json.loads(self.log.read_text())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        with contextlib.suppress(Exception):
            self.err.close()


def start(args: list[str], tmp: Path, name: str) -> tuple[subprocess.Popen, Path]:
    """`sgf ARGS` in the folder `tmp` (so no params.yaml of the checkout applies); stderr to tmp/NAME.err."""
    err = tmp / f"{name}.err"
    with open(err, "w") as f:
        proc = subprocess.Popen([*SGF, *args], stdout=subprocess.PIPE, stderr=f, text=True, env=ENV, cwd=tmp)
    return proc, err


def wait_for(path: Path, text: str, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until `text` appears in the file a process writes (or the process ends)."""
    end = time.time() + timeout
    while time.time() < end:
        if text in path.read_text():
            return
        if proc.poll() is not None:
            raise RuntimeError(f"process ended before {text!r}: {path.read_text()}")
        time.sleep(0.05)
    raise TimeoutError(f"no {text!r} in {path} within {timeout} s")


def commands_by_robot(truth: dict) -> dict[int, np.ndarray]:
    """{robot index: [C, 4] (t, vx, vy, wz)} of every command the stand-in received."""
    c = np.array(truth["commands"], dtype=float).reshape(-1, 5)
    return {i: c[c[:, 1] == i][:, [0, 2, 3, 4]] for i in range(len(truth["robots"]))}


def spread(truth: dict, row: int) -> float:
    """Mean pairwise distance of the true positions in trajectory row `row`."""
    tr = np.array(truth["trajectory"][row][1:]).reshape(-1, 3)[:, :2]
    d = np.linalg.norm(tr[:, None] - tr[None], axis=-1)
    n = len(tr)
    return float(d.sum() / (n * (n - 1)))
