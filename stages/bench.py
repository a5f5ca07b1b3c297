"""`sgf bench envs`: agent-steps per second of the batched tasks beside one-world numpy, as a table;
`sgf bench train`: the adversarial loop's CPU-s per round, phase by phase, and one cell's projection;
`sgf bench deploy`: the deploy loop's cost per tick, phase by phase."""

from __future__ import annotations

import csv
import importlib.util
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import torch
import typer

from sgf_cli.bench.envs import CLOCKS, EnvSpeed, bench_envs, keep_freed_memory
from sgf_cli.bench.peers import PeerSpeed, peer_speed
from sgf_cli.bench.train import TrainCost
from sgf_cli.config import Params
from sgf_cli.envs import TASKS
from sgf_cli.errors import SgfError
from sgf_cli.logs import progress
from stages.io import atomic_file, write_json

# The targets: (task, N, B, column) -> the least agent-steps/s, and the least torch/numpy ratio
TARGETS = {("rendezvous", 10, 1024, "torch_policy"): 1.5e6, ("pursuit", 10, 1024, "torch_policy"): 0.5e6}
RATIO_TARGETS = {("rendezvous", 10, 1024, "ratio_policy"): 20.0}
COLUMNS = ("task", "N", "B", "torch", "+MLP", "numpy", "+MLP", "torch/numpy", "+MLP")
PEER_TARGET = (10, 1024, 4.0)  # N, B, and the least ratio of rendezvous +MLP over the peer's +MLP
PEER_COLUMNS = ("peer", "N", "B", "fixed", "+MLP", "rendezvous/peer", "+MLP")


def _si(x: float | None) -> str:
    return "-" if x is None else f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.1f}k"


def _ratio(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}x"


def _text_table(cells: Sequence[Sequence[str]]) -> str:
    """Columns padded to their widest cell (the first left-aligned), a rule under the header row."""
    widths = [max(len(c[k]) for c in cells) for k in range(len(cells[0]))]
    lines = ["  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(row, widths, strict=True)))
             for row in cells]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def format_table(rows: Sequence[EnvSpeed]) -> str:
    cells = [COLUMNS] + [(r.task, str(r.n_agents), str(r.batch), _si(r.torch), _si(r.torch_policy), _si(r.numpy),
                          _si(r.numpy_policy), _ratio(r.ratio), _ratio(r.ratio_policy)) for r in rows]
    return _text_table(cells)


def target_lines(rows: Sequence[EnvSpeed]) -> list[str]:
    by_cell = {(r.task, r.n_agents, r.batch): r.as_dict() for r in rows}
    out = []
    for targets, fmt in ((TARGETS, _si), (RATIO_TARGETS, _ratio)):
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


def peer_table(rows: Sequence[EnvSpeed], peers: Sequence[PeerSpeed]) -> str:
    """The peers' rows, with ours over theirs where rendezvous was measured at the same N and B."""
    ours = {(r.n_agents, r.batch): r for r in rows if r.task == "rendezvous"}
    cells = [PEER_COLUMNS]
    for p in peers:
        r = ours.get((p.n_agents, p.batch))
        cells.append((p.peer, str(p.n_agents), str(p.batch), _si(p.fixed), _si(p.policy),
                      f"{r.torch / p.fixed:.1f}x" if r else "-", f"{r.torch_policy / p.policy:.1f}x" if r else "-"))
    return _text_table(cells)


def peer_target_lines(rows: Sequence[EnvSpeed], peers: Sequence[PeerSpeed]) -> list[str]:
    n, b, least = PEER_TARGET
    r = next((r for r in rows if (r.task, r.n_agents, r.batch) == ("rendezvous", n, b)), None)
    p = next((p for p in peers if (p.n_agents, p.batch) == (n, b)), None)
    if r is None or p is None:
        return []
    got = r.torch_policy / p.policy
    return [f"target rendezvous N={n} B={b} +MLP over {p.peer} +MLP: {got:.1f}x (at least {least:.1f}x) "
            f"{'met' if got >= least else 'MISSED'}"]


