"""The retraining table of this page, from the cells' committed metrics: per task, the score of a fresh
policy trained on each run's frozen reward snapshot, S-MA-AIRL's beside the baseline's, with the one-sided
Mann-Whitney test of "S-MA-AIRL's reward teaches better" (Holm over the page's tasks) and the IQM's CI.

    python docs/results/retrain-snapshot/table.py [ROOT]

A sweep's retraining is in the cell's metrics.json (`retrained`); the first two seeds were retrained by
hand (`sgf retrain --snapshot K --out CELL/retrained-rK`, then `sgf evaluate --out CELL/retrained-rK-eval`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sgf_cli.evaluation.report import fmt_p, markdown_table
from sgf_cli.evaluation.stats import Stat, compare_family, iqm, iqm_ci

TARGET = 0.8


def retrained(cell: Path, metrics: dict) -> float | None:
    if isinstance(metrics.get("retrained"), dict):
        return float(metrics["retrained"]["normalized_score"])
    by_hand = sorted(cell.glob("retrained-r*-eval/metrics.json"))
    if len(by_hand) > 1:
        raise SystemExit(f"{cell}: more than one retraining ({', '.join(p.parent.name for p in by_hand)})")
    return float(json.loads(by_hand[0].read_text())["normalized_score"]) if by_hand else None


def collect(root: Path) -> dict[tuple[str, str], dict[int, tuple[float, float]]]:
    """(task, variant) -> seed -> (adversarial score, retrained score)."""
    out: dict[tuple[str, str], dict[int, tuple[float, float]]] = {}
    for f in sorted((root / "cells").glob("*/metrics.json")):
        m = json.loads(f.read_text())
        r = retrained(f.parent, m)
        if m.get("algo") == "ma-airl" and r is not None:
            out.setdefault((m["task"], m["variant"]), {})[int(m["seed"])] = (float(m["normalized_score"]), r)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", nargs="?", type=Path, default=Path(__file__).parent)
    args = ap.parse_args()
    runs = collect(args.root)
    tasks = sorted({t for t, _ in runs if (t, "sad") in runs and (t, "none") in runs})
    fam = {t: ([r for _, r in runs[t, "sad"].values()], [r for _, r in runs[t, "none"].values()], True)
           for t in tasks}
    verdicts = compare_family(fam)
    for t in tasks:
        seeds = sorted(set(runs[t, "sad"]) & set(runs[t, "none"]))
        print(f"## {t}: seeds {', '.join(map(str, seeds))}\n")
        rows = [[s, *(f"{runs[t, v][s][k]:.3f}" for v in ("sad", "none") for k in (0, 1))] for s in seeds]
        print(markdown_table(["seed", "S-MA-AIRL adversarial", "S-MA-AIRL retrained", "MA-AIRL adversarial",
                              "MA-AIRL retrained"], rows))
        summary = []
        for v, label in (("sad", "S-MA-AIRL"), ("none", "MA-AIRL")):
            x = [r for _, r in runs[t, v].values()]
            lo, hi = iqm_ci(x)
            st = Stat.of(x)
            summary.append([label, st.n, f"{st.mean:.3f} ± {st.std:.3f}", f"{iqm(x):.3f} [{lo:.3f}, {hi:.3f}]",
                            sum(s >= TARGET for s in x)])
        print(markdown_table(["reward of", "seeds", "retrained: mean ± std", "IQM [95% CI]",
                              f"seeds >= {TARGET}"], summary))
        c = verdicts[t]
        print(f"S-MA-AIRL's snapshot teaches better than MA-AIRL's: {c.verdict.text(3)}, p = {fmt_p(c.verdict.p)}, "
              f"Holm over {len(tasks)} = {fmt_p(c.verdict.p_holm)}\n")


if __name__ == "__main__":
    main()
