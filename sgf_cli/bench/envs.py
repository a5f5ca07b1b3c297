"""Agent-steps per second of the batched torch tasks beside a one-world-at-a-time numpy version.

Every measurement steps through what a rollout does: observe, (optionally) a 2x64 tanh MLP from
observations to actions, step, and auto-reset of the worlds that ended (torch: VecEnv; numpy: the
world is reset in the loop). Without the policy a fixed random action is replayed, so the column
measures the simulator alone. A measurement is several time-budgeted rounds after a warm-up; the
best round is reported, since on a shared machine the slower rounds measure the neighbours.
"""

from __future__ import annotations

import ctypes
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from sgf_cli.bench.numpy_ref import mlp_forward, numpy_reference
from sgf_cli.envs import VecEnv, get_task
from sgf_cli.envs.base import Task

HIDDEN = (64, 64)


@dataclass(frozen=True)
class EnvSpeed:
    """One row of the table: agent-steps per second (worlds x agents x steps / seconds of the clock)."""

    task: str
    n_agents: int
    batch: int
    torch: float
    torch_policy: float
    numpy: float | None  # None: the task has no numpy reference
    numpy_policy: float | None

    @property
    def ratio(self) -> float | None:
        return None if self.numpy is None else self.torch / self.numpy

    @property
    def ratio_policy(self) -> float | None:
        return None if self.numpy_policy is None else self.torch_policy / self.numpy_policy

    def as_dict(self) -> dict[str, float | int | str]:
        return {**asdict(self), "ratio": self.ratio, "ratio_policy": self.ratio_policy}


def mlp_policy(obs_dim: int, act_dim: int, seed: int = 0) -> torch.nn.Sequential:
    """The policy in the loop: obs -> 64 -> 64 -> action with tanh, as the MAPPO actor's mean."""
    with torch.random.fork_rng():  # seeded weights without touching the caller's random state
        torch.manual_seed(seed)
        layers: list[torch.nn.Module] = []
        width = obs_dim
        for h in HIDDEN:
            layers += [torch.nn.Linear(width, h), torch.nn.Tanh()]
            width = h
        return torch.nn.Sequential(*layers, torch.nn.Linear(width, act_dim)).eval()


def numpy_weights(policy: torch.nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    """The same MLP's weights for numpy, as (W [in, out], b [out]) float32."""
    return [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
            for m in policy if isinstance(m, torch.nn.Linear)]


CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}


def timed(step: Callable[[], None], seconds: float, rounds: int = 3, warmup: float = 0.1, clock: str = "wall") -> float:
    """Calls of `step` per second: the best of `rounds` rounds of seconds/rounds each (at least one call
    per round), after a warm-up of max(warmup * seconds, 2 calls). clock "cpu" divides by this process's
    CPU time instead of wall time: on a machine shared with other jobs that measures the code rather than
    the neighbours (with one thread it is the wall rate of an idle core)."""
    now = CLOCKS[clock]
    t0, k = now(), 0
    while k < 2 or now() - t0 < warmup * seconds:
        step()
        k += 1
    best = 0.0
    for _ in range(rounds):
        t0, k = now(), 0
        while True:
            step()
            k += 1
            dt = now() - t0
            if dt >= seconds / rounds:
                break
        best = max(best, k / dt)
    return best


def torch_speed(task: Task, batch: int, seconds: float, policy: bool, seed: int = 0, clock: str = "wall") -> float:
    """Agent-steps/s of VecEnv over `task` with `batch` worlds."""
    env = VecEnv(task, batch, seed)
    mlp = mlp_policy(task.obs_dim, task.act_dim, seed)
    fixed = torch.rand(batch, task.n_agents, task.act_dim, generator=torch.Generator().manual_seed(seed)) * 2 - 1
    with torch.inference_mode():
        obs = [env.reset()]

        def step() -> None:
            obs[0] = env.step(mlp(obs[0]) if policy else fixed).obs

        return timed(step, seconds, clock=clock) * batch * task.n_agents


def numpy_speed(task: Task, batch: int, seconds: float, policy: bool, seed: int = 0, clock: str = "wall"
                ) -> float | None:
    """Agent-steps/s of the numpy reference stepping `batch` worlds one at a time; None without a reference."""
    ref = numpy_reference(task)
    if ref is None:
        return None
    weights = numpy_weights(mlp_policy(task.obs_dim, task.act_dim, seed))
    rng = np.random.default_rng(seed)
    worlds = [ref.reset(rng) for _ in range(batch)]
    obs = [ref.observe(w) for w in worlds]
    fixed = (rng.random((batch, task.n_agents, task.act_dim), dtype=np.float32) * 2 - 1).astype(np.float32)

    def step() -> None:
        for i in range(batch):
            action = mlp_forward(weights, obs[i]) if policy else fixed[i]
            world, _, terminated, truncated, o = ref.step_observe(worlds[i], action)
            if terminated or truncated:
                world = ref.reset(rng)
                o = ref.observe(world)
            worlds[i], obs[i] = world, o

    return timed(step, seconds, clock=clock) * batch * task.n_agents


def env_speed(task: str, n_agents: int, batch: int, seconds: float, seed: int = 0, clock: str = "wall") -> EnvSpeed:
    """One row: the four measurements of one task x N x B, side by side."""
    t = get_task(task, n_agents=n_agents)
    return EnvSpeed(task, n_agents, batch,
                    torch=torch_speed(t, batch, seconds, policy=False, seed=seed, clock=clock),
                    torch_policy=torch_speed(t, batch, seconds, policy=True, seed=seed, clock=clock),
                    numpy=numpy_speed(t, batch, seconds, policy=False, seed=seed, clock=clock),
                    numpy_policy=numpy_speed(t, batch, seconds, policy=True, seed=seed, clock=clock))


def bench_envs(tasks: Sequence[str], agents: Sequence[int], batches: Sequence[int], seconds: float,
               seed: int = 0, progress: Callable[[EnvSpeed], object] | None = None,
               clock: str = "wall") -> list[EnvSpeed]:
    """The table: every task x N x B."""
    rows = []
    for task in tasks:
        for n in agents:
            for b in batches:
                rows.append(env_speed(task, n, b, seconds, seed, clock))
                if progress is not None:
                    progress(rows[-1])
    return rows


def keep_freed_memory() -> bool:
    """Ask glibc to keep freed memory instead of handing it back to the kernel after every large tensor.

    By default each tensor over the mmap threshold (or the trimmed top of the heap) comes back as fresh
    pages that the kernel must fault in and zero: about a thousand page faults per step at B=1024. This
    is process-wide, costs only resident memory, and is what LD_PRELOAD=jemalloc would also give.
    Returns whether it took effect (False off glibc)."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(libc.mallopt(m_trim_threshold, 1 << 30)) and bool(libc.mallopt(m_mmap_threshold, 1 << 25))
