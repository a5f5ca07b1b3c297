"""`sgf train-expert`: an expert for a task, trained with MAPPO on the true reward or scripted.

Outputs in DIR (written as a whole: a failed run leaves an earlier DIR untouched):
  policy.pt            the actor (sgf_cli.marl.policy format); or expert.json for a scripted expert
  checkpoint.pt        everything to resume or extend the run
  metrics.json         final evaluation beside the scripted and random policies
  scores.json          its numbers alone (what `dvc metrics show` reads; stages.io.scores)
  learning_curve.png   training return per iteration, with the scripted and random levels
  dvclive/             per-iteration metrics (return, losses, entropy, steps/s)
  config.json          the task and the train_expert parameters

While training, everything lives in DIR.partial, where a checkpoint is written atomically every
`checkpoint_every` iterations; a killed run leaves it there, and `--resume` continues from it
(or, without one, extends a finished DIR from DIR/checkpoint.pt). The last step swaps DIR.partial
into DIR.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import shutil
from pathlib import Path
from typing import Any

import torch
import typer

from sgf_cli import __version__
from sgf_cli.config import TaskConfig, TrainExpertConfig, make_task, mappo_config, torch_device
from sgf_cli.envs import Task
from sgf_cli.envs.rollout import Policy, random_policy, rollout, scripted_policy
from sgf_cli.errors import Interrupted, SgfError
from sgf_cli.logs import progress
from sgf_cli.marl import Mappo, MappoConfig
from sgf_cli.marl.policy import read_torch_file, save_policy, write_torch_file
from sgf_cli.marl.pretrain import ImitationConfig, imitate
from stages.io import atomic_dir, atomic_file, claim, partial_dir, replace_dir, write_json, write_metrics
from stages.policies import SCRIPTED_KIND
from stages.runs import CHECKPOINT, check_resumable, checkpoint_to_resume
from stages.tracking import Tracker

CHECKPOINT_FORMAT = "sgf-train-expert/1"
# Parameters that may change when a run is resumed: they do not alter what one iteration computes.
RESUMABLE = {"iterations", "checkpoint_every", "eval_episodes", "eval_seed", "expert", "device"}
logger = logging.getLogger(__name__)
CURVE_KEYS = ("episode_return", "policy_loss", "value_loss", "entropy", "action_std", "approx_kl", "clip_frac",
              "explained_variance", "capture_rate", "agent_steps_per_s", "env_steps_per_s")


def which_expert(cfg: TrainExpertConfig, task: Task) -> str:
    if cfg.expert == "auto":
        return "scripted" if task.expert_is_rule else "mappo"
    return cfg.expert


def warm_start_law(cfg: TrainExpertConfig, task: Task) -> str | None:
    """The law the actor imitates before MAPPO (None: a cold start)."""
    if cfg.warm_start == "none":
        return None
    law = task.teacher if cfg.warm_start == "auto" else cfg.warm_start
    if law not in task.laws():
        choices = ", ".join(["auto", "none", *task.laws()])
        raise SgfError(f"train_expert.warm_start: unknown {cfg.warm_start!r} for {task.name}; choose one of {choices}")
    return law


def run(task_cfg: TaskConfig, cfg: TrainExpertConfig, out: Path, resume: bool = False, force: bool = False
        ) -> dict[str, Any]:
    """force: replace an --out folder sgf did not write."""
    task = make_task(task_cfg)
    expert = which_expert(cfg, task)
    warm_start_law(cfg, task)
    torch_device("train_expert.device", cfg.device)
    if expert == "scripted" and resume:
        raise SgfError("resume: a scripted expert has nothing to resume")
    with claim(out, force=force) as out:
        if expert == "scripted":
            return _scripted(task, cfg, out, force)
        return _train(task, cfg, mappo_config(cfg), out, resume, force)


# -- scripted ------------------------------------------------------------------------------------


def _scripted(task: Task, cfg: TrainExpertConfig, out: Path, force: bool) -> dict[str, Any]:
    logger.info("%s N=%d: the expert is the task's scripted rule; evaluating it", task.name, task.n_agents)
    metrics = _metrics(task, cfg, None, expert="scripted")
    with atomic_dir(out, force=force) as tmp:
        write_json(tmp / "expert.json", {"kind": SCRIPTED_KIND, "task": {"name": task.name, **task.params()},
                                         "sgf_version": __version__})
        write_metrics(tmp, metrics)
        write_json(tmp / "config.json", _config_json(task, cfg))
    _echo_summary(task, metrics, out)
    return metrics


# -- MAPPO ---------------------------------------------------------------------------------------


def _train(task: Task, cfg: TrainExpertConfig, mcfg: MappoConfig, out: Path, resume: bool, force: bool
           ) -> dict[str, Any]:
    work = partial_dir(out)
    if resume:
        trainer, source, warm = _resume(task, cfg, mcfg, out, work)
        logger.info("resuming from %s at iteration %d", source, trainer.iteration)
    else:
        if work.exists():
            logger.info("discarding the unfinished run in %s (use --resume to continue one)", work)
            shutil.rmtree(work)
        trainer = Mappo(task, mcfg, seed=cfg.seed, device=torch_device("train_expert.device", cfg.device))
        warm = {}
        law = warm_start_law(cfg, task)
        if law is not None:
            warm = _warm_start(trainer, task, cfg, law)
    work.mkdir(parents=True, exist_ok=True)
    write_json(work / "config.json", _config_json(task, cfg))
    live = _live(work, trainer.history)
    try:
        _loop(trainer, cfg, work, live, warm)
        _save_checkpoint(trainer, cfg, work, warm)
        metrics = _metrics(task, cfg, trainer, expert="mappo")
        metrics["warm_start"] = {"kind": cfg.warm_start, **warm}
        save_meta = {"trainer": "mappo", "iteration": trainer.iteration, "env_steps": trainer.env_steps,
                     "seed": cfg.seed, "sgf_version": __version__, "eval": metrics["eval"]["mappo"]}
        with atomic_file(work / "policy.pt") as tmp:
            save_policy(tmp, trainer.actor, task, save_meta)
        write_metrics(work, metrics)
        _learning_curve(trainer.history, metrics, work / "learning_curve.png", task)
    finally:
        live.close()
    replace_dir(work, out, force=force)
    _echo_summary(task, metrics, out)
    return metrics


def _warm_start(trainer: Mappo, task: Task, cfg: TrainExpertConfig, law: str) -> dict[str, Any]:
    teacher = scripted_policy(task, torch.Generator().manual_seed(cfg.seed), law)
    worlds = max(1, round(cfg.warm_start_samples / (cfg.warm_start_steps * task.n_agents)))
    icfg = ImitationConfig(rounds=cfg.warm_start_rounds, num_envs=worlds, steps=cfg.warm_start_steps,
                           epochs=cfg.warm_start_epochs)
    with progress(total=icfg.rounds, desc=f"warm start: DAgger on the {law} law", unit="round",
                  dynamic_ncols=True) as bar:
        def tick(mse: float) -> None:
            bar.set_postfix({"mse": f"{mse:.3f}"}, refresh=False)
            bar.update(1)

        fit = imitate(trainer.actor, task, teacher, icfg, generator=trainer.generator, progress=tick)
    # What MAPPO starts from, scored as the final policy will be (so the fine-tuning's share is on record).
    start = rollout(task, trainer.policy(deterministic=True), cfg.eval_episodes, seed=cfg.eval_seed).summary()
    logger.info(f"warm start: the imitated actor scores {start['return_mean']:.2f}"
                + (f" ({task.termination} {100 * start['terminated_rate']:.0f}%)" if task.termination else ""))
    return {"law": law, **fit, "return_mean": start["return_mean"], "terminated_rate": start["terminated_rate"]}


def _resume(task: Task, cfg: TrainExpertConfig, mcfg: MappoConfig, out: Path,
            work: Path) -> tuple[Mappo, Path, dict]:
    source = checkpoint_to_resume(out, work)
    ckpt = read_torch_file(source, "resume")
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT or not isinstance(ckpt.get("trainer"),
                                                                                                dict):
        raise SgfError(f"resume: {source} is not an sgf train-expert checkpoint")
    saved_task = ckpt.get("task", {})
    mine = {"name": task.name, **task.params()}
    for key in sorted(set(saved_task) | set(mine)):
        if saved_task.get(key) != mine.get(key):
            raise SgfError(f"resume: task.{key} is {mine.get(key)!r}, the checkpoint's {saved_task.get(key)!r}")
    saved_cfg = {**dataclasses.asdict(TrainExpertConfig()), **ckpt.get("train_expert", {})}  # older: defaults
    check_resumable("train_expert", saved_cfg, dataclasses.asdict(cfg), RESUMABLE)
    try:
        trainer = Mappo.from_state_dict(task, ckpt["trainer"], torch_device("train_expert.device", cfg.device))
    except (KeyError, ValueError, RuntimeError, TypeError) as e:
        raise SgfError(f"resume: {source} does not restore ({str(e).splitlines()[0][:120]})") from None
    if dataclasses.asdict(trainer.cfg) != dataclasses.asdict(mcfg):
        raise SgfError(f"resume: {source} holds a trainer of another configuration")
    if trainer.iteration >= cfg.iterations:
        raise SgfError(f"resume: {source} is at iteration {trainer.iteration} already; ask for more "
                       f"--iterations than that")
    return trainer, source, dict(ckpt.get("warm_start") or {})


def _loop(trainer: Mappo, cfg: TrainExpertConfig, work: Path, live: Tracker, warm: dict) -> None:
    bar = progress(total=cfg.iterations, initial=trainer.iteration, desc=f"mappo {trainer.task.name}", unit="it",
                   dynamic_ncols=True)
    try:
        while trainer.iteration < cfg.iterations:
            stats = trainer.train_iteration()
            live.log(_curve_stats(stats))
            bar.update(1)
            bar.set_postfix({"return": f"{stats['episode_return']:.1f}",
                             "steps/s": f"{stats['agent_steps_per_s']:.0f}"}, refresh=False)
            if trainer.iteration % cfg.checkpoint_every == 0:
                _save_checkpoint(trainer, cfg, work, warm)
    except KeyboardInterrupt:
        done = trainer.iteration - trainer.iteration % cfg.checkpoint_every
        raise Interrupted(f"interrupted; `sgf train-expert --resume` continues from {work} (its checkpoint at "
                          f"iteration {done})") from None
    finally:
        bar.close()


def _save_checkpoint(trainer: Mappo, cfg: TrainExpertConfig, work: Path, warm: dict) -> None:
    """checkpoint.pt: {"format", "task", "train_expert": the config, "warm_start": its fit,
    "trainer": Mappo.state_dict()}."""
    with atomic_file(work / CHECKPOINT) as tmp:
        write_torch_file({"format": CHECKPOINT_FORMAT, "task": {"name": trainer.task.name, **trainer.task.params()},
                    "train_expert": dataclasses.asdict(cfg), "warm_start": dict(warm),
                    "trainer": trainer.state_dict()}, tmp)


# -- logging and figures -------------------------------------------------------------------------


def _live(work: Path, history: list[dict[str, float]]) -> Tracker:
    """A dvclive logger in work/dvclive, refilled from the checkpoint's history on resume."""
    return Tracker.from_history(work / "dvclive", [_curve_stats(h) for h in history])


