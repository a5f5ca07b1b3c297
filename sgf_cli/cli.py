"""The `sgf` command line: one command per stage. It parses, then calls stages.<name>.run.

Every command reads params.yaml (--params) and takes --set section.key=value for any key; explicit
flags win over both; `--help` shows the value each such flag takes now (sgf_cli.help_params). Errors print
one line and exit non-zero.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from sgf_cli import logs
from sgf_cli.config import help_of
from sgf_cli.errors import Interrupted, SafetyStop, SgfError
from sgf_cli.help_params import Typer

if TYPE_CHECKING:
    from sgf_cli.config import Params, TaskConfig

logger = logging.getLogger("sgf_cli.cli")  # by name: `python -m sgf_cli.cli` runs it as __main__
HELP = {"help_option_names": ["-h", "--help"]}
app = Typer(  # --help shows each params-backed flag's current value (sgf_cli.help_params)
    help="Symmetry-guided multi-agent inverse RL: train an expert, collect and augment demos, learn a "
    "reward and a policy, evaluate, export and deploy to robots.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings=HELP,
)
bench_app = Typer(help="Benchmarks that print tables.", no_args_is_help=True, context_settings=HELP)
app.add_typer(bench_app, name="bench")


def _version(value: bool) -> None:
    if value:
        from sgf_cli import __version__

        typer.echo(f"sgf {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
    verbose: Annotated[bool, typer.Option("-v", "--verbose", help="Also show debug messages on stderr.")] = False,
    quiet: Annotated[bool, typer.Option("-q", "--quiet", help="Only warnings and errors on stderr, no progress "
                                        "bars (the results still go to stdout).")] = False,
    log_file: Annotated[Path | None, typer.Option("--log-file", help="Also append every message, debug included, "
                                                  "with its time, to this file.")] = None,
) -> None:
    """Symmetry-guided multi-agent inverse RL: train an expert, collect and augment demos, learn a reward and
    a policy, evaluate, export and deploy to robots. `sgf COMMAND -h` explains each command. Results go to
    stdout, progress and warnings to stderr."""
    if verbose and quiet:
        raise SgfError("-v and -q: choose one")
    logs.configure(1 if verbose else -1 if quiet else 0, log_file)
    from sgf_cli import __version__

    logger.debug("sgf %s in %s: %s", __version__, Path.cwd(), " ".join(sys.argv[1:]))


def flag(key: str, *decls: str, more: str = "") -> Any:
    """The option of params key "section.key": the key's own help (sgf_cli.config), naming the key, so that
    --help shows the value it takes now (sgf_cli.help_params); `more` adds what only the flag does."""
    return typer.Option(*decls, help=f"{help_of(key)}{more} ({key}).")


ParamsOpt = Annotated[Path | None, typer.Option("--params", help="params.yaml to read (default: ./params.yaml).")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Override any key: section.key=value (repeatable).")]
TaskOpt = Annotated[str | None, flag("task.name", "--task")]
AgentsOpt = Annotated[int | None, flag("task.n_agents", "--n-agents")]
ForceOpt = Annotated[bool, typer.Option(
    "--force", help="Replace an --out folder that sgf did not write (never one that is or holds an input).")]


def _params(path: Path | None, sets: list[str] | None) -> Params:
    """The command's params (the file and --set), read and checked whole before any work: the one Params it
    hands to the stages."""
    from sgf_cli.config import Params, params_path

    path = params_path(path)
    p = Params.read(path, sets)
    logger.debug("params: %s checked", path)
    return p


def _task_cfg(p: Params, task: str | None, n_agents: int | None) -> TaskConfig:
    from sgf_cli.config import TaskConfig

    return p.section(TaskConfig, name=task, n_agents=n_agents)


# --- foundations -------------------------------------------------------------------------------


@app.command()
def rollout(
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    policy: Annotated[str, typer.Option(help="scripted | random | another law of the task (pursuit: cornering), "
                                        "or a trained checkpoint.")] = "scripted",
    episodes: Annotated[int, typer.Option(help="Episodes to run.")] = 20,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Run a policy on the true reward and print its return (a quick look at a task)."""
    from stages import rollout as stage

    stage.run(_task_cfg(_params(params, set_), task, n_agents), policy=policy, episodes=episodes, seed=seed)


