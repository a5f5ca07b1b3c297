"""Typed parameter models, one per params.yaml section, overridable from the command line.

Each key is declared once, with `param`: its default, its help (its flag's and its params.yaml comment) and its
range. Precedence, lowest first: the dataclass defaults, params.yaml, `--set section.key=value`, explicit
flags. The file and the --set overrides are read once, into a `Params` the CLI hands to the stages; an
unknown key or a value of the wrong type fails there, before any work, naming the key.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import yaml

from sgf_cli.errors import SgfError
from sgf_cli.methods import ADVERSARIAL, ALGOS, VARIANTS
from sgf_cli.task_names import TASK_NAMES


@dataclass(frozen=True)
class Range:
    """Where a key's value may lie: between bounds (closed unless open_*), or among choices."""

    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    open_hi: bool = False
    choices: tuple[str, ...] = ()

    def check(self, key: str, value: Any) -> None:
        if self.choices:
            if value not in self.choices:
                raise SgfError(f"{key}: expected {', '.join(self.choices[:-1])} or {self.choices[-1]}, got {value!r}")
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return  # a wrong type is build's to name
        below = self.lo is not None and (value <= self.lo if self.open_lo else value < self.lo)
        above = self.hi is not None and (value >= self.hi if self.open_hi else value > self.hi)
        if below or above:
            raise SgfError(f"{key}: must {self}, got {value}")

    def __str__(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f"lie in {'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}{')' if self.open_hi else ']'}"
        if self.lo is not None:
            if self.lo == 0:
                return "be positive" if self.open_lo else "not be negative"
            return f"be {'above' if self.open_lo else 'at least'} {self.lo:g}"
        return f"be {'below' if self.open_hi else 'at most'} {self.hi:g}"


def param(default: Any, help: str, *, at_least: float | None = None, above: float | None = None,
          at_most: float | None = None, below: float | None = None, choices: Sequence[str] = (),
          absent: Any = dataclasses.MISSING, merge: bool = False) -> Any:
    """A params key, declared once: its default, its help (params.yaml's comment and its flag's help; "" where
    the section's header says it all) and its range, checked whenever a section is made. absent: the value at
    which the cells' hash leaves the key out (a key added after cells were made, at the value they were made
    with, keeps them complete). merge: a mapping that a later layer (the file, --set) updates key by key;
    every other value, a mapping included, is replaced whole, so `--set study.retrain={}` means none."""
    lo = at_least if at_least is not None else above
    hi = at_most if at_most is not None else below
    bounded = lo is not None or hi is not None or choices
    rng = Range(lo, hi, above is not None, below is not None, tuple(choices)) if bounded else None
    return _field(default, {"help": help, "range": rng, **({"merge": True} if merge else {})}, absent)


def _field(default: Any, meta: dict[str, Any], absent: Any) -> Any:
    if absent is not dataclasses.MISSING:
        meta = {**meta, "hash_absent": absent}
    if isinstance(default, (list, dict)):
        return field(default_factory=functools.partial(copy.deepcopy, default), metadata=meta)
    return field(default=default, metadata=meta)


def restate(base: type[Section], name: str, default: Any, absent: Any = dataclasses.MISSING) -> Any:
    """A key of `base` with this section's own default (and hash_absent); its help and range stay the base's."""
    meta = base.__dataclass_fields__[name].metadata
    return _field(default, {"help": meta["help"], "range": meta["range"]}, absent)


def help_of(key: str) -> str:
    """The help of "section.key"."""
    section, name = key.split(".", 1)
    return SECTIONS[section].__dataclass_fields__[name].metadata["help"]


class Section:
    """A params section: every field is a key declared with `param`, checked against its range when made."""

    if TYPE_CHECKING:  # every section is a dataclass: what dataclasses.fields reads (no annotation at run time)
        __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

    def __post_init__(self) -> None:
        name = SECTION_OF.get(type(self), type(self).__name__)
        for f in dataclasses.fields(self):
            if f.metadata.get("range") is not None:
                f.metadata["range"].check(f"{name}.{f.name}", getattr(self, f.name))


@dataclass(frozen=True)
class TaskConfig(Section):
    name: str = param("rendezvous", "rendezvous | pursuit | vicsek | any other of sgf_cli/task_names.py")
    n_agents: int = param(5, "number of agents N")
    params: dict = param({}, "any task constant, e.g. {max_steps: 100}", merge=True)


@dataclass(frozen=True)
class PpoKeys(Section):
    """The MAPPO generator's keys (sgf_cli.marl.MappoConfig, made by mappo_config), declared once for
    train-expert and train; a section restates the defaults it differs in."""

    num_envs: int = param(64, "worlds stepped together per rollout", at_least=1)
    rollout_steps: int = param(100, "env steps of every world per rollout", at_least=1)
    epochs: int = param(5, "passes over each rollout", at_least=1)
    minibatches: int = param(4, "minibatches per pass", at_least=1)
    lr: float = param(3e-4, "the actor's learning rate", above=0)
    critic_lr: float = param(1e-3, "the critic's learning rate", above=0)
    gamma: float = param(0.99, "discount (also AIRL's shaping term)", above=0, at_most=1)
    gae_lambda: float = param(0.95, "GAE lambda", at_least=0, at_most=1)
    clip: float = param(0.2, "PPO's ratio clip", above=0)
    value_clip: float = param(0.0, "in normalised value units (0: off; 0.2 stalled the critic, measured)", at_least=0)
    entropy_coef: float = param(0.0, "entropy bonus", at_least=0)
    max_grad_norm: float = param(0.5, "gradient norm clip", above=0)
    hidden: int = param(128, "actor: `layers` tanh layers of this width", at_least=1)
    layers: int = param(3, "tanh layers of the actor and of the critic", at_least=1)
    critic_hidden: int = param(64, "critic: `layers` tanh layers of this width", at_least=1)
    log_std_init: float = param(-1.2, "the policy's log std at the start (-1.2: std 0.3, to explore around a warm "
                                "start)")
    critic_warmup: int = param(10, "first iterations that train only the critic (so a warm start is not undone)",
                               at_least=0)

    @property
    def keeps_actor_norm(self) -> bool:
        """Whether the actor keeps the observation statistics it starts with (a warm start's)."""
        return False


@dataclass(frozen=True)
class TrainExpertConfig(PpoKeys):
    expert: str = param("auto", "auto (vicsek: scripted, else mappo) | mappo | scripted (the task's rule or law, "
                        "evaluated, no training)", choices=("auto", "mappo", "scripted"))
    iterations: int = param(100, "MAPPO iterations in all, counting resumed ones", at_least=1)
    warm_start: str = param("auto", "fit the actor to a law first (DAgger), then MAPPO: auto = the task's teacher "
                            "(pursuit: cornering, else scripted) | scripted | cornering | none")
    warm_start_rounds: int = param(12, "DAgger rounds of the warm start", at_least=1)
    warm_start_samples: int = param(80_000, "agent-steps per round (worlds = samples / (steps * N)): the cornering "
                                    "law needs about 1 M in all (N = 4: -96 with 1 M, -148 with 0.4 M)", at_least=1)
    warm_start_steps: int = param(250, "env steps of every world per round", at_least=1)
    warm_start_epochs: int = param(40, "training per round, in passes over one round's worth of samples", at_least=1)
    device: str = param("cpu", "cpu | cuda | cuda:K: where the worlds and networks live (random draws stay on the "
                        "CPU, so a seed starts the same run on any device)", absent="cpu")
    seed: int = param(0, "random seed")
    checkpoint_every: int = param(10, "iterations between checkpoints (and always at the end)", at_least=1)
    eval_episodes: int = param(100, "episodes of the final evaluation, beside the task's laws and the random "
                               "policy", at_least=1)
    eval_seed: int = param(12345, "seed of the final evaluation")

    @property
    def keeps_actor_norm(self) -> bool:
        return self.warm_start != "none"


@dataclass(frozen=True)
class CollectConfig(Section):
    expert: str = param("data/expert", "'scripted' (the task's law or rule, the Vicsek rule with its noise), "
                        "another law of the task (pursuit: 'cornering'), 'random', or a trained checkpoint (a "
                        "folder with policy.pt or expert.json, or a policy.pt file)")
    episodes: int = param(100, "whole episodes to record", at_least=1)
    seed: int = param(1, "random seed; the same as `sgf rollout --seed` gives the same episodes")
    deterministic: bool = param(True, "a trained expert's mean actions (false: sampled ones)")
    with_obs: bool = param(False, "also store obs/next_obs (derivable from the states by observe)")
    num_envs: int = param(256, "worlds stepped together (as sgf rollout batches them, so seeds agree)", at_least=1)


@dataclass(frozen=True)
class AugmentConfig(Section):
    group: str = param("D4", "the group whose images are added, e.g. D4")
    approximate: bool = param(False, "accept a group that is not an exact symmetry of the task")
    check: int = param(0, "replay this many random augmented rows through the simulator and print the largest "
                       "deviation from their stored next states", at_least=0)
    seed: int = param(0, "which rows the check replays")


def _ppo(name: str, default: Any, absent: Any = dataclasses.MISSING) -> Any:
    return restate(PpoKeys, name, default, absent)


@dataclass(frozen=True)
class TrainConfig(PpoKeys):
    num_envs: int = _ppo("num_envs", 32)
    hidden: int = _ppo("hidden", 64)
    # The generator's keys that were the library's defaults before params.yaml held them: hashed as absent at
    # those values, so the cells made then stay complete.
    critic_lr: float = _ppo("critic_lr", 1e-3, absent=1e-3)
    gamma: float = _ppo("gamma", 0.99, absent=0.99)
    gae_lambda: float = _ppo("gae_lambda", 0.95, absent=0.95)
    clip: float = _ppo("clip", 0.2, absent=0.2)
    value_clip: float = _ppo("value_clip", 1.0, absent=1.0)
    max_grad_norm: float = _ppo("max_grad_norm", 0.5, absent=0.5)
    layers: int = _ppo("layers", 2, absent=2)
    critic_hidden: int = _ppo("critic_hidden", 128, absent=128)
    log_std_init: float = _ppo("log_std_init", -0.5, absent=-0.5)
    critic_warmup: int = _ppo("critic_warmup", 0, absent=0)
    algo: str = param("ma-airl", "ma-gail | ma-airl | bc (behaviour cloning: the reference, no reward)",
                      choices=ALGOS)
    sgda: bool = param(True, "learn from the augmented demos file (SGDA); false: the original file")
    sad: bool = param(True, "symmetry-aware discriminator loss L + L_S")
    n_demos: int = param(100, "M: joint transitions (or episodes, see demo_unit) taken from the file's start",
                         at_least=1)
    demo_unit: str = param("transitions", "what M counts: transitions (the paper's M) | episodes",
                           choices=("transitions", "episodes"))
    iterations: int = param(150, "rounds: adversarial ones (one rollout, disc_steps discriminator steps, one MAPPO "
                            "update; rendezvous N = 10 with the state input is still improving at 60-100), or sgf "
                            "retrain's MAPPO ones", at_least=1)
    disc_steps: int = param(8, "discriminator steps per round", at_least=1)
    disc_batch: int = param(512, "transitions per side per discriminator step", at_least=1)
    disc_lr: float = param(1e-3, "the discriminator's learning rate", above=0)
    disc_hidden: int = param(64, "the discriminator's two hidden layers' width", at_least=1)
    shared_disc: bool = param(False, "one discriminator network for all agents instead of D_1..D_N")
    disc_input: str = param("state", "state: the paper's D_i(s, a_i, s') on the global state | obs: agent i's (o, "
                            "a, o'), from which rendezvous is learnt with 10 transitions", choices=("state", "obs"))
    gail_reward: str = param("logit", "logit: log D - log(1-D) | neg_log: -log(1-D)", choices=("logit", "neg_log"))
    state_only: bool = param(False, "AIRL: reward g(o) instead of g(o, a)")
    # The cells made before the keys below existed ran as they are at their absent values.
    plateau_window: int = param(0, "stop before `iterations` once the true return's moving average over this many "
                                "rounds has not improved on its earlier best for as many rounds; 0: off",
                                at_least=0, absent=0)
    plateau_tol: float = param(0.05, "...by more than this fraction of the range the average has covered",
                               at_least=0, below=1, absent=0.05)
    bc_steps: int = param(2000, "algo bc: minibatch steps of the actor's mean onto the demo actions", at_least=1,
                          absent=2000)
    bc_batch: int = param(512, "per-agent rows per behaviour cloning step", at_least=1, absent=512)
    bc_lr: float = param(1e-3, "behaviour cloning's learning rate", above=0, absent=1e-3)
    bc_warm_start: bool = param(False, "ma-gail/ma-airl: start the generator from BC on the run's own demos (every "
                                "method alike, with these bc_ keys); false: a random start, as the paper",
                                absent=False)
    device: str = param("cpu", "cpu | cuda | cuda:K (as train_expert.device)", absent="cpu")
    retrain_reward: str = param("g", "sgf retrain's frozen reward: g (AIRL's disentangled reward; GAIL: its logit) "
                                "| shaped (AIRL's f = g + gamma h(s') - h(s)) | soft (the adversarial generator's "
                                "own: AIRL's f - log pi, with the fresh policy's log pi)", absent="g")
    reward_snapshots: list[int] = param([], "rounds after which the discriminator is kept too (OUT/snapshots/"
                                        "rNNN/disc.pt): the reward as it stood mid-training, for sgf retrain "
                                        "--snapshot", absent=[])
    retrain_snapshot: int = param(0, "sgf retrain: freeze the reward of this round's snapshot (one of the run's "
                                  "reward_snapshots); 0: the final one", at_least=0, absent=0)
    retrain_restarts: int = param(1, "sgf retrain: fresh policies (seeds seed, seed+1, ...) trained retrain_probe "
                                  "rounds each; the one earning the most learned reward over its last 10 trains on "
                                  "(the true reward is not read); 1: one policy", at_least=1, absent=1)
    retrain_probe: int = param(60, "sgf retrain with restarts: rounds each fresh policy trains before the choice "
                               "(a take-off on rendezvous shows by round 40-70)", at_least=1, absent=60)
    checkpoint_every: int = param(10, "rounds between checkpoints (and always at the end)", at_least=1)
    seed: int = param(0, "random seed")

    @property
    def keeps_actor_norm(self) -> bool:
        return self.bc_warm_start and self.algo != "bc"  # a BC warm start keeps its own


@dataclass(frozen=True)
class EvaluateConfig(Section):
    episodes: int = param(100, "evaluation episodes per policy, deterministic actions", at_least=1)
    seed: int = param(12345, "random seed")
    expert: str = param("", "the expert to compare with; empty: the one recorded in the demos the model learned "
                        "from")
    recovery_episodes: int = param(8, "held-out episodes per policy for the reward-recovery correlations",
                                   at_least=1)
    # 2-3 CPU-s a run; the cells evaluated before it existed stay complete (they just have no clip).
    clip: bool = param(True, "also write OUT/clip.gif, the learned policy beside the expert on the first episode",
                       absent=True)


@dataclass(frozen=True)
class ExportConfig(Section):
    pairs: int = param(8, "recorded input/output pairs deploy re-checks", at_least=1)
    seed: int = param(0, "seeds the states the pairs are recorded on")
    atol: float = param(1e-4, "how far onnxruntime may differ from torch on the pairs", above=0)
    opset: int = param(17, "the ONNX opset")


@dataclass(frozen=True)
class DeployConfig(Section):
    backend: str = param("rosbridge", "rosbridge (roslibpy to a rosbridge_server or sgf standin: robots) | sim (an "
                         "in-process simulated fleet on virtual time)", choices=("rosbridge", "sim"))
    url: str = param("ws://127.0.0.1:9090", "rosbridge WebSocket URL, e.g. ws://192.168.1.10:9090")
    robots: int = param(0, "N alone: N Limos on /limoK/cmd_vel and /vrpn_client_node/limoK/pose, K = 1..N (for "
                        "pursuit the last is the prey); 0: the task's agents, +1 prey for pursuit")
    config: str = param("", "a fleet YAML (robots, topics, drives, roles, arena, scale, limits, rate), or 'limo5', "
                        "the packaged sample; empty: `robots` Limos")
    duration: float = param(30.0, "seconds to run the loop", above=0)
    rate: float = param(0.0, "command rate, Hz, a multiple of 1/dt; 0: the fleet config's (20 Hz for the default "
                        "Limos)")
    arm: bool = param(False, "allow non-zero commands to a non-loopback URL (without it a run there is a dry run "
                      "publishing zeros)")
    heading_test: bool = param(True, "preflight: nudge each robot forward a few cm and refuse to start if it moves "
                               "against its reported yaw (armed or loopback only)")
    pose_wait: float = param(3.0, "s to wait for every robot's first pose")
    connect_timeout: float = param(5.0, "s to wait for the bridge")
    stop_timeout: float = param(30.0, "s to keep reconnecting and sending the final zeros until they are confirmed",
                                above=0)
    seed: int = param(0, "the sim backend's start poses and noise; the random policy")

    def __post_init__(self) -> None:
        super().__post_init__()
        from urllib.parse import urlparse

        try:
            u = urlparse(self.url)
            ok = u.scheme in ("ws", "wss") and bool(u.hostname) and (u.port is None or u.port > 0)
        except ValueError:
            ok = False
        if not ok:
            raise SgfError(f"deploy.url: expected ws://HOST:PORT (or wss://), got {self.url!r}")


def _grid_lists(section: str, cfg: Any) -> None:
    """The lists of a grid section: known tasks, algorithms and variants; positive counts."""
    for f in dataclasses.fields(cfg):
        values = getattr(cfg, f.name)
        if isinstance(values, list) and f.name != "sets":  # --set overrides are checked when applied
            _grid_list(section, f.name, values)


def _grid_list(section: str, name: str, values: list) -> None:
    allowed = {"tasks": TASK_NAMES, "algos": ALGOS, "variants": VARIANTS, "extent": ("full",),
               "main_variants": VARIANTS, "count_variants": VARIANTS}
    if name in allowed:
        bad = [v for v in values if v not in allowed[name]]
        if bad:
            raise SgfError(f"{section}.{name}: unknown {bad[0]!r}; known: {', '.join(allowed[name])}")
    elif any(v < (0 if name.endswith("seeds") else 1) for v in values):
        raise SgfError(f"{section}.{name}: values must be {'>= 0' if name.endswith('seeds') else '>= 1'}, got {values}")
    if len(set(values)) != len(values):
        raise SgfError(f"{section}.{name}: repeated values in {values}")


@dataclass(frozen=True)
class GridConfig(Section):
    """The small default grid (dvc.yaml stage `grid`): every combination of these lists is a cell, trained
    on the demos of the team (task, agents) under data/grid/."""

    tasks: list[str] = param(["rendezvous"], "")
    agents: list[int] = param([5], "")
    demos: list[int] = param([100], "M, joint transitions (train.demo_unit)")
    algos: list[str] = param(list(ADVERSARIAL), "")
    variants: list[str] = param(list(VARIANTS), "")
    seeds: list[int] = param([0, 1], "")

    def __post_init__(self) -> None:
        super().__post_init__()
        _grid_lists("grid", self)


PAPER_TASKS = ("rendezvous", "pursuit", "vicsek")  # the paper's, each with its keys below (and dvc.yaml's stages)


@dataclass(frozen=True)
class PaperConfig(Section):
    """The paper's full grid under data/paper/ (main figure, SAD ablation, agent counts): off while extent
    is [], on with extent [full] (`dvc exp run -S 'paper.extent=[full]'`). Its tasks are PAPER_TASKS, whatever
    else the registry holds."""

    extent: list[str] = param([], "")
    seeds: list[int] = param([0, 1, 2, 3, 4], "")
    algos: list[str] = param(list(ADVERSARIAL), "")
    agents: list[int] = param([5, 10, 15, 20], "teams: every task x these N")
    main_agents: list[int] = param([10], "main figure + ablation")
    main_variants: list[str] = param(list(VARIANTS), "")
    rendezvous_demos: list[int] = param([100, 300, 500, 700], "")
    pursuit_demos: list[int] = param([500, 1000, 1500, 2000], "")
    vicsek_demos: list[int] = param([100, 300, 500, 700], "")
    count_agents: list[int] = param([5, 15, 20], "agent-count table (+ N = 10 above)")
    count_variants: list[str] = param(["none", "sad"], "")
    rendezvous_count_demos: list[int] = param([300], "")
    pursuit_count_demos: list[int] = param([1000], "")
    vicsek_count_demos: list[int] = param([300], "")

    def __post_init__(self) -> None:
        super().__post_init__()
        _grid_lists("paper", self)
        for name in ("main_agents", "count_agents"):
            missing = [n for n in getattr(self, name) if n not in self.agents]
            if missing:
                raise SgfError(f"paper.{name}: N = {missing[0]} has no team; add it to paper.agents {self.agents}")
        overlap = set(self.main_agents) & set(self.count_agents)
        if overlap:
            raise SgfError(f"paper.count_agents: N = {min(overlap)} is also in paper.main_agents (a cell twice)")


STUDY_DEMOS = {"rendezvous": [10, 30, 100, 300, 1000], "vicsek": [10, 30, 100, 300, 1000],
               "pursuit": [100, 300, 1000, 2000]}


@dataclass(frozen=True)
class StudyConfig(Section):
    """The sample-efficiency study under its own root (`sgf sweep --study` runs it, `sgf study` reports it):
    every combination of these lists is a cell, its teams and cells built with the params plus `sets`. Off
    while extent is []. The claims are tested only at each task's M in `confirm`, chosen beforehand on
    validation seeds (another root, other seeds and evaluate.seed), so the report's family of tests stays small."""

    extent: list[str] = param([], "[full] adds the study's cells to sgf sweep (what --study does)")
    root: str = param("docs/results/study", "cells' metrics.json are committed there (models and demos are not)")
    tasks: list[str] = param(["rendezvous"], "")
    agents: list[int] = param([10], "")
    demos: dict[str, list[int]] = param(STUDY_DEMOS, "M on a log grid, per task")
    algos: list[str] = param(["ma-airl"], "bc: behaviour cloning on the same demos, the reference")
    variants: list[str] = param(list(VARIANTS), "")
    seeds: list[int] = param([0, 1, 2, 3, 4], "")
    confirm: dict[str, int] = param({"rendezvous": 300}, "per task, the confirmatory M where the claims are "
                                    "tested, chosen on its pilot (seeds 100, 101, eval seed 777) by a rule fixed "
                                    "beforehand: the M of the largest mean score gap S- minus baseline")
    confirm_seeds: list[int] = param([], "the seeds at the confirmatory M: 5 against 5 can give no rank p below "
                                     "1/252, too few for the Holm family of the grid's claims")
    retrain: dict[str, list[int]] = param({}, "per task, the seeds whose confirmatory baseline and S- cells also "
                                          "train a fresh policy on their frozen learned reward (sgf retrain) and "
                                          "score it")
    sets: dict[str, list[str]] = param({t: ["train_expert.expert=scripted"] for t in ("rendezvous", "vicsek")},
                                       "per task, overrides for its teams and cells (part of their hash)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.retrain, dict):
            raise SgfError(f"study.retrain: expected a mapping task: [seed, ...], got {self.retrain!r}")
        _grid_lists("study", self)
        if not self.root:
            raise SgfError("study.root: must name a folder")
        for task in self.tasks:
            ms = self.demos.get(task)
            if not isinstance(ms, list) or not ms:
                raise SgfError(f"study.demos: no list of M for {task!r} (a mapping task: [M, ...])")
            _grid_list("study", f"demos.{task}", [_coerce(f"study.demos.{task}[{i}]", int, m)
                                                  for i, m in enumerate(ms)])
        for task, m in self.confirm.items():  # an M without cells tests nothing, and the page says so
            _coerce(f"study.confirm.{task}", int, m)
        for i, seed in enumerate(self.confirm_seeds):
            _coerce(f"study.confirm_seeds[{i}]", int, seed)
        for task, seeds in self.retrain.items():
            if task not in self.confirm:
                raise SgfError(f"study.retrain: {task!r} has no confirmatory M in study.confirm")
            if not isinstance(seeds, list):
                raise SgfError(f"study.retrain.{task}: expected a list of seeds, got {seeds!r}")
            for i, seed in enumerate(seeds):
                _coerce(f"study.retrain.{task}[{i}]", int, seed)
        for task, sets in self.sets.items():
            if task not in TASK_NAMES:
                raise SgfError(f"study.sets: unknown task {task!r}; known: {', '.join(TASK_NAMES)}")
            if not isinstance(sets, list):
                raise SgfError(f"study.sets.{task}: expected a list of section.key=value, got {sets!r}")
            parse_sets(sets)

    @property
    def extra_seeds(self) -> list[int]:
        """The seeds confirm_seeds adds to `seeds` at each task's confirmatory M."""
        return [s for s in self.confirm_seeds if s not in self.seeds]

    def has_seed(self, task: str, demos: int, seed: int) -> bool:
        """Whether the study has a cell of this seed at (task, M): the rule study_cells expands by."""
        return seed in self.seeds or (demos == self.confirm.get(task) and seed in self.extra_seeds)


@dataclass(frozen=True)
class ReportConfig(Section):
    paper: str = param("", "the published numbers (CSV); empty: the copy packaged with sgf")


@dataclass(frozen=True)
class SweepConfig(Section):
    backend: str = param("local", "local (a process pool) | ray", choices=("local", "ray"))
    jobs: int = param(0, "cells at once; 0: the machine's cores (local) or the cluster's CPUs / threads (ray)",
                      at_least=0)
    address: str = param("", "ray: an existing cluster (e.g. ray://host:10001 or host:6379); empty: a local Ray")
    threads: int = param(1, "torch threads per job (small tensors: one is fastest, and jobs fill the cores)",
                         at_least=1)


T = TypeVar("T", bound=Section)

SECTIONS: dict[str, type[Section]] = {
    "task": TaskConfig,
    "train_expert": TrainExpertConfig,
    "collect": CollectConfig,
    "augment": AugmentConfig,
    "train": TrainConfig,
    "evaluate": EvaluateConfig,
    "export": ExportConfig,
    "deploy": DeployConfig,
    "grid": GridConfig,
    "paper": PaperConfig,
    "study": StudyConfig,
    "report": ReportConfig,
    "sweep": SweepConfig,
}


SECTION_OF: dict[type, str] = {cls: name for name, cls in SECTIONS.items()}


def read_params(path: str | Path | None) -> dict[str, Any]:
    """The whole params file as a dict ({} when no file is given)."""
    if path is None:
        return {}
    p = Path(path)
    if not p.is_file():
        raise SgfError(f"params: no such file {str(p)!r}")
    try:
        text = p.read_text()
    except UnicodeDecodeError:
        raise SgfError(f"params: {p} is not a text file (not UTF-8)") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        raise SgfError(f"params: {p} is not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise SgfError(f"params: {p} must hold a mapping of sections")
    return data


def parse_sets(sets: Sequence[str] | None) -> dict[str, dict[str, Any]]:
    """['train.n_demos=300', 'task.params.r_c=30'] -> {'train': {'n_demos': 300}, 'task': {'params': {'r_c': 30}}};
    values parsed as YAML scalars (or flow collections: task.params={max_steps: 50})."""
    out: dict[str, dict[str, Any]] = {}
    for item in sets or []:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise SgfError(f"--set: expected section.key=value, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError:
            raise SgfError(f"--set: cannot parse the value of {key} ({raw!r})") from None
        *path, last = key.split(".")
        node: dict[str, Any] = out
        for part in path:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise SgfError(f"--set: {key} sets inside a value that is not a mapping")
        node[last] = value
    return out


def build(cls: type[T], section: str, *layers: dict[str, Any] | None) -> T:
    """Merge the layers (lowest first) over the defaults of `cls`, checking every key and type."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = _hints(cls)  # type: ignore[arg-type]  # mypy takes a class for unhashable (python/mypy#11470)
    values: dict[str, Any] = {}
    for layer in layers:
        for key, value in (layer or {}).items():
            if value is None:
                continue
            if key not in fields:
                raise SgfError(f"{section}.{key}: unknown parameter; known: {', '.join(fields)}")
            value = _coerce(f"{section}.{key}", hints[key], value)
            if fields[key].metadata.get("merge") and isinstance(values.get(key), dict):
                value = {**values[key], **value}
            values[key] = value
    return cls(**values)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def params_path(path: Path | None) -> Path | None:
    """The params file a command reads: --params, else ./params.yaml where there is one."""
    if path is None and Path("params.yaml").is_file():
        return Path("params.yaml")
    return path


@dataclass(frozen=True)
class Params:
    """The params file and the --set overrides, checked whole on creation (every section, key and type), so a
    typo stops any command before it starts. Made once at the edge (the CLI) and handed down: every stage
    takes its sections from it, and none reads a file."""

    file: dict[str, Any] = field(default_factory=dict)  # the file's sections, as read
    sets: tuple[str, ...] = ()  # section.key=value, lowest first
    _layer: dict[str, dict[str, Any]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        layer = parse_sets(self.sets)
        for s, keys in layer.items():
            if s not in SECTIONS:
                raise SgfError(f"--set: unknown section {s!r}; known: {', '.join(SECTIONS)}")
            known = [f.name for f in dataclasses.fields(SECTIONS[s])]
            for key in keys:  # every --set names a real key, whichever section a command reads
                if key not in known:
                    raise SgfError(f"--set {s}.{key}: unknown parameter; known: {', '.join(known)}")
        for s, body in self.file.items():
            if s not in SECTIONS:
                raise SgfError(f"{s}: unknown section in the params file; known: {', '.join(SECTIONS)}")
            if body is not None and not isinstance(body, dict):
                raise SgfError(f"{s}: must be a mapping in the params file, got {body!r}")
        object.__setattr__(self, "_layer", layer)
        for cls in SECTIONS.values():
            self.section(cls)

    @classmethod
    def read(cls, path: str | Path | None, sets: Sequence[str] | None = None) -> Params:
        """A params file (None: the built-in defaults) with --set overrides."""
        return cls(read_params(path), tuple(sets or ()))

    def section(self, cls: type[T], **flags: Any) -> T:
        """One section's config: its defaults, then the file, then --set, then the flags given (None: not given)."""
        name = SECTION_OF[cls]
        return build(cls, name, copy.deepcopy(self.file.get(name)), copy.deepcopy(self._layer.get(name)), flags)

    def under(self, sets: Sequence[str]) -> Params:
        """These params with `sets` applied before their own --set (which still wins): a study task's overrides."""
        return Params(self.file, (*sets, *self.sets)) if sets else self


def _coerce(key: str, hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(key, args[0], value)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise SgfError(f"{key}: expected true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise SgfError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SgfError(f"{key}: expected a number, got {value!r}")
        try:
            number = float(value)
        except OverflowError:  # an int beyond the float range (400 digits in YAML): not a traceback
            number = math.inf
        if not math.isfinite(number):  # lr=.inf stopped training later with an error blaming the learning rates
            raise SgfError(f"{key}: expected a finite number, got {value!r}")
        return number
    if hint is str:
        if not isinstance(value, str):
            raise SgfError(f"{key}: expected a string, got {value!r}")
        return value
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise SgfError(f"{key}: expected a mapping, got {value!r}")
        return dict(value)
    if hint is list or origin is list:
        if not isinstance(value, list):
            raise SgfError(f"{key}: expected a list, got {value!r}")
        item = typing.get_args(hint)
        return [_coerce(f"{key}[{i}]", item[0], v) for i, v in enumerate(value)] if item else list(value)
    return value


MAX_AGENTS = 1000  # N^2 pairwise terms: 1000 agents are 11 MiB a world, 10000 would be 1.1 GiB


def torch_device(key: str, name: str):
    """The torch.device a `device` key names, or a one-line error: cpu, cuda or cuda:K, where CUDA exists."""
    import torch

    try:
        device = torch.device(name)
    except RuntimeError:
        raise SgfError(f"{key}: expected cpu, cuda or cuda:K, got {name!r}") from None
    if device.type not in ("cpu", "cuda"):
        raise SgfError(f"{key}: expected cpu, cuda or cuda:K, got {name!r}")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SgfError(f"{key}: {name} asked for, but this torch ({torch.__version__}) sees no CUDA device")
    if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
        raise SgfError(f"{key}: {name} asked for, but there are {torch.cuda.device_count()} CUDA devices")
    return device


def make_task(cfg: TaskConfig):
    """The task a TaskConfig names (one of the config layer's two bridges to the library)."""
    from sgf_cli.envs import TaskParamError, get_task

    if cfg.n_agents > MAX_AGENTS:
        per_world = cfg.n_agents**2 * 12 / 2**30  # the pairwise offsets and distances every step makes
        raise SgfError(f"task.n_agents: {cfg.n_agents} agents need ~{per_world:.1f} GiB of pairwise distances "
                       f"per world per step; at most {MAX_AGENTS} are supported")
    try:
        return get_task(cfg.name, n_agents=cfg.n_agents, **cfg.params)
    except TaskParamError as e:
        raise SgfError(f"task.{e}") from None


def mappo_config(cfg: PpoKeys):
    """The MappoConfig of a section's generator keys (train-expert's or train's), every field from a key: none is
    left to the library's defaults, which DVC would not see."""
    from sgf_cli.marl.mappo import MappoConfig

    try:
        return MappoConfig(num_envs=cfg.num_envs, rollout_steps=cfg.rollout_steps, epochs=cfg.epochs,
                           minibatches=cfg.minibatches, lr=cfg.lr, critic_lr=cfg.critic_lr, gamma=cfg.gamma,
                           gae_lambda=cfg.gae_lambda, clip=cfg.clip, value_clip=cfg.value_clip,
                           entropy_coef=cfg.entropy_coef, max_grad_norm=cfg.max_grad_norm,
                           hidden=(cfg.hidden,) * cfg.layers, critic_hidden=(cfg.critic_hidden,) * cfg.layers,
                           log_std_init=cfg.log_std_init, critic_warmup=cfg.critic_warmup,
                           freeze_actor_norm=cfg.keeps_actor_norm)
    except ValueError as e:
        raise SgfError(f"{SECTION_OF[type(cfg)]}.{e}") from None
