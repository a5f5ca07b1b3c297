"""The paper's tables from a grid's metrics, beside the published numbers.

Pure functions over lists of metrics dicts (one per grid cell or deploy run): which records are runs,
grouping, the paper's numbers, a verdict on each of the paper's claimed directions (stats.compare_family: a rank
test, Holm-corrected over every comparison the report makes, with the effect size and its CI) and Markdown
tables; the main figure is figures.main_figure. A cell that has no runs is shown as missing, never as a zero.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from sgf_cli.evaluation.stats import TEST_NAME, Comparison, Family, Stat, compare_family
from sgf_cli.methods import ALGOS, method_label
from sgf_cli.task_names import TASK_NAMES

MISSING = "missing"
NO_PAPER = "n/a"

# Identity of one grid run; runs that agree on all but `seed` are the seeds of one cell.
RUN_KEY = ("task", "n_agents", "demos", "algo", "variant", "seed")
CELL_KEY = RUN_KEY[:-1]


# --- records ---------------------------------------------------------------------------------------


def is_grid_run(m: Mapping[str, Any]) -> bool:
    """An adversarial run's evaluation (a retrained policy's shares its identity, so it is kept apart)."""
    return all(k in m for k in (*RUN_KEY, "return_mean")) and m.get("policy", "adversarial") == "adversarial"


def is_deploy_run(m: Mapping[str, Any]) -> bool:
    return "cumulative_distance" in m and "task" in m


def dedupe(runs: Iterable[Mapping[str, Any]], key: Sequence[str] = RUN_KEY) -> list[dict[str, Any]]:
    """One record per run identity (the last one wins), e.g. a cell's metrics.json and its evaluation's copy."""
    out: dict[tuple, dict[str, Any]] = {}
    for m in runs:
        out[tuple(m.get(k) for k in key)] = dict(m)
    return list(out.values())


def group(runs: Iterable[Mapping[str, Any]], key: Sequence[str], value: str) -> dict[tuple, list[float]]:
    """{key tuple: [value of each run]} over the runs that have a finite `value`."""
    out: dict[tuple, list[float]] = {}
    for m in runs:
        v = m.get(value)
        if v is None or not isinstance(v, (int, float)) or math.isnan(float(v)):
            continue
        out.setdefault(tuple(m.get(k) for k in key), []).append(float(v))
    return out


# --- the paper's numbers ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperValue:
    table: str
    task: str
    n_agents: int
    demos: int | None
    algo: str
    variant: str
    metric: str
    mean: float
    std: float | None


def read_paper(text: str) -> list[PaperValue]:
    """Rows of reference/paper_results.csv ('#' lines are comments)."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    out = []
    for row in csv.DictReader(io.StringIO("\n".join(lines))):
        out.append(PaperValue(
            table=row["table"], task=row["task"], n_agents=int(row["n_agents"]),
            demos=int(row["demos"]) if row["demos"] else None, algo=row["algo"], variant=row["variant"],
            metric=row["metric"], mean=float(row["mean"]), std=float(row["std"]) if row["std"] else None))
    return out


def paper_value(paper: Sequence[PaperValue], task: str, n: int, demos: int | None, algo: str, variant: str,
                metric: str = "return") -> PaperValue | None:
    """The paper's number for a cell from any of its tables (the tables repeat some cells; they agree)."""
    for p in paper:
        if (p.task, p.n_agents, p.algo, p.variant, p.metric) == (task, n, algo, variant, metric) and (
                demos is None or p.demos is None or p.demos == demos):
            return p
    return None


# --- formatting ------------------------------------------------------------------------------------


def fmt_stat(s: Stat, digits: int = 1) -> str:
    if s.n == 0:
        return MISSING
    if math.isnan(s.std):
        return f"{s.mean:.{digits}f} (n={s.n})"
    return f"{s.mean:.{digits}f} ± {s.std:.{digits}f} (n={s.n})"


def fmt_paper(p: PaperValue | None, digits: int = 1) -> str:
    if p is None:
        return NO_PAPER
    return f"{p.mean:.{digits}f}" + (f" ± {p.std:.{digits}f}" if p.std is not None else "")


def fmt_holds(c: Comparison) -> str:
    if c.method.n == 0 or c.baseline.n == 0:
        return MISSING
    return c.verdict.text(1)


def fmt_p(p: float) -> str:
    if math.isnan(p):
        return "—"
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


# --- tables ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    """One line of a comparison table: its labels, the two sides and the test, as data and as text."""

    labels: tuple
    comparison: Comparison
    paper_method: PaperValue | None
    paper_baseline: PaperValue | None
    extra: tuple = ()

    def cells(self, digits: int = 1) -> list[str]:
        c = self.comparison
        return [*(str(x) for x in self.labels), *self.extra, fmt_stat(c.baseline, digits),
                fmt_paper(self.paper_baseline, digits), fmt_stat(c.method, digits),
                fmt_paper(self.paper_method, digits), fmt_holds(c), fmt_p(c.verdict.p_holm)]


