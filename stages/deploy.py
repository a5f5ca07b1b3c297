"""`sgf deploy` and `sgf deploy check`: an exported (or scripted) policy on a fleet, and the fleet's preflight.

Reads the policy export and the fleet config, picks the backend, runs the control loop, and writes the
run log (Parquet), metrics.json and scores.json (its numbers alone, for DVC) into --out once the loop has
started (an aborted run is logged too: the robots moved). Whatever happens the robots get zero commands
before the process exits; SIGTERM and Ctrl-C end the run the same way (exit 143 / 130), a fault or e-stop
exits 2 with its reason.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import signal
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
import yaml

from sgf_cli.config import DeployConfig, TaskConfig
from sgf_cli.deploy import observe as obs_fn
from sgf_cli.deploy.fleet import Fleet, FleetError
from sgf_cli.deploy.fleet_config import FleetConfig, FleetConfigError, from_dict
from sgf_cli.deploy.loop import Controller, Decide, Terminated, random_policy, scripted, task_law
from sgf_cli.deploy.metrics import run_metrics
from sgf_cli.deploy.preflight import DeployAbort, DeployOptions, FleetView
from sgf_cli.deploy.protocol import is_loopback
from sgf_cli.deploy.runlog import RunResult
from sgf_cli.deploy.runner import PolicyMismatch, verify
from sgf_cli.deploy.simulator import Fault, FleetSim, SimParams, parse_fault
from sgf_cli.errors import SafetyStop, SgfError
from sgf_cli.logs import progress
from stages.io import atomic_dir, claim, write_json, write_metrics

if TYPE_CHECKING:
    from tqdm import tqdm

BUILTIN = ("scripted", "random")
logger = logging.getLogger(__name__)


def need_torch(what: str) -> None:
    """A one-line error where deploy needs torch: an export on robots runs without it (a '.[deploy]' install)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise SgfError(f"deploy: {what} needs torch, which is not installed (pip install '.[full]')") from None


# -- inputs ------------------------------------------------------------------------------------


def read_fleet(spec: str, robots: int | None, evaders: int) -> FleetConfig:
    """The fleet from a YAML file, a packaged sample by name ('limo5'), or `robots` Limos on the default topics."""
    data: dict[str, Any] = {}
    if spec:
        path = Path(spec)
        if not path.is_file() and not spec.endswith((".yaml", ".yml")):
            packaged = resources.files("sgf_cli.resources") / f"{spec}.yaml"
            if not packaged.is_file():
                raise SgfError(f"deploy.config: no such file {spec!r} (nor a packaged fleet config of that name)")
            text = packaged.read_text()
        elif path.is_file():
            text = path.read_text()
        else:
            raise SgfError(f"deploy.config: no such file {spec!r}")
        try:
            data = yaml.safe_load(text) or {}
        except yaml.YAMLError as e:
            raise SgfError(f"deploy.config: {spec} is not valid YAML ({str(e).splitlines()[0]})") from None
    try:
        return from_dict(data, robots=robots, evaders=evaders)
    except FleetConfigError as e:
        raise SgfError(f"fleet config {spec or '(default Limos)'}: {e}") from None


