"""`sgf record`: listen to a fleet (poses and the commands someone else sends, e.g. a human teleoperating
it) and write the run as a demo file (design: Demo files), which `sgf augment` and `sgf train` accept."""

from __future__ import annotations

import logging
import signal
import time
from pathlib import Path

import numpy as np
import typer

from sgf_cli import __version__
from sgf_cli.config import DeployConfig, TaskConfig, make_task
from sgf_cli.data import write_demos
from sgf_cli.deploy.fleet import FleetError
from sgf_cli.deploy.loop import Terminated
from sgf_cli.deploy.observe import DEPLOYABLE
from sgf_cli.errors import SgfError
from sgf_cli.logs import progress
from stages.deploy import fleet_for, make_backend, raise_terminated
from stages.io import atomic_file, claim

logger = logging.getLogger(__name__)


def run(task_cfg: TaskConfig, cfg: DeployConfig, duration: float, out: str | Path, smooth: float = 0.05) -> dict:
    with claim(out, folder=False):
        return _run(task_cfg, cfg, duration, Path(out), smooth)


def _run(task_cfg: TaskConfig, cfg: DeployConfig, duration: float, out: Path, smooth: float) -> dict:
    from sgf_cli.deploy.record import RecordError, Recording, to_demos
    from sgf_cli.deploy.rosbridge import RosbridgeFleet

    if not duration > 0:
        raise SgfError(f"record: --duration must be positive, got {duration}")
    if smooth < 0:
        raise SgfError(f"record: --smooth must not be negative, got {smooth}")
    task = make_task(task_cfg)
    if task.name not in DEPLOYABLE:
        raise SgfError(f"record: {task.name} cannot be recorded on a fleet ({', '.join(DEPLOYABLE)} can)")
    fleet = fleet_for(cfg.config, cfg.robots, {"name": task.name, "n_agents": task.n_agents}, cfg.rate)
    backend = make_backend(cfg, fleet, None, (), listen_commands=True, keep_history=True)
    assert isinstance(backend, RosbridgeFleet)  # only rosbridge listens: make_backend refuses the sim
    previous = signal.signal(signal.SIGTERM, raise_terminated)
    stopped_early = ""
    try:
        try:
            backend.connect(cfg.connect_timeout)
        except FleetError as e:
            raise SgfError(f"record: {e}") from None
        logger.info("record: listening to %d robots on %s for %g s", len(fleet.robots), cfg.url, duration)
        t0 = time.monotonic()
        with progress(total=round(duration), desc=f"record {len(fleet.robots)} robots", unit="s", leave=False) as bar:
            while (left := duration - (time.monotonic() - t0)) > 0:
                time.sleep(min(0.25, left))
                bar.update(int(time.monotonic() - t0) - bar.n)
    except KeyboardInterrupt:
        stopped_early = "Ctrl-C"
    except Terminated:
        stopped_early = "SIGTERM"
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        backend.close()
    try:
        poses = [np.array(h, dtype=float).reshape(-1, 4) for h in backend.pose_history]
        cmds = [np.array(h, dtype=float).reshape(-1, 4) for h in backend.cmd_history]
        offset = float(np.median(backend.age_history)) if backend.age_history else 0.0
        producer = {"sgf_version": __version__, "stage": "record", "source": cfg.url, "seed": None,
                    "expert": "recorded", "expert_sha256": None}
        try:
            demos, summary = to_demos(task, fleet, Recording(poses, cmds, offset), producer, smooth, source=cfg.url)
        except RecordError as e:
            raise SgfError(str(e)) from None
        with atomic_file(out) as tmp:
            write_demos(tmp, demos)
    finally:
        signal.signal(signal.SIGTERM, previous)
    n_cmd = sum(len(c) for c in cmds)
    typer.echo(f"wrote {out}: {len(demos)} transitions of {task.name} N={task.n_agents} recorded at "
               f"{summary['rate_hz']:g} Hz over {summary['duration_s']:.1f} s ({n_cmd} commands heard); actions "
               f"clipped in {100 * summary['action_clipped']:.1f}% of rows, speed above v_max in "
               f"{100 * summary['speed_clipped']:.1f}%" + (f"; stopped early by {stopped_early}" if stopped_early
                                                            else ""))
    return {"rows": len(demos), **summary}
