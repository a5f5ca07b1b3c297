"""The sample-efficiency study: per task, the normalised score against the number of demonstrations M.

Pure functions over the cells' metrics dicts. Per method and M: the interquartile mean (IQM) over seeds with
a 95% bootstrap CI, the reward-recovery correlation and the cost. Per method: the demos it needs to reach
0.9 of the expert ("demos to 90%"), and the symmetry multiplier, the baseline's demos-to-90% over the
S- method's. The claims (S- beats its baseline, SGDA alone beats it, SAD beats SGDA alone) are tested only
at the study's confirmatory M, with the report module's rank test and Holm's correction over all of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sgf_cli.evaluation.report import PaperValue
from sgf_cli.evaluation.stats import TEST_NAME, Comparison, Family, compare_family, finite, iqm, iqm_ci
from sgf_cli.methods import ALGOS, VARIANTS, method_label

THRESHOLD = 0.9  # of the expert's normalised score (1.0)
# (method variant, baseline variant, what the claim says), within one algorithm (for bc: does symmetry help
# imitation too?); and the adversarial S- method against cloning the same augmented demos.
CLAIMS = (("sad", "none", "S- beats its baseline"), ("normal", "none", "SGDA alone beats the baseline"),
          ("sad", "normal", "SAD beats SGDA alone"))
AGAINST_BC = ("sad", ("bc", "normal"), "S- beats BC + SGDA")
COLORS = {("ma-airl", "none"): "tab:gray", ("ma-airl", "normal"): "tab:orange", ("ma-airl", "sad"): "tab:red",
          ("ma-gail", "none"): "tab:cyan", ("ma-gail", "normal"): "tab:green", ("ma-gail", "sad"): "tab:blue",
          ("bc", "none"): "tab:brown", ("bc", "normal"): "tab:purple"}


@dataclass(frozen=True)
class Point:
    """One method at one M, over its seeds."""

    demos: int
    scores: tuple[float, ...]
    iqm: float
    ci: tuple[float, float]
    returns: tuple[float, ...]
    rho: float  # IQM of the learned reward's Pearson correlation with the true one on expert transitions
    train_s: float  # mean wall seconds of a cell's training
    retrained: tuple[float, ...] = ()  # scores of fresh policies trained on the frozen learned reward
    cpu_s: float = math.nan  # mean CPU seconds of a whole cell (its retraining too), over those recording them


Method = tuple[str, str]  # (algo, variant)


def cpu_seconds(m: Mapping[str, Any]) -> float | None:
    """A cell's CPU seconds: training, evaluation and its retraining; None for a cell made before sgf recorded
    them. Less load-dependent than its wall time, though a busy core (SMT, caches) still slows it."""
    parts = [m.get("cell", {})] + ([m["retrained"]] if isinstance(m.get("retrained"), dict) else [])
    times = [p.get(k) for p in parts for k in ("train_cpu_s", "evaluate_cpu_s")]
    recorded = finite(times)  # a time missing or not finite: not recorded
    return float(recorded.sum()) if recorded.size == len(times) else None


@dataclass(frozen=True)
class Cost:
    """What a set of cells cost, from those that recorded their CPU seconds."""

    cells: int  # all of them
    timed: tuple[float, ...]  # the CPU seconds of each that recorded them

    @property
    def cpu_s(self) -> float:
        return float(sum(self.timed))

    @property
    def mean_cpu_s(self) -> float:
        return self.cpu_s / len(self.timed) if self.timed else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {"cells": self.cells, "timed_cells": len(self.timed), "cpu_s": self.cpu_s,
                "median_cpu_s": float(np.median(self.timed)) if self.timed else math.nan}

    def text(self) -> str:
        if not self.timed:
            return "No cell here records its CPU time: those made before sgf recorded it do not."
        left_out = self.cells - len(self.timed)
        old = f", and the {left_out} cell{'s' * (left_out != 1)} made before sgf recorded it" if left_out else ""
        return (f"{len(self.timed)} of the {self.cells} cells recorded their CPU time: {self.cpu_s:,.0f} CPU-s "
                f"({self.cpu_s / 3600:.1f} CPU-hours), a median of {np.median(self.timed):,.0f} CPU-s per cell "
                f"(training, evaluation and any retraining). Not counted: the teams (experts and demos){old}.")


def cost(runs: Sequence[Mapping[str, Any]]) -> Cost:
    return Cost(len(runs), tuple(c for c in map(cpu_seconds, runs) if c is not None))


def team_runs(runs: Sequence[Mapping[str, Any]], task: str, n_agents: int) -> list[Mapping[str, Any]]:
    """The cells of one task and N."""
    return [m for m in runs if m.get("task") == task and m.get("n_agents") == n_agents]


def _vals(runs: Sequence[Mapping[str, Any]], key: str) -> tuple[float, ...]:
    return tuple(float(v) for v in finite([m.get(key) for m in runs]))


def curves(runs: Sequence[Mapping[str, Any]], task: str, n_agents: int) -> dict[Method, list[Point]]:
    """{(algo, variant): points sorted by M} of one task and N."""
    by: dict[tuple[str, str, int], list[Mapping[str, Any]]] = {}
    for m in team_runs(runs, task, n_agents):
        by.setdefault((m["algo"], m["variant"], int(m["demos"])), []).append(m)
    out: dict[Method, list[Point]] = {}
    for (a, v, d), rs in sorted(by.items()):
        scores = _vals(rs, "normalized_score")
        train = finite([m.get("cell", {}).get("train_s") for m in rs])
        retrained = _vals([m["retrained"] for m in rs if isinstance(m.get("retrained"), dict)], "normalized_score")
        out.setdefault((a, v), []).append(Point(d, scores, iqm(scores), iqm_ci(scores), _vals(rs, "return_mean"),
                                                iqm(_vals(rs, "reward_pearson_expert")),
                                                float(train.mean()) if train.size else math.nan, retrained,
                                                cost(rs).mean_cpu_s))
    return dict(sorted(out.items(), key=lambda kv: (ALGOS.index(kv[0][0]), VARIANTS.index(kv[0][1]))))


def demos_to(points: Sequence[Point], threshold: float = THRESHOLD) -> int | None:
    """The smallest M from which on the IQM stays at or above the threshold; None if it never gets there."""
    reached = None
    for p in sorted(points, key=lambda p: p.demos, reverse=True):
        if p.iqm >= threshold:
            reached = p.demos
        else:
            break
    return reached


@dataclass(frozen=True)
class Multiplier:
    """The baseline's demos-to-90% over the S- method's; a lower bound when the baseline never gets there."""

    value: float  # NaN: the S- method does not get there either
    lower_bound: bool

    def text(self) -> str:
        if math.isnan(self.value):
            return "— (neither reaches 0.9)"
        return f"≥ {self.value:.3g}" if self.lower_bound else f"{self.value:.3g}"


def multiplier(baseline: Sequence[Point], method: Sequence[Point]) -> Multiplier:
    b, s = demos_to(baseline), demos_to(method)
    if s is None:
        return Multiplier(math.nan, False)
    # A lower bound when the baseline misses at every M tried (it needs more than the largest), or when the
    # method is there already at its smallest M (it might need fewer).
    at_least = s == min(p.demos for p in method)
    if b is None:
        return Multiplier(max(p.demos for p in baseline) / s if baseline else math.nan, True)
    return Multiplier(b / s, at_least)


def demos_to_text(points: Sequence[Point]) -> str:
    """'300', '≤ 100' (there at the smallest M tried) or '> 1000' (never there)."""
    d = demos_to(points)
    if d is None:
        return f"> {max(p.demos for p in points)}"
    return f"≤ {d}" if d == min(p.demos for p in points) else str(d)


TEAM_TOL = 1e-3  # of the expert-random range: below it, a normalised score moves by less than 0.001


def team_mismatches(runs: Sequence[Mapping[str, Any]]) -> list[str]:
    """One line per task and N whose cells were scored against different experts (at one evaluation seed):
    cells made from different teams, say an expert trained again on another CPU, whose demos and normalised
    scores cannot be compared. Names the cells outside the most common expert's."""
    by: dict[tuple, list[Mapping[str, Any]]] = {}
    for m in runs:
        if isinstance(m.get("expert_return"), (int, float)):
            by.setdefault((m["task"], m["n_agents"], m.get("eval_seed"), m.get("episodes")), []).append(m)
    out = []
    for (task, n, seed, _), ms in sorted(by.items(), key=lambda kv: str(kv[0])):
        values = [m["expert_return"] for m in ms]
        ref = max(values, key=values.count)
        scale = abs(ref - ms[values.index(ref)].get("random_return", 0.0))
        odd = [m for m in ms if abs(m["expert_return"] - ref) > TEAM_TOL * scale]
        if odd:
            names = sorted(str(m.get("cell", {}).get("id", "?")) for m in odd)
            out.append(f"{task} N = {n} (evaluation seed {seed}): {len(odd)} of {len(ms)} cells scored against an "
                       f"expert returning {odd[0]['expert_return']:.2f}, not {ref:.2f} (another team): "
                       f"{', '.join(names[:3])}{', ...' if len(names) > 3 else ''}")
    return out


