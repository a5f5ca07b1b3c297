"""`sgf train`: learn a reward and a policy from demonstrations (MA-GAIL / MA-AIRL, SGDA, SAD).

The run works in DIR.partial (checkpoints every few rounds, so a killed run resumes with --resume)
and becomes DIR only when complete: a failed run never clobbers an earlier DIR.

DIR: policy.pt (the generator's policy, the format every stage reads), disc.pt (the discriminator),
train.json (what was trained on what), metrics.json and scores.json (its numbers alone, for DVC),
learning_curve.png, dvclive/.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import typer

from sgf_cli import __version__, methods
from sgf_cli.config import TaskConfig, TrainConfig, make_task, mappo_config, torch_device
from sgf_cli.data import file_sha256, read_demos, read_meta
from sgf_cli.errors import Interrupted, SgfError
from sgf_cli.irl.batch import TransitionBatch
from sgf_cli.irl.discriminator import DiscriminatorSpec, disc_payload
from sgf_cli.irl.plateau import Plateau
from sgf_cli.irl.retrain import REWARD_FORMS
from sgf_cli.irl.trainer import AdversarialConfig, AdversarialTrainer
from sgf_cli.logs import progress
from sgf_cli.marl.bc import BcConfig, behaviour_clone
from sgf_cli.marl.mappo import MappoConfig
from sgf_cli.marl.policy import GaussianActor, read_torch_file, save_policy, write_torch_file
from stages.io import atomic_dir, atomic_file, claim, partial_dir, replace_dir, write_metrics
from stages.runs import CHECKPOINT, REWARD, check_resumable, checkpoint_to_resume, snapshot
from stages.tracking import Tracker, curve, final_return, plot_curves

# Keys a resumed run may change (the rest shape the result, so a change is refused, as in train-expert).
RESUMABLE = {"iterations", "checkpoint_every", "plateau_window", "plateau_tol", "device", "retrain_reward",
             "reward_snapshots", "retrain_snapshot", "retrain_restarts", "retrain_probe"}


def variant_of(cfg: TrainConfig) -> str:
    return methods.variant_of(cfg.sgda, cfg.sad)


def _check(cfg: TrainConfig) -> None:
    """What the keys' ranges (sgf_cli.config) cannot say alone."""
    if cfg.algo == "bc" and cfg.sad:
        raise SgfError("train.sad: bc has no discriminator for SAD to act on (pass --no-sad; --sgda clones the "
                       "augmented demos)")
    if cfg.retrain_reward not in REWARD_FORMS:
        raise SgfError(f"train.retrain_reward: expected one of {', '.join(REWARD_FORMS)}, got {cfg.retrain_reward!r}")
    outside = [r for r in cfg.reward_snapshots if not 1 <= r <= cfg.iterations]
    if outside:
        raise SgfError(f"train.reward_snapshots: rounds must lie in 1..train.iterations ({cfg.iterations}), got "
                       f"{outside}")


def expert_batch(task, demos_path: Path, cfg: TrainConfig) -> tuple[TransitionBatch, dict[str, Any]]:
    """The first M demonstrations (with SGDA, all images of each) as discriminator samples."""
    meta = read_meta(demos_path, task, augmented=None)
    if cfg.sgda and not meta.augmented:
        raise SgfError(f"demos: {demos_path} is not augmented, but train.sgda is on (run `sgf augment` first, "
                       "or pass --no-sgda)")
    if not cfg.sgda and meta.augmented:
        raise SgfError(f"demos: {demos_path} is augmented, but train.sgda is off (pass the original file, or --sgda)")
    sel = {"transitions": cfg.n_demos} if cfg.demo_unit == "transitions" else {"episodes": cfg.n_demos}
    d = read_demos(demos_path, task, augmented=cfg.sgda, **sel)
    batch = TransitionBatch.from_demos(d, task)
    info = {"path": str(demos_path), "sha256": file_sha256(demos_path), "rows": len(d),
            "source_transitions": len(d) // meta.images, "images": meta.images, "producer": meta.producer,
            "augmented": meta.augmented}
    return batch, info


def plateau(cfg: TrainConfig) -> Plateau:
    try:
        return Plateau(cfg.plateau_window, cfg.plateau_tol)
    except ValueError as e:
        raise SgfError(f"train.{e}") from None


@dataclass(frozen=True)
class Settings:
    """A train section checked once, as the library's configs: train, retrain and bench read it."""

    mappo: MappoConfig
    adv: AdversarialConfig | None  # None: bc, which has no discriminator
    bc: BcConfig | None  # bc, or the BC warm start
    stop: Plateau
    device: Any  # torch.device


def settings(cfg: TrainConfig) -> Settings:
    """Every check of the train section, one-line errors naming the key, before any work."""
    _check(cfg)
    stop = plateau(cfg)
    device = torch_device("train.device", cfg.device)
    bc = _bc(cfg) if cfg.algo == "bc" or cfg.bc_warm_start else None
    mappo, adv = _configs(cfg)
    return Settings(mappo, adv, bc, stop, device)


