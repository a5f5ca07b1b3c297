"""When adversarial training has converged: a plateau of the true return's moving average.

A fixed round count under-trains one setting and wastes rounds on another (rendezvous N = 10 with the
state input still improves at 100 rounds; vicsek moves little after 40). The rule stops when the moving
average of the last `window` rounds has not risen above its best from before them by more than `tol` of
the range the average has covered, so it needs no knowledge of the task's return scale. It reads the true
return, which the generator never trains on: it is a rule for studies in simulation, where that return is
logged, not a part of the learning.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Plateau:
    window: int = 0  # rounds of the moving average, and how long it may go without improving; 0: off
    tol: float = 0.05  # improvement that counts, as a fraction of the moving average's range so far

    def __post_init__(self) -> None:
        if self.window < 0 or not 0 <= self.tol < 1:
            raise ValueError(f"plateau_window/plateau_tol: need window >= 0 and 0 <= tol < 1, got {self.window}, "
                             f"{self.tol}")

    def reached(self, returns: Sequence[float]) -> bool:
        """Whether training with this per-round true return (NaN while no episode has ended) has converged."""
        if self.window == 0:
            return False
        ma = moving_average([r for r in returns if math.isfinite(r)], self.window)
        if len(ma) < 2 * self.window:  # a full window to improve on, and a full window to improve in
            return False
        before, recent = max(ma[:-self.window]), max(ma[-self.window:])
        span = max(ma) - min(ma)
        return recent - before <= self.tol * span


def moving_average(x: Sequence[float], window: int) -> list[float]:
    """Trailing means of `window` values, one per value from the window-th on."""
    out, acc = [], 0.0
    for i, v in enumerate(x):
        acc += v
        if i >= window:
            acc -= x[i - window]
        if i >= window - 1:
            out.append(acc / window)
    return out


def stop_round(rule: Plateau, returns: Sequence[float]) -> int:
    """The round at which training with this curve would have stopped (its length if never)."""
    for t in range(1, len(returns) + 1):
        if rule.reached(returns[:t]):
            return t
    return len(returns)


@dataclass(frozen=True)
class Choice:
    """How a rule would have done on curves run to the full budget: the round it stops each at, the share of
    rounds it uses, and the largest fall of the run's final score (last `tail` rounds' mean, normalised by
    expert minus random)."""

    rule: Plateau
    rounds_share: float
    worst_loss: float
    stops: tuple[int, ...] = ()  # per curve, in the order given


def evaluate_rules(curves: Sequence[tuple[Sequence[float | None], float]], rules: Sequence[Plateau],
                   tail: int = 10) -> list[Choice]:
    """curves: (true return per round, expert minus random return) of runs made without a rule, e.g. on
    validation seeds. A rule that had stopped a run at round t scores it by the mean of rounds t-tail..t."""
    out = []
    for rule in rules:
        shares, losses, stops = [], [], []
        for returns, scale in curves:
            r = [float("nan") if v is None else float(v) for v in returns]
            t = stop_round(rule, r)
            stops.append(t)
            shares.append(t / len(r))
            loss = (_tail_mean(r, len(r), tail) - _tail_mean(r, t, tail)) / scale
            losses.append(loss if math.isfinite(loss) else math.inf)  # a curve it cannot judge counts against it
        out.append(Choice(rule, sum(shares) / len(shares), max(losses), tuple(stops)))
    return out


def choose(choices: Sequence[Choice], max_loss: float) -> Choice | None:
    """The rule that uses the fewest rounds while no curve loses more than max_loss (None if none does)."""
    ok = [c for c in choices if c.worst_loss <= max_loss]
    return min(ok, key=lambda c: (c.rounds_share, c.rule.window, -c.rule.tol)) if ok else None


def _tail_mean(returns: Sequence[float], t: int, tail: int) -> float:
    vals = [v for v in returns[max(0, t - tail):t] if math.isfinite(v)]
    return sum(vals) / len(vals) if vals else math.nan
