"""Recording an expert's demonstrations: M whole episodes, batched, in file order."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from sgf_cli.data.demos import Demos
from sgf_cli.data.schema import DemoMeta
from sgf_cli.envs import Task
from sgf_cli.envs.base import select
from sgf_cli.envs.rollout import Policy, RolloutResult


@torch.no_grad()
def collect(task: Task, policy: Policy, episodes: int, seed: int, producer: dict[str, Any], *,
            with_obs: bool = False, num_envs: int = 256,
            progress: Callable[[int], object] | None = None) -> tuple[Demos, RolloutResult]:
    """The first episode of each of `episodes` worlds, rows ordered episode after episode.

    Worlds are seeded as `envs.rollout` seeds them (chunks of `num_envs`, seed + 7919·chunk),
    so the demonstrations are the episodes `sgf rollout --seed` scores. Finished worlds leave the
    batch; nothing is auto-reset, so next_state at an episode's end is its final state.
    `progress(k)` is told of k more finished episodes."""
    parts, results, start, chunk = [], [], 0, 0
    while start < episodes:
        b = min(num_envs, episodes - start)
        gen = torch.Generator().manual_seed(int(seed) + 7919 * chunk)
        demos, res = _chunk(task, policy, task.reset(gen, b), with_obs, progress)
        parts.append((demos, start))
        results.append(res)
        start += b
        chunk += 1
    cols: dict[str, Any] = {k: torch.cat([p[k] for p, _ in parts]) for k in parts[0][0]}
    cols["episode"] = torch.cat([p["episode"] + s for p, s in parts])
    meta = DemoMeta.for_task(task, producer, episodes=episodes, rows=int(cols["episode"].shape[0]),
                             with_obs=with_obs)
    result = RolloutResult(*(torch.cat([getattr(r, f) for r in results]) for f in ("returns", "lengths", "terminated")))
    return Demos(meta=meta, **cols), result


def _chunk(task: Task, policy: Policy, state: Any, with_obs: bool,
           progress: Callable[[int], object] | None) -> tuple[dict[str, torch.Tensor], RolloutResult]:
    b = task.global_state(state).shape[0]
    world = torch.arange(b)
    obs = task.observe(state)
    steps: list[dict[str, torch.Tensor]] = []
    ret = torch.zeros(b)
    length = torch.zeros(b, dtype=torch.long)
    term_of = torch.zeros(b, dtype=torch.bool)
    while world.numel():
        action = policy(state, obs).clamp(-1.0, 1.0)
        s = task.global_state(state)
        nxt, reward, term, trunc = task.step(state, action)
        next_obs = task.observe(nxt)
        row = {"episode": world, "step": state.t.to(torch.int32), "state": s, "action": action, "reward": reward,
               "next_state": task.global_state(nxt), "terminated": term, "truncated": trunc}
        if with_obs:
            row["obs"], row["next_obs"] = obs, next_obs
        steps.append(row)
        ret[world] += reward[:, 0]
        done = term | trunc
        state, obs = nxt, next_obs
        if bool(done.any()):  # finished worlds leave the batch
            length[world[done]] = nxt.t[done]
            term_of[world[done]] = term[done]
            if progress is not None:
                progress(int(done.sum()))
            keep = ~done
            world, state, obs = world[keep], select(nxt, keep), next_obs[keep]
    cols = {k: torch.cat([r[k] for r in steps]) for k in steps[0]}
    # Rows were appended step by step across worlds; files hold them episode after episode.
    order = torch.argsort(cols["episode"] * (int(cols["step"].max()) + 1) + cols["step"].long())
    return {k: v[order] for k, v in cols.items()}, RolloutResult(ret, length, term_of)