def sorted_keys(keys: Iterable[tuple]) -> list[tuple]:
    task_order = {t: i for i, t in enumerate(TASK_NAMES)}
    algo_order = {a: i for i, a in enumerate(ALGOS)}

    def rank(k: tuple) -> tuple:
        return tuple((task_order.get(x, 9), str(x)) if i == 0 else (algo_order.get(x, 9), x) if x in algo_order
                     else (0, x) if isinstance(x, (int, float)) else (1, str(x)) for i, x in enumerate(k))

    return sorted(set(keys), key=rank)


# The report's claims: table name -> (method variant, baseline variant) on the grid's return.
CLAIMS = {"s_vs_baseline": ("sad", "none"), "sad_vs_normal": ("sad", "normal")}


def family(runs: Sequence[Mapping[str, Any]], deploys: Sequence[Mapping[str, Any]]) -> dict[tuple, Comparison]:
    """Every comparison the report makes, compared together: (table, task, N, M, algo) for the grid's claims,
    ('real', task, robots, algo) for the robots."""
    g = group(runs, CELL_KEY, "return_mean")
    fam: Family = {}
    for table, (method, baseline) in CLAIMS.items():
        for t, n, d, a in sorted_keys((t, n, d, a) for (t, n, d, a, v) in g if v in (method, baseline)):
            fam[table, t, n, d, a] = (g.get((t, n, d, a, method), []), g.get((t, n, d, a, baseline), []), True)
    by = group(_deploy_runs(deploys), ("task", "n_agents", "algo", "variant"), "cumulative_distance")
    for t, n, a in sorted_keys((t, n, a) for (t, n, a, v) in by if a in ALGOS):
        fam["real", t, n, a] = (by.get((t, n, a, "sad"), []), by.get((t, n, a, "none"), []), False)
    return compare_family(fam)


def variant_rows(runs: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue], table: str,
                 fam: Mapping[tuple, Comparison]) -> list[Row]:
    """One row per (task, N, M, algo) of `runs` where either variant of the table's claim ran."""
    method, baseline = CLAIMS[table]
    g = group(runs, CELL_KEY, "return_mean")
    keys = sorted_keys((t, n, d, a) for (t, n, d, a, v) in g if v in (method, baseline))
    return [Row((t, n, d, a.upper()), fam[table, t, n, d, a], paper_value(paper, t, n, d, a, method),
                paper_value(paper, t, n, d, a, baseline)) for t, n, d, a in keys]


def varying(runs: Sequence[Mapping[str, Any]], fixed: tuple[str, str], varying: str) -> list[Mapping[str, Any]]:
    """Per task, the runs whose `fixed` pair occurs with several `varying` values (e.g. the (task, N) run with
    several M: the main figure's), or all of the task's runs when it has none."""
    seen: dict[tuple, set] = {}
    for m in runs:
        seen.setdefault((m.get(fixed[0]), m.get(fixed[1])), set()).add(m.get(varying))
    keep = {k for k, v in seen.items() if len(v) > 1}
    covered = {k[0] for k in keep}
    return [m for m in runs if m.get(fixed[0]) not in covered or (m.get(fixed[0]), m.get(fixed[1])) in keep]


VERDICT_HEAD = "verdict (Δ mean [95% CI])"
P_HEAD = "p (Holm)"


def main_table(runs: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue],
               fam: Mapping[tuple, Comparison] | None = None) -> str:
    """The numbers behind the main figure: S- against its baseline at every (task, N, M, algo) of the
    (task, N) run with several M."""
    fam = family(runs, ()) if fam is None else fam
    rows = variant_rows(varying(runs, ("task", "n_agents"), "demos"), paper, "s_vs_baseline", fam)
    header = ["task", "N", "M", "algo", "baseline (ours)", "baseline (paper)", "S- (ours)", "S- (paper)",
              f"S- beats baseline: {VERDICT_HEAD}", P_HEAD]
    return markdown_table(header, [r.cells() for r in rows]) if rows else "No grid runs with variants none/sad.\n"


def ablation_table(runs: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue],
                   fam: Mapping[tuple, Comparison] | None = None) -> str:
    """The SAD ablation: SGDA + SAD against SGDA with a plain discriminator."""
    fam = family(runs, ()) if fam is None else fam
    rows = variant_rows(runs, paper, "sad_vs_normal", fam)
    header = ["task", "N", "M", "algo", "normal (ours)", "normal (paper)", "SAD (ours)", "SAD (paper)",
              f"SAD beats normal: {VERDICT_HEAD}", P_HEAD]
    return markdown_table(header, [r.cells() for r in rows]) if rows else "No grid runs with variants normal/sad.\n"


