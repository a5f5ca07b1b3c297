"""`sgf collect`: an expert's demonstrations to a Parquet demo file (design: Demo files)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from sgf_cli import __version__
from sgf_cli.config import CollectConfig, TaskConfig, make_task
from sgf_cli.data import collect, file_sha256, write_demos
from sgf_cli.envs import Task
from sgf_cli.logs import progress
from stages.io import atomic_file, claim
from stages.policies import is_builtin, load_policy, resolve


def expert_hash(spec: str, task: Task) -> str:
    """sha256 of the file the policy comes from (policy.pt or expert.json), or the built-in's name."""
    return spec if is_builtin(spec, task) else file_sha256(resolve(spec))


def run(task_cfg: TaskConfig, cfg: CollectConfig, out: str | Path) -> dict:
    task = make_task(task_cfg)
    inputs = () if is_builtin(cfg.expert, task) else (cfg.expert,)
    with claim(out, inputs, folder=False):
        return _run(task, cfg, Path(out))


def _run(task: Task, cfg: CollectConfig, out: Path) -> dict:
    # seed + 1 seeds the rule's noise (or sampling) as `sgf rollout` does, so the episodes are the ones it scores.
    policy = load_policy(cfg.expert, task, deterministic=cfg.deterministic, seed=cfg.seed + 1)
    producer = {"sgf_version": __version__, "stage": "collect", "expert": cfg.expert,
                "expert_sha256": expert_hash(cfg.expert, task), "deterministic": cfg.deterministic, "seed": cfg.seed}
    if not is_builtin(cfg.expert, task):
        producer["expert_file"] = resolve(cfg.expert).name  # policy.pt, or expert.json (a scripted rule)
    t0 = time.perf_counter()
    with progress(total=cfg.episodes, desc=f"collect {task.name} N={task.n_agents}", unit="ep", leave=False) as bar:
        demos, result = collect(task, policy, cfg.episodes, cfg.seed, producer, with_obs=cfg.with_obs,
                                num_envs=cfg.num_envs, progress=bar.update)
    with atomic_file(out) as tmp:
        write_demos(tmp, demos)
    res = result.summary()
    line = (f"wrote {out}: {cfg.episodes} episodes, {len(demos)} transitions of {task.name} N={task.n_agents} "
            f"by {cfg.expert}; return {res['return_mean']:.2f} ± {res['return_std']:.2f}")
    if task.termination:
        line += f", {task.termination} {100 * res['terminated_rate']:.0f}%"
    typer.echo(f"{line}; {time.perf_counter() - t0:.1f} s")
    return {**res, "rows": len(demos), "path": str(out)}