def run_envs(tasks: Sequence[str], agents: Sequence[int], batches: Sequence[int], seconds: float,
             out: Path | None = None, threads: int | None = 1, keep_memory: bool = True,
             clock: str = "wall", peers: bool = False) -> list[EnvSpeed]:
    """Measure, print the table (and the targets), optionally write it as CSV. threads None
    leaves torch's own choice. peers: also time VMAS's simple_spread at each N and B (its CSV beside out's)."""
    _check(tasks, agents, batches, seconds, threads, clock)
    if peers and importlib.util.find_spec("vmas") is None:
        raise SgfError("peers: vmas is not installed (pip install '.[peers]')")
    if threads is not None:
        torch.set_num_threads(threads)
    kept = keep_freed_memory() if keep_memory else False
    sizes = [(n, b) for n in agents for b in batches]
    with progress(total=len(tasks) * len(sizes) + (len(sizes) if peers else 0), desc="bench envs", unit="row",
                  leave=False) as bar:
        rows = bench_envs(tasks, agents, batches, seconds, progress=lambda _: bar.update(), clock=clock)
        peer_rows = []
        for n, b in sizes if peers else []:
            peer_rows.append(peer_speed(n, b, seconds, clock=clock))
            bar.update()
    per = "wall-clock second" if clock == "wall" else "CPU second of this process"
    typer.echo(f"agent-steps per {per}; torch {torch.__version__} with {torch.get_num_threads()} threads, numpy "
               f"{np.__version__} one world at a time; best of 3 rounds of {seconds / 3:.2f} s; glibc keeps freed "
               f"memory: {'yes' if kept else 'no'}")
    typer.echo(format_table(rows))
    if peer_rows:
        typer.echo("\n" + peer_table(rows, peer_rows))
    for line in target_lines(rows) + peer_target_lines(rows, peer_rows):
        typer.echo(line)
    if out is not None:
        extra = {"threads": torch.get_num_threads(), "kept_freed_memory": kept, "clock": clock}
        _write_csv(out, [{**r.as_dict(), **extra} for r in rows])
        if peer_rows:
            _write_csv(out.with_name(f"{out.stem}-peers{out.suffix}"), [{**p.as_dict(), **extra} for p in peer_rows])
    return rows


def _write_csv(out: Path, records: Sequence[dict]) -> None:
    with atomic_file(out) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(records[0]))
        w.writeheader()
        w.writerows(records)
    typer.echo(f"wrote {out}")


# -- sgf bench train ---------------------------------------------------------------------------

TRAIN_COLUMNS = ("task", "N", "collect CPU-s", "disc CPU-s", "reward CPU-s", "update CPU-s", "CPU-s/round",
                 "min-max CPU-s/round", "CPU-s/cell")


def format_train_table(rows: Sequence[TrainCost]) -> str:
    cells = [TRAIN_COLUMNS] + [(r.task, str(r.n_agents), f"{r.collect:.3f}", f"{r.disc:.3f}", f"{r.reward:.3f}",
                                f"{r.update:.3f}", f"{r.total:.3f}", f"{r.total_min:.2f}-{r.total_max:.2f}",
                                f"{r.cell:.0f}") for r in rows]
    return _text_table(cells)