@app.command()
def render(
    policy: Annotated[list[str] | None, typer.Option(
        "--policy", metavar="[LABEL=]P", help="A panel: scripted | random | a law of the task (pursuit: cornering) "
        "| a trained folder or policy.pt; repeatable, side by side from the same start state. LABEL= names the "
        "panel (default: the law, or the run's method from train.json).")] = None,
    demos: Annotated[Path | None, typer.Option(
        help="Instead of policies: a demo file (Parquet) whose episode to show; an augmented one shows every group "
        "image (3 x 3 for D4).")] = None,
    episode: Annotated[int, typer.Option(help="Which episode of --demos.")] = 0,
    out: Annotated[Path, typer.Option(help="File to write: .gif (no ffmpeg needed) or .mp4.")] = Path(
        "data/render.gif"),
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    seed: Annotated[int, typer.Option(help="Seeds the start state (and each policy with seed + 1), as sgf rollout "
                                      "--episodes 1 --seed does.")] = 0,
    steps: Annotated[int, typer.Option(help="Steps to show; 0: the whole episode.")] = 0,
    every: Annotated[int, typer.Option(help="Draw every k-th step (and the last).")] = 1,
    fps: Annotated[float, typer.Option(help="Frames per second of the video (the tasks' dt is 0.1 s).")] = 20.0,
    dpi: Annotated[int, typer.Option(help="Pixels per inch of the 4-inch panels (3-inch in a 3 x 3 grid).")] = 80,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Watch what was learned: policies side by side on the same start state with each panel's running true
    return (e.g. --policy expert=data/expert --policy data/model), or a recorded demo episode (--demos). A
    policy file plays its own task and N unless --task/--n-agents name one; built-ins play params.yaml's."""
    from stages import render as stage

    if (policy is None) == (demos is None):
        raise SgfError("render: name the policies (--policy, repeatable) or a demo file (--demos), not both")
    if demos is not None:
        if task is not None or n_agents is not None:
            raise SgfError("render: --task/--n-agents do not apply to --demos (the file names its task)")
        stage.run_demos(demos, episode, out, steps=steps, every=every, fps=fps, dpi=dpi)
        return
    named = task is not None or n_agents is not None
    stage.run_policies(_task_cfg(_params(params, set_), task, n_agents), policy or [], out, prefer_file=not named,
                       seed=seed, steps=steps, every=every, fps=fps, dpi=dpi)


@bench_app.command("envs")
def bench_envs(
    tasks: Annotated[str, typer.Option(help="Comma-separated tasks.")] = "rendezvous,pursuit,vicsek",
    agents: Annotated[str, typer.Option(help="Comma-separated agent counts.")] = "5,10,20",
    batches: Annotated[str, typer.Option(help="Comma-separated batch sizes B.")] = "1,64,1024",
    seconds: Annotated[float, typer.Option(help="Time budget per measurement (best of 3 equal rounds).")] = 1.0,
    out: Annotated[Path | None, typer.Option(help="Also write the table as CSV here.")] = None,
    threads: Annotated[int, typer.Option(help="torch intra-op threads, 0 for torch's own choice. 1 by default: on a "
                                              "2-core machine shared with other jobs a second spinning OpenMP thread "
                                              "stalls every parallel op (50x slower here); with more than 1, run "
                                              "under OMP_WAIT_POLICY=PASSIVE.")] = 1,
    keep_memory: Annotated[bool, typer.Option(help="Let glibc keep freed memory (no page faults per tensor).")] = True,
    clock: Annotated[str, typer.Option(help="wall | cpu: divide by wall time, or by this process's CPU time "
                                            "(measures the code, not the neighbours, on a shared machine).")] = "wall",
    peers: Annotated[bool, typer.Option(help="Also time VMAS's simple_spread at each N and B, in the same process "
                                             "(needs the peers extra: pip install '.[peers]').")] = False,
) -> None:
    """Agent-steps per second of the batched simulators, with and without a 2x64 MLP policy, beside a
    one-world-at-a-time numpy version of the same dynamics (and, with --peers, another simulator)."""
    from stages import bench as stage

    def ints(name: str, text: str) -> list[int]:
        try:
            return [int(x) for x in text.split(",") if x]
        except ValueError:
            raise SgfError(f"{name}: expected comma-separated integers, got {text!r}") from None

    stage.run_envs([t for t in tasks.split(",") if t], ints("agents", agents), ints("batches", batches), seconds, out,
                   threads=threads or None, keep_memory=keep_memory, clock=clock, peers=peers)


@bench_app.command("train")
def bench_train(
    task: Annotated[list[str] | None, typer.Option(
        "--task", metavar="TASK[,TASK]",
        help="Task(s): repeatable or comma-separated (default: rendezvous,pursuit,vicsek).")] = None,
    agents: Annotated[list[str] | None, typer.Option(
        "--agents", metavar="N[,N]",
        help="Agent counts N: repeatable or comma-separated (default: 5,10,20).")] = None,
    rounds: Annotated[int, typer.Option(help="Timed rounds per task x N (the mean is reported).")] = 3,
    warmup: Annotated[int, typer.Option(help="Untimed rounds before them (first-call allocations).")] = 1,
    threads: Annotated[int, typer.Option(help="torch intra-op threads, 0 for torch's own choice (1, as sweep.threads "
                                              "runs cells).")] = 1,
    csv_out: Annotated[Path | None, typer.Option("--csv", "--out", help="Also write the table as CSV here.")] = None,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """CPU-s per adversarial round of `sgf train` (the train section: S-MA-AIRL by default) by phase -- collect,
    discriminator steps, discriminator reward, MAPPO update -- and one cell's CPU-s (x train.iterations), on
    scripted demonstrations made in memory."""
    from stages import bench as stage

    def items(opts: list[str] | None, default: str) -> list[str]:
        return [x.strip() for o in (opts or [default]) for x in o.split(",") if x.strip()]

    try:
        ns = [int(x) for x in items(agents, "5,10,20")]
    except ValueError:
        raise SgfError(f"agents: expected integers, got {agents!r}") from None
    stage.run_train(items(task, "rendezvous,pursuit,vicsek"), ns, _params(params, set_), rounds, warmup, csv_out,
                    threads=threads or None)


# --- the learning stages ---------------------------------------------------------------------------


@app.command("train-expert")
def train_expert(
    out: Annotated[Path, typer.Option(help="Expert folder to write (policy.pt or expert.json, checkpoint.pt, "
                                      "metrics.json, learning_curve.png, dvclive/).")] = Path("data/expert"),
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    expert: Annotated[str | None, flag("train_expert.expert")] = None,
    iterations: Annotated[int | None, flag("train_expert.iterations")] = None,
    seed: Annotated[int | None, flag("train_expert.seed")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue a killed run from OUT.partial/checkpoint.pt, "
                                         "or extend a finished one from OUT/checkpoint.pt to --iterations.")] = False,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Train an expert with MAPPO on the task's true reward (or take the scripted rule), evaluate it
    beside the task's laws and the random policy, and write it where `sgf collect --expert` reads it.

    MAPPO starts from a DAgger fit to the task's teacher law (train_expert.warm_start: pursuit's
    cornering law, else the scripted one) and fine-tunes it on the true reward."""
    from sgf_cli.config import TrainExpertConfig
    from stages import train_expert as stage

    p = _params(params, set_)
    cfg = p.section(TrainExpertConfig, expert=expert, iterations=iterations, seed=seed)
    stage.run(_task_cfg(p, task, n_agents), cfg, out, resume=resume, force=force)


@app.command()
def collect(
    out: Annotated[Path, typer.Option("--out", help="Demo file to write (Parquet, design: Demo files).")] = Path(
        "data/demos.parquet"),
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    expert: Annotated[str | None, flag("collect.expert")] = None,
    episodes: Annotated[int | None, flag("collect.episodes")] = None,
    seed: Annotated[int | None, flag("collect.seed")] = None,
    with_obs: Annotated[bool | None, flag("collect.with_obs", "--with-obs/--no-obs")] = None,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Roll out an expert for whole episodes and write its joint transitions, with the task, N, layouts,
    group and producer in the file's metadata."""
    from sgf_cli.config import CollectConfig
    from stages import collect as stage

    p = _params(params, set_)
    cfg = p.section(CollectConfig, expert=expert, episodes=episodes, seed=seed, with_obs=with_obs)
    stage.run(_task_cfg(p, task, n_agents), cfg, out)


@app.command()
def augment(
    in_: Annotated[Path, typer.Option("--in", help="Demo file to augment (from sgf collect or sgf record).")] = Path(
        "data/demos.parquet"),
    out: Annotated[Path, typer.Option("--out", help="Augmented demo file to write.")] = Path(
        "data/demos_aug.parquet"),
    group: Annotated[str | None, flag("augment.group")] = None,
    approximate: Annotated[bool | None, flag("augment.approximate", "--approximate/--exact")] = None,
    check: Annotated[int | None, flag("augment.check")] = None,
    task: Annotated[str | None, typer.Option(
        "--task", help="Refuse a file that is not of this task (with the task section of params.yaml and "
        "--n-agents); default: take the task from the file.")] = None,
    n_agents: Annotated[int | None, typer.Option(
        "--n-agents", help="Refuse a file with another number of agents (implies the task check).")] = None,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """SGDA: write every row under every element of the group (|G| x the rows; the g column says which,
    the source column links each image to its source row) with the provenance in the metadata."""
    from sgf_cli.config import AugmentConfig
    from stages import augment as stage

    p = _params(params, set_)
    cfg = p.section(AugmentConfig, group=group, approximate=approximate, check=check)
    expect = _task_cfg(p, task, n_agents) if task is not None or n_agents is not None else None
    stage.run(cfg, in_, out, expect)


# --- symmetry-guided adversarial IRL --------------------------------------------------------------


@app.command()
def train(
    demos: Annotated[Path, typer.Option(help="Demo file: the augmented one with --sgda, the original without.")] = Path(
        "data/demos_aug.parquet"),
    out: Annotated[Path, typer.Option(help="Run folder to write (policy.pt, disc.pt, metrics, curves).")] = Path(
        "data/model"),
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    algo: Annotated[str | None, flag("train.algo")] = None,
    sgda: Annotated[bool | None, flag("train.sgda", "--sgda/--no-sgda")] = None,
    sad: Annotated[bool | None, flag("train.sad", "--sad/--no-sad")] = None,
    n_demos: Annotated[int | None, flag("train.n_demos", "--n-demos")] = None,
    demo_unit: Annotated[str | None, flag("train.demo_unit")] = None,
    iterations: Annotated[int | None, flag("train.iterations")] = None,
    plateau_window: Annotated[int | None, flag("train.plateau_window")] = None,
    disc_steps: Annotated[int | None, flag("train.disc_steps")] = None,
    disc_batch: Annotated[int | None, flag("train.disc_batch")] = None,
    num_envs: Annotated[int | None, flag("train.num_envs")] = None,
    seed: Annotated[int | None, flag("train.seed")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue a killed run from its last checkpoint.")] = False,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Learn a reward and a policy from demonstrations: MA-GAIL or MA-AIRL with a MAPPO generator, with
    SGDA (augmented demos) and SAD (symmetry-aware discriminator). S-MA-AIRL is --sgda --sad."""
    from sgf_cli.config import TrainConfig
    from stages import train as stage

    p = _params(params, set_)
    cfg = p.section(TrainConfig, algo=algo, sgda=sgda, sad=sad, n_demos=n_demos, demo_unit=demo_unit,
                    iterations=iterations, plateau_window=plateau_window, disc_steps=disc_steps,
                    disc_batch=disc_batch, num_envs=num_envs, seed=seed)
    expect = _task_cfg(p, task, n_agents) if task is not None or n_agents is not None else None
    stage.run(expect, cfg, demos, out, resume=resume, force=force)


@app.command()
def retrain(
    reward: Annotated[Path, typer.Option(help="A `sgf train` run folder: its learned reward (disc.pt), "
                                         "frozen.")] = Path("data/model"),
    out: Annotated[Path, typer.Option(help="Run folder to write (policy.pt, disc.pt, train.json, metrics).")] = Path(
        "data/retrain"),
    n_agents: Annotated[int | None, typer.Option(help="Train at this N instead of the reward's (a reward on the "
                                                 "observation with one shared network only).")] = None,
    iterations: Annotated[int | None, flag("train.iterations")] = None,
    seed: Annotated[int | None, flag("train.seed")] = None,
    reward_form: Annotated[str | None, flag("train.retrain_reward")] = None,
    snapshot: Annotated[int | None, flag("train.retrain_snapshot")] = None,
    restarts: Annotated[int | None, flag("train.retrain_restarts")] = None,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Train a fresh MAPPO policy on the frozen reward a `sgf train` run learned (no discriminator update, no
    demonstration) with the train section's generator keys; `sgf evaluate --model OUT` scores it on the true
    reward. What IRL gives that imitation does not: a reward that teaches from scratch."""
    from sgf_cli.config import TrainConfig
    from stages import retrain as stage

    cfg = _params(params, set_).section(TrainConfig, iterations=iterations, seed=seed, retrain_reward=reward_form,
                                        retrain_snapshot=snapshot, retrain_restarts=restarts)
    stage.run(cfg, reward, out, n_agents=n_agents, force=force)


@app.command()
def evaluate(
    model: Annotated[Path, typer.Option(help="A run folder of sgf train.")] = Path("data/model"),
    out: Annotated[Path, typer.Option(help="Folder for metrics.json and the figures.")] = Path("data/eval"),
    episodes: Annotated[int | None, flag("evaluate.episodes")] = None,
    seed: Annotated[int | None, flag("evaluate.seed")] = None,
    expert: Annotated[str | None, flag("evaluate.expert")] = None,
    clip: Annotated[bool | None, flag("evaluate.clip", "--clip/--no-clip")] = None,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """True return of a learned policy beside the expert and a random policy, the normalised score, and how
    well the learned reward explains the true one (correlations, reward landscape), and a clip to watch."""
    from sgf_cli.config import EvaluateConfig
    from stages import evaluate as stage

    cfg = _params(params, set_).section(EvaluateConfig, episodes=episodes, seed=seed, expert=expert, clip=clip)
    stage.run(None, cfg, model, out, force=force)


# --- export and deploy to robots, the stand-in fleet, recording demos on robots -------------------

FleetUrlOpt = Annotated[str | None, flag("deploy.url", "--url", more="; given alone it selects the rosbridge backend")]
BackendOpt = Annotated[str | None, flag("deploy.backend", "--backend")]
RobotsOpt = Annotated[int | None, flag("deploy.robots", "--robots")]
FleetCfgOpt = Annotated[str | None, flag("deploy.config", "--config")]
FaultOpt = Annotated[list[str] | None, typer.Option(
    "--fault", help="Inject a fault, KIND[:ROBOT][@START[-END]] with KIND freeze | drop | nan | yaw-flip | jump | "
    "socket-loss, times in s since the first command (repeatable).")]


def _deploy_cfg(p: Params, **flags):
    from sgf_cli.config import DeployConfig

    if flags.get("url") is not None and flags.get("backend") is None:
        flags["backend"] = "rosbridge"  # an explicit URL means a bridge, whatever params.yaml's backend says
    return p.section(DeployConfig, **flags)


@app.command()
def export(
    policy: Annotated[str, typer.Option(help="A trained policy: a folder with policy.pt, or the file.")] = (
        "data/expert"),
    out: Annotated[Path, typer.Option(help="Folder to write policy.onnx and policy.json.")] = Path("data/export"),
    pairs: Annotated[int | None, flag("export.pairs")] = None,
    seed: Annotated[int | None, flag("export.seed")] = None,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """policy.pt -> policy.onnx (embedded weights, dynamic batch and agent axes, raw observations in, mean
    actions out) + policy.json (layouts, normalisation, action box, dynamics, roles, arena, sha256 of both
    files, task, recorded input/output pairs), checked with onnxruntime before writing."""
    from sgf_cli.config import ExportConfig
    from stages import export as stage

    cfg = _params(params, set_).section(ExportConfig, pairs=pairs, seed=seed)
    stage.run(cfg, policy, out, force=force)


deploy_app = Typer(help="Run a policy on a fleet (`sgf deploy`), or check the fleet first (`sgf deploy "
                         "check`).", invoke_without_command=True, context_settings=HELP)
app.add_typer(deploy_app, name="deploy")


@deploy_app.callback()
def deploy(
    ctx: typer.Context,
    policy: Annotated[str, typer.Option(help="An exported policy folder (policy.onnx + policy.json from sgf "
                                        "export), 'scripted' (the task's law, to bring a fleet up before any "
                                        "training) or 'random'.")] = "scripted",
    out: Annotated[Path, typer.Option(help="Folder for run.parquet (poses, observations, actions, commands, "
                                      "timing) and metrics.json (cumulative distance).")] = Path("data/deploy"),
    backend: BackendOpt = None,
    url: FleetUrlOpt = None,
    robots: RobotsOpt = None,
    config: FleetCfgOpt = None,
    duration: Annotated[float | None, flag("deploy.duration")] = None,
    rate: Annotated[float | None, flag("deploy.rate")] = None,
    arm: Annotated[bool | None, flag("deploy.arm", "--arm/--no-arm")] = None,
    heading_test: Annotated[bool | None, flag("deploy.heading_test", "--heading-test/--no-heading-test")] = None,
    seed: Annotated[int | None, flag("deploy.seed")] = None,
    fault: FaultOpt = None,
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Deploy: poses -> sim-frame state -> observe -> ONNX policy -> point-mass integrator -> safety filter
    (speed and turn-rate clamps, geofence, separation, stale-pose watchdog, e-stop) -> kinematic map ->
    geometry_msgs/Twist per robot at a fixed rate. Preflight first (recorded pairs, fresh poses inside the
    arena, heading test); zero commands to every robot on every exit. Exit 3 when the safety layer stopped the
    run (2: bad input)."""
    if ctx.invoked_subcommand is not None:
        return
    from stages import deploy as stage

    p = _params(params, set_)
    cfg = _deploy_cfg(p, backend=backend, url=url, robots=robots, config=config, duration=duration, rate=rate,
                      arm=arm, heading_test=heading_test, seed=seed)
    # An export says which task, N and roles it plays; params.yaml's task only for the built-in policies.
    named = task is not None or n_agents is not None or policy in stage.BUILTIN
    stage.run(_task_cfg(p, task, n_agents) if named else None, cfg, policy, out, fault, force=force)


@deploy_app.command("check")
def deploy_check(
    backend: BackendOpt = None,
    url: FleetUrlOpt = None,
    robots: RobotsOpt = None,
    config: FleetCfgOpt = None,
    listen: Annotated[float, typer.Option(help="Seconds to listen to the pose streams.")] = 2.0,
    arm: Annotated[bool | None, typer.Option(
        "--arm/--no-arm", help="Also nudge each robot forward, one at a time: heading (a yaw flipped by pi), "
        "crossed topics, command-to-pose latency.")] = None,
    out: Annotated[Path | None, typer.Option(help="Also write the report as JSON here.")] = None,
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Preflight a fleet: pose topics live and their rates, pose age and jitter, poses plausible (finite,
    planar, inside the arena, no jumps), topics known to rosapi, and with --arm each robot's heading and
    command-to-pose latency. Exit 2 naming every problem."""
    from stages import deploy as stage

    p = _params(params, set_)
    cfg = _deploy_cfg(p, backend=backend, url=url, robots=robots, config=config, arm=arm)
    stage.run_check(_task_cfg(p, task, n_agents), cfg, listen, out)


@app.command()
def standin(
    robots: Annotated[int, typer.Option(help="N Limos on the default topics (0: the task's agents, +1 prey for "
                                        "pursuit).")] = 0,
    config: Annotated[str, typer.Option(help="Fleet YAML or 'limo5' instead of --robots.")] = "",
    host: Annotated[str, typer.Option(help="Address to bind.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port; 0 picks a free one. The bound port is printed alone on the "
                                      "first line of stdout.")] = 9090,
    seed: Annotated[int, typer.Option(help="Start poses and noise.")] = 0,
    mocap_rate: Annotated[float, typer.Option(help="Pose messages per robot per second.")] = 50.0,
    noise: Annotated[float, typer.Option(help="Mocap position noise (std), m.")] = 0.001,
    pose_latency: Annotated[float, typer.Option(help="Mocap latency, s.")] = 0.01,
    cmd_latency: Annotated[float, typer.Option(help="Latency from a command's arrival to the wheels, s.")] = 0.02,
    drive: Annotated[str | None, typer.Option(
        help="differential | mecanum for every robot (default: the config's).")] = None,
    fault: FaultOpt = None,
    log: Annotated[Path | None, typer.Option(help="Write the ground truth (commands received, collisions, arena "
                                             "exits, true trajectory) here as JSON on exit.")] = None,
    duration: Annotated[float, typer.Option(help="Stop after this many seconds (0: run until SIGTERM/Ctrl-C).")] = 0.0,
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """A stand-in fleet: a rosbridge v2 server (advertise, publish, subscribe, unsubscribe, two rosapi
    services) simulating Limo bases (differential or mecanum, last command latched, 1 m/s saturation) and
    PoseStamped mocap streams with noise and latency; for pursuit the prey runs the task's evader rule.
    Faults on request; the ground truth goes to --log on exit (SIGTERM-safe)."""
    from sgf_cli.deploy.simulator import SimParams
    from stages import standin as stage

    sim = SimParams(noise_pos=noise, pose_latency=pose_latency, cmd_latency=cmd_latency)
    stage.run(_task_cfg(_params(params, set_), task, n_agents), robots, config, host, port, seed, mocap_rate, fault,
              log, duration, drive, sim)


@app.command()
def record(
    out: Annotated[Path, typer.Option(help="Demo file to write (Parquet, design: Demo files).")] = Path(
        "data/recorded.parquet"),
    duration: Annotated[float, typer.Option(help="Seconds to record (Ctrl-C or SIGTERM stops early and still "
                                            "writes).")] = 30.0,
    smooth: Annotated[float, typer.Option(help="Gaussian time constant smoothing the mocap stream, s (0: none).")] = (
        0.05),
    url: FleetUrlOpt = None,
    robots: RobotsOpt = None,
    config: FleetCfgOpt = None,
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Record a run on robots (poses, and the commands someone else sends on the same topics, e.g. a human
    teleoperating) as demonstrations: states from the poses in the sim frame, actions recovered by inverting
    the task's point-mass dynamics, the commands kept as an extra column; metadata marks it as recorded."""
    from stages import record as stage

    p = _params(params, set_)
    cfg = _deploy_cfg(p, backend="rosbridge", url=url, robots=robots, config=config)
    stage.run(_task_cfg(p, task, n_agents), cfg, duration, out, smooth)


@bench_app.command("deploy")
def bench_deploy(
    robots: Annotated[int, typer.Option(help="Rendezvous robots.")] = 20,
    rate: Annotated[float, typer.Option(help="Command rate, Hz.")] = 20.0,
    seconds: Annotated[float, typer.Option(help="Seconds of loop to time (virtual time on the sim backend).")] = 10.0,
    policy: Annotated[str, typer.Option(help="mlp (an untrained 2x64 actor on onnxruntime) | scripted | an export "
                                        "folder.")] = "mlp",
    backend: Annotated[str, typer.Option(help="sim (in-process) | standin (spawns sgf standin, publishes over "
                                         "roslibpy in real time).")] = "sim",
    out: Annotated[Path | None, typer.Option(help="Also write the table as JSON here.")] = None,
) -> None:
    """Per-tick cost of the deploy loop (sense, observe, ONNX policy, safety filter + kinematic map,
    publish) against the command period."""
    from stages import bench as stage

    stage.run_deploy(robots, rate, seconds, policy, backend, out)


# --- the grid: one cell, a sweep of them, the report, the study ------------------------------------


@app.command()
def cell(
    task: Annotated[str, typer.Option(help="rendezvous | pursuit | vicsek.")],
    n_agents: Annotated[int, typer.Option("--n-agents", help="Number of agents N.")],
    demos: Annotated[int, typer.Option(help="M, demonstrations to train on (train.demo_unit).")],
    algo: Annotated[str, typer.Option(help="ma-gail | ma-airl | bc (behaviour cloning, the reference).")],
    variant: Annotated[str, typer.Option(
        help="none (no symmetry) | normal (SGDA only) | sad (SGDA + SAD; not for bc).")],
    seed: Annotated[int, typer.Option(help="Training seed.")],
    root: Annotated[str, typer.Option(help="Grid root: reads ROOT/teams/TASK-nN/, writes ROOT/cells/ID/.")] = (
        "data/grid"),
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """One grid cell: train on its team's demos (augmented for normal/sad) with the train section's budget,
    evaluate with the evaluate section's, write ROOT/cells/ID/{model,eval,metrics.json} (metrics.json last).
    dvc.yaml's grid stages run this; `sgf sweep` runs the same code."""
    from stages import cell as stage
    from stages.grid import make_cell

    stage.run(make_cell(root, task, n_agents, demos, algo, variant, seed), _params(params, set_))


@app.command()
def sweep(
    backend: Annotated[str | None, flag("sweep.backend")] = None,
    address: Annotated[str | None, flag("sweep.address")] = None,
    jobs: Annotated[int | None, flag("sweep.jobs", "-j", "--jobs")] = None,
    threads: Annotated[int | None, flag("sweep.threads")] = None,
    paper: Annotated[bool, typer.Option(
        "--paper", help="Add the paper's full grid (sets paper.extent to \\[full]).")] = False,
    study: Annotated[bool, typer.Option(
        "--study", help="Run only the sample-efficiency study's cells (the study section, under study.root).")] = False,
    match: Annotated[str | None, typer.Option(help="Only cells whose id contains this text, e.g. 'ma-airl-sad'.")] = (
        None),
    force: Annotated[bool, typer.Option("--force", help="Redo complete cells too.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="List what would run, run nothing.")] = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Run the grid's teams (expert, demos, augmented demos) and cells in parallel, writing exactly what
    dvc.yaml's grid stages write. A failing job is reported with its error and the others go on; a rerun
    skips complete cells and redoes half-written or stale ones. Exits 1 if any job failed."""
    from sgf_cli.config import SweepConfig
    from stages import sweep as stage

    p = _params(params, [*(set_ or []), *(["paper.extent=[full]"] if paper else [])])
    cfg = p.section(SweepConfig, backend=backend, address=address, jobs=jobs, threads=threads)
    cells = None
    if study:
        from stages import study as study_stage

        cells = study_stage.cells(p)
    result = stage.run(p, cfg, match=(lambda i: match in i) if match else None, force=force, dry_run=dry_run,
                       cells=cells)
    if result.failed:
        raise typer.Exit(1)


@app.command()
def report(
    inputs: Annotated[list[Path] | None, typer.Argument(
        help="Folders (searched for metrics.json) or metrics files: grid cells and deploy runs.")] = None,
    out: Annotated[Path, typer.Option(help="Folder to write report.md, the tables, main_figure.png, "
                                      "report.json.")] = Path("data/report"),
    paper_csv: Annotated[str | None, flag("report.paper", "--paper")] = None,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """The paper's results from the grid's metrics: return against demos (main figure, PNG), the SAD
    ablation, the agent-count and real-robot tables, as Markdown. Each cell: our mean ± std over seeds, the
    paper's value, and whether the paper's direction holds: only at p < 0.05 by a one-sided Mann-Whitney test,
    Holm-corrected over all the report's comparisons, else 'not shown' with the effect and its 95% CI."""
    from sgf_cli.config import ReportConfig
    from stages import report as stage

    cfg = _params(params, set_).section(ReportConfig, paper=paper_csv)
    stage.run(cfg, inputs or stage.default_inputs(), out, force=force)


@app.command()
def study(
    inputs: Annotated[list[Path] | None, typer.Argument(
        help="Folders (searched for metrics.json) of the study's cells; default: study.root.")] = None,
    out: Annotated[Path, typer.Option(help="Folder for README.md, a page and a figure per task, "
                                      "study.json.")] = Path("docs/results/sample-efficiency"),
    choose_plateau: Annotated[bool, typer.Option(
        help="Write nothing; print how each plateau rule (train.plateau_window, plateau_tol) would have done on "
             "the cells' learning curves (validation seeds, full budget) and the one to use.")] = False,
    max_loss: Annotated[float, typer.Option(help="With --choose-plateau: the most normalised score a rule may "
                                            "lose on any curve.")] = 0.02,
    force: ForceOpt = False,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """The sample-efficiency study's report: per task the normalised score against M (IQM and 95% CI over
    seeds, log axis), demos to 90% of the expert, the symmetry multiplier, the reward recovery, and the
    claims tested at the confirmatory M (one-sided Mann-Whitney, Holm over every claim the study's grid
    declares, those not yet run counted at p = 1). Run the cells with `sgf sweep --study`. Cells of one task
    scored against different experts (a team rebuilt on another CPU kind) are refused, by name."""
    from sgf_cli.config import StudyConfig
    from stages import study as stage

    cfg = _params(params, set_).section(StudyConfig)
    if choose_plateau:
        if not inputs:  # study.root holds the test seeds, on which nothing may be chosen
            raise SgfError("study --choose-plateau: name the folder of the validation seeds' cells (e.g. "
                           "docs/results/study-pilot), not the study's own")
        typer.echo(stage.plateau_rules(inputs, max_loss))
        return
    stage.run(cfg, inputs or [Path(cfg.root)], out, force=force)


def main() -> None:
    # One intra-op thread unless asked otherwise: the tensors are small, and on a busy 2-core machine a
    # second thread waiting for a core made training up to 10x slower (measured: 1.2 s vs 12 s a round).
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        app()
    except SafetyStop as e:
        _fail(f"error: {e}", 3)
    except SgfError as e:
        _fail(f"error: {e}", 2)
    except Interrupted as e:
        _fail(str(e), 130)
    except KeyboardInterrupt:
        _fail("interrupted", 130)
    finally:
        logs.shutdown()


def _fail(message: str, code: int) -> None:
    """The one line on stderr whatever -q says (and in --log-file's file), then the exit code."""
    typer.echo(message, err=True)
    logs.exit_log.error(message)
    sys.exit(code)


if __name__ == "__main__":
    main()
