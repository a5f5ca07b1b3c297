"""`sgf study`: the sample-efficiency study's pages from its cells' metrics.

OUT/README.md (the summary of every task), OUT/TASK-nN.md and OUT/TASK-nN.png (score against M), and
OUT/study.json (every point and test, as data).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import typer

from sgf_cli.config import Params, ReportConfig, StudyConfig
from sgf_cli.errors import SgfError
from sgf_cli.evaluation import study as st
from sgf_cli.evaluation.report import read_paper
from sgf_cli.methods import method_label
from stages.grid import Cell, study_cells
from stages.io import atomic_dir, claim, finite_json
from stages.report import find_metrics, paper_text


def remake(cfg: StudyConfig, inputs: list[Path], out: Path, runs: list[dict[str, Any]]) -> str:
    """The commands that remake the page: every study key as --set (a key left to params.yaml would change
    with it), the root its cells are under, and the evaluation seed they were scored with. Cells made with
    other settings are stale, so a command that leaves one out would redo them."""
    import dataclasses

    sets = "".join(f" --set 'study.{f.name}={json.dumps(getattr(cfg, f.name))}'" for f in dataclasses.fields(cfg)
                   if f.name not in ("extent", "root"))
    root = str(inputs[0]) if len(inputs) == 1 else cfg.root
    seeds = {m.get("eval_seed") for m in runs}
    seed = (f" --set evaluate.seed={next(iter(seeds))}" if len(seeds) == 1 and None not in seeds else
            "   # and --set evaluate.seed=THE_SEED: the cells do not all record one")
    return (f"sgf sweep --study{sets} --set study.root={root}{seed}\n"
            f"sgf study {' '.join(map(str, inputs))}{sets} --out {out}")


def cells(params: Params) -> list[Cell]:
    """What `sgf sweep --study` runs: the study's cells alone, whatever study.extent says."""
    return study_cells(params.section(StudyConfig, extent=["full"]))


PLATEAU_WINDOWS = (5, 10, 15, 20, 30)
PLATEAU_TOLS = (0.0, 0.01, 0.02, 0.05, 0.1)


def full_budget_runs(inputs: list[Path]) -> list[dict[str, Any]]:
    """The cells under inputs that ran their whole budget and kept their learning curve: what a plateau rule
    is judged on."""
    runs = [m for m in find_metrics(inputs)[0] if m.get("curve") and m.get("stopped_by") == "budget"]
    if not runs:
        raise SgfError(f"study: no learning curves of full-budget cells under {', '.join(map(str, inputs))}")
    return runs


def scaled_curve(m: dict[str, Any]) -> tuple[list[float | None], float]:
    """A run's curve and its scale (expert minus random return), as `evaluate_rules` reads them."""
    return m["curve"], m["expert_return"] - m["random_return"]


def plateau_rules(inputs: list[Path], max_loss: float) -> str:
    """Per task, how each plateau rule would have done on the learning curves of the cells under inputs (run
    to their full budget, on validation seeds), and the one using the fewest rounds that lost at most
    max_loss of normalised score on every curve: the choice made before the rule is used on test seeds."""
    from sgf_cli.irl.plateau import Plateau, choose, evaluate_rules

    runs = full_budget_runs(inputs)
    rules = [Plateau(w, t) for w in PLATEAU_WINDOWS for t in PLATEAU_TOLS]
    lines = []
    for task in sorted({m["task"] for m in runs}):
        mine = [m for m in runs if m["task"] == task]
        choices = evaluate_rules([scaled_curve(m) for m in mine], rules)
        best = choose(choices, max_loss)
        lines += [f"## {task}: {len(mine)} curves of {max(len(m['curve']) for m in mine)} rounds "
                  f"({', '.join(sorted({m['cell']['id'] for m in mine}))})", "",
                  "| plateau_window | plateau_tol | rounds used | worst loss of normalised score |",
                  "|---|---|---|---|"]
        lines += [f"| {c.rule.window} | {c.rule.tol:g} | {c.rounds_share:.0%} | {c.worst_loss:+.3f} |" for c in choices]
        lines += ["", f"chosen (fewest rounds, worst loss <= {max_loss:g}): " + (
            f"`--set train.plateau_window={best.rule.window} --set train.plateau_tol={best.rule.tol:g}` "
            f"({best.rounds_share:.0%} of the rounds)" if best else "none"), ""]
    return "\n".join(lines)


