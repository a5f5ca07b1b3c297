"""Per-iteration metrics of long runs: dvclive for DVC's plots, and a learning-curve PNG."""

from __future__ import annotations

import math
import shutil
import warnings
from collections.abc import Sequence
from pathlib import Path

from stages.io import atomic_file


def _live(directory: Path):
    """A dvclive Live that only writes its files. Its DVC discovery is skipped: outside a DVC repo it
    runs `dvc init` in the enclosing Git repo (staging .dvc/ there), and in a Git repo without a commit
    it fails (SCMError "Empty git repo"); we save no DVC experiment and write no dvc.yaml anyway."""
    import logging

    from dvclive import Live

    class FilesOnly(Live):
        def _init_dvc(self) -> None:
            pass

    logging.getLogger("dvclive").setLevel(logging.ERROR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return FilesOnly(dir=str(directory), save_dvc_exp=False, dvcyaml=None)


class Tracker:
    """dvclive logging of scalar metrics, one step per iteration."""

    def __init__(self, directory: Path):
        self.live = _live(directory)

    @classmethod
    def from_history(cls, directory: Path, history: Sequence[dict[str, float]]) -> Tracker:
        """A fresh log in `directory` holding `history`, one step per entry: on resume the log then matches
        the checkpoint, even where a killed run had logged past it."""
        shutil.rmtree(directory, ignore_errors=True)
        tracker = cls(directory)
        for stats in history:
            tracker.log(stats)
        return tracker

    def log(self, stats: dict[str, float]) -> None:
        for k, v in stats.items():
            if isinstance(v, (int, float)) and math.isfinite(v):
                self.live.log_metric(k, float(v), plot=True)
        self.live.next_step()

    def close(self) -> None:
        self.live.end()


def final_return(history: Sequence[dict[str, float]], key: str, last: int = 10) -> float:
    """The mean of `key` over the last rounds that have one (NaN while no episode had ended): a run's summary."""
    tail = [h[key] for h in history[-last:] if math.isfinite(h.get(key, math.nan))]
    return sum(tail) / len(tail) if tail else math.nan


def curve(history: Sequence[dict[str, float]], key: str) -> list[float | None]:
    """`key` per round, rounded for a JSON file (None where no episode had ended): what a study commits of a
    run's learning curve, so a stopping rule can be chosen afterwards on curves already paid for."""
    return [round(h[key], 3) if math.isfinite(h.get(key, math.nan)) else None for h in history]


def plot_curves(history: Sequence[dict[str, float]], path: Path, title: str,
                panels: Sequence[tuple[str, str]]) -> None:
    """One panel per (metric, label) against the iteration, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [p for p in panels if any(p[0] in h for h in history)]
    fig, axes = plt.subplots(1, max(len(panels), 1), figsize=(3.6 * max(len(panels), 1), 3.0), squeeze=False)
    for ax, (key, label) in zip(axes[0], panels, strict=False):
        xs = [i + 1 for i, h in enumerate(history) if math.isfinite(h.get(key, math.nan))]
        ys = [h[key] for h in history if math.isfinite(h.get(key, math.nan))]
        ax.plot(xs, ys, lw=1.2)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("iteration", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
