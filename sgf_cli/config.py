"""Typed parameter models, one per params.yaml section, overridable from the command line.

Precedence, lowest first: the dataclass defaults, params.yaml, `--set section.key=value`, explicit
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
from typing import Any, TypeVar

import yaml

from sgf_cli.errors import SgfError
from sgf_cli.methods import ADVERSARIAL, ALGOS, VARIANTS
from sgf_cli.task_names import TASK_NAMES


@dataclass(frozen=True)
class TaskConfig:
    name: str = "rendezvous"
    n_agents: int = 5
    params: dict = field(default_factory=dict)  # any task constant, e.g. {max_steps: 100}


@dataclass(frozen=True)
class TrainExpertConfig:
    expert: str = "auto"  # auto (vicsek: scripted, else mappo) | mappo | scripted (the task's rule or law)
    iterations: int = 100
    num_envs: int = 64
    rollout_steps: int = 100
    epochs: int = 5
    minibatches: int = 4
    lr: float = 3e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    value_clip: float = 0.0  # in normalised value units (0: off; 0.2 stalled the critic, measured)
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    hidden: int = 128  # actor: `layers` tanh layers of this width
    layers: int = 3
    critic_hidden: int = 64
    log_std_init: float = -1.2  # exploration around the warm start: std 0.3
    warm_start: str = "auto"  # DAgger fit to a law, then MAPPO: auto (the task's teacher) | a law | none
    warm_start_rounds: int = 12  # DAgger rounds of the warm start
    warm_start_samples: int = 80_000  # agent-steps per round: worlds = samples / (steps * N), so any N gets as many
    warm_start_steps: int = 250  # env steps of every world per round
    warm_start_epochs: int = 40  # minibatch passes per round, in units of the round's new samples
    critic_warmup: int = 10  # first iterations that train only the critic (so a warm start is not undone)
    device: str = field(default="cpu", metadata={"hash_absent": "cpu"})  # cpu | cuda | cuda:K (see torch_device)
    seed: int = 0
    checkpoint_every: int = 10  # iterations between checkpoints (and always at the end)
    eval_episodes: int = 100
    eval_seed: int = 12345


@dataclass(frozen=True)
class CollectConfig:
    expert: str = "data/expert"  # a checkpoint folder or file, or 'scripted' | 'random'
    episodes: int = 100
    seed: int = 1
    deterministic: bool = True
    with_obs: bool = False  # also store obs/next_obs (derivable from the states by observe)
    num_envs: int = 256  # worlds stepped together (as sgf rollout batches them, so seeds agree)


@dataclass(frozen=True)
class AugmentConfig:
    group: str = "D4"
    approximate: bool = False  # accept a group that is not an exact symmetry of the task
    check: int = 0  # replay this many random augmented rows through the simulator
    seed: int = 0  # which rows --check replays


@dataclass(frozen=True)
class TrainConfig:
    algo: str = "ma-airl"  # ma-gail | ma-airl | bc
    sgda: bool = True  # learn from the augmented demos file (SGDA); false: the original file
    sad: bool = True  # symmetry-aware discriminator loss L + L_S
    n_demos: int = 100  # M: joint transitions (or episodes, see demo_unit) taken from the file's start
    demo_unit: str = "transitions"  # transitions | episodes
    iterations: int = 150  # adversarial rounds (one rollout, disc_steps discriminator steps, one MAPPO update)
    num_envs: int = 32
    rollout_steps: int = 100
    epochs: int = 5
    minibatches: int = 4
    lr: float = 3e-4
    entropy_coef: float = 0.0
    hidden: int = 64
    disc_steps: int = 8
    disc_batch: int = 512
    disc_lr: float = 1e-3
    disc_hidden: int = 64
    shared_disc: bool = False  # one discriminator network for all agents instead of D_1..D_N
    disc_input: str = "state"  # state: the paper's D_i(s, a_i, s') on the global state | obs: agent i's (o, a, o')
    gail_reward: str = "logit"  # logit: log D - log(1-D) | neg_log: -log(1-D)
    state_only: bool = False  # AIRL: reward g(o) instead of g(o, a)
    # Stop before `iterations` once the true return's moving average has plateaued (sgf_cli.irl.plateau); the
    # cells made before these keys existed ran the whole budget, so they hash as absent while off.
    plateau_window: int = field(default=0, metadata={"hash_absent": 0})
    plateau_tol: float = field(default=0.05, metadata={"hash_absent": 0.05})
    # Behaviour cloning (algo bc): minibatch steps, batch and learning rate of the fit (absent as the others).
    bc_steps: int = field(default=2000, metadata={"hash_absent": 2000})
    bc_batch: int = field(default=512, metadata={"hash_absent": 512})
    bc_lr: float = field(default=1e-3, metadata={"hash_absent": 1e-3})
    # Start the generator from behaviour cloning on the run's own demos (every method alike), its
    # observation statistics then kept; off: the random start the paper uses.
    bc_warm_start: bool = field(default=False, metadata={"hash_absent": False})
    device: str = field(default="cpu", metadata={"hash_absent": "cpu"})  # where the worlds and networks live
    # sgf retrain: which frozen reward the fresh policy trains on (sgf_cli.irl.retrain.REWARD_FORMS): g, shaped
    # (AIRL's f) or soft (the adversarial generator's own reward, AIRL's f - log pi).
    retrain_reward: str = field(default="g", metadata={"hash_absent": "g"})
    checkpoint_every: int = 10
    seed: int = 0


@dataclass(frozen=True)
class EvaluateConfig:
    episodes: int = 100
    seed: int = 12345
    expert: str = ""  # the expert to compare with; empty: the one recorded in the demos the model learned from
    recovery_episodes: int = 8  # held-out episodes per policy for the reward-recovery correlations
    # OUT/clip.gif, the learned policy beside the expert (2-3 CPU-s a run); hashed as absent while on, so the cells
    # evaluated before it existed stay complete (they just have no clip).
    clip: bool = field(default=True, metadata={"hash_absent": True})


@dataclass(frozen=True)
class ExportConfig:
    pairs: int = 8  # recorded input/output pairs deploy re-checks
    seed: int = 0  # seeds the states the pairs are recorded on
    atol: float = 1e-4  # how far onnxruntime may differ from torch on the pairs
    opset: int = 17


@dataclass(frozen=True)
class DeployConfig:
    backend: str = "rosbridge"  # rosbridge | sim (in-process simulated fleet, virtual time)
    url: str = "ws://127.0.0.1:9090"
    robots: int = 0  # 0: the task's agents (+1 evader for pursuit); N alone: N Limos on the default topics
    config: str = ""  # a fleet YAML (or 'limo5', the packaged sample); empty: --robots N Limos
    duration: float = 30.0
    rate: float = 0.0  # Hz; 0: the fleet config's rate (20 Hz for the default Limos)
    arm: bool = False  # non-zero commands to a non-loopback URL need it (else a dry run publishing zeros)
    heading_test: bool = True  # preflight nudge of every robot (armed or loopback only)
    pose_wait: float = 3.0  # s to wait for every robot's first pose
    connect_timeout: float = 5.0
    stop_timeout: float = 30.0  # s to keep reconnecting and sending the final zeros until they are confirmed
    seed: int = 0  # the sim backend's start poses and noise; the random policy

    def __post_init__(self) -> None:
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
class GridConfig:
    """The small default grid (dvc.yaml stage `grid`): every combination of these lists is a cell, trained
    on the demos of the team (task, agents) under data/grid/."""

    tasks: list[str] = field(default_factory=lambda: ["rendezvous"])
    agents: list[int] = field(default_factory=lambda: [5])
    demos: list[int] = field(default_factory=lambda: [100])  # M, joint transitions (train.demo_unit)
    algos: list[str] = field(default_factory=lambda: list(ADVERSARIAL))
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    seeds: list[int] = field(default_factory=lambda: [0, 1])

    def __post_init__(self) -> None:
        _grid_lists("grid", self)


@dataclass(frozen=True)
class PaperConfig:
    """The paper's full grid under data/paper/ (main figure, SAD ablation, agent counts): off while extent
    is [], on with extent [full] (`dvc exp run -S 'paper.extent=[full]'`)."""

    extent: list[str] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    algos: list[str] = field(default_factory=lambda: list(ADVERSARIAL))
    agents: list[int] = field(default_factory=lambda: [5, 10, 15, 20])  # teams: every task x these N
    main_agents: list[int] = field(default_factory=lambda: [10])  # main figure + ablation
    main_variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    rendezvous_demos: list[int] = field(default_factory=lambda: [100, 300, 500, 700])
    pursuit_demos: list[int] = field(default_factory=lambda: [500, 1000, 1500, 2000])
    vicsek_demos: list[int] = field(default_factory=lambda: [100, 300, 500, 700])
    count_agents: list[int] = field(default_factory=lambda: [5, 15, 20])  # agent-count table (+ N = 10 above)
    count_variants: list[str] = field(default_factory=lambda: ["none", "sad"])
    rendezvous_count_demos: list[int] = field(default_factory=lambda: [300])
    pursuit_count_demos: list[int] = field(default_factory=lambda: [1000])
    vicsek_count_demos: list[int] = field(default_factory=lambda: [300])

    def __post_init__(self) -> None:
        _grid_lists("paper", self)
        for name in ("main_agents", "count_agents"):
            missing = [n for n in getattr(self, name) if n not in self.agents]
            if missing:
                raise SgfError(f"paper.{name}: N = {missing[0]} has no team; add it to paper.agents {self.agents}")
        overlap = set(self.main_agents) & set(self.count_agents)
        if overlap:
            raise SgfError(f"paper.count_agents: N = {min(overlap)} is also in paper.main_agents (a cell twice)")


@dataclass(frozen=True)
class StudyConfig:
    """The sample-efficiency study under its own root (`sgf sweep --study` runs it, `sgf study` reports it):
    every combination of these lists is a cell, its teams and cells built with the params plus `sets`. Off
    while extent is []. The claims are tested only at each task's M in `confirm`, chosen beforehand on
    validation seeds (another root, other seeds and evaluate.seed), so the report's family of tests stays small."""

    extent: list[str] = field(default_factory=list)
    root: str = "docs/results/study"
    tasks: list[str] = field(default_factory=lambda: ["rendezvous"])
    agents: list[int] = field(default_factory=lambda: [10])
    demos: dict[str, list[int]] = field(default_factory=lambda: {t: list(m) for t, m in STUDY_DEMOS.items()})
    algos: list[str] = field(default_factory=lambda: ["ma-airl"])
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    confirm: dict[str, int] = field(default_factory=lambda: {"rendezvous": 300})  # chosen on pilots: params.yaml
    # more seeds at the confirmatory M, where the claims are tested (with seeds, the sample of each claim)
    confirm_seeds: list[int] = field(default_factory=list)
    # per task, the seeds whose confirmatory baseline and S- cells also retrain a policy on their learned reward
    retrain: dict[str, list[int]] = field(default_factory=dict)
    # per task, overrides of the params for its teams and cells (e.g. the expert: pursuit's is trained)
    sets: dict[str, list[str]] = field(default_factory=lambda: {t: ["train_expert.expert=scripted"]
                                                                for t in ("rendezvous", "vicsek")})

    def __post_init__(self) -> None:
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