def family(runs: Sequence[Mapping[str, Any]], confirm: Mapping[str, int],
           planned: Sequence[tuple[str, int, Method]] = (), min_seeds: int = 0) -> dict[tuple, Comparison]:
    """The study's tests on the normalised score: every claim at every (task, N, algo) at the task's
    confirmatory M, Holm-corrected together. `planned` (task, N, method) declares the family before its cells
    exist: every claim between two planned methods is in it, run or not, and only those; one not yet tested
    counts at p = 1, so that adding cells cannot make the correction stricter. Without a plan, the family is
    the claims the runs allow. A claim with a side of fewer than `min_seeds` seeds stays untested (an interim
    look), its effect shown. Keyed (task, N, M, (algo, method variant), (algo, baseline variant))."""
    g: dict[tuple, list[float]] = {(t, n, confirm[t], *method): [] for t, n, method in planned if t in confirm}
    for m in runs:
        v = m.get("normalized_score")
        if not (int(m.get("demos", -1)) == confirm.get(m.get("task", ""))
                and isinstance(v, (int, float)) and math.isfinite(v)):
            continue
        key = (m["task"], m["n_agents"], int(m["demos"]), m["algo"], m["variant"])
        if not planned or key in g:
            g.setdefault(key, []).append(float(v))
    pairs = [((a, mv), (a, bv)) for a in ALGOS for mv, bv, _ in CLAIMS]
    pairs += [((a, AGAINST_BC[0]), AGAINST_BC[1]) for a in ALGOS if a != "bc"]
    fam: Family = {}
    for (t, n, d) in sorted({k[:3] for k in g}):
        for method, baseline in pairs:
            if (t, n, d, *method) in g and (t, n, d, *baseline) in g:
                fam[t, n, d, method, baseline] = (g[t, n, d, *method], g[t, n, d, *baseline], True)
    return compare_family(fam, count_untested=bool(planned), min_n=min_seeds)


