"""A threshold rule for restarts, checked on the starts this page recorded, at no new CPU cost: keep the first start
whose learned reward per step over its last probe rounds clears tau = random + alpha * (expert - random), the two
being the frozen reward's per-step mean on expert and on random-policy transitions; where none of the 4 clears it,
keep the best (what `--restarts 4` does). A start's final score is known only where it is the first start (the
snapshot page's single start) or the one `--restarts 4` kept; any other is printed as "?".

    python docs/results/retrain-restarts/threshold.py [--alpha 0.5 1.0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).parent
SINGLE = HERE.parent / "retrain-snapshot" / "cells"


def load(path: Path) -> dict:
    return json.loads(path.read_text())


def single_start(cell: str) -> float:
    """The snapshot page's retraining of the same round-20 reward from the cell's own seed (the first start)."""
    m = load(SINGLE / cell / "metrics.json")
    if isinstance(m.get("retrained"), dict):
        return float(m["retrained"]["normalized_score"])
    return float(load(SINGLE / cell / "retrained-r20-eval" / "metrics.json")["normalized_score"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.5, 1.0])
    args = ap.parse_args()
    print("| reward of | seed | expert; random | " + " | ".join(f"alpha {a}: kept, score" for a in args.alpha)
          + " | best of 4: kept, score |")
    print("|---" * (3 + len(args.alpha) + 1) + "|")
    for cell in sorted(p.name for p in (HERE / "cells").iterdir()):
        run = load(HERE / "cells" / cell / "retrained-r20-k4" / "metrics.json")
        ev = load(HERE / "cells" / cell / "retrained-r20-k4-eval" / "metrics.json")
        probes, seeds, kept = run["restart_learned_reward"], run["restart_seeds"], run["restart_seed"]
        expert, rand = ev["learned_reward_expert"], ev["learned_reward_random"]
        known = {seeds[0]: single_start(cell), kept: ev["normalized_score"]}
        cols = []
        for a in args.alpha:
            tau = rand + a * (expert - rand)
            first = [i for i, p in enumerate(probes) if p >= tau]
            pick, where = (seeds[first[0]], f"start {first[0] + 1}") if first else (kept, "none cleared: the best")
            score = known.get(pick)
            cols.append(f"{pick} ({where}), {'?' if score is None else f'{score:.3f}'}")
        name = "S-MA-AIRL" if ev["variant"] == "sad" else "MA-AIRL"
        print(f"| {name} | {ev['seed']} | {expert:+.2f}; {rand:+.2f} | " + " | ".join(cols)
              + f" | {kept}, {ev['normalized_score']:.3f} |")


if __name__ == "__main__":
    main()