def run(cfg: StudyConfig, inputs: list[Path], out: Path, force: bool = False) -> dict[str, Any]:
    """force: replace an --out folder sgf did not write."""
    with claim(out, tuple(inputs), force=force):
        return _run(cfg, inputs, Path(out), force)


def _run(cfg: StudyConfig, inputs: list[Path], out: Path, force: bool) -> dict[str, Any]:
    runs, _ = find_metrics(inputs)
    runs = [m for m in runs if m["task"] in cfg.tasks and m["n_agents"] in cfg.agents
            and cfg.has_seed(m["task"], m["demos"], m["seed"]) and m["demos"] in cfg.demos.get(m["task"], [])
            and m["algo"] in cfg.algos and m["variant"] in cfg.variants]
    if not runs:
        raise SgfError(f"study: no cells of tasks {cfg.tasks} at N = {cfg.agents} under "
                       f"{', '.join(map(str, inputs))} (run `sgf sweep --study` first)")
    mixed = st.team_mismatches(runs)
    if mixed:
        raise SgfError(f"study: {mixed[0]}; rerun them from the same team, or study them apart")
    planned = sorted({(c.task, c.n_agents, (c.algo, c.variant)) for c in study_cells(replace(cfg, extent=["full"]))
                      if c.demos == cfg.confirm.get(c.task)})  # the grid's cells declare the family
    fam = st.family(runs, cfg.confirm, planned, len(cfg.confirm_seeds))  # decided only at the declared seeds
    paper = read_paper(paper_text(ReportConfig()))
    teams = sorted({(m["task"], m["n_agents"]) for m in runs}, key=lambda k: (cfg.tasks.index(k[0]), k[1]))
    summary: dict[str, Any] = {"cells": len(runs), "teams": [], "tests": [], "test": st.TEST_NAME}
    import matplotlib.pyplot as plt

    with atomic_dir(out, force=force) as tmp:
        index = ["# Sample efficiency: where symmetry pays\n",
                 f"{len(runs)} cells. One page per task; the claims are tested at each task's confirmatory M "
                 f"only ({', '.join(f'{t}: M = {m}' for t, m in cfg.confirm.items() if t in cfg.tasks)}).\n"]
        for task, n in teams:
            name = f"{task}-n{n}"
            cs = st.curves(runs, task, n)
            fig = st.figure(cs, task, n)
            fig.savefig(tmp / f"{name}.png", dpi=120)
            plt.close(fig)
            (tmp / f"{name}.md").write_text(st.task_markdown(runs, task, n, fam, f"{name}.png",
                                                             remake(cfg, inputs, out, runs), paper))
            index.append(f"## [{task}, N = {n}]({name}.md)\n")
            index.append(st.efficiency_table(cs))
            summary["teams"].append({"task": task, "n_agents": n, "methods": [
                {"algo": a, "variant": v, "label": method_label(a, v), "demos_to_90": st.demos_to(pts),
                 "points": [{"demos": p.demos, "n": len(p.scores), "iqm": p.iqm, "ci": list(p.ci),
                             "rho": p.rho, "train_s": p.train_s, "cpu_s": p.cpu_s} for p in pts]}
                for (a, v), pts in cs.items()]})
        for (t, n, d, (a, m), (ba, b)), c in fam.items():
            v = c.verdict
            summary["tests"].append({"task": t, "n_agents": n, "demos": d, "algo": a, "method": m, "baseline": b,
                                     "baseline_algo": ba, "holds": c.holds, "p": v.p, "p_holm": v.p_holm,
                                     "diff": v.diff, "diff_ci": list(v.ci)})
        spent = st.cost(runs)
        index.append("## What the cells cost\n\n" + spent.text() + "\n")
        summary["cost"] = spent.as_dict()
        (tmp / "README.md").write_text("\n".join(index))
        (tmp / "study.json").write_text(json.dumps(finite_json(summary), indent=1) + "\n")
    held = sum(1 for x in summary["tests"] if x["holds"])
    typer.echo(f"study: {len(runs)} cells, {len(teams)} tasks; {held} of {len(fam)} claims hold (p < 0.05, Holm) "
               f"-> {out / 'README.md'}")
    return summary