def _configs(cfg: TrainConfig) -> tuple[MappoConfig, AdversarialConfig | None]:
    """The library's configs of a run (bc has no discriminator); their own range checks become one-line
    errors naming the key."""
    mappo = mappo_config(cfg)
    if cfg.algo == "bc":
        return mappo, None
    try:
        spec = DiscriminatorSpec(algo=cfg.algo, hidden=(cfg.disc_hidden, cfg.disc_hidden), shared=cfg.shared_disc,
                                 inputs=cfg.disc_input, gail_reward=cfg.gail_reward, state_only=cfg.state_only,
                                 gamma=mappo.gamma)
        adv = AdversarialConfig(disc=spec, sad=cfg.sad, disc_steps=cfg.disc_steps, disc_batch=cfg.disc_batch,
                                disc_lr=cfg.disc_lr)
    except ValueError as e:
        raise SgfError(f"train.{e}") from None
    return mappo, adv


def run(task_cfg: TaskConfig | None, cfg: TrainConfig, demos: str | Path, out: str | Path, resume: bool = False,
        force: bool = False) -> dict:
    """task_cfg: the task the demos must be of (None: the one their metadata names). force: replace an --out
    folder sgf did not write."""
    s = settings(cfg)
    demos, out = Path(demos), Path(out)
    task = make_task(task_cfg) if task_cfg is not None else read_meta(demos).make_task()  # the file says what it is
    with claim(out, (demos,), force=force):
        if s.adv is None:
            return _clone(task, cfg, s, demos, out, force)
        return _train(task, cfg, s, demos, out, resume, force)


def _bc(cfg: TrainConfig) -> BcConfig:
    try:
        return BcConfig(cfg.bc_steps, cfg.bc_batch, cfg.bc_lr)
    except ValueError as e:
        raise SgfError(f"train.{e}") from None


def _clone(task, cfg: TrainConfig, s: Settings, demos: Path, out: Path, force: bool) -> dict:
    """Behaviour cloning: the policy file a run folder holds, no discriminator (it learns no reward)."""
    expert, demos_info = expert_batch(task, demos, cfg)
    gen = torch.Generator().manual_seed(cfg.seed)
    actor = GaussianActor(task.obs_dim, task.act_dim, s.mappo.hidden, s.mappo.log_std_init, gen)
    t0 = time.perf_counter()
    assert s.bc is not None  # settings() makes it for bc
    fit = behaviour_clone(actor, expert.obs, expert.action, s.bc, gen)
    identity = _identity(task, cfg)
    summary = {**identity, "rounds": 0, "rounds_used": 0, "stopped_by": "budget", "seconds": time.perf_counter() - t0,
               **fit}
    meta = {"sgf_version": __version__, "stage": "train", **identity, "demos_sha256": demos_info["sha256"]}
    with atomic_dir(out, force=force) as tmp:
        save_policy(tmp / "policy.pt", actor, task, meta)
        _write_info(tmp, task, cfg, identity, demos_info)
        write_metrics(tmp, summary)
    typer.echo(f"wrote {out}: behaviour cloning on {demos_info['rows']} demo rows in {summary['seconds']:.1f} s, "
               f"fit MSE {fit['bc_mse']:.4f}")
    return summary


def _identity(task, cfg: TrainConfig) -> dict:
    return {"task": task.name, "n_agents": task.n_agents, "algo": cfg.algo, "variant": variant_of(cfg),
            "demos": cfg.n_demos, "demo_unit": cfg.demo_unit, "seed": cfg.seed}


def _write_info(folder: Path, task, cfg: TrainConfig, identity: dict, demos_info: dict) -> None:
    """train.json: what was trained on what (evaluate reads the expert from it)."""
    expert_spec = demos_info["producer"].get("expert", "scripted")
    (folder / "train.json").write_text(json.dumps({**identity, "config": asdict(cfg), "task_params": {
        "name": task.name, **task.params()}, "demos_file": demos_info, "expert": expert_spec,
        "sgf_version": __version__}, indent=2, default=str) + "\n")


