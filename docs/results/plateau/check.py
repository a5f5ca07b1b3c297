"""A plateau rule chosen on validation seeds, applied after the fact to the test seeds' learning curves.

`sgf study VALIDATION_ROOT --choose-plateau` picks the rule on validation curves; this script asks what the
same rule would have done on the committed curves of full-budget test cells, per task, M and method: the
round it would have stopped each run at, the share of the budget used, and the worst fall of the run's
score (the true return's mean over the last 10 rounds before stopping against the last 10 of the budget,
normalised by expert minus random: the measure --choose-plateau uses).

    python docs/results/plateau/check.py --window 30 --tol 0.1 docs/results/study docs/results/retrain-snapshot

A cell found under two roots (the same config and seed, so the same curve) counts once.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sgf_cli.evaluation.report import CELL_KEY, markdown_table
from sgf_cli.irl.plateau import Plateau, evaluate_rules
from sgf_cli.methods import method_label
from stages.study import full_budget_runs, scaled_curve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path)
    ap.add_argument("--window", type=int, required=True)
    ap.add_argument("--tol", type=float, required=True)
    args = ap.parse_args()
    rule = Plateau(args.window, args.tol)
    runs = full_budget_runs(args.roots)  # one record per run identity (find_metrics dedupes)
    groups: dict[tuple, list[dict]] = {}
    for m in sorted(runs, key=lambda m: m["seed"]):
        groups.setdefault(tuple(m[k] for k in CELL_KEY), []).append(m)
    rows = []
    for (task, n, d, a, v), ms in sorted(groups.items()):
        c = evaluate_rules([scaled_curve(m) for m in ms], [rule])[0]
        stops = ", ".join(f"{m['seed']}: {t}" for m, t in zip(ms, c.stops, strict=True))
        rows.append([task, n, d, method_label(a, v), len(ms), f"{c.rounds_share:.0%}", f"{c.worst_loss:+.3f}", stops])
    print(f"Rule: plateau_window {rule.window}, plateau_tol {rule.tol:g}; {len(runs)} full-budget curves.\n")
    print(markdown_table(["task", "N", "M", "method", "runs", "rounds used", "worst loss of normalised score",
                          "seed: stop round"], rows))


if __name__ == "__main__":
    main()