def claim_text(method: Method, baseline: Method) -> str:
    if baseline[0] != method[0]:
        return AGAINST_BC[2]
    return {(m, b): text for m, b, text in CLAIMS}[method[1], baseline[1]]


# --- text and figure --------------------------------------------------------------------------------


def _f(x: float, digits: int = 2) -> str:
    return "—" if math.isnan(x) else f"{x:.{digits}f}"


def _paper_return(paper: Sequence[PaperValue], task: str, n: int, d: int, a: str, v: str) -> str:
    want = (task, n, d, a, v, "return")
    hit = [p for p in paper if (p.task, p.n_agents, p.demos, p.algo, p.variant, p.metric) == want]
    if not hit:
        return "—"
    return f"{hit[0].mean:.1f}" + (f" ± {hit[0].std:.1f}" if hit[0].std is not None else "")


def score_table(cs: Mapping[Method, list[Point]], paper: Sequence[PaperValue] = (), task: str = "",
                n_agents: int = 0) -> str:
    from sgf_cli.evaluation.report import markdown_table

    rows = []
    for (a, v), pts in cs.items():
        for p in pts:
            ret = f"{np.mean(p.returns):.1f}" if p.returns else "—"
            rows.append([method_label(a, v), p.demos, len(p.scores), f"{_f(p.iqm)} [{_f(p.ci[0])}, {_f(p.ci[1])}]",
                         ", ".join(f"{x:.2f}" for x in p.scores), ret,
                         _paper_return(paper, task, n_agents, p.demos, a, v), _f(p.rho),
                         f"{_f(iqm(p.retrained))} (n = {len(p.retrained)})" if p.retrained else "—",
                         _f(p.train_s, 0), _f(p.cpu_s, 0)])
    header = ["method", "M", "seeds", "normalised score: IQM [95% CI]", "per seed", "true return (mean)",
              "true return (paper)", "reward ρ (IQM)", "retrained on the learned reward: score (IQM)",
              "train wall s / cell (grows with load)", "CPU-s / cell: train + evaluate + retrain (cells recording it)"]
    return markdown_table(header, rows)


