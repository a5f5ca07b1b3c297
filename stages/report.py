"""`sgf report`: the paper's tables and main figure from the grid's (and deploy runs') metrics.json files.

Writes OUT/report.md (every table), OUT/{main,ablation,agents,real,cells}.md, OUT/main_figure.png and
OUT/report.json (the comparisons as data), all at once: the folder is replaced whole at the end.
"""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path
from typing import Any

import typer

from sgf_cli.config import ReportConfig
from sgf_cli.errors import SgfError
from sgf_cli.evaluation import report as rep
from sgf_cli.evaluation.figures import main_figure
from stages.io import atomic_dir, claim, finite_json


def find_metrics(inputs: list[Path]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(grid runs, deploy runs) from metrics.json files under the inputs (files or folders)."""
    files: list[Path] = []
    for p in inputs:
        if p.is_dir():
            files += sorted(p.rglob("metrics.json"))
        elif p.is_file():
            files.append(p)
        else:
            raise SgfError(f"report: no such file or folder {str(p)!r}")
    runs, deploys = [], []
    for f in files:
        try:
            m = json.loads(f.read_text())
        except ValueError as e:
            raise SgfError(f"report: {f} is not JSON ({e})") from None
        if not isinstance(m, dict):
            continue
        if rep.is_grid_run(m):
            runs.append(m)
        elif rep.is_deploy_run(m):
            deploys.append({**m, "source": str(f)})
    return rep.dedupe(runs), rep.dedupe(deploys, ("source",))


def paper_text(cfg: ReportConfig) -> str:
    if cfg.paper:
        p = Path(cfg.paper)
        if not p.is_file():
            raise SgfError(f"report.paper: no such file {cfg.paper!r}")
        return p.read_text()
    return resources.files("sgf_cli").joinpath("resources/paper_results.csv").read_text()


def watch_page(inputs: list[Path], out: Path) -> str:
    """What to watch: every run folder's clip (evaluate's clip.gif) and learning curve under the inputs, linked
    relative to the report's folder (not copied: a paper grid has hundreds)."""
    found: dict[Path, dict[str, Path]] = {}
    for root in inputs:
        if not root.is_dir():
            continue
        for p in sorted(root.rglob("clip.gif")):
            found.setdefault(p.parent.parent, {})["clip"] = p
        for p in sorted(root.rglob("learning_curve.png")):
            found.setdefault(p.parent.parent, {})["curve"] = p
    if not found:
        return "# What was learned\n\nNo clips or learning curves under the inputs.\n"
    link = lambda p, text: f"[{text}]({os.path.relpath(p.resolve(), out.resolve())})"  # noqa: E731
    rows = [f"| {run.name} | {link(f['clip'], 'clip') if 'clip' in f else '—'} | "
            f"{link(f['curve'], 'curve') if 'curve' in f else '—'} |" for run, f in sorted(found.items())]
    return "\n".join(["# What was learned", "", "Each run's evaluation clip (the learned policy beside the expert) "
                      "and its learning curve.", "", "| run | clip | learning curve |", "|---|---|---|", *rows, ""])


def default_inputs() -> list[Path]:
    """Where the grid, the paper's grid and deploy runs land, those that exist (the grid if none does)."""
    from stages.grid import GRID_ROOT, PAPER_ROOT

    found = [d for d in (Path(GRID_ROOT), Path(PAPER_ROOT), Path("data/deploy")) if d.exists()]
    return found or [Path(GRID_ROOT)]


def run(cfg: ReportConfig, inputs: list[Path], out: Path, force: bool = False) -> dict[str, Any]:
    """force: replace an --out folder sgf did not write."""
    with claim(out, tuple(inputs), force=force):
        return _run(cfg, inputs, Path(out), force)


def _run(cfg: ReportConfig, inputs: list[Path], out: Path, force: bool) -> dict[str, Any]:
    try:
        paper = rep.read_paper(paper_text(cfg))
    except (KeyError, ValueError) as e:
        raise SgfError(f"report.paper: not the paper_results.csv format ({e})") from None
    runs, deploys = find_metrics(inputs)
    if not runs and not deploys:
        raise SgfError(f"report: no grid or deploy metrics.json under {', '.join(map(str, inputs))}")
    fig = main_figure(runs, paper)
    fam = rep.family(runs, deploys)  # every comparison once: its tests and bootstraps are the report's cost
    rows = rep.comparisons(runs, deploys, paper, fam)
    with atomic_dir(out, force=force) as tmp:
        (tmp / "report.md").write_text(rep.report_markdown(runs, deploys, paper, fam=fam))
        (tmp / "main.md").write_text(rep.main_table(runs, paper, fam))
        (tmp / "ablation.md").write_text(rep.ablation_table(runs, paper, fam))
        (tmp / "agents.md").write_text(rep.agents_table(runs, paper, fam))
        (tmp / "real.md").write_text(rep.real_table(deploys, paper, fam))
        (tmp / "cells.md").write_text(rep.cells_table(runs, paper))
        (tmp / "watch.md").write_text(watch_page(inputs, out))
        fig.savefig(tmp / "main_figure.png", dpi=120)
        _close(fig)
        summary = {"runs": len(runs), "deploys": len(deploys), "comparisons": rows}
        (tmp / "report.json").write_text(json.dumps(finite_json(summary), indent=2) + "\n")
    n_cells = len(rep.group(runs, rep.CELL_KEY, "return_mean"))
    held = sum(1 for r in rows if r["holds"])
    tested = sum(1 for r in rows if r["holds"] is not None)
    leaning = sum(1 for r in rows if r["direction"])
    typer.echo(f"report: {len(runs)} runs in {n_cells} cells, {len(deploys)} deploy runs; the paper's direction "
               f"holds (p < 0.05, Holm) in {held} of {tested} comparisons, and the means lean its way in {leaning} "
               f"-> {out / 'report.md'}")
    return summary


def _close(fig: Any) -> None:
    import matplotlib.pyplot as plt

    plt.close(fig)
