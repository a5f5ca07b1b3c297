"""The one policy loader every stage uses: a spec string -> a Policy for a given task.

    load_policy("scripted", task)            # the task's scripted law or rule
    load_policy("cornering", task)           # any other law the task has (Task.laws: pursuit's cornering)
    load_policy("random", task)
    load_policy("data/experts/rendezvous-n5", task)   # a folder holding policy.pt or expert.json
    load_policy("runs/x/policy.pt", task)             # a policy file

A learned policy is checked against the task it is asked to act in: the task name, the number of
agents, the observation/action layouts, and the observation itself on a probe state (so a policy
trained with other observation scales is refused too, naming the constants that differ).
Constants that do not change what the policy sees (e.g. max_steps) may differ.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from sgf_cli.envs import Task, TaskParamError, task_from_params
from sgf_cli.envs.rollout import Policy, random_policy, scripted_policy
from sgf_cli.errors import SgfError
from sgf_cli.marl import GaussianActor, actor_policy, load_policy_file

SCRIPTED_KIND = "scripted"
_HELP = "expected scripted, random, a folder holding policy.pt or expert.json, or a policy.pt file"


def is_builtin(spec: str, task: Task) -> bool:
    """A policy with no file behind it: 'random' or one of the task's laws."""
    return spec == "random" or spec in task.laws()


def resolve(spec: str) -> Path:
    """The file a spec names: a policy.pt or an expert.json (a folder's policy.pt wins)."""
    p = Path(spec)
    if p.is_dir():
        for name in ("policy.pt", "expert.json"):
            if (p / name).is_file():
                return p / name
        raise SgfError(f"policy: folder {spec!r} holds neither policy.pt nor expert.json")
    if p.is_file():
        return p
    raise SgfError(f"policy: no such file or folder {spec!r} ({_HELP})")


def load_actor(spec: str, task: Task) -> tuple[GaussianActor, dict[str, Any]]:
    """(actor, meta) of a learned policy, checked against `task`. For export and evaluation."""
    path = resolve(spec)
    if path.suffix == ".json":
        raise SgfError(f"policy: {path} is a scripted expert, which has no network")
    actor, task_params, meta = load_policy_file(path)
    check_task(task_params, task, str(path))
    if actor.obs_dim != task.obs_dim or actor.act_dim != task.act_dim:
        raise SgfError(f"policy: {path} has obs_dim/act_dim {actor.obs_dim}/{actor.act_dim}, the task "
                       f"{task.obs_dim}/{task.act_dim}")
    return actor, meta


def load_policy(spec: str, task: Task, deterministic: bool = True, seed: int = 0) -> Policy:
    """A Policy (state, obs) -> action for `task`. Learned policies act with their mean action
    unless deterministic=False; `seed` seeds sampling and the scripted rule's noise."""
    gen = torch.Generator().manual_seed(int(seed))
    if spec in task.laws():
        return scripted_policy(task, gen, spec)
    if spec == "random":
        return random_policy(task, gen)
    if spec.isidentifier() and not Path(spec).exists():  # a name, not a path: a law of another task?
        raise SgfError(f"policy: {task.name} has no law {spec!r} (its laws: {', '.join(task.laws())}; "
                       f"or random, or a trained checkpoint)")
    path = resolve(spec)
    if path.suffix == ".json":
        check_task(read_expert_json(path), task, str(path))
        return scripted_policy(task, gen)
    actor, _ = load_actor(str(path), task)
    return actor_policy(actor, deterministic, gen)


def read_expert_json(path: Path) -> dict[str, Any]:
    """The task params of an expert.json {"kind": "scripted", "task": {...}}."""
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SgfError(f"policy: {path} is not valid JSON ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict) or d.get("kind") != SCRIPTED_KIND or not isinstance(d.get("task"), dict):
        raise SgfError(f"policy: {path} is not an expert description (need kind 'scripted' and a task)")
    return d["task"]


def check_task(params: dict[str, Any], task: Task, source: str) -> None:
    """Refuse a policy made for another task, N or observation, naming the field."""
    name = params.get("name")
    if name != task.name:
        raise SgfError(f"policy: {source} is for task {name!r}, not {task.name!r}")
    n = params.get("n_agents")
    if n != task.n_agents:
        raise SgfError(f"policy: {source} is for n_agents={n}, not {task.n_agents}")
    try:
        theirs = task_from_params(params)
    except (TaskParamError, TypeError) as e:
        raise SgfError(f"policy: {source} names a task that cannot be built ({e})") from None
    if theirs.layouts.obs.to_json() != task.layouts.obs.to_json():
        raise SgfError(f"policy: {source} has another observation layout than {task.name} with N={task.n_agents}")
    if theirs.layouts.action.to_json() != task.layouts.action.to_json():
        raise SgfError(f"policy: {source} has another action layout than {task.name}")
    probe = task.reset(torch.Generator().manual_seed(0), 4)
    probe = task.step(probe, task.random_action(probe, torch.Generator().manual_seed(1)))[0]
    if not torch.allclose(theirs.observe(probe), task.observe(probe), atol=1e-6):
        mine = {"name": task.name, **task.params()}
        differ = []
        for k, v in params.items():  # name the constants that change the observation on their own
            if mine.get(k) != v:
                try:
                    alone = task_from_params({**mine, k: v})
                except (TaskParamError, TypeError):
                    continue
                if not torch.allclose(alone.observe(probe), task.observe(probe), atol=1e-6):
                    differ.append(f"{k}={v!r}, here {mine.get(k)!r}")
        raise SgfError(f"policy: {source} observes the task differently ({'; '.join(differ) or 'constants differ'})")