def run_train(tasks: Sequence[str], agents: Sequence[int], params: Params, rounds: int = 3, warmup: int = 1,
              out: Path | None = None, threads: int | None = 1) -> list[TrainCost]:
    """Time the train section's loop (params.yaml, then --set) on every task x N, print the table, optionally
    write it as CSV. The expert side is M scripted transitions (train.n_demos, train.demo_unit), under the
    augment section's group when train.sgda is on, as `sgf train` would read them from a file."""
    from sgf_cli.bench.train import bench_train, expert_batch
    from sgf_cli.config import AugmentConfig, TaskConfig, TrainConfig, make_task
    from sgf_cli.envs import TaskParamError
    from sgf_cli.symmetry import parse_group
    from stages.train import settings, variant_of

    _check(tasks, agents, [1], 1.0, threads, "cpu")
    if rounds < 1:
        raise SgfError(f"rounds: must be at least 1, got {rounds}")
    if warmup < 0:
        raise SgfError(f"warmup: must not be negative, got {warmup}")
    cfg = params.section(TrainConfig)
    s = settings(cfg)
    mappo, adv = s.mappo, s.adv
    if adv is None:
        raise SgfError(f"train.algo: bench train times adversarial rounds, and {cfg.algo} has none")
    aug = params.section(AugmentConfig)
    try:
        group = parse_group(aug.group) if cfg.sgda else None
    except ValueError as e:
        raise SgfError(f"augment.{e}") from None
    if threads is not None:
        torch.set_num_threads(threads)
    typer.echo(f"CPU-s of this process (time.process_time) per adversarial round: {cfg.algo} variant {variant_of(cfg)} "
               f"(sgda {cfg.sgda}, sad {cfg.sad}), M = {cfg.n_demos} {cfg.demo_unit}"
               f"{f' x {group.order} {group.name} images' if group else ''}, {cfg.num_envs} worlds x "
               f"{cfg.rollout_steps} steps, {cfg.epochs} epochs x {cfg.minibatches} minibatches, {cfg.disc_steps} "
               f"disc steps x {cfg.disc_batch}, disc input {cfg.disc_input}; torch {torch.__version__} with "
               f"{torch.get_num_threads()} threads; mean of {rounds} rounds after {warmup} warm-up")
    rows = []
    with progress(total=len(tasks) * len(agents), desc="bench train", unit="row", leave=False) as bar:
        for name in tasks:
            for n in agents:
                task = make_task(params.section(TaskConfig, name=name, n_agents=n))
                try:
                    if group is not None:
                        task.require_symmetry(group, aug.approximate)
                except TaskParamError as e:
                    raise SgfError(f"augment.{e}") from None
                expert = expert_batch(task, cfg.n_demos, cfg.demo_unit, group)
                try:
                    rows.append(bench_train(task, expert, mappo, adv, cfg.iterations, rounds, warmup, cfg.seed))
                except FloatingPointError as e:
                    raise SgfError(f"bench train: {e} (lower train.disc_lr or train.lr)") from None
                bar.update()
    typer.echo(format_train_table(rows))
    typer.echo(f"CPU-s/cell = CPU-s/round x train.iterations = {cfg.iterations} rounds (the training alone: no "
               "expert, demos or evaluation); disc = the discriminator steps, reward = its reward of the rollout")
    if out is not None:
        extra = {"threads": torch.get_num_threads(), "algo": cfg.algo, "variant": variant_of(cfg), "clock": "cpu"}
        _write_csv(out, [{**r.as_dict(), **extra} for r in rows])
    return rows


# -- sgf bench deploy --------------------------------------------------------------------------


def run_deploy(robots: int = 20, rate: float = 20.0, seconds: float = 10.0, policy: str = "mlp",
               backend: str = "sim", out: Path | None = None) -> dict:
    """Per-tick cost of the control loop for `robots` rendezvous robots: sensing, observe, the policy on
    onnxruntime, the safety filter and kinematic map, publishing; on the sim backend (publishing is a
    call into the simulator) or through a stand-in over roslibpy (publishing is JSON over the socket)."""
    from sgf_cli.bench.deploy import phase_table
    from sgf_cli.deploy.metrics import run_metrics

    if backend not in ("sim", "standin"):
        raise SgfError(f"bench deploy: --backend sim | standin, got {backend!r}")
    decide, task = _bench_policy(policy, robots)
    ctl, result = _bench_loop(robots, rate, seconds, backend, decide, task)
    if not len(result.log):
        raise SgfError(f"bench deploy: the loop did not run ({result.reason})")
    table = phase_table(result.log.rows)
    res = {"robots": robots, "rate_hz": rate, "period_ms": 1000.0 / rate, "ticks": len(result.log),
           "backend": backend, "policy": policy, "phases_ms": table, "completed": result.completed,
           "reason": result.reason, "late_ticks": run_metrics(ctl, result)["late_ticks"]}
    _print_deploy(res, task)
    if out is not None:
        write_json(out, res)
    return res