def agents_table(runs: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue],
                 fam: Mapping[tuple, Comparison] | None = None) -> str:
    """The agent-count table: per (task, N, M, algo) the expert, the baseline and the S- method."""
    fam = family(runs, ()) if fam is None else fam
    rows = variant_rows(varying(runs, ("task", "demos"), "n_agents"), paper, "s_vs_baseline", fam)
    order = {t: i for i, t in enumerate(TASK_NAMES)}
    rows.sort(key=lambda r: (order.get(r.labels[0], 9), r.labels[0], r.labels[2], r.labels[1],
                             ALGOS.index(r.labels[3].lower())))  # by M, then N: the table's rows
    experts = group(runs, ("task", "n_agents"), "expert_return")
    out = []
    for r in rows:
        t, n, d, _ = r.labels
        ex = Stat.of(sorted(set(experts.get((t, n), []))))  # every cell re-measures the same expert
        ex_paper = paper_value(paper, t, n, d, "expert", "expert")
        out.append([*r.cells()[:4], fmt_stat(ex), fmt_paper(ex_paper), *r.cells()[4:]])
    header = ["task", "N", "M", "algo", "expert (ours)", "expert (paper)", "baseline (ours)", "baseline (paper)",
              "S- (ours)", "S- (paper)", f"S- beats baseline: {VERDICT_HEAD}", P_HEAD]
    return markdown_table(header, out) if out else "No grid runs with variants none/sad.\n"


def _deploy_runs(deploys: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    return [{**m, "n_agents": _team_size(m), "where": where_deployed(m)} for m in deploys]


def where_deployed(m: Mapping[str, Any]) -> str:
    """'robots' only for a rosbridge run to another machine; the simulated fleet and a loopback bridge (the
    stand-in, or a simulator on this machine) are not hardware, and the table must not read as if they were."""
    if m.get("backend") == "sim":
        return "simulated fleet"
    url = str(m.get("url") or "")
    host = url.split("://", 1)[-1].split("/", 1)[0].rsplit(":", 1)[0].strip("[]")
    return "loopback bridge (stand-in?)" if host in ("127.0.0.1", "localhost", "::1") else "robots"


def real_title(deploys: Sequence[Mapping[str, Any]]) -> str:
    hardware = any(where_deployed(m) == "robots" for m in deploys)
    return ("Real robots (cumulative distance, lower is better)" if hardware else
            "Deployed policies (cumulative distance, lower is better): nothing here ran on hardware")


def real_rows(deploys: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue],
              fam: Mapping[tuple, Comparison] | None = None) -> list[Row]:
    """Per (task, robots, algo) with deploy runs: the S- policy's cumulative distance against the baseline's."""
    fam = family((), deploys) if fam is None else fam
    return [Row((t, n, a.upper()), c, paper_value(paper, t, n, None, a, "sad", "cumulative_distance"),
                paper_value(paper, t, n, None, a, "none", "cumulative_distance"))
            for (table, t, n, a), c in ((k, c) for k, c in fam.items() if k[0] == "real")]


def real_table(deploys: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue],
               fam: Mapping[tuple, Comparison] | None = None) -> str:
    """The real-robot table: cumulative distance (lower is better) of every deployed policy, then for each
    (task, robots, algo) whether the S- policy's is lower than the baseline's."""
    runs = _deploy_runs(deploys)
    dist = group(runs, ("task", "n_agents", "where", "policy", "algo", "variant"), "cumulative_distance")
    lines = []
    for t, n, where, pol, a, v in sorted_keys(dist):
        known = a in ALGOS
        p = paper_value(paper, t, n, None, a, v, "cumulative_distance") if known else None
        lines.append([t, n, where, pol, method_label(a, v) if known else str(pol),
                      fmt_stat(Stat.of(dist[t, n, where, pol, a, v])), fmt_paper(p)])
    if not lines:
        return "No deploy runs.\n"
    text = markdown_table(["task", "robots", "backend", "policy", "method", "cumulative distance (ours, m·s)",
                           "cumulative distance (paper, real robots)"], lines)
    pairs = [r.cells() for r in real_rows(deploys, paper, fam)]
    if pairs:
        text += "\n" + markdown_table(["task", "robots", "algo", "baseline (ours)", "baseline (paper)", "S- (ours)",
                                       "S- (paper)", f"S- lower: {VERDICT_HEAD}", P_HEAD], pairs)
    return text


def _team_size(m: Mapping[str, Any]) -> int | None:
    """Deploy metrics count robots; the paper's pursuit row counts the 4 pursuers of a 4 + 1 team."""
    if m.get("n_agents") is not None:
        return int(m["n_agents"])
    n = m.get("n_robots")
    return None if n is None else int(n)


