"""Watching what was learned: episodes as tracks of states, frames of panels side by side, GIF or MP4.

    tracks = [play(task, pol, start, steps) for pol in policies]     # the same start state for each
    n = write_video(path, frames(Renderer(task, 1, len(tracks)), tracks, names), fps=20, fmt="gif")

A track holds the states it passed and the running true return after each, so a panel's title says
how well its policy is doing at every frame. Demo files give tracks too (`demo_tracks`): one per
group element of an augmented file, the rows' own rewards summed.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sgf_cli.data.demos import Demos
from sgf_cli.envs import Task
from sgf_cli.envs.render import Panel, Renderer
from sgf_cli.envs.rollout import Policy
from sgf_cli.symmetry import DihedralGroup

FORMATS = {".gif": "gif", ".mp4": "mp4"}


@dataclass(frozen=True)
class Track:
    """One world's episode as drawn: states[k] after k steps (batches of one), returns[k] the true
    return so far, and whether the task ended it (pursuit: capture) rather than the time limit."""

    states: tuple[Any, ...]
    returns: tuple[float, ...]
    terminated: bool = False

    def __len__(self) -> int:
        return len(self.states)


@torch.no_grad()
def play(task: Task, policy: Policy, start: Any, steps: int) -> Track:
    """Run `policy` from the one-world state `start` for `steps` steps or to the episode's end. The
    return is agent 0's, as `envs.rollout` scores it (the tasks' rewards are shared)."""
    state, obs = start, task.observe(start)
    states, returns, total, term = [start], [0.0], 0.0, False
    for _ in range(steps):
        state, reward, terminated, truncated = task.step(state, policy(state, obs))
        total += float(reward[0, 0])
        states.append(state)
        returns.append(total)
        if bool(terminated[0]) or bool(truncated[0]):
            term = bool(terminated[0])
            break
        obs = task.observe(state)
    return Track(tuple(states), tuple(returns), term)


def demo_tracks(task: Task, demos: Demos, episode: int) -> dict[int, Track]:
    """The recorded episode `episode` as one track per group element g in the rows (just g = 0 for an
    original file): its states in step order, then the last row's next state."""
    out: dict[int, Track] = {}
    rows = demos.episode == int(episode)
    assert demos.g is not None  # Demos.__post_init__ fills it in
    for g in sorted(set(demos.g[rows].tolist())):
        idx = torch.nonzero(rows & (demos.g == g)).flatten()
        idx = idx[torch.argsort(demos.step[idx].long(), stable=True)]
        t = demos.step[idx].long()
        vecs = torch.cat([demos.state[idx], demos.next_state[idx[-1:]]])
        clock = torch.cat([t, t[-1:] + 1])
        states = tuple(task.state_from_vector(vecs[k : k + 1].clone(), clock[k : k + 1]) for k in range(len(vecs)))
        returns = (0.0, *torch.cumsum(demos.reward[idx, 0].double(), 0).tolist())
        out[int(g)] = Track(states, returns, bool(demos.terminated[idx[-1]]))
    return out


def element_name(group: DihedralGroup, k: int) -> str:
    """A name for element k in the groups' fixed indexing: rotations, then reflections R_k S, which
    mirror across the line at 180k/n degrees."""
    n = group.n
    if k == 0:
        return "identity"
    if k < n:
        return f"rotate {360 * k / n:g}°"
    return f"mirror across {180 * (k - n) / n:g}°"


def ring_layout(count: int) -> tuple[int, int, list[int | None]]:
    """(rows, cols, which track each panel shows): 8 tracks go round a 3 x 3 grid with track 0 (the
    identity) again in the middle; any other count is one row."""
    if count == 8:
        ring = [0, 1, 2, 5, 8, 7, 6, 3]  # clockwise from the top left
        cells: list[int | None] = [None] * 9
        for k, cell in enumerate(ring):
            cells[cell] = k
        cells[4] = 0
        return 3, 3, cells
    return 1, count, list(range(count))


def _title(name: str, track: Track, k: int) -> str:
    end = ""
    if k == len(track) - 1 and len(track) > 1:
        end = "  captured" if track.terminated else ""
    return f"{name}\nt = {k}  return {track.returns[k]:.2f}{end}"


def frames(renderer: Renderer, tracks: Sequence[Track | None], names: Sequence[str],
           every: int = 1) -> Iterator[np.ndarray]:
    """Frames of the tracks side by side (panel i: tracks[i] under names[i]; None: an empty panel),
    every `every`-th step and the last; a track that ended keeps showing its last state."""
    if every < 1:
        raise ValueError(f"every: must be at least 1, got {every}")
    length = max(len(t) for t in tracks if t is not None)
    steps = list(range(0, length, every))
    if steps[-1] != length - 1:
        steps.append(length - 1)
    for i in steps:
        panels = []
        for t, name in zip(tracks, names, strict=True):
            k = min(i, len(t) - 1) if t is not None else 0
            panels.append(None if t is None else Panel(t.states[k], _title(name, t, k)))
        yield renderer.draw(panels)


def video_format(path: str | Path) -> str:
    """'gif' or 'mp4' from the file name; ValueError naming the choices otherwise."""
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise ValueError(f"expected a .gif or .mp4 file name, got {str(path)!r}")
    return FORMATS[ext]


def write_video(path: str | Path, images: Iterable[np.ndarray], fps: float, fmt: str) -> int:
    """Write the frames to `path` as `fmt` ('gif': Pillow, no ffmpeg needed; 'mp4': H.264 through
    imageio-ffmpeg's own ffmpeg), whatever the file's name. Returns the number of frames."""
    if fps <= 0:
        raise ValueError(f"fps: must be positive, got {fps}")
    count = 0
    if fmt == "gif":
        import imageio.v3 as iio
        from imageio.plugins.pillow import PillowPlugin

        with iio.imopen(path, "w", extension=".gif", plugin="pillow") as f:
            assert isinstance(f, PillowPlugin)  # imopen is typed as any plugin: this one's write takes Pillow's options
            for im in images:
                # quantised as it arrives (bits=8): Pillow keeps every frame until it writes the file
                f.write(im, duration=round(1000 / fps), loop=0, bits=8)
                count += 1
        return count
    if fmt != "mp4":
        raise ValueError(f"fmt: expected gif or mp4, got {fmt!r}")
    import imageio_ffmpeg

    writer = None
    try:
        for im in images:
            im = _even(im)
            if writer is None:
                writer = imageio_ffmpeg.write_frames(str(path), (im.shape[1], im.shape[0]), fps=fps, codec="libx264",
                                                     macro_block_size=1, output_params=["-f", "mp4"])
                writer.send(None)
            writer.send(np.ascontiguousarray(im))
            count += 1
    finally:
        if writer is not None:
            writer.close()
    return count


def _even(im: np.ndarray) -> np.ndarray:
    """H.264 in yuv420p needs even sides: pad one white row or column where one is odd."""
    h, w = im.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return im
    return np.pad(im, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)


__all__ = ["FORMATS", "Track", "demo_tracks", "element_name", "frames", "play", "ring_layout", "video_format",
           "write_video"]