def _bench_policy(policy: str, robots: int) -> tuple[Any, dict]:
    """(decide, task params) for --policy; 'mlp' is an untrained 2x64 actor: the cost is the network's, not what
    it learned."""
    from sgf_cli.config import TaskConfig
    from stages.deploy import policy_for

    if policy != "mlp":
        decide, task, _ = policy_for(policy, TaskConfig(name="rendezvous", n_agents=robots), 0)
        return decide, task
    from sgf_cli.deploy.export import export_policy
    from sgf_cli.deploy.runner import OnnxPolicy
    from sgf_cli.envs import get_task
    from sgf_cli.marl.policy import GaussianActor

    task_obj = get_task("rendezvous", n_agents=robots)
    onnx, spec = export_policy(GaussianActor(task_obj.obs_dim, 2, (64, 64)), task_obj, "bench", pairs=2)
    runner = OnnxPolicy(onnx, spec)  # export_policy has verified it
    return (lambda vec, obs: runner(obs)), {"name": "rendezvous", **task_obj.params()}


def _bench_loop(robots: int, rate: float, seconds: float, backend: str, decide: Any, task: dict) -> tuple[Any, Any]:
    """(controller, result) of one run on the bench arena."""
    from sgf_cli.bench.deploy import bench_arena
    from sgf_cli.config import DeployConfig
    from sgf_cli.deploy.fleet_config import from_dict
    from sgf_cli.deploy.loop import Controller
    from sgf_cli.deploy.preflight import DeployOptions
    from stages.deploy import make_backend

    arena = bench_arena(robots, rate)
    fleet = from_dict(arena, robots=robots)
    with _standin(robots, arena) if backend == "standin" else nullcontext(None) as url:
        cfg = DeployConfig(backend="sim") if url is None else DeployConfig(backend="rosbridge", url=url)
        be = make_backend(cfg, fleet, task, ())
        ctl = Controller(task, fleet, be, decide, DeployOptions(duration=seconds, heading_test=False))
        be.connect(10.0)
        result = ctl.execute()
        be.close()
    return ctl, result


@contextmanager
def _standin(robots: int, arena: dict) -> Iterator[str]:
    """`sgf standin` on the arena in a child process, for as long as the block runs; yields its URL."""
    import os
    import subprocess
    import tempfile

    import yaml

    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        yaml.safe_dump(arena, f)
    proc = subprocess.Popen([sys.executable, "-m", "sgf_cli.cli", "standin", "--robots", str(robots),
                             "--config", f.name, "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        os.unlink(f.name)
        if not line.strip().isdigit():
            raise SgfError("bench deploy: the stand-in did not start")
        yield f"ws://127.0.0.1:{int(line)}"
    finally:
        proc.terminate()
        proc.wait(10)


def _print_deploy(res: dict, task: dict) -> None:
    from sgf_cli.bench.deploy import LABELS

    rate, period_ms, table = res["rate_hz"], res["period_ms"], res["phases_ms"]
    typer.echo(f"deploy loop, {res['robots']} robots at {rate:g} Hz ({period_ms:.0f} ms period), {res['backend']} "
               f"backend, policy {res['policy']}, {res['ticks']} ticks")
    typer.echo(f"{'phase':<22} {'mean ms':>8} {'p50':>8} {'p99':>8} {'max':>8}")
    for ph, st in table.items():
        typer.echo(f"{LABELS[ph]:<22} {st['mean']:>8.3f} {st['p50']:>8.3f} {st['p99']:>8.3f} {st['max']:>8.3f}")
    typer.echo(f"* on the ticks that run the policy (every {round(rate * task['dt'])} ticks at dt = {task['dt']:g} s)")
    typer.echo(f"compute per tick: {100 * table['t_compute']['mean'] / period_ms:.1f}% of the period on average, "
               f"{100 * table['t_compute']['p99'] / period_ms:.1f}% at p99; late ticks {res['late_ticks']}")