def _train(task, cfg: TrainConfig, s: Settings, demos: Path, out: Path, resume: bool, force: bool) -> dict:
    expert, demos_info = expert_batch(task, demos, cfg)
    work = partial_dir(out)
    identity = _identity(task, cfg)
    assert s.adv is not None
    trainer = AdversarialTrainer(task, expert, s.mappo, s.adv, seed=cfg.seed, device=s.device)
    ckpt = work / CHECKPOINT
    if resume:
        ckpt = checkpoint_to_resume(out, work)
        state = read_torch_file(ckpt, "resume")
        if state.get("identity") != identity:
            raise SgfError(f"resume: {ckpt} belongs to another run ({state.get('identity')}), not {identity}")
        _check_resumable(state, cfg, demos_info, ckpt)
        try:
            trainer.load_state_dict(state["trainer"])
        except (KeyError, ValueError, RuntimeError) as e:
            raise SgfError(f"resume: {ckpt} does not restore ({str(e).splitlines()[0][:120]})") from None
    else:
        shutil.rmtree(work, ignore_errors=True)
        if s.bc is not None:  # the warm start, on its own stream: the generator's and discriminator's are untouched
            behaviour_clone(trainer.mappo.actor, expert.obs, expert.action, s.bc,
                            torch.Generator().manual_seed(cfg.seed + 31))
    work.mkdir(parents=True, exist_ok=True)
    tracker = Tracker.from_history(work / "dvclive", trainer.history)
    t0 = time.perf_counter()
    steps_done = 0
    bar = progress(total=cfg.iterations, initial=trainer.round, desc=f"train {cfg.algo} {variant_of(cfg)}",
                   unit="round", leave=False)
    converged = s.stop.reached([h["episode_return"] for h in trainer.history])  # a resumed run may be there already
    try:
        while trainer.round < cfg.iterations and not converged:
            try:
                stats = trainer.train_round()
            except FloatingPointError as e:
                raise SgfError(f"train: {e} (lower train.disc_lr or train.lr)") from None
            steps_done += cfg.num_envs * cfg.rollout_steps
            # the run's rate so far, not the round's
            stats["agent_steps_per_s"] = steps_done * task.n_agents / max(time.perf_counter() - t0, 1e-9)
            tracker.log(stats)
            bar.update(1)
            bar.set_postfix(ret=f"{stats['episode_return']:.1f}", acc_e=f"{stats['disc_acc_expert']:.2f}",
                            acc_g=f"{stats['disc_acc_generated']:.2f}")
            converged = s.stop.reached([h["episode_return"] for h in trainer.history])
            if trainer.round in cfg.reward_snapshots:
                keep_snapshot(trainer, work)
            if trainer.round % cfg.checkpoint_every == 0 or trainer.round == cfg.iterations or converged:
                with atomic_file(ckpt) as tmp:
                    write_torch_file({"identity": identity, "config": asdict(cfg),
                                      "demos_sha256": demos_info["sha256"], "trainer": trainer.state_dict()}, tmp)
    except KeyboardInterrupt:
        done = trainer.round - trainer.round % cfg.checkpoint_every
        raise Interrupted(f"interrupted; `sgf train --resume` continues from {work} (its checkpoint at round "
                          f"{done})") from None
    finally:
        bar.close()
        tracker.close()
    seconds = time.perf_counter() - t0
    return _finish(task, cfg, trainer, work, out, identity, demos_info, seconds, force)


def keep_snapshot(trainer: AdversarialTrainer, work: Path) -> None:
    """The reward as it stands now: a frozen adversarial reward teaches a fresh policy only near where its
    generator was, so a reward from before the generator reached the expert may teach from further away."""
    folder = snapshot(work, trainer.round)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_file(folder / REWARD) as tmp:
        write_torch_file(disc_payload(trainer.disc), tmp)


def _check_resumable(state: dict, cfg: TrainConfig, demos_info: dict, ckpt: Path) -> None:
    """A resumed run continues the same training: the same demos and every key but the RESUMABLE ones."""
    saved = state.get("demos_sha256")
    if saved is not None and saved != demos_info["sha256"]:
        raise SgfError(f"resume: {demos_info['path']} changed since {ckpt} was written (sha256 "
                       f"{demos_info['sha256'][:12]}, the checkpoint's {saved[:12]})")
    check_resumable("train", state.get("config") or {}, asdict(cfg), RESUMABLE)


def _finish(task, cfg: TrainConfig, trainer: AdversarialTrainer, work: Path, out: Path, identity: dict,
            demos_info: dict, seconds: float, force: bool) -> dict:
    hist = trainer.history
    summary = {**identity, "rounds": trainer.round, "seconds": seconds, "rounds_used": trainer.round,
               "stopped_by": "plateau" if trainer.round < cfg.iterations else "budget",
               "final_true_return": final_return(hist, "episode_return"),
               "agent_steps_per_s": hist[-1]["agent_steps_per_s"] if hist and "agent_steps_per_s" in hist[-1]
               else math.nan, "disc_acc_expert": hist[-1]["disc_acc_expert"] if hist else math.nan,
               "disc_acc_generated": hist[-1]["disc_acc_generated"] if hist else math.nan}
    meta = {"sgf_version": __version__, "stage": "train", **identity, "demos_sha256": demos_info["sha256"]}
    save_policy(work / "policy.pt", trainer.mappo.actor, task, meta)
    write_torch_file(disc_payload(trainer.disc), work / REWARD)
    _write_info(work, task, cfg, identity, demos_info)
    write_metrics(work, summary)
    plot_curves(hist, work / "learning_curve.png", title=f"{cfg.algo} {variant_of(cfg)} M={cfg.n_demos}",
                panels=(("episode_return", "true return (logged, not trained on)"),
                        ("disc_acc_expert", "disc. accuracy: expert"), ("disc_acc_generated", "disc. accuracy: gen."),
                        ("disc_loss", "L"), ("disc_loss_sym", "L_S")))
    replace_dir(work, out, force=force)
    typer.echo(f"wrote {out}: {summary['rounds']} rounds in {summary['seconds']:.0f} s, true return (last rounds) "
               f"{summary['final_true_return']:.2f}, {summary['agent_steps_per_s']:.0f} agent-steps/s")
    return {**summary, "curve": curve(hist, "episode_return")}