def cells_table(runs: Sequence[Mapping[str, Any]], paper: Sequence[PaperValue]) -> str:
    """Every cell of the grid: return and normalised score over seeds, beside the paper's return."""
    g_ret = group(runs, CELL_KEY, "return_mean")
    g_norm = group(runs, CELL_KEY, "normalized_score")
    keys = sorted_keys(set(g_ret) | set(g_norm))
    rows = [[t, n, d, method_label(a, v), fmt_stat(Stat.of(g_ret.get(k, []))),
             fmt_stat(Stat.of(g_norm.get(k, [])), 2), fmt_paper(paper_value(paper, t, n, d, a, v))]
            for k in keys for (t, n, d, a, v) in [k]]
    header = ["task", "N", "M", "method", "return (ours)", "normalised score (ours)", "return (paper)"]
    return markdown_table(header, rows) if rows else "No grid runs.\n"


# --- the whole report ------------------------------------------------------------------------------


def report_markdown(runs: Sequence[Mapping[str, Any]], deploys: Sequence[Mapping[str, Any]],
                    paper: Sequence[PaperValue], figure_name: str | None = "main_figure.png",
                    fam: Mapping[tuple, Comparison] | None = None) -> str:
    """The paper's results side by side with ours, as one Markdown document."""
    seeds = sorted({m["seed"] for m in runs})
    fam = family(runs, deploys) if fam is None else fam
    tested = sum(1 for c in fam.values() if c.holds is not None)
    parts = [
        "# Results against the paper\n",
        f"{len(runs)} grid runs ({len(group(runs, CELL_KEY, 'return_mean'))} cells, seeds {seeds}), "
        f"{len(deploys)} deploy runs. Ours: mean ± sample std over seeds (n = runs); the paper: mean ± std "
        "over 5 seeds. 'missing': no run of that cell. A claimed direction 'holds' only at p < 0.05 by the "
        f"{TEST_NAME} over all {tested} comparisons of this report; otherwise it is 'not shown', beside the "
        "difference of the means (method − baseline, improvement positive) and its 95% bootstrap CI. With n "
        "seeds a side the smallest possible p is 1/C(2n, n) (n = 2: 0.17, 3: 0.05, 5: 0.004), and Holm's "
        f"first step asks for p < 0.05/{max(tested, 1)}: a large family of few seeds can show nothing, which is "
        "why the sample-efficiency study (`sgf study`) tests only at its pre-chosen M.\n",
        "## Return against the number of demonstrations (main figure)\n",
        *([f"![main figure]({figure_name})\n"] if figure_name else []),
        main_table(runs, paper, fam),
        "\n## SAD ablation (SGDA + SAD against SGDA with a plain discriminator)\n",
        ablation_table(runs, paper, fam),
        "\n## Number of agents\n",
        agents_table(runs, paper, fam),
        f"\n## {real_title(deploys)}\n",
        real_table(deploys, paper, fam),
        "\n## Every cell\n",
        cells_table(runs, paper),
        "\nTo watch what was learned: [watch.md](watch.md) links every run's clip and learning curve.\n",
    ]
    return "\n".join(parts)


def comparisons(runs: Sequence[Mapping[str, Any]], deploys: Sequence[Mapping[str, Any]],
                paper: Sequence[PaperValue], fam: Mapping[tuple, Comparison] | None = None) -> list[dict[str, Any]]:
    """The tables' comparisons as data (report.json): one dict per row."""
    out = []
    fam = family(runs, deploys) if fam is None else fam

    def add(table: str, rows: Sequence[Row], names: Sequence[str]) -> None:
        for r in rows:
            c = r.comparison
            v = c.verdict
            d = dict(zip(names, r.labels, strict=True))
            d.update(table=table, holds=c.holds, direction=c.direction, p_value=_num(v.p), p_holm=_num(v.p_holm),
                     diff=_num(v.diff), diff_ci=[_num(v.ci[0]), _num(v.ci[1])], test=TEST_NAME)
            for side, s, p in (("method", c.method, r.paper_method), ("baseline", c.baseline, r.paper_baseline)):
                d[f"{side}_n"] = s.n
                d[f"{side}_mean"] = None if s.n == 0 else s.mean
                d[f"{side}_std"] = None if math.isnan(s.std) else s.std
                d[f"{side}_paper"] = None if p is None else p.mean
            out.append(d)

    names = ("task", "n_agents", "demos", "algo")
    add("s_vs_baseline", variant_rows(runs, paper, "s_vs_baseline", fam), names)
    add("sad_vs_normal", variant_rows(runs, paper, "sad_vs_normal", fam), names)
    add("real", real_rows(deploys, paper, fam), ("task", "n_agents", "algo"))
    return out


def _num(x: float) -> float | None:
    return None if math.isnan(x) else x
