"""`sgf evaluate`: a learned policy's true return beside the expert's and a random policy's, the
normalised score, and how well the learned reward explains the true one.

OUT: metrics.json (the record: numbers, the run's identity and the expert's path), scores.json (its numbers
alone, what DVC declares as metrics), reward_landscape.png, returns.png, and with evaluate.clip clip.gif
(the learned policy beside the expert on the evaluation's first episode; see stages/render.py).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import torch
import typer

from sgf_cli.config import EvaluateConfig, TaskConfig, make_task
from sgf_cli.envs import Task, task_from_params
from sgf_cli.envs.rollout import Policy, random_policy, rollout
from sgf_cli.errors import SgfError
from sgf_cli.evaluation.figures import plot_landscape, plot_returns
from sgf_cli.evaluation.reward import Landscape, RewardRecovery, recover_reward
from sgf_cli.irl.discriminator import disc_from_payload
from sgf_cli.marl.mappo import actor_policy
from sgf_cli.marl.policy import load_policy_file, read_torch_file
from stages.io import atomic_dir, claim, write_metrics
from stages.policies import check_task, is_builtin, load_policy

if TYPE_CHECKING:
    from tqdm import tqdm


def run(task_cfg: TaskConfig | None, cfg: EvaluateConfig, model: str | Path, out: str | Path,
        force: bool = False) -> dict:
    """force: replace an --out folder sgf did not write."""
    model = Path(model)
    info = read_train_info(model)
    expert_spec = cfg.expert or info.get("expert") or "scripted"
    inputs = (model, expert_spec) if Path(expert_spec).exists() else (model,)  # --out must not hold the expert
    with claim(out, inputs, force=force):
        return _run(task_cfg, cfg, model, Path(out), force, info, expert_spec)


def read_train_info(model: Path) -> dict:
    """What a run folder's train.json says it was trained on (one-line errors for a folder that is not one)."""
    info_path = model / "train.json"
    if not info_path.is_file():
        raise SgfError(f"model: {model} is not a run folder of sgf train (no train.json)")
    try:
        info = json.loads(info_path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise SgfError(f"model: {info_path} is not JSON ({e})") from None
    if not isinstance(info, dict):
        raise SgfError(f"model: {info_path} is not a train.json (a {type(info).__name__}, not a mapping)")
    return info


def _check_recorded_expert(spec: str, info: dict, task) -> None:
    """The expert the score is normalised by must be the one that made the demos: its path is relative to
    where collect ran, and whatever sits there now scored 1.000 against itself."""
    from stages.collect import expert_hash

    want = (info.get("demos_file") or {}).get("producer", {}).get("expert_sha256")
    if want is None or is_builtin(spec, task):
        return
    try:
        have = expert_hash(spec, task)
    except (SgfError, OSError):
        raise SgfError(f"evaluate: the demos' expert {spec!r} is not there (run from the folder collect ran in, "
                       "or pass --expert)") from None
    if have != want:
        raise SgfError(f"evaluate: {spec} is not the expert that made the demos (sha256 {have[:12]}, recorded "
                       f"{want[:12]}); pass --expert to compare with another")


def _clip(path: Path, task, expert_spec: str, learned_pol, info: dict, cfg: EvaluateConfig) -> None:
    """A short GIF to watch (~2-3 CPU-s): the expert (freshly seeded, as for its rollout) beside the learned policy."""
    from sgf_cli.methods import method_label
    from stages.render import write_clip

    name = method_label(info["algo"], info.get("variant") or "none") if info.get("algo") else "learned"
    write_clip(path, task, {"expert": load_policy(expert_spec, task, seed=cfg.seed + 1), name: learned_pol}, cfg.seed,
               cfg.episodes)


def _run(task_cfg: TaskConfig | None, cfg: EvaluateConfig, model: Path, out: Path, force: bool, info: dict,
         expert_spec: str) -> dict:
    actor, task_params, _ = load_policy_file(model / "policy.pt")
    task = task_from_params(task_params)
    if task_cfg is not None:
        check_task(task_params, make_task(task_cfg), f"model: {model}")
    # Behaviour cloning learns no reward: its run has no discriminator, and no reward to recover.
    disc = None if info.get("algo") == "bc" else disc_from_payload(read_torch_file(model / "disc.pt", "model"), task)

    learned_pol = actor_policy(actor)
    if not cfg.expert:
        _check_recorded_expert(expert_spec, info, task)
    expert_pol = load_policy(expert_spec, task, seed=cfg.seed + 1)
    rand_pol = random_policy(task, torch.Generator().manual_seed(cfg.seed + 2))
    from sgf_cli.logs import progress

    bar = progress(total=5, desc=f"evaluate {model}", unit="phase", leave=False)  # on stderr, gone when done
    scores = _returns(task, {"learned": learned_pol, "expert": expert_pol, "random": rand_pol}, cfg, bar)
    bar.set_postfix_str("reward recovery")
    s2 = cfg.seed + 1000
    rec = recover_reward(disc, task, load_policy(expert_spec, task, seed=s2), rand_pol, learned_pol,
                         cfg.recovery_episodes, s2)
    metrics = _metrics(task, cfg, info, expert_spec, scores, rec)
    label = f"{info.get('algo')} {info.get('variant')} M={info.get('demos')}"
    bar.update(1)
    bar.set_postfix_str("figures" + (" and clip" if cfg.clip else ""))
    with atomic_dir(out, force=force) as tmp:
        write_metrics(tmp, metrics)
        _figures(tmp, task, scores, rec.landscape, label, cfg.episodes)
        if cfg.clip:
            _clip(tmp / "clip.gif", task, expert_spec, learned_pol, info, cfg)
    bar.update(1)
    bar.close()
    _echo(task, label, scores, metrics["normalized_score"], rec, out)
    return metrics


def _returns(task: Task, policies: dict[str, Policy], cfg: EvaluateConfig, bar: tqdm) -> dict[str, dict]:
    """Each policy's true-return summary over the same evaluation episodes, a phase of the bar each."""
    scores = {}
    for name, pol in policies.items():
        bar.set_postfix_str(f"{cfg.episodes} episodes of the {name} policy")
        scores[name] = rollout(task, pol, cfg.episodes, cfg.seed).summary()
        bar.update(1)
    return scores


def _normalized_score(scores: dict[str, dict]) -> float:
    """The learned policy's return on the scale random 0, expert 1 (NaN where the two do not differ)."""
    learned, expert, rand = (scores[k]["return_mean"] for k in ("learned", "expert", "random"))
    gap = expert - rand
    return (learned - rand) / gap if abs(gap) > 1e-9 else math.nan


def _metrics(task: Task, cfg: EvaluateConfig, info: dict, expert_spec: str, scores: dict[str, dict],
             rec: RewardRecovery) -> dict:
    learned, expert, rand = scores["learned"], scores["expert"], scores["random"]
    c_ex, c_ot, both = rec.expert, rec.other, rec.all
    metrics = {
        "task": task.name, "n_agents": task.n_agents, "algo": info.get("algo"), "variant": info.get("variant"),
        "demos": info.get("demos"), "demo_unit": info.get("demo_unit"), "seed": info.get("seed"),
        "policy": "retrained" if info.get("retrained_from") else "adversarial",
        "episodes": cfg.episodes, "eval_seed": cfg.seed, "expert": expert_spec,
        "return_mean": learned["return_mean"], "return_std": learned["return_std"],
        "expert_return": expert["return_mean"], "expert_return_std": expert["return_std"],
        "random_return": rand["return_mean"], "random_return_std": rand["return_std"],
        "normalized_score": _normalized_score(scores),
        "reward_pearson_expert": c_ex.pearson, "reward_spearman_expert": c_ex.spearman,
        "reward_pearson_other": c_ot.pearson, "reward_spearman_other": c_ot.spearman,
        "reward_pearson_all": both.pearson, "reward_spearman_all": both.spearman,
        # The learned reward per agent-step on each policy's transitions: a policy trained on it (sgf retrain)
        # that beats the expert here but not on the true return found a flaw in the reward; one below the
        # expert here too did not optimise it.
        **{f"learned_reward_{k}": v for k, v in rec.levels.items()},
    }
    if task.termination:  # e.g. capture_rate: the share of episodes that ended so
        term = task.termination
        metrics.update({f"{term}_rate": learned["terminated_rate"], f"expert_{term}_rate": expert["terminated_rate"],
                        f"random_{term}_rate": rand["terminated_rate"]})
    return metrics


def _figures(folder: Path, task: Task, scores: dict[str, dict], landscape: Landscape | None, label: str,
             episodes: int) -> None:
    if landscape is not None:
        plot_landscape(folder / "reward_landscape.png", landscape.axis, landscape.reward, landscape.expert_action,
                       landscape.state, task, f"learned reward of agent 0 ({label})")
    plot_returns(folder / "returns.png", scores, f"{task.name} N={task.n_agents}: true return over {episodes} episodes")


def _echo(task: Task, label: str, scores: dict[str, dict], score: float, rec: RewardRecovery, out: Path) -> None:
    learned, expert, rand = scores["learned"], scores["expert"], scores["random"]
    c_ex, c_ot = rec.expert, rec.other
    typer.echo(f"{task.name} N={task.n_agents} {label}: return {learned['return_mean']:.2f} ± "
               f"{learned['return_std']:.2f} (expert {expert['return_mean']:.2f}, random {rand['return_mean']:.2f}); "
               f"normalised score {score:.3f}; reward corr. expert {c_ex.pearson:.2f}/{c_ex.spearman:.2f}, "
               f"other {c_ot.pearson:.2f}/{c_ot.spearman:.2f} (Pearson/Spearman) -> {out}")
