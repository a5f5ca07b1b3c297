"""The `sgf` command line: one command per stage. It parses, then calls stages.<name>.run.

Every command reads params.yaml (--params) and takes --set section.key=value for any key; explicit
flags win over both. Errors print one line and exit non-zero.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from sgf_cli.errors import SgfError

app = typer.Typer(
    help="Symmetry-guided multi-agent inverse RL: train an expert, collect and augment demos, learn a "
    "reward and a policy, evaluate, export and deploy to robots.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks that print tables.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")

ParamsOpt = Annotated[Path | None, typer.Option("--params", help="params.yaml to read (default: ./params.yaml).")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Override any key: section.key=value (repeatable).")]
TaskOpt = Annotated[str | None, typer.Option("--task", help="rendezvous | pursuit | vicsek (task.name).")]
AgentsOpt = Annotated[int | None, typer.Option("--n-agents", help="Number of agents (task.n_agents).")]


def _params(path: Path | None) -> Path | None:
    if path is not None:
        return path
    default = Path("params.yaml")
    return default if default.is_file() else None


def _task_cfg(params: Path | None, sets: list[str] | None, task: str | None, n_agents: int | None):
    from sgf_cli.config import TaskConfig, load

    return load(TaskConfig, "task", _params(params), sets, name=task, n_agents=n_agents)


# --- foundations -------------------------------------------------------------------------------


@app.command()
def rollout(
    task: TaskOpt = None,
    n_agents: AgentsOpt = None,
    policy: Annotated[str, typer.Option(help="scripted | random, or a trained checkpoint.")] = "scripted",
    episodes: Annotated[int, typer.Option(help="Episodes to run.")] = 20,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    params: ParamsOpt = None,
    set_: SetOpt = None,
) -> None:
    """Run a policy on the true reward and print its return (a quick look at a task)."""
    from stages import rollout as stage

    stage.run(_task_cfg(params, set_, task, n_agents), policy=policy, episodes=episodes, seed=seed)


@bench_app.command("envs")
def bench_envs(
    tasks: Annotated[str, typer.Option(help="Comma-separated tasks.")] = "rendezvous,pursuit,vicsek",
    agents: Annotated[str, typer.Option(help="Comma-separated agent counts.")] = "5,10,20",
    batches: Annotated[str, typer.Option(help="Comma-separated batch sizes B.")] = "1,64,1024",
    seconds: Annotated[float, typer.Option(help="Time budget per measurement.")] = 1.0,
    out: Annotated[Path | None, typer.Option(help="Also write the table as CSV here.")] = None,
) -> None:
    """Agent-steps per second of the batched simulators, with and without a 2x64 MLP policy, beside a
    one-world-at-a-time numpy version of the same dynamics."""
    from stages import bench as stage

    stage.run_envs([t for t in tasks.split(",") if t], [int(x) for x in agents.split(",")],
                   [int(x) for x in batches.split(",")], seconds, out)


# --- later stages register below (one command each) --------------------------------------------


def main() -> None:
    try:
        app()
    except SgfError as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
