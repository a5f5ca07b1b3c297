"""`sgf sweep`: the grid's teams and cells in parallel, in a local process pool or on a Ray cluster.

Each job runs stages.cell.run_team / run_cell, so a cell writes exactly the artefacts its DVC stage would
and `sgf report` (or `dvc commit` then `dvc metrics show`) reads either. A team's cells start when the
team's demos exist. A failing job is reported with its error (its traceback in ROOT/logs/ID.log) and the
others go on; rerunning skips complete cells (metrics.json of the same configs) and redoes half-written or
stale ones.

On Ray, workers need not share a file system with the driver: each job runs in a scratch folder holding
its inputs at their project paths (a cell gets its team's expert and demos through the object store),
returns its outputs as a tar archive, and the driver unpacks each atomically into place. The paths the
artefacts record (the expert a demo file came from, the demos a policy learned from) are then the same
as a local or DVC run's.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import shutil
import signal
import sys
import tarfile
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import typer

from sgf_cli.config import Params, SweepConfig
from sgf_cli.errors import SgfError
from sgf_cli.logs import progress
from stages.cell import cell_state, clear_cell, clear_team, team_complete
from stages.grid import Cell, CellJob, TeamJob, cell_job, expand, team_job
from stages.io import SCORES, scores, write_json

WORKER_ENV = {"TQDM_MININTERVAL": "15"}  # cells' own bars go to their logs: a line every 15 s is plenty
logger = logging.getLogger(__name__)


@dataclass
class SweepResult:
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # job name -> error
    wall_s: float = 0.0

    def summary(self) -> str:
        return (f"sweep: {len(self.done)} run, {len(self.skipped)} already complete, {len(self.failed)} failed "
                f"in {self.wall_s:.0f} s")


def _name(job: TeamJob | CellJob) -> str:
    if isinstance(job, TeamJob):
        return f"team {job.team.dir}"
    return f"cell {job.cell.dir}"


def _log_path(job: TeamJob | CellJob) -> Path:
    if isinstance(job, TeamJob):
        return Path(job.team.root) / "logs" / f"team-{job.team.name}.log"
    return Path(job.cell.root) / "logs" / f"{job.cell.id}.log"


# --- what a worker runs ----------------------------------------------------------------------------


@contextlib.contextmanager
def _logged(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        yield


def _execute(job: TeamJob | CellJob) -> tuple[str, str]:
    """Run one job in the working directory, its output in its log; ('ok', '') or ('error', one line)."""
    from stages.cell import run_cell, run_team

    try:
        with _logged(_log_path(job)):
            try:
                if isinstance(job, TeamJob):
                    run_team(job)
                else:
                    run_cell(job)
            except BaseException:
                traceback.print_exc()
                raise
        return "ok", ""
    except SgfError as e:
        return "error", str(e)
    except BaseException as e:  # a worker must report, not die: the sweep goes on
        return "error", f"{type(e).__name__}: {e}".splitlines()[0]


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this worker when the driver dies, even by kill -9 (it can clean up nothing then):
    orphaned workers finished their cell and then waited forever, ~550 MB each."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    parent = os.getppid()
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:  # the driver died before the request took hold
        os._exit(1)


def _init_worker(threads: int, cwd: str | None = None, parent_watch: bool = True) -> None:
    if parent_watch:
        _die_with_parent()
    os.environ.update(WORKER_ENV, OMP_NUM_THREADS=str(threads))
    from sgf_cli import logs

    logs.configure()  # a job's notes and warnings into its log with its output (_logged redirects stderr)
    if cwd is not None:
        os.chdir(cwd)
    import torch

    torch.set_num_threads(threads)
    _warm()


def _warm() -> None:
    """Pay the one-off costs once per worker, not in its first cell's time: the first torch.optim.Adam imports
    torch._dynamo and sympy (~1.0 s measured) and the first figure matplotlib (~0.35 s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401
    import torch

    torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))])


def _pack(paths: list[Path]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=1) as tar:
        for p in paths:
            if p.exists():
                tar.add(p, arcname=str(p))
    return buf.getvalue()


def _remote_job(job: TeamJob | CellJob, inputs: bytes | None, threads: int) -> tuple[str, str, bytes]:
    """A Ray task: in a scratch folder holding the job's inputs at their project paths, run the job and
    return its outputs (and its log) as a tar archive."""
    here = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="sgf-sweep-") as tmp:
        _init_worker(threads, tmp, parent_watch=False)  # a Ray worker outlives tasks: Ray manages it
        try:
            if inputs is not None:
                with tarfile.open(fileobj=io.BytesIO(inputs), mode="r:gz") as tar:
                    tar.extractall(".", filter="data")
            status, msg = _execute(job)
            outs = [*job.team.outputs(), job.team.stamp] if isinstance(job, TeamJob) else [job.cell.dir]
            return status, msg, _pack([*outs, _log_path(job)])
        finally:
            os.chdir(here)


