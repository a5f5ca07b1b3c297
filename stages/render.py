"""`sgf render`: watch policies side by side from one start state, or a recorded demo episode, as a GIF
or an MP4; and the short clip `sgf evaluate` leaves beside its metrics.

The start state is world 0 of `task.reset` seeded by --seed and each policy is seeded with seed + 1, as
`sgf rollout --episodes 1 --seed S` runs them: a panel's last return is the one rollout prints.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
import typer

from sgf_cli.config import TaskConfig, make_task
from sgf_cli.data import read_demos, read_meta
from sgf_cli.envs import Task, TaskParamError, task_from_params
from sgf_cli.envs.base import select
from sgf_cli.envs.render import Renderer
from sgf_cli.envs.rollout import Policy
from sgf_cli.errors import SgfError
from sgf_cli.evaluation.render import (
    Track,
    demo_tracks,
    element_name,
    frames,
    play,
    ring_layout,
    video_format,
    write_video,
)
from sgf_cli.marl import load_policy_file
from sgf_cli.methods import method_label
from stages.io import atomic_file, claim
from stages.policies import load_policy, read_expert_json, resolve

CLIP_FRAMES = 100  # evaluate's clip: the whole episode, every k-th step so that at most ~100 frames remain
ROLLOUT_BATCH = 256  # envs.rollout's num_envs: its first batch's world 0 is the evaluation's first episode


def _format(out: str | Path) -> str:
    try:
        return video_format(out)
    except ValueError as e:
        raise SgfError(f"out: {e}") from None


def split_spec(spec: str) -> tuple[str | None, str]:
    """'LABEL=SPEC' -> (LABEL, SPEC); a spec that exists as a path, or has no '=', has no label."""
    if "=" in spec and not Path(spec).exists():
        label, rest = spec.split("=", 1)
        if label and rest:
            return label, rest
    return None, spec


def default_label(spec: str) -> str:
    """A panel's name: a built-in's own name, a `sgf train` run's method (train.json), else the folder's."""
    p = Path(spec)
    folder = p if p.is_dir() else p.parent
    info = folder / "train.json"
    if p.exists() and info.is_file():
        import json

        try:
            d = json.loads(info.read_text())
            if isinstance(d, dict) and d.get("algo") and d.get("variant"):
                return method_label(str(d["algo"]), str(d["variant"])) + (" retrained" if d.get("retrained_from")
                                                                           else "")
        except (OSError, ValueError, UnicodeDecodeError):
            pass
    if p.exists():
        return p.name if p.is_dir() or p.name not in ("policy.pt", "expert.json") else folder.name
    return spec


def file_task(spec: str) -> Task:
    """The task a policy file (policy.pt or expert.json) was made for."""
    path = resolve(spec)
    params = read_expert_json(path) if path.suffix == ".json" else load_policy_file(path)[1]
    try:
        return task_from_params(params)
    except (TaskParamError, TypeError, KeyError) as e:
        raise SgfError(f"policy: {path} names a task that cannot be built ({e})") from None


def start_state(task: Task, seed: int, batch: int = 1) -> Any:
    """World 0 of the reset of `batch` worlds seeded by `seed`: what rollouts and evaluate start from."""
    return select(task.reset(torch.Generator().manual_seed(int(seed)), batch), slice(0, 1))


def run_policies(task_cfg: TaskConfig, specs: Sequence[str], out: str | Path, *, prefer_file: bool = True,
                 seed: int = 0, steps: int = 0, every: int = 1, fps: float = 20.0, dpi: int = 80) -> dict:
    """The policies side by side from one start state. prefer_file: the first policy file's own task
    (and N) instead of `task_cfg` (params.yaml's; used when no spec is a file, or a flag named one)."""
    if not specs:
        raise SgfError("policy: name at least one (--policy P, repeatable)")
    fmt = _format(out)
    _check_numbers(steps, every, fps, dpi)
    named = [split_spec(s) for s in specs]
    files = [s for _, s in named if Path(s).exists()]
    with claim(out, tuple(files), folder=False):
        task = file_task(files[0]) if prefer_file and files else make_task(task_cfg)
        policies = [load_policy(spec, task, seed=seed + 1) for _, spec in named]  # one-line errors of their own
        labels = [label or default_label(spec) for label, spec in named]
        start = start_state(task, seed)
        horizon = task.horizon if steps <= 0 else min(steps, task.horizon)
        tracks = [play(task, pol, start, horizon) for pol in policies]
        res = _write(Path(out), fmt, Renderer(task, 1, len(tracks), dpi=dpi), tracks, labels, every, fps)
    typer.echo(f"wrote {out}: {res['frames']} frames of {task.name} N={task.n_agents}, seed {seed}, "
               f"{res['width']}x{res['height']} px in {res['seconds']:.1f} s; return "
               + ", ".join(f"{name} {t.returns[-1]:.2f}" for name, t in zip(labels, tracks, strict=True)))
    return {**res, "returns": {name: t.returns[-1] for name, t in zip(labels, tracks, strict=True)}}


def run_demos(demos: str | Path, episode: int, out: str | Path, *, steps: int = 0, every: int = 1,
              fps: float = 20.0, dpi: int = 80) -> dict:
    """A recorded episode; of an augmented file, every group element's image of it (3 x 3 for D4)."""
    fmt = _format(out)
    _check_numbers(steps, every, fps, dpi)
    demos = Path(demos)
    with claim(out, (demos,), folder=False):
        meta = read_meta(demos)
        if episode < 0 or episode >= meta.episodes:
            raise SgfError(f"episode: {demos} holds episodes 0-{meta.episodes - 1}, not {episode}")
        task = meta.make_task()
        by_g = demo_tracks(task, read_demos(demos, episodes=episode + 1), episode)
        if not by_g:  # episode ids that do not count from 0 in file order: look through the whole file
            by_g = demo_tracks(task, read_demos(demos), episode)
        if not by_g:
            raise SgfError(f"episode: {demos} has no rows of episode {episode}")
        if steps > 0:
            by_g = {g: Track(t.states[: steps + 1], t.returns[: steps + 1], t.terminated and len(t) <= steps + 1)
                    for g, t in by_g.items()}
        if meta.augmented:
            group = meta.group_obj
            order = [by_g.get(g) for g in range(meta.images)]
            names = [element_name(group, g) if g < group.order else f"g = {g}" for g in range(meta.images)]
            rows, cols, cells = ring_layout(len(order))
            tracks = [None if c is None else order[c] for c in cells]
            labels = [f"recorded (episode {episode})" if (rows == 3 and i == 4) else ("" if c is None else names[c])
                      for i, c in enumerate(cells)]
            size = 3.0
        else:
            rows, cols, tracks, labels, size = 1, 1, [by_g[min(by_g)]], [f"episode {episode}"], 4.0
        res = _write(Path(out), fmt, Renderer(task, rows, cols, size=size, dpi=dpi), tracks, labels, every, fps)
    kind = f"{meta.augmented.get('group')} images" if meta.augmented else "recorded"
    typer.echo(f"wrote {out}: {res['frames']} frames of episode {episode} of {demos} ({task.name} "
               f"N={task.n_agents}, {kind}), {res['width']}x{res['height']} px in {res['seconds']:.1f} s")
    return res


def write_clip(path: Path, task: Task, policies: dict[str, Policy], seed: int, episodes: int, dpi: int = 50) -> int:
    """evaluate's clip: the policies side by side over the first episode of evaluate's seed (world 0 of
    the batch `envs.rollout` resets first), every k-th step so that at most ~100 frames remain,
    small. Returns the number of frames."""
    start = start_state(task, seed, min(episodes, ROLLOUT_BATCH))
    tracks = [play(task, pol, start, task.horizon) for pol in policies.values()]
    every = max(1, math.ceil((max(len(t) for t in tracks) - 1) / CLIP_FRAMES))
    renderer = Renderer(task, 1, len(tracks), size=4.0, dpi=dpi, fontsize=12.0)
    try:
        return write_video(path, frames(renderer, tracks, list(policies), every), fps=10.0, fmt="gif")
    finally:
        renderer.close()


def _write(out: Path, fmt: str, renderer: Renderer, tracks: Sequence[Track | None], labels: Sequence[str],
           every: int, fps: float) -> dict:
    t0 = time.perf_counter()
    try:
        with atomic_file(out) as tmp:
            count = write_video(tmp, frames(renderer, tracks, labels, every), fps=fps, fmt=fmt)
    except (OSError, RuntimeError) as e:  # a full disk, or ffmpeg failing: nothing is left behind
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise SgfError(f"out: could not write {out} ({first[:160]})") from None
    finally:
        renderer.close()
    h, w, _ = renderer.shape
    return {"path": str(out), "frames": count, "width": w, "height": h, "format": fmt,
            "seconds": time.perf_counter() - t0}


def _check_numbers(steps: int, every: int, fps: float, dpi: int) -> None:
    if steps < 0:
        raise SgfError(f"steps: must not be negative (0: the whole episode), got {steps}")
    if every < 1:
        raise SgfError(f"every: must be at least 1, got {every}")
    if not fps > 0 or not math.isfinite(fps):
        raise SgfError(f"fps: must be positive, got {fps}")
    if not 10 <= dpi <= 400:
        raise SgfError(f"dpi: must lie in [10, 400], got {dpi}")
