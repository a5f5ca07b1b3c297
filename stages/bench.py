"""`sgf bench envs`: agent-steps per second of the batched tasks beside one-world numpy, as a table."""

from __future__ import annotations

import csv
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import typer
from tqdm import tqdm

from sgf_cli.bench.envs import CLOCKS, EnvSpeed, bench_envs, keep_freed_memory
from sgf_cli.envs import TASKS
from sgf_cli.errors import SgfError
from stages.io import atomic_file

# issue 2: (task, N, B, column) -> the least agent-steps/s, and the least torch/numpy ratio
TARGETS = {("rendezvous", 10, 1024, "torch_policy"): 1.5e6, ("pursuit", 10, 1024, "torch_policy"): 0.5e6}
RATIO_TARGETS = {("rendezvous", 10, 1024, "ratio_policy"): 20.0}
COLUMNS = ("task", "N", "B", "torch", "+MLP", "numpy", "+MLP", "torch/numpy", "+MLP")


def _si(x: float) -> str:
    return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.1f}k"


def format_table(rows: Sequence[EnvSpeed]) -> str:
    cells = [COLUMNS] + [(r.task, str(r.n_agents), str(r.batch), _si(r.torch), _si(r.torch_policy), _si(r.numpy),
                          _si(r.numpy_policy), f"{r.ratio:.1f}x", f"{r.ratio_policy:.1f}x") for r in rows]
    widths = [max(len(c[k]) for c in cells) for k in range(len(COLUMNS))]
    lines = ["  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(row, widths, strict=True)))
             for row in cells]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def target_lines(rows: Sequence[EnvSpeed]) -> list[str]:
    by_cell = {(r.task, r.n_agents, r.batch): r.as_dict() for r in rows}
    out = []
    for targets, fmt in ((TARGETS, _si), (RATIO_TARGETS, lambda x: f"{x:.1f}x")):
        for (task, n, b, col), least in targets.items():
            if (task, n, b) in by_cell:
                got = float(by_cell[(task, n, b)][col])
                out.append(f"target {task} N={n} B={b} {col}: {fmt(got)} (at least {fmt(least)}) "
                           f"{'met' if got >= least else 'MISSED'}")
    return out


def _check(tasks: Sequence[str], agents: Sequence[int], batches: Sequence[int], seconds: float,
           threads: int | None, clock: str) -> None:
    for t in tasks:
        if t not in TASKS:
            raise SgfError(f"tasks: unknown task {t!r}; choose from {', '.join(sorted(TASKS))}")
    if not tasks or not agents or not batches:
        raise SgfError("tasks, agents, batches: each needs at least one value")
    if min(agents) < 2:
        raise SgfError(f"agents: every count must be at least 2, got {min(agents)}")
    if min(batches) < 1:
        raise SgfError(f"batches: every batch size must be at least 1, got {min(batches)}")
    if not seconds > 0:
        raise SgfError(f"seconds: must be positive, got {seconds}")
    if threads is not None and threads < 1:
        raise SgfError(f"threads: must be at least 1, got {threads}")
    if clock not in CLOCKS:
        raise SgfError(f"clock: choose from {', '.join(CLOCKS)}, got {clock!r}")


def run_envs(tasks: Sequence[str], agents: Sequence[int], batches: Sequence[int], seconds: float,
             out: Path | None = None, threads: int | None = 1, keep_memory: bool = True,
             clock: str = "wall") -> list[EnvSpeed]:
    """Measure, print the table (and the issue's targets), optionally write it as CSV. threads None
    leaves torch's own choice."""
    _check(tasks, agents, batches, seconds, threads, clock)
    if threads is not None:
        torch.set_num_threads(threads)
    kept = keep_freed_memory() if keep_memory else False
    cells = len(tasks) * len(agents) * len(batches)
    with tqdm(total=cells, desc="bench envs", unit="row", file=sys.stderr, leave=False) as bar:
        rows = bench_envs(tasks, agents, batches, seconds, progress=lambda _: bar.update(), clock=clock)
    per = "wall-clock second" if clock == "wall" else "CPU second of this process"
    typer.echo(f"agent-steps per {per}; torch {torch.__version__} with {torch.get_num_threads()} threads, numpy "
               f"{np.__version__} one world at a time; best of 3 rounds of {seconds / 3:.2f} s; glibc keeps freed "
               f"memory: {'yes' if kept else 'no'}")
    typer.echo(format_table(rows))
    for line in target_lines(rows):
        typer.echo(line)
    if out is not None:
        with atomic_file(out) as tmp, tmp.open("w", newline="") as f:
            fields = list(rows[0].as_dict()) + ["threads", "kept_freed_memory", "clock"]
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            for r in rows:
                w.writerow({**r.as_dict(), "threads": torch.get_num_threads(), "kept_freed_memory": kept,
                            "clock": clock})
        typer.echo(f"wrote {out}")
    return rows
