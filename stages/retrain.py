"""`sgf retrain`: a fresh policy trained on the frozen reward a `sgf train` run learned, scored on the true one.

The generator gets the train section's MAPPO keys and budget (train.iterations rounds of the same size),
so its score sits beside the adversarial policy's on equal terms. At another N only a reward that can read
it (`--set train.disc_input=obs --set train.shared_disc=true` at training) is accepted.

The reward is the run's final one, or with train.retrain_snapshot the one it kept after that round
(train.reward_snapshots): a reward from before the generator reached the expert still grades the
behaviour far from it.

Whether a fresh policy takes off on a frozen reward is also a matter of its seed, so train.retrain_restarts
starts several and keeps the one the reward it trains on (never the true one) ranks first after
train.retrain_probe rounds; with the plateau rule off, `--seed` of the start kept (restart_seed) remakes its
policy alone.

DIR: policy.pt, disc.pt (the reward it trained on), train.json (the source run's, with `retrained_from`),
so `sgf evaluate --model DIR` scores it like any run; metrics.json and learning_curve.png.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import typer

from sgf_cli import __version__
from sgf_cli.config import TrainConfig
from sgf_cli.data import file_sha256
from sgf_cli.envs import TaskParamError, get_task, task_from_params
from sgf_cli.errors import SgfError
from sgf_cli.irl.discriminator import disc_from_payload, disc_payload, spec_from_payload
from sgf_cli.irl.retrain import best_start, transfers_to
from sgf_cli.logs import progress
from sgf_cli.marl.policy import read_torch_file, save_policy, write_torch_file
from stages.evaluate import read_train_info
from stages.io import atomic_dir, claim, write_metrics
from stages.runs import REWARD, snapshot, snapshot_rounds
from stages.tracking import curve, final_return, plot_curves
from stages.train import Settings, settings


def run(cfg: TrainConfig, reward: str | Path, out: str | Path, n_agents: int | None = None,
        force: bool = False) -> dict:
    """reward: a `sgf train` run folder (its disc.pt and train.json). n_agents: score another N than the
    reward was trained at. force: replace an --out folder sgf did not write."""
    s = settings(cfg)
    reward = Path(reward)
    info = read_train_info(reward)
    disc_file = reward_file(reward, cfg.retrain_snapshot)
    payload = read_torch_file(disc_file, "reward")
    try:
        spec = spec_from_payload(payload)
        source = task_from_params(payload["task"])
    except (ValueError, KeyError, TypeError):
        raise SgfError(f"reward: {disc_file} is not an sgf discriminator file") from None
    target = source
    if n_agents is not None and n_agents != source.n_agents:
        try:
            target = get_task(source.name, **{**source.params(), "n_agents": n_agents})
        except TaskParamError as e:
            raise SgfError(f"n_agents: {e}") from None
    if cfg.retrain_reward == "shaped" and spec.algo != "ma-airl":
        raise SgfError(f"train.retrain_reward: shaped is AIRL's f = g + shaping; the reward in {reward} is "
                       f"{spec.algo}'s, which has no shaping term (use g or soft)")
    why = transfers_to(source, spec, target)
    if why is not None:
        raise SgfError(f"retrain: the reward in {reward} cannot score {target.name} N = {target.n_agents}: {why}")
    try:
        disc = disc_from_payload(payload, target)
    except (ValueError, RuntimeError, KeyError, TypeError) as e:
        raise SgfError(f"reward: {disc_file} does not load ({str(e).splitlines()[0]})") from None
    with claim(Path(out), (reward,), force=force):
        return _run(cfg, s, disc, target, reward, disc_file, info, Path(out), force)


def reward_file(run: Path, round_: int) -> Path:
    """The run's final reward, or (round_ > 0) the snapshot it kept after that round."""
    path = snapshot(run, round_) / REWARD if round_ else run / REWARD
    if round_ and not path.is_file():
        kept = ", ".join(map(str, snapshot_rounds(run))) or "none; train with train.reward_snapshots"
        raise SgfError(f"train.retrain_snapshot: {run} kept no reward at round {round_} (kept: {kept})")
    return path


def _run(cfg: TrainConfig, s: Settings, disc, task, reward: Path, disc_file: Path, info: dict, out: Path,
         force: bool) -> dict:
    seeds = [cfg.seed + k for k in range(cfg.retrain_restarts)]
    probe = min(cfg.retrain_probe, cfg.iterations)
    t0 = time.perf_counter()  # the adversarial run's plateau rule, on this run's own true return
    total = cfg.iterations + (len(seeds) - 1) * probe
    with progress(total=total, desc=f"retrain on {reward.name}", unit="round", leave=False) as bar:
        trainer, reward_fn, probes, kept = best_start(task, disc, s.mappo, seeds, probe, s.device,
                                                      cfg.retrain_reward, on_round=lambda: bar.update(1))
        while (trainer.iteration < cfg.iterations
               and not s.stop.reached([h["episode_return"] for h in trainer.history])):
            stats = trainer.train_iteration(reward_fn)
            bar.update(1)
            bar.set_postfix(ret=f"{stats['episode_return']:.1f}")
    seconds = time.perf_counter() - t0
    hist = trainer.history
    identity = {k: info.get(k) for k in ("algo", "variant", "demos", "demo_unit")}
    summary = {"task": task.name, "n_agents": task.n_agents, **identity, "seed": cfg.seed, "rounds": trainer.iteration,
               "seconds": seconds, "reward": cfg.retrain_reward,
               "final_true_return": final_return(hist, "episode_return"), "reward_from": str(reward),
               "reward_snapshot": cfg.retrain_snapshot,
               "reward_n_agents": disc_trained_n(info)}
    if probes:
        summary.update(restart_seeds=seeds, restart_learned_reward=probes, restart_seed=seeds[kept],
                       rounds_trained=trainer.iteration + (len(seeds) - 1) * probe)
    meta = {"sgf_version": __version__, "stage": "retrain", "retrained_from": str(reward),
            "reward_sha256": file_sha256(disc_file)}
    with atomic_dir(out, force=force) as tmp:
        save_policy(tmp / "policy.pt", trainer.actor, task, meta)
        write_torch_file(disc_payload(disc), tmp / REWARD)
        train_info = {**info, "n_agents": task.n_agents, "seed": cfg.seed, "task_params": {"name": task.name,
                      **task.params()}, "retrained_from": str(reward), "retrain_config": asdict(cfg),
                      "sgf_version": __version__, **({"restart_seed": summary["restart_seed"]} if probes else {})}
        if task.n_agents != disc_trained_n(info):
            train_info["expert"] = "scripted"  # the recorded expert plays the training N: the task's law scores it
        (tmp / "train.json").write_text(json.dumps(train_info, indent=2, default=str) + "\n")
        write_metrics(tmp, summary)
        plot_curves(hist, tmp / "learning_curve.png", title=f"retrained on the reward of {reward.name}",
                    panels=(("episode_return", "true return (logged, not trained on)"),
                            ("reward_mean", "learned reward per step")))
    typer.echo(f"wrote {out}: {trainer.iteration} rounds on the frozen reward of {reward} in {seconds:.0f} s, "
               f"true return (last rounds) {summary['final_true_return']:.2f}")
    return {**summary, "curve": curve(hist, "episode_return")}


def disc_trained_n(info: dict) -> int | None:
    n = info.get("n_agents")
    return int(n) if isinstance(n, int) else None