def _unpack(blob: bytes) -> None:
    """Put each top-level output of an archive in place atomically (a folder replaces a folder whole)."""
    from stages.io import atomic_dir, atomic_file

    Path("data").mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".sgf-unpack-", dir="data") as tmp:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
            names = [m.name for m in tar.getmembers()]
            tar.extractall(tmp, filter="data")
        tops = [n for n in names if not any(n.startswith(o + "/") for o in names if o != n)]
        for name in sorted(set(tops)):
            src, dst = Path(tmp) / name, Path(name)
            if src.is_dir():
                with atomic_dir(dst) as d:
                    shutil.rmtree(d)
                    shutil.copytree(src, d)
            else:
                with atomic_file(dst) as f:
                    shutil.copyfile(src, f)


# --- backends --------------------------------------------------------------------------------------


class _Local:
    """A process pool (spawned: torch and fork do not mix) sized to the cores, in this directory."""

    def __init__(self, jobs: int, threads: int):
        self.jobs, self.threads = jobs, threads
        self._new_pool()

    def _new_pool(self) -> None:
        import multiprocessing

        self.pool = ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_init_worker, initargs=(self.threads, os.getcwd()))

    def submit(self, job: TeamJob | CellJob) -> Future:
        return self.pool.submit(_execute, job)

    def wait(self, handles: list[Future]) -> list[tuple[Future, tuple[str, str]]]:
        finished, _ = wait(handles, return_when=FIRST_COMPLETED)
        out = []
        for f in finished:
            try:
                out.append((f, f.result()))
            except BrokenProcessPool:
                out.append((f, ("broken", "a worker process died (killed, out of memory or crashed)")))
        if any(r[0] == "broken" for _, r in out):
            self.pool.shutdown(wait=False, cancel_futures=True)
            self._new_pool()
        return out

    def close(self, abort: bool = False) -> None:
        if abort:  # Ctrl-C or an error in the driver: the workers stop now, not after their cells
            for proc in list(getattr(self.pool, "_processes", {}).values()):
                proc.terminate()
        self.pool.shutdown(wait=True, cancel_futures=True)


