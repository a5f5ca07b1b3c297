"""The vicsek rows of this page: each cell's adversarial score, its four starts' learned reward per step over
probe rounds 51-60, the start kept, and the retrained score; then baseline against S-MA-AIRL.

    PYTHONPATH=. python docs/results/retrain-restarts/vicsek_table.py [ROOT]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sgf_cli.evaluation.stats import iqm, mean_diff_ci, rank_p

root = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/retrain-restarts") / "cells"
scores: dict[str, list[float]] = {"none": [], "sad": []}
print("| seed | reward of | adversarial policy | starts' learned reward per step, probe rounds 51–60 | kept | "
      "retrained with restarts | CPU-s: cell, retraining |")
print("|---|---|---|---|---|---|---|")
for variant, label in (("none", "MA-AIRL"), ("sad", "S-MA-AIRL")):
    for cell in sorted(root.glob(f"vicsek-n10-m30-ma-airl-{variant}-s*"), key=lambda p: int(p.name.rsplit("s", 1)[1])):
        if not (cell / "metrics.json").exists():
            continue  # not complete
        m = json.loads((cell / "metrics.json").read_text())
        r = json.loads((cell / "retrained" / "metrics.json").read_text())
        probes, kept = r["restart_learned_reward"], r["restart_seeds"].index(r["restart_seed"])
        starts = ", ".join(f"**{x:+.2f}**" if i == kept else f"{x:+.2f}" for i, x in enumerate(probes))
        score = m["retrained"]["normalized_score"]
        scores[variant].append(score)
        cpu = (m["cell"]["train_cpu_s"] + m["cell"]["evaluate_cpu_s"],
               m["retrained"]["train_cpu_s"] + m["retrained"]["evaluate_cpu_s"])
        print(f"| {m['seed']} | {label} | {m['normalized_score']:.3f} | {starts} | {r['restart_seed']} | "
              f"{score:.3f} | {cpu[0]:.0f}, {cpu[1]:.0f} |")
print()
for variant, label in (("none", "MA-AIRL"), ("sad", "S-MA-AIRL")):
    s = scores[variant]
    print(f"{label}'s rewards: mean {sum(s) / len(s):.3f}, IQM {iqm(s):.3f}, {sum(x >= 0.8 for x in s)} of {len(s)} "
          "at 0.8 or more")
d, lo, hi = mean_diff_ci(scores["sad"], scores["none"])
print(f"S-MA-AIRL against MA-AIRL: {d:+.3f} [{lo:+.3f}, {hi:+.3f}], one-sided Mann-Whitney p = "
      f"{rank_p(scores['sad'], scores['none']):.3f}")
