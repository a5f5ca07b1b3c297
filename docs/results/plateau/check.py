"""A plateau rule chosen on validation seeds, applied after the fact to the test seeds' learning curves.

`sgf study VALIDATION_ROOT --choose-plateau` picks the rule on validation curves; this script asks what the
same rule would have done on the committed curves of full-budget test cells, per task, M and method: the
round it would have stopped each run at, the share of the budget used, and the worst fall of the run's
score (the true return's mean over the last 10 rounds before stopping against the last 10 of the budget,
normalised by expert minus random: the measure --choose-plateau uses).

    python docs/results/plateau/check.py --window 30 --tol 0.1 docs/results/study docs/results/retrain-snapshot
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sgf_cli.evaluation.report import markdown_table
from sgf_cli.irl.plateau import Plateau, evaluate_rules, stop_round
from sgf_cli.methods import method_label
from stages.report import find_metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path)
    ap.add_argument("--window", type=int, required=True)
    ap.add_argument("--tol", type=float, required=True)
    args = ap.parse_args()
    rule = Plateau(args.window, args.tol)
    runs = [m for m in find_metrics(args.roots)[0] if m.get("curve") and m.get("stopped_by") == "budget"]
    groups: dict[tuple, dict[int, dict]] = {}
    for m in runs:  # a cell rerun under another root (same config, same seed) trains the same curve: count it once
        groups.setdefault((m["task"], m["n_agents"], int(m["demos"]), m["algo"], m["variant"]), {}).setdefault(
            int(m["seed"]), m)
    rows = []
    for (task, n, d, a, v), by_seed in sorted(groups.items()):
        ms = [by_seed[s] for s in sorted(by_seed)]
        curves = [([float("nan") if r is None else float(r) for r in m["curve"]],
                   m["expert_return"] - m["random_return"]) for m in ms]
        c = evaluate_rules(curves, [rule])[0]
        stops = [f"{m['seed']}: {stop_round(rule, r)}" for m, (r, _) in zip(ms, curves, strict=True)]
        rows.append([task, n, d, method_label(a, v), len(ms), f"{c.rounds_share:.0%}", f"{c.worst_loss:+.3f}",
                     ", ".join(stops)])
    print(f"Rule: plateau_window {rule.window}, plateau_tol {rule.tol:g}; "
          f"{sum(len(g) for g in groups.values())} full-budget curves.\n")
    print(markdown_table(["task", "N", "M", "method", "runs", "rounds used", "worst loss of normalised score",
                          "seed: stop round"], rows))


if __name__ == "__main__":
    main()