class _Ray:
    """Tasks on a Ray cluster (or a local Ray); inputs and outputs travel as archives, see the module doc."""

    def __init__(self, address: str, jobs: int, threads: int):
        try:
            import ray
        except ImportError:
            raise SgfError("sweep.backend: ray is not installed (pip install 'sgf[ray]')") from None
        self.ray, self.threads = ray, threads
        self._own = not ray.is_initialized()
        if self._own:
            env = {"env_vars": {**WORKER_ENV, "OMP_NUM_THREADS": str(threads)}}
            kwargs: dict[str, Any] = {"runtime_env": env, "include_dashboard": False, "log_to_driver": False}
            if address:
                ray.init(address=address, **kwargs)
            else:
                # Ray's gcs_server and raylet listen on every interface whatever the node address (seen with
                # ss -ltnp, Ray 2.x, _node_ip_address=127.0.0.1): say so rather than imply it is local only.
                logger.warning("sweep: a local Ray listens on every network interface, without authentication; "
                               "use it on a trusted network (or behind a firewall)")
                ray.init(num_cpus=(jobs * threads) or None, **kwargs)
        self.fn = ray.remote(num_cpus=threads, max_retries=0)(_remote_job)
        self._inputs: dict[Any, Any] = {}
        self._inflight: set[Any] = set()
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.jobs = jobs or max(1, cpus // threads)

    def submit(self, job: TeamJob | CellJob):
        inputs = None
        if isinstance(job, CellJob):  # the team's expert (evaluate compares with it) and demos, once per team
            team = job.cell.team
            if team not in self._inputs:
                self._inputs[team] = self.ray.put(_pack([team.expert, team.demos, team.demos_aug]))
            inputs = self._inputs[team]
        handle = self.fn.remote(job, inputs, self.threads)
        self._inflight.add(handle)
        return handle

    def wait(self, handles: list) -> list[tuple[Any, tuple[str, str]]]:
        ready, _ = self.ray.wait(handles, num_returns=1)
        out = []
        for h in ready:
            self._inflight.discard(h)
            try:
                status, msg, blob = self.ray.get(h)
                _unpack(blob)
            except Exception as e:  # the task or its node died
                status, msg = "error", f"ray: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            out.append((h, (status, msg)))
        return out

    def close(self, abort: bool = False) -> None:
        if abort:
            for h in self._inflight:
                self.ray.cancel(h, force=True)
        if self._own:
            self.ray.shutdown()


# --- the sweep -------------------------------------------------------------------------------------


def _terminated(signum, frame) -> None:
    raise SystemExit(143)


class _Schedule:
    """Teams first; a team's cells once it is made (or failed with it); a job a broken pool took gets one more
    try, since a neighbour may have killed the pool."""

    def __init__(self, teams: list[TeamJob], cells: list[CellJob], result: SweepResult):
        self.result = result
        self.waiting: dict[Any, list[CellJob]] = {}  # team -> its cells
        for j in cells:
            self.waiting.setdefault(j.cell.team, []).append(j)
        making = {t.team for t in teams}
        self.queue: list[TeamJob | CellJob] = [*teams, *(j for team, js in self.waiting.items() if team not in making
                                                         for j in js)]
        self.inflight: dict[Any, TeamJob | CellJob] = {}
        self.retried: set[str] = set()

    def drain(self, backend: _Local | _Ray, bar) -> None:
        while self.queue or self.inflight:
            while self.queue and len(self.inflight) < backend.jobs:
                job = self.queue.pop(0)
                self.inflight[backend.submit(job)] = job
            for handle, (status, msg) in backend.wait(list(self.inflight)):
                self._finished(self.inflight.pop(handle), status, msg, bar)

    def _finished(self, job: TeamJob | CellJob, status: str, msg: str, bar) -> None:
        name = _name(job)
        if status == "broken" and name not in self.retried:
            self.retried.add(name)
            self.queue.insert(0, job)
            return
        bar.update()
        if status == "ok":
            self.result.done.append(name)
            if isinstance(job, TeamJob):
                self.queue += self.waiting.get(job.team, [])
        else:
            self.result.failed[name] = msg
            logger.warning("failed %s: %s (log: %s)", name, msg, _log_path(job))
            if isinstance(job, TeamJob):
                for cj in self.waiting.get(job.team, []):
                    self.result.failed[_name(cj)] = f"its team {job.team.name} failed"
                    bar.update()
        bar.set_postfix(failed=len(self.result.failed))


def plan(params: Params, match: Callable[[str], bool] | None = None, force: bool = False,
         cells: list[Cell] | None = None) -> tuple[list[TeamJob], list[CellJob], list[CellJob]]:
    """(teams to make, cells to run, cells already complete) for the params' grid (or the given cells), in
    the working directory."""
    if cells is None:
        cells = expand(params)[1]
    cjobs = [cell_job(c, params) for c in cells if match is None or match(c.id)]
    todo = [j for j in cjobs if force or cell_state(j) != "complete"]
    done = [j for j in cjobs if j not in todo]
    needed = sorted({j.cell.team for j in todo})
    tjobs = [j for j in (team_job(t, params) for t in needed) if not team_complete(j)]
    return tjobs, todo, done


def run(params: Params, cfg: SweepConfig, match: Callable[[str], bool] | None = None, force: bool = False,
        dry_run: bool = False, cells: list[Cell] | None = None) -> SweepResult:
    """Every team and cell the params ask for (or the given cells), in the working directory (a project root,
    as for DVC)."""
    t0 = time.perf_counter()
    tjobs, todo, done = plan(params, match, force, cells)
    result = SweepResult(skipped=[_name(j) for j in done])
    for j in done:
        logger.debug("skipping %s: complete", _name(j))
    cores = os.cpu_count() or 1
    if dry_run:
        pending: list[TeamJob | CellJob] = [*tjobs, *todo]
        for job in pending:
            typer.echo(f"would run {_name(job)}")
        typer.echo(f"{len(tjobs)} teams and {len(todo)} cells to run, {len(done)} complete")
        return result
    for j in done:  # complete before cells wrote scores.json, which the DVC stages declare: give them theirs
        if not (j.cell.dir / SCORES).exists():
            write_json(j.cell.dir / SCORES, scores(json.loads(j.cell.metrics.read_text())))
    if not todo:
        typer.echo(f"sweep: all {len(done)} cells complete")
        return result
    jobs = cfg.jobs or (cores if cfg.backend == "local" else 0)
    threads = cfg.threads
    for j in todo:
        clear_cell(j.cell)
    for t in tjobs:
        clear_team(t.team)
    backend = _Local(jobs, threads) if cfg.backend == "local" else _Ray(cfg.address, jobs, threads)
    schedule = _Schedule(tjobs, todo, result)
    aborted = True
    previous = signal.signal(signal.SIGTERM, _terminated) if threading.current_thread() is threading.main_thread() \
        else None
    try:
        with progress(total=len(tjobs) + len(todo), desc=f"sweep ({cfg.backend}, {backend.jobs} at once)",
                      unit="job") as bar:
            schedule.drain(backend, bar)
        aborted = False
    finally:
        backend.close(abort=aborted)  # on Ctrl-C or SIGTERM the workers are stopped, not orphaned
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    result.wall_s = time.perf_counter() - t0
    typer.echo(result.summary())
    for name, msg in result.failed.items():
        typer.echo(f"  failed {name}: {msg}")
    return result