def read_export(spec: str) -> tuple[bytes, dict]:
    p = Path(spec)
    folder = p.parent if p.is_file() else p
    onnx, js = folder / "policy.onnx", folder / "policy.json"
    if not folder.is_dir():
        raise SgfError(f"deploy: --policy {spec!r} is neither scripted, random nor a folder with policy.onnx")
    for f in (onnx, js):
        if not f.is_file():
            hint = " (run sgf export on a trained policy first)" if (folder / "policy.pt").is_file() else ""
            raise SgfError(f"deploy: {folder} has no {f.name}{hint}")
    try:
        spec_d = json.loads(js.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SgfError(f"deploy: {js} is not valid JSON ({str(e).splitlines()[0]})") from None
    if not isinstance(spec_d, dict):
        raise SgfError(f"deploy: {js} is not a policy sidecar")
    return onnx.read_bytes(), spec_d


def check_task(spec_task: dict, task_cfg: TaskConfig) -> None:
    """The export's task must be the task config's (name, N, and every constant the config sets)."""
    got = (spec_task.get("name"), spec_task.get("n_agents"))
    want = (task_cfg.name, task_cfg.n_agents)
    if got != want:
        raise SgfError(f"deploy: policy.json is for {got[0]} with {got[1]} agents, the task config says {want[0]} "
                       f"with {want[1]} (set --task/--n-agents or the task section of params.yaml)")
    for key, value in task_cfg.params.items():
        if spec_task.get(key) != value:
            raise SgfError(f"deploy: policy.json has task.{key} = {spec_task.get(key)!r}, the task config "
                           f"{value!r}")


def policy_for(policy: str, task_cfg: TaskConfig | None, seed: int) -> tuple[Any, dict, dict]:
    """(decide, task params with name, description) for --policy; task_cfg None: an export's own task."""
    if policy in BUILTIN:
        if task_cfg is None:
            raise SgfError(f"deploy: --policy {policy} needs a task (--task, --n-agents or params.yaml's)")
        need_torch(f"--policy {policy}, unlike an export,")  # the task's constants come from its class
        from sgf_cli.config import make_task

        task = make_task(task_cfg)
        params = {"name": task.name, **task.params()}
        try:
            obs_fn.check_task(params)
        except obs_fn.TaskSpecError as e:
            raise SgfError(f"deploy: {e}") from None
        if policy == "random":
            decide = random_policy(params, seed)
        else:
            decide = scripted(params) if task.name in obs_fn.LAWS else task_law(task, seed)
        return decide, params, {"policy": policy, "algo": None, "variant": None}
    onnx, spec = read_export(policy)
    try:
        runner = verify(onnx, spec)
    except (PolicyMismatch, KeyError, TypeError, ValueError) as e:
        msg = str(e) if isinstance(e, PolicyMismatch) else f"policy.json: malformed ({type(e).__name__}: {e})"
        raise SgfError(f"deploy: {msg}") from None
    if task_cfg is not None:
        check_task(spec["task"], task_cfg)
    meta = spec.get("source", {}).get("meta", {})
    return (lambda vec, obs: runner(obs)), dict(spec["task"]), {
        "policy": str(policy), "algo": meta.get("algo"), "variant": meta.get("variant"),
        "onnx_sha256": spec["onnx"]["sha256"], "source_sha256": spec.get("source", {}).get("sha256")}


def make_backend(cfg: DeployConfig, fleet: FleetConfig, task: dict | None, faults: tuple[Fault, ...],
                 listen_commands: bool = False, keep_history: bool = False) -> Fleet:
    if cfg.backend == "rosbridge":
        from sgf_cli.deploy.rosbridge import RosbridgeFleet

        if faults:
            raise SgfError("deploy: --fault injects faults into the sim backend; for rosbridge give them to "
                           "sgf standin")
        return RosbridgeFleet(fleet, cfg.url, listen_commands=listen_commands, keep_history=keep_history)
    if cfg.backend == "sim":
        from sgf_cli.deploy.fleet import SimFleet

        if listen_commands:
            raise SgfError("record: needs the rosbridge backend (it listens to what others send)")
        if task is not None and obs_fn.evaders(task):
            need_torch("the sim backend's pursuit prey (the task's evader rule)")
        try:
            sim = FleetSim(fleet, SimParams(), faults, seed=cfg.seed, task=task)
        except ValueError as e:
            raise SgfError(f"deploy: {e}") from None
        return SimFleet(fleet, sim)
    raise SgfError(f"deploy.backend: one of rosbridge, sim; got {cfg.backend!r}")


def faults_from(texts: list[str] | None) -> tuple[Fault, ...]:
    try:
        return tuple(parse_fault(t) for t in texts or [])
    except ValueError as e:
        raise SgfError(str(e)) from None


def fleet_for(spec: str, robots: int, task: dict[str, Any], rate: float = 0.0) -> FleetConfig:
    """The fleet for `task` ({name, n_agents, ...}): from `spec` (read_fleet), else `robots` Limos, by default
    one per agent and evader; `rate` > 0 overrides the command rate."""
    ev = obs_fn.evaders(task)
    if robots <= 0 and not spec:
        robots = int(task["n_agents"]) + ev
    fleet = read_fleet(spec, robots if robots > 0 else None, ev)
    return dataclasses.replace(fleet, rate=rate) if rate > 0 else fleet


def raise_terminated(signum, frame) -> None:
    """The SIGTERM handler of the robot-facing stages: end the run through the stop sequence."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the stop sequence must not be interrupted again
    raise Terminated()


# -- sgf deploy --------------------------------------------------------------------------------


def run(task_cfg: TaskConfig | None, cfg: DeployConfig, policy: str, out: str | Path,
        faults: list[str] | None = None, force: bool = False) -> dict:
    """The run log's folder is claimed (checked writable, locked) before anything connects or moves.
    force: replace an --out folder sgf did not write."""
    inputs = (() if policy in ("scripted", "random") else (policy,)) + ((cfg.config,) if Path(cfg.config).is_file()
                                                                        else ())
    with claim(out, inputs, force=force):
        return _run(task_cfg, cfg, policy, Path(out), faults, force)


def _run(task_cfg: TaskConfig | None, cfg: DeployConfig, policy: str, out: Path, faults: list[str] | None,
         force: bool) -> dict:
    decide, task, info = policy_for(policy, task_cfg, cfg.seed)
    fleet = fleet_for(cfg.config, cfg.robots, task, cfg.rate)
    backend = make_backend(cfg, fleet, task, faults_from(faults))
    ctl = _controller(cfg, fleet, backend, task, decide, info)
    ctl.on_status = status = StatusLine(cfg.duration)
    previous = signal.signal(signal.SIGTERM, raise_terminated)
    result = _execute(ctl, backend, cfg.connect_timeout, status)
    try:
        backend.close()
        metrics = {**run_metrics(ctl, result), **info, "backend": cfg.backend,
                   "url": cfg.url if cfg.backend == "rosbridge" else None}
        if len(result.log):
            _write_run(out, force, result, metrics, {"task": task, "fleet": fleet.to_dict(), "policy": info,
                                                     "preflight": result.preflight})
            _summary(metrics, out)
    finally:
        signal.signal(signal.SIGTERM, previous)
    _end(result, cfg, fleet, metrics)
    return metrics


def _controller(cfg: DeployConfig, fleet: FleetConfig, backend: Fleet, task: dict, decide: Decide,
                info: dict) -> Controller:
    """The loop, armed only where it may move robots: the sim, a loopback stand-in, or --arm."""
    armed = cfg.backend == "sim" or is_loopback(cfg.url) or cfg.arm
    if not armed:
        logger.warning("dry run: not armed, publishing zero commands to %s (add --arm to move the robots)", cfg.url)
    elif cfg.backend != "sim" and fleet.cmd_timeout == 0:
        logger.warning("deploy: the fleet config says the bases have no command timeout (cmd_timeout: 0): if sgf is "
                       "killed, the robots keep their last command")
    opts = DeployOptions(duration=cfg.duration, armed=armed, heading_test=cfg.heading_test, pose_wait=cfg.pose_wait,
                         stop_timeout=cfg.stop_timeout)
    try:
        ctl = Controller(task, fleet, backend, decide, opts, policy_name=info["policy"])
    except DeployAbort as e:
        raise SgfError(f"deploy: {e}") from None
    ctl.on_start = lambda: logger.info("deploy: preflight passed; running %s on %d robots for %g s", info["policy"],
                                       len(fleet.robots), cfg.duration)
    return ctl


def _execute(ctl: Controller, backend: Fleet, connect_timeout: float, status: StatusLine) -> RunResult:
    """Connect and run the loop (which ends a SIGTERM of its own through the stop sequence); one while connecting
    exits 143. Leaves SIGTERM ignored, so that the writing of the run log is not cut short."""
    try:
        try:
            backend.connect(connect_timeout)
        except FleetError as e:
            raise SgfError(f"deploy: {e}") from None
        return ctl.execute()
    except Terminated:
        backend.stop(1.0)
        backend.close()
        raise SystemExit(143) from None
    finally:
        status.close()
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _write_run(out: Path, force: bool, result: RunResult, metrics: dict, meta: dict) -> None:
    table = result.log.table(meta)
    import pyarrow.parquet as pq

    with atomic_dir(out, force=force) as tmp:
        pq.write_table(table, tmp / "run.parquet")
        write_metrics(tmp, metrics)


def _end(result: RunResult, cfg: DeployConfig, fleet: FleetConfig, metrics: dict) -> None:
    """The warning and the exit a run that did not end cleanly owes."""
    if not result.stopped_confirmed:
        typer.secho(f"deploy: WARNING: the final zero commands were NOT confirmed within {cfg.stop_timeout:g} s: "
                    f"{', '.join(r.name for r in fleet.robots if r.role != 'evader')} may still be driving on their "
                    "last command. Stop them by hand; a base-side command timeout (cmd_vel watchdog, see the "
                    "fleet config's cmd_timeout) is the only protection when sgf cannot reach them.", err=True,
                    fg="red", bold=True)
    if result.interrupted:
        raise SystemExit(143 if result.interrupted == "SIGTERM" else 130)
    if not result.completed:
        where = f" after {metrics.get('duration_s', 0):.1f} s" if len(result.log) else " before moving"
        raise SafetyStop(f"deploy: stopped{where}: {result.reason}")


class StatusLine:
    """The live status line on stderr while the loop runs (Controller.on_status; hidden by sgf -q): seconds
    run of the duration, tick rate, robots driving, spread. Gone when the run ends."""

    def __init__(self, duration: float) -> None:
        self.duration = duration
        self.bar: tqdm | None = None

    def __call__(self, s: dict[str, Any]) -> None:
        total = max(1, math.ceil(self.duration))
        if self.bar is None:
            self.bar = progress(total=total, unit="s", leave=False, bar_format="deploy {n}/{total} s |{bar}| {desc}")
        self.bar.n = min(int(s["t"]), total)
        self.bar.set_description_str(f"{s['rate_hz']:.1f} Hz, {s['robots_ok']}/{s['robots']} robots ok, spread "
                                     f"{s['spread_m']:.2f} m")  # and redraws the line

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _summary(m: dict, out: Path) -> None:
    line = (f"deploy: {m['task']} with {m['n_robots']} robots, {m['policy']}, {m.get('duration_s', 0):.1f} s at "
            f"{m['rate_hz']:g} Hz: cumulative distance {m.get('cumulative_distance', float('nan')):.1f} m*s "
            f"(spread {m.get('spread_start_m', float('nan')):.2f} -> {m.get('spread_end_m', float('nan')):.2f} m)")
    if "tick_ms" in m:
        line += f"; tick {m['tick_ms']['mean']:.2f} ms mean, {m['tick_ms']['p99']:.2f} ms p99"
    typer.echo(line)
    for e in m.get("events", []):
        logger.warning(f"deploy: t={e['t']:.2f} s {e['kind']} {e['robot']}: {e['reason']}")
    typer.echo(f"wrote {out}/run.parquet and {out}/metrics.json")


# -- sgf deploy check --------------------------------------------------------------------------


def run_check(task_cfg: TaskConfig, cfg: DeployConfig, listen: float, out: str | Path | None = None) -> dict:
    from sgf_cli.deploy.check import check_fleet

    if not listen > 0:
        raise SgfError(f"deploy check: --listen must be positive, got {listen}")
    fleet = fleet_for(cfg.config, cfg.robots, {"name": task_cfg.name, "n_agents": task_cfg.n_agents}, cfg.rate)
    backend = make_backend(cfg, fleet, None, ())
    arm = cfg.arm or cfg.backend == "sim"
    opts = DeployOptions()
    if cfg.arm and cfg.backend == "rosbridge" and not is_loopback(cfg.url):
        logger.warning(f"armed: nudging each robot forward {100 * opts.nudge_speed * opts.nudge_time:.0f} cm, one at "
                       "a time")
    view = FleetView(fleet, backend, fleet.scale_for(50.0), opts)
    previous = signal.signal(signal.SIGTERM, raise_terminated)
    report: dict[str, Any] = {}
    try:
        try:
            backend.connect(cfg.connect_timeout)
        except FleetError as e:
            raise SgfError(f"deploy check: {e}") from None
        report = check_fleet(view, listen, arm=arm)
    except Terminated:
        raise SystemExit(143) from None
    finally:
        backend.stop(1.0)
        backend.close()
        signal.signal(signal.SIGTERM, previous)
    _print_check(report, cfg)
    if out is not None:
        write_json(out, report)
    if not report["ok"]:
        raise SgfError("deploy check: " + "; ".join(f"{r['robot']}: {', '.join(r['problems'])}"
                                                    for r in report["robots"] if r["problems"]))
    return report


def _print_check(rep: dict, cfg: DeployConfig) -> None:
    where = cfg.url if cfg.backend == "rosbridge" else "the sim backend"
    known = "listed by rosapi" if rep["topics_known"] else "not listable (no rosapi)"
    typer.echo(f"deploy check on {where}: listened {rep['listened_s']} s; topics {known}")
    typer.echo(f"{'robot':<10} {'rate Hz':>8} {'age ms':>7} {'jitter mm':>9} {'x m':>7} {'y m':>7} {'yaw deg':>7} "
               f"{'head. err deg':>13} {'latency ms':>10}  problems")
    for r in rep["robots"]:
        h = r.get("heading") or {}
        err = h.get("heading_error_deg")
        lat = None if h.get("latency_s") is None else 1000 * h["latency_s"]
        f = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
        typer.echo(f"{r['robot']:<10} {r['pose_rate_hz']:>8.1f} {f(r['pose_age_ms'], '7.1f'):>7} "
                   f"{f(r['position_jitter_mm'], '9.2f'):>9} {f(r['x'], '7.2f'):>7} {f(r['y'], '7.2f'):>7} "
                   f"{f(r['yaw_deg'], '7.0f'):>7} {f(err, '13.1f'):>13} {f(lat, '10.0f'):>10}  "
                   f"{'; '.join(r['problems']) or 'ok'}")
    if not rep["heading_tested"]:
        logger.info("heading and latency: not tested (needs --arm, and no problems above)")
    elif rep["command_to_pose_latency_s"] is not None:
        typer.echo(f"command-to-pose latency (median): {1000 * rep['command_to_pose_latency_s']:.0f} ms")
