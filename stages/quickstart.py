"""`make quickstart`: the whole pipeline on a small embedded default, from nothing to the paper's tables and
a deploy run on the stand-in fleet, in a few minutes on a laptop.

Rendezvous with N = 5 agents and M = 100 demonstrations: an expert, its demos and their D4 images, then a
small grid — MA-AIRL without symmetry against S-MA-AIRL (SGDA + SAD), two seeds each, trained in
parallel by the sweep machinery — the report, and both policies exported and deployed on `sgf standin`
(5 simulated Limos behind a rosbridge server on 127.0.0.1). Everything lands in data/quickstart/, with
the params file it used (data/quickstart/params.yaml: every `sgf` command takes it). A rerun skips the
cells already complete.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import typer
import yaml

from sgf_cli import config, logs
from sgf_cli.errors import SgfError

OUT = Path("data/quickstart")
GRID_ROOT = str(OUT / "grid")

# The embedded default: the dataclass defaults with a short budget (minutes, not hours).
QUICK: dict[str, dict] = {
    "task": {"name": "rendezvous", "n_agents": 5},
    # rendezvous' PD law is an easy fit: a small actor and a short warm start (the defaults suit pursuit)
    "train_expert": {"iterations": 50, "eval_episodes": 50, "hidden": 64, "layers": 2, "warm_start_rounds": 4,
                     "warm_start_samples": 20000},
    "collect": {"episodes": 20},
    # 30 rounds: the observation input learns rendezvous in that; the paper's state input needs ~150.
    "train": {"algo": "ma-airl", "n_demos": 100, "iterations": 30, "disc_input": "obs"},
    "evaluate": {"episodes": 50},
    "deploy": {"backend": "rosbridge", "duration": 20.0},
    "grid": {"tasks": ["rendezvous"], "agents": [5], "demos": [100], "algos": ["ma-airl"],
             "variants": ["none", "sad"], "seeds": [0, 1]},
    "sweep": {"jobs": 2},
}


def params_text() -> str:
    """The whole params file of the quickstart: every section and key, the budget shortened."""
    data, quick = {}, config.Params(QUICK)
    for name, cls in config.SECTIONS.items():
        data[name] = dataclasses.asdict(quick.section(cls))
    head = "# The quickstart's params (stages/quickstart.py): the defaults with a budget of minutes.\n"
    return head + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=110)


SGF = [sys.executable, "-m", "sgf_cli.cli"]


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def _say(text: str) -> None:
    typer.secho(f"\n== {text}", bold=True)


@contextlib.contextmanager
def standin(robots: int, log: Path) -> Iterator[str]:
    """`sgf standin` in a subprocess on a free port of 127.0.0.1; yields its URL, always ends it (by pid)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log.with_suffix(".err"), "w") as err:
        proc = subprocess.Popen([*SGF, "standin", "--task", "rendezvous", "--robots", str(robots), "--host",
                                 "127.0.0.1", "--port", "0", "--log", str(log)],
                                stdout=subprocess.PIPE, stderr=err, text=True, env=_env())
        try:
            line = proc.stdout.readline() if proc.stdout else ""
            if not line.strip().isdigit():
                raise SgfError(f"quickstart: the stand-in did not start ({line.strip() or 'no port printed'}; "
                               f"see {log.with_suffix('.err')})")
            yield f"ws://127.0.0.1:{int(line)}"
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def main() -> None:
    from stages import export, report, sweep
    from stages.grid import Cell, grid_cells

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # as the sgf command: small tensors, one thread each
    logs.configure()  # as the sgf command: the stages' notes and warnings on stderr
    t0 = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    params_file = OUT / "params.yaml"
    params_file.write_text(params_text())
    params = config.Params.read(params_file)
    grid = params.section(config.GridConfig)
    cells = grid_cells(grid, GRID_ROOT)
    team = cells[0].team

    _say(f"1/4  expert, demos, D4 images, then {len(cells)} grid cells (rendezvous, N = 5, M = 100: MA-AIRL "
         f"and S-MA-AIRL, 2 seeds), {QUICK['sweep']['jobs']} at once   [sgf sweep; logs in {GRID_ROOT}/logs]")
    typer.echo(f"     the same by hand: sgf train-expert / collect / augment --params {params_file} ...; "
               f"sgf cell --params {params_file} --root {GRID_ROOT} --task rendezvous --n-agents 5 --demos 100 "
               f"--algo ma-airl --variant sad --seed 0")
    res = sweep.run(params, params.section(config.SweepConfig), cells=cells)
    if res.failed:
        raise SgfError(f"quickstart: {len(res.failed)} jobs failed (see above and {GRID_ROOT}/logs)")

    _say("2/4  export both policies to ONNX   [sgf export]")
    exports = {}
    for variant in ("none", "sad"):
        cell = Cell(GRID_ROOT, team.task, team.n_agents, grid.demos[0], "ma-airl", variant, grid.seeds[0])
        exports[variant] = OUT / "export" / variant
        # force: data/quickstart is the quickstart's own (folders from before the output markers included)
        export.run(params.section(config.ExportConfig), str(cell.model), exports[variant], force=True)

    _say("3/4  deploy each on the stand-in fleet (5 simulated Limos over rosbridge on 127.0.0.1)   "
         "[sgf standin, sgf deploy]")
    for variant, folder in exports.items():  # a process each: roslibpy's reactor runs once per process
        with standin(5, OUT / "standin" / f"{variant}.json") as url:
            cmd = ["deploy", "--params", str(params_file), "--url", url, "--policy", str(folder), "--out",
                   str(OUT / "deploy" / variant), "--force"]
            typer.echo(f"     sgf {' '.join(cmd)}")
            if subprocess.run([*SGF, *cmd], env=_env()).returncode != 0:
                raise SgfError(f"quickstart: sgf deploy of {folder} failed (see above)")

    _say("4/4  the paper's tables from the grid and the deploy runs   [sgf report]")
    report.run(config.ReportConfig(), [Path(GRID_ROOT) / "cells", OUT / "deploy"], OUT / "report", force=True)
    typer.echo("")
    typer.echo((OUT / "report" / "main.md").read_text())
    typer.echo((OUT / "report" / "real.md").read_text())
    typer.secho(f"quickstart done in {time.perf_counter() - t0:.0f} s: {OUT / 'report' / 'report.md'} (tables), "
                f"{OUT / 'report' / 'main_figure.png'}; the paper's grid: README, 'The grid'", bold=True)


if __name__ == "__main__":
    try:
        main()
    except SgfError as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