def efficiency_table(cs: Mapping[Method, list[Point]]) -> str:
    from sgf_cli.evaluation.report import markdown_table

    rows = []
    for (a, v), pts in cs.items():
        row = [method_label(a, v), demos_to_text(pts)]
        base = cs.get((a, "none"))
        row.append(multiplier(base, pts).text() if base and v != "none" else "—")
        rows.append(row)
    return markdown_table(["method", f"demos to {THRESHOLD:g} (IQM)", "symmetry multiplier (baseline / this)"], rows)


def verdict_table(fam: Mapping[tuple, Comparison], task: str, n_agents: int) -> str:
    from sgf_cli.evaluation.report import fmt_p, fmt_stat, markdown_table

    rows = []
    for (t, n, d, m, b), c in fam.items():
        if (t, n) != (task, n_agents):
            continue
        rows.append([claim_text(m, b), d, f"{method_label(*m)} vs {method_label(*b)}", fmt_stat(c.method, 3),
                     fmt_stat(c.baseline, 3), c.verdict.text(3), fmt_p(c.verdict.p), fmt_p(c.verdict.p_holm)])
    if not rows:
        return "No confirmatory comparisons (no cells at the confirmatory M).\n"
    return markdown_table(["claim", "M", "methods", "method: mean ± std", "baseline: mean ± std",
                           "verdict (Δ mean [95% CI])", "p", "p (Holm)"], rows)


def figure(cs: Mapping[Method, list[Point]], task: str, n_agents: int):
    """Normalised score against M (log axis): one colour per method, the IQM and its 95% CI band. The legend
    sits outside the axes: inside, wherever it goes, some task has its curves there."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.8, 4.2), layout="constrained")
    for (a, v), pts in cs.items():
        xs = [p.demos for p in pts]
        color = COLORS.get((a, v))
        ax.plot(xs, [p.iqm for p in pts], marker="o", color=color, label=method_label(a, v))
        ax.fill_between(xs, [p.ci[0] for p in pts], [p.ci[1] for p in pts], color=color, alpha=0.18, lw=0)
    ax.axhline(1.0, color="k", lw=1, label="expert")
    ax.axhline(THRESHOLD, color="k", lw=0.8, ls=":", label=f"{THRESHOLD:g} of the expert")
    ax.set_xscale("log")
    ax.set_xlabel("demonstrations M (joint transitions, log scale)")
    ax.set_ylabel("normalised score (IQM over seeds, 95% CI)")
    ax.set_title(f"{task}, N = {n_agents}: score against the number of demonstrations", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    fig.legend(fontsize=8, loc="outside right upper")
    return fig


def task_markdown(runs: Sequence[Mapping[str, Any]], task: str, n_agents: int, fam: Mapping[tuple, Comparison],
                  figure_name: str, remake: str, paper: Sequence[PaperValue] = ()) -> str:
    cs = curves(runs, task, n_agents)
    seeds = sorted({m["seed"] for m in team_runs(runs, task, n_agents)})
    untested = sum(1 for c in fam.values() if c.verdict.holds is None)
    return "\n".join([
        f"# {task}, N = {n_agents}: where symmetry pays\n",
        f"Seeds {seeds}; the normalised score is (R − R_random) / (R_expert − R_random) over the evaluation's "
        "episodes. Curves: the interquartile mean (IQM) over seeds, with its 95% percentile-bootstrap CI.\n",
        f"![score against M]({figure_name})\n",
        "## Demonstrations needed\n",
        efficiency_table(cs),
        "\n## The claims, at the confirmatory M\n",
        f"A claim 'holds' only at p < 0.05 by the {TEST_NAME}, over all {len(fam)} comparisons the study "
        "declares (every task" + (f"; the {untested} not yet tested count at p = 1, so that adding cells "
                                   "cannot make the correction stricter" if untested else "")
        + "); otherwise it is 'not shown', with the difference of the mean scores and its 95% bootstrap CI. "
        "A claim is tested only once both its sides have every declared seed (`study.confirm_seeds`); "
        "until then it reads 'untested', with its effect.\n",
        verdict_table(fam, task, n_agents),
        "\n## Every point\n",
        score_table(cs, paper, task, n_agents),
        "\n" + cost(team_runs(runs, task, n_agents)).text() + "\n",
        "\n## Remake\n",
        f"```sh\n{remake}\n```\n",
    ])
