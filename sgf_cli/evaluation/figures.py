"""Figures people would rather look at than read: the reward landscape, returns side by side, the paper's main
figure."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sgf_cli.evaluation.report import CELL_KEY, PaperValue, group, paper_value, sorted_keys, varying
from sgf_cli.evaluation.stats import Stat
from sgf_cli.methods import ALGOS, method_label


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


def main_figure(runs: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue]):
    """Return against the number of demonstrations, one panel per (task, N): mean ± std over seeds of the
    baselines and S- methods, the paper's values (where its tables give them) as open markers, the expert as
    a horizontal line."""
    plt = _plt()

    g = group(varying(runs, ("task", "n_agents"), "demos"), CELL_KEY, "return_mean")
    panels = sorted_keys((t, n) for (t, n, *_rest) in g)
    if not panels:
        fig, ax = plt.subplots(figsize=(4, 3))
        ax.text(0.5, 0.5, "no grid runs", ha="center", va="center")
        ax.set_axis_off()
        return fig
    # Constrained layout keeps the two-line title and the legend below the panels inside the figure (tight_layout
    # ignored the suptitle: it was cut off at the top, and wider than a one-panel figure).
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.4), squeeze=False, layout="constrained")
    experts = group(runs, ("task", "n_agents"), "expert_return")
    # One colour per method (algo, variant): the grid's baseline and S- variant of one algo used to share it.
    colors = {("ma-gail", "none"): "tab:blue", ("ma-gail", "sad"): "tab:green", ("ma-airl", "none"): "tab:orange",
              ("ma-airl", "sad"): "tab:red", ("bc", "none"): "tab:brown", ("bc", "sad"): "tab:pink"}
    styles = {"none": ("--", "o"), "normal": (":", "s"), "sad": ("-", "D")}
    legend: dict[str, Any] = {}
    for ax, (t, n) in zip(axes[0], panels, strict=True):
        for a in ALGOS:
            for v in ("none", "sad"):  # the paper's four methods; the ablation is a table
                pts = sorted((d, Stat.of(vals)) for (tt, nn, d, aa, vv), vals in g.items()
                             if (tt, nn, aa, vv) == (t, n, a, v))
                if not pts:
                    continue
                ls, mk = styles[v]
                color = colors.get((a, v), "tab:gray")
                xs = [d for d, _ in pts]
                ys = [s.mean for _, s in pts]
                es = [0.0 if math.isnan(s.std) else s.std for _, s in pts]
                line = ax.errorbar(xs, ys, yerr=es, color=color, ls=ls, marker=mk, capsize=3, label=method_label(a, v))
                legend.setdefault(method_label(a, v), line)
                published = [(d, paper_value(paper, t, n, d, a, v)) for d in xs]
                ref = [(d, p.mean) for d, p in published if p is not None and p.demos is not None]
                if ref:
                    ax.scatter(*zip(*ref, strict=True), facecolors="none", edgecolors=color, marker=mk, s=60)
        if experts.get((t, n)):
            legend.setdefault("expert", ax.axhline(float(np.mean(experts[t, n])), color="k", ls="-", lw=1))
        ax.set_title(f"{t}, N = {n}")
        ax.set_xlabel("demonstrations M (joint transitions)")
        ax.set_ylabel("true return")
        ax.grid(alpha=0.3)
    fig.legend(list(legend.values()), list(legend), loc="outside lower center", ncols=min(len(legend), 3 * len(panels)),
               fontsize=8)
    fig.suptitle("Return against the number of demonstrations\n(mean ± std over seeds; open markers: the paper)",
                 fontsize=10)
    return fig
