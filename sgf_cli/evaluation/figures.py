"""Figures people would rather look at than read: the reward landscape, returns side by side."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_landscape(path: Path, axis: np.ndarray, reward: np.ndarray, expert_action: np.ndarray, state: Any,
                   task: Any, title: str) -> None:
    """The paper's figure: one agent's learned reward over a grid of its actions (expert's marked),
    beside where the agents are."""
    plt = _plt()
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(8.2, 3.6))
    if reward.ndim == 2:
        im = a0.imshow(reward, origin="lower", extent=(axis[0], axis[-1], axis[0], axis[-1]), cmap="viridis")
        fig.colorbar(im, ax=a0, fraction=0.046)
        a0.plot(*np.clip(expert_action[:2], -1, 1), marker="*", ms=14, color="red", mec="white", label="expert")
        a0.set_xlabel("action x (acceleration)")
        a0.set_ylabel("action y")
    else:
        a0.plot(axis, reward)
        a0.axvline(float(np.clip(expert_action[0], -1, 1)), color="red", ls="--", label="expert")
        a0.set_xlabel("action (turn rate)")
        a0.set_ylabel("learned reward")
    a0.legend(loc="upper right", fontsize=7)
    a0.set_title(title, fontsize=9)
    pos = state.pos[0].numpy()
    a1.scatter(pos[:, 0], pos[:, 1], s=18, color="tab:blue", label="agents")
    a1.scatter(pos[0, 0], pos[0, 1], s=160, marker="*", color="gold", edgecolor="k", zorder=3, label="agent 0")
    vel = getattr(state, "vel", None)
    if vel is None:
        vel = getattr(state, "heading", None)
    if vel is not None:
        v = vel[0].numpy()
        a1.quiver(pos[:, 0], pos[:, 1], v[:, 0], v[:, 1], angles="xy", color="gray", width=0.004)
    ev = getattr(state, "evader_pos", None)
    if ev is not None:
        a1.scatter(*ev[0].numpy(), s=60, marker="X", color="red", label="evader")
    h = task.arena / 2
    a1.set_xlim(-h, h)
    a1.set_ylim(-h, h)
    a1.set_aspect("equal")
    a1.set_title("agent locations", fontsize=9)
    a1.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def plot_returns(path: Path, results: dict[str, dict[str, float]], title: str) -> None:
    plt = _plt()
    names = list(results)
    means = [results[n]["return_mean"] for n in names]
    stds = [results[n]["return_std"] for n in names]
    fig, ax = plt.subplots(figsize=(4.2, 3.0))
    ax.bar(names, means, yerr=stds, capsize=4, color=["tab:green", "tab:blue", "tab:gray"][: len(names)])
    ax.set_ylabel("true return")
    ax.set_title(title, fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
