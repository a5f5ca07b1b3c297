"""Statistics over seeds, chosen for few seeds and very unequal spreads.

A baseline that sometimes learns and sometimes does not has a spread many times its S- method's; Welch's
t-test is weak there (p = 0.06 where every S- run beat every baseline run). So a claimed direction is
tested with the one-sided Mann-Whitney U test (exact: see rank_p), a family of such tests is
corrected with Holm's step-down method, and every comparison carries an effect size with a bootstrap
confidence interval, so a claim that is not shown still says how large the difference looked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

ALPHA = 0.05
RESAMPLES = 4000
PERMUTATIONS = 200_000  # with ties, every arrangement is counted up to this many (10 v 10 has 184,756), else drawn
TEST_NAME = "one-sided Mann-Whitney U (exact; with ties, by permutation), Holm-corrected"


def finite(values: Sequence[float | None]) -> np.ndarray:
    return np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle half (the mean for n < 4, the median-ish core above)."""
    x = np.sort(finite(values))
    if x.size == 0:
        return math.nan
    from scipy import stats

    return float(stats.trim_mean(x, 0.25))


def iqm_ci(values: Sequence[float], level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI of the IQM over seeds (the runs are the one stratum of a cell)."""
    x = finite(values)
    if x.size < 2:  # one seed says nothing about the spread
        return math.nan, math.nan
    if np.ptp(x) == 0:
        return float(x[0]), float(x[0])
    from scipy import stats

    res = stats.bootstrap(  # type: ignore[call-overload]  # scipy-stubs: a scalar-or-array statistic fits neither
        (x,), lambda s, axis=-1: stats.trim_mean(s, 0.25, axis=axis), confidence_level=level,
        n_resamples=RESAMPLES, method="percentile", rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def rank_p(method: Sequence[float], baseline: Sequence[float], higher_is_better: bool = True) -> float:
    """One-sided p of 'method beats baseline' by the Mann-Whitney U test; NaN with fewer than 2 a side."""
    a, b = finite(method), finite(baseline)
    if a.size < 2 or b.size < 2:
        return math.nan
    from scipy import stats

    alt: Literal["greater", "less"] = "greater" if higher_is_better else "less"
    if np.unique(np.concatenate([a, b])).size == a.size + b.size:  # no ties: U's exact null distribution
        return float(stats.mannwhitneyu(a, b, alternative=alt, method="exact").pvalue)
    # Ties: the permutation distribution, exact while the arrangements number at most PERMUTATIONS (about 2
    # CPU-s at 10 v 10) and drawn from that many otherwise (p >= 1 / (PERMUTATIONS + 1)); scipy's "auto" takes
    # the normal approximation, which halved p for 5 ones against 5 zeros.
    perm = stats.PermutationMethod(n_resamples=PERMUTATIONS, rng=np.random.default_rng(0))
    return float(stats.mannwhitneyu(a, b, alternative=alt, method=perm).pvalue)


def mean_diff_ci(method: Sequence[float], baseline: Sequence[float], level: float = 0.95,
                 seed: int = 0) -> tuple[float, float, float]:
    """mean(method) - mean(baseline) and its percentile bootstrap CI (each side resampled on its own)."""
    a, b = finite(method), finite(baseline)
    if a.size == 0 or b.size == 0:
        return math.nan, math.nan, math.nan
    d = float(a.mean() - b.mean())
    if a.size < 2 or b.size < 2:
        return d, math.nan, math.nan
    rng = np.random.default_rng(seed)
    ra = a[rng.integers(0, a.size, (RESAMPLES, a.size))].mean(1)
    rb = b[rng.integers(0, b.size, (RESAMPLES, b.size))].mean(1)
    lo, hi = np.quantile(ra - rb, [(1 - level) / 2, (1 + level) / 2])
    return d, float(lo), float(hi)


def holm(pvalues: Sequence[float], count_untested: bool = False) -> list[float]:
    """Holm's step-down adjusted p-values. NaN (untested) stays NaN; it counts towards the family's size, at
    p = 1, only with count_untested: a family declared before its data, which must not shrink when some of
    it is missing."""
    idx = [i for i, p in enumerate(pvalues) if not math.isnan(p)]
    order = sorted(idx, key=lambda i: pvalues[i])
    m = len(pvalues) if count_untested else len(order)
    out = [math.nan] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        out[i] = running
    return out


@dataclass(frozen=True)
class Verdict:
    """What a report may say of one claimed direction, once the family's correction is known."""

    p: float  # the one-sided rank test's p
    p_holm: float
    diff: float  # mean(method) - mean(baseline), in the compared value's units
    ci: tuple[float, float]

    @property
    def holds(self) -> bool | None:
        """True only when significant after correction; None when it could not be tested."""
        return None if math.isnan(self.p_holm) else self.p_holm < ALPHA

    def text(self, digits: int = 2) -> str:
        lo, hi = self.ci
        effect = f"Δ {self.diff:+.{digits}f}" + ("" if math.isnan(lo) else f" [{lo:+.{digits}f}, {hi:+.{digits}f}]")
        if self.holds is None:
            return f"untested ({effect})" if not math.isnan(self.diff) else "missing"
        return f"holds ({effect})" if self.holds else f"not shown ({effect})"


def verdicts(pairs: Sequence[tuple[Sequence[float], Sequence[float]]], higher_is_better: Sequence[bool] | None = None,
             count_untested: bool = False, min_n: int = 0) -> list[Verdict]:
    """One Verdict per (method, baseline) pair, Holm-corrected over the whole list: the report's family
    (count_untested: as holm's). A pair with a side of fewer than `min_n` values (the seeds the family was
    declared with) is untested, its effect still shown: an interim look must not decide a claim."""
    hib = list(higher_is_better) if higher_is_better is not None else [True] * len(pairs)
    ps = [rank_p(a, b, h) if min(len(a), len(b)) >= min_n else math.nan
          for (a, b), h in zip(pairs, hib, strict=True)]
    adj = holm(ps, count_untested)
    out = []
    for (a, b), h, p, q in zip(pairs, hib, ps, adj, strict=True):
        d, lo, hi = mean_diff_ci(a, b)
        if not h:  # report the improvement as positive either way
            d, lo, hi = -d, -hi, -lo
        out.append(Verdict(p, q, d, (lo, hi)))
    return out


@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation (ddof = 1) of one cell's values over seeds."""

    n: int
    mean: float
    std: float  # NaN with fewer than two values

    @staticmethod
    def of(values: Sequence[float]) -> Stat:
        x = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
        if x.size == 0:
            return Stat(0, math.nan, math.nan)
        return Stat(int(x.size), float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else math.nan)


@dataclass(frozen=True)
class Comparison:
    """Does `method` beat `baseline` in the paper's direction in our runs, and is that shown?"""

    method: Stat
    baseline: Stat
    verdict: Verdict  # its p is corrected over the family the comparison was made in

    @property
    def holds(self) -> bool | None:
        """Shown at p < 0.05 after Holm's correction; None: a side has too few runs to test."""
        return None if self.method.n == 0 or self.baseline.n == 0 else self.verdict.holds

    @property
    def direction(self) -> bool | None:
        """The means lie in the paper's direction (shown or not)."""
        return None if math.isnan(self.verdict.diff) else self.verdict.diff > 0


# (method values, baseline values, higher is better) of each comparison, keyed by (table, *labels)
Family = dict[tuple, tuple[Sequence[float], Sequence[float], bool]]


def compare_family(family: Family, count_untested: bool = False, min_n: int = 0) -> dict[tuple, Comparison]:
    """Every comparison of a report at once, so that Holm's correction covers all of them (count_untested
    and min_n: as verdicts')."""
    keys = list(family)
    vs = verdicts([family[k][:2] for k in keys], [family[k][2] for k in keys], count_untested, min_n)
    return {k: Comparison(Stat.of(family[k][0]), Stat.of(family[k][1]), v) for k, v in zip(keys, vs, strict=True)}


def compare(method: Sequence[float], baseline: Sequence[float], higher_is_better: bool = True) -> Comparison:
    """One comparison on its own (a family of one)."""
    return compare_family({(): (method, baseline, higher_is_better)})[()]