STUDY_DEMOS = {"rendezvous": (10, 30, 100, 300, 1000), "vicsek": (10, 30, 100, 300, 1000),
               "pursuit": (100, 300, 1000, 2000)}


@dataclass(frozen=True)
class ReportConfig:
    paper: str = ""  # the published numbers (CSV); empty: the copy packaged with sgf


@dataclass(frozen=True)
class SweepConfig:
    backend: str = "local"  # local (a process pool) | ray
    jobs: int = 0  # cells at once; 0: the machine's cores (local) or the cluster's CPUs (ray)
    address: str = ""  # ray: an existing cluster (e.g. ray://host:10001 or host:6379); empty: a local Ray
    threads: int = 1  # torch threads per job (small tensors: one is fastest, and jobs fill the cores)

    def __post_init__(self) -> None:
        if self.backend not in ("local", "ray"):
            raise SgfError(f"sweep.backend: unknown {self.backend!r}; known: local, ray")
        if self.jobs < 0:
            raise SgfError(f"sweep.jobs: must be >= 0, got {self.jobs}")
        if self.threads < 1:
            raise SgfError(f"sweep.threads: must be >= 1, got {self.threads}")


T = TypeVar("T")

SECTIONS: dict[str, type] = {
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
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    hints = _hints(cls)
    values: dict[str, Any] = {}
    for layer in layers:
        for key, value in (layer or {}).items():
            if value is None:
                continue
            if key not in fields:
                raise SgfError(f"{section}.{key}: unknown parameter; known: {', '.join(fields)}")
            value = _coerce(f"{section}.{key}", hints[key], value)
            if isinstance(value, dict) and isinstance(values.get(key), dict):
                value = {**values[key], **value}  # a mapping (task.params) is merged key by key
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
        args = typing.get_args(hint)
        return [_coerce(f"{key}[{i}]", args[0], v) for i, v in enumerate(value)] if args else list(value)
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
    """The task a TaskConfig names (the config layer's one bridge to the library)."""
    from sgf_cli.envs import TaskParamError, get_task

    if cfg.n_agents > MAX_AGENTS:
        per_world = cfg.n_agents**2 * 12 / 2**30  # the pairwise offsets and distances every step makes
        raise SgfError(f"task.n_agents: {cfg.n_agents} agents need ~{per_world:.1f} GiB of pairwise distances "
                       f"per world per step; at most {MAX_AGENTS} are supported")
    try:
        return get_task(cfg.name, n_agents=cfg.n_agents, **cfg.params)
    except TaskParamError as e:
        raise SgfError(f"task.{e}") from None
