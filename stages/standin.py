"""`sgf standin`: a stand-in fleet behind a rosbridge v2 server, for testing deploy without robots.

Prints the bound port alone on the first line of stdout (port 0 picks a free one), serves until SIGTERM,
Ctrl-C or --duration, then writes the ground truth (every command received, collisions, arena exits,
the true trajectory) to --log.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
import time
from pathlib import Path

from sgf_cli.config import TaskConfig
from sgf_cli.deploy.simulator import FleetSim, SimParams
from sgf_cli.errors import SgfError
from stages.deploy import faults_from, fleet_for
from stages.io import atomic_file

logger = logging.getLogger(__name__)


def run(task_cfg: TaskConfig, robots: int, config: str, host: str, port: int, seed: int = 0,
        mocap_rate: float = 50.0, faults: list[str] | None = None, log: Path | None = None, duration: float = 0.0,
        drive: str | None = None, params: SimParams = SimParams()) -> dict:
    from sgf_cli.deploy import standin

    if not 0 <= port < 65536:
        raise SgfError(f"standin: --port must be 0 (any free port) or a port number, got {port}")
    if not mocap_rate > 0:
        raise SgfError(f"standin: --mocap-rate must be positive, got {mocap_rate}")
    fleet = fleet_for(config, robots, {"name": task_cfg.name, "n_agents": task_cfg.n_agents})
    from sgf_cli.deploy.protocol import is_loopback

    if not is_loopback(f"ws://{host}:1" if ":" not in host else f"ws://[{host}]:1"):
        logger.warning("standin: listening on %s, reachable from other machines: the bridge has no authentication, "
                       "and anyone who reaches it can command the simulated robots", host)
    if drive is not None:
        if drive not in ("differential", "mecanum"):
            raise SgfError(f"standin: --drive is differential or mecanum, got {drive!r}")
        fleet = fleet.with_robots(tuple(dataclasses.replace(r, drive=drive) for r in fleet.robots))
    task = None
    if fleet.evaders:  # the prey runs the pursuit evader rule against the other robots
        from sgf_cli.config import make_task

        t = make_task(dataclasses.replace(task_cfg, name="pursuit", n_agents=max(2, len(fleet.agents))))
        task = {"name": t.name, **t.params()}
    try:
        sim = FleetSim(fleet, params, faults_from(faults), seed=seed, t0=time.time(), task=task)
    except ValueError as e:
        raise SgfError(str(e)) from None

    def ready(bound: int) -> None:
        print(bound, flush=True)
        logger.info(f"standin: {len(fleet.robots)} robots ({', '.join(r.name for r in fleet.robots)}) on "
                    f"ws://{host}:{bound}, mocap {mocap_rate:g} Hz; stop with Ctrl-C or SIGTERM")

    try:
        truth = standin.run(fleet, sim, host, port, ready, mocap_rate=mocap_rate, duration=duration)
    except OSError as e:
        raise SgfError(f"standin: cannot listen on {host}:{port} ({e.strerror or e})") from None
    if log is not None:
        with atomic_file(log) as tmp:
            tmp.write_text(json.dumps(truth, default=float) + "\n")
    n_cmd = len(truth["commands"])
    logger.info(f"standin: {n_cmd} commands received, {len(truth['collisions'])} collisions, "
                f"{len(truth['exits'])} arena exits" + (f"; ground truth in {log}" if log else ""))
    sys.stdout.flush()
    return truth