def _curve_stats(stats: dict[str, float]) -> dict[str, float]:
    return {f"train/{key}": stats[key] for key in CURVE_KEYS if key in stats}


def _learning_curve(history: list[dict[str, float]], metrics: dict, path: Path, task: Task) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [h["env_steps"] for h in history]
    rets = [h["episode_return"] for h in history]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax.plot(steps, rets, label="MAPPO (training episodes)", color="C0")
    for i, name in enumerate([*task.laws(), "random"]):
        ax.axhline(metrics["eval"][name]["return_mean"], ls="--", color=f"C{i + 2}", label=f"{name} (eval)")
    ax.axhline(metrics["eval"]["mappo"]["return_mean"], ls=":", color="C0", label="MAPPO (eval, mean action)")
    if "return_mean" in metrics.get("warm_start", {}):
        ax.axhline(metrics["warm_start"]["return_mean"], ls=":", color="C1", label="warm start alone (eval)")
    ax.set_xlabel("env steps (all worlds)")
    ax.set_ylabel("episode return")
    ax.set_title(f"{task.name}, N = {task.n_agents}")
    ax.legend(fontsize=8)
    for key, color in (("policy_loss", "C0"), ("value_loss", "C1"), ("entropy", "C2")):
        ax2.plot(steps, [h[key] for h in history], label=key, color=color)
    ax2.set_xlabel("env steps (all worlds)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    with atomic_file(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


# -- evaluation ----------------------------------------------------------------------------------


def _metrics(task: Task, cfg: TrainExpertConfig, trainer: Mappo | None, expert: str) -> dict[str, Any]:
    gen = torch.Generator().manual_seed(cfg.eval_seed + 1)
    policies: dict[str, Policy] = {}
    if trainer is not None:
        policies["mappo"] = trainer.policy(deterministic=True)
    for law in task.laws():
        policies[law] = scripted_policy(task, gen, law)
    policies["random"] = random_policy(task, gen)
    ev = {name: rollout(task, pol, cfg.eval_episodes, seed=cfg.eval_seed).summary() for name, pol in policies.items()}
    if task.termination:
        for s in ev.values():
            s[f"{task.termination}_rate"] = s["terminated_rate"]
    best = ev.get("mappo", ev["scripted"])
    spread = ev["scripted"]["return_mean"] - ev["random"]["return_mean"]
    out: dict[str, Any] = {
        "task": task.name, "n_agents": task.n_agents, "expert": expert,
        "return_mean": best["return_mean"], "return_std": best["return_std"],
        "score_vs_scripted": (best["return_mean"] - ev["random"]["return_mean"]) / spread if spread else math.nan,
        "eval": ev, "eval_episodes": cfg.eval_episodes, "eval_seed": cfg.eval_seed,
    }
    if task.termination:
        out[f"{task.termination}_rate"] = best[f"{task.termination}_rate"]
    if trainer is not None:
        wall = sum(h.get("collect_s", 0.0) + h.get("reward_s", 0.0) + h.get("update_s", 0.0) for h in trainer.history)
        out.update(iterations=trainer.iteration, env_steps=trainer.env_steps, train_wall_s=wall,
                   env_steps_per_s=trainer.env_steps / wall if wall else math.nan,
                   agent_steps_per_s=trainer.env_steps * task.n_agents / wall if wall else math.nan)
    return out


def _config_json(task: Task, cfg: TrainExpertConfig) -> dict[str, Any]:
    return {"task": {"name": task.name, **task.params()}, "train_expert": dataclasses.asdict(cfg),
            "sgf_version": __version__}


def _echo_summary(task: Task, metrics: dict, out: Path) -> None:
    ev = metrics["eval"]
    parts = []
    for name, s in ev.items():
        part = f"{name} {s['return_mean']:.2f} ± {s['return_std']:.2f}"
        if task.termination:
            part += f" ({task.termination} {100 * s['terminated_rate']:.0f}%)"
        parts.append(part)
    typer.echo(f"{task.name} N={task.n_agents} over {metrics['eval_episodes']} episodes: " + "; ".join(parts))
    if "train_wall_s" in metrics:
        typer.echo(f"trained {metrics['iterations']} iterations, {metrics['env_steps']} env steps in "
                   f"{metrics['train_wall_s']:.0f} s ({metrics['agent_steps_per_s']:.0f} agent-steps/s); wrote {out}")
    else:
        typer.echo(f"wrote {out}")
