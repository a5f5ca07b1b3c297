"""Task names -> task classes. A new task is one module in envs/ and one line here."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from sgf_cli.envs.base import Task, TaskParamError
from sgf_cli.envs.formation import Formation
from sgf_cli.envs.pursuit import Pursuit
from sgf_cli.envs.rendezvous import Rendezvous
from sgf_cli.envs.vicsek import Vicsek

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (Rendezvous, Pursuit, Vicsek, Formation)}


def get_task(name: str, **params: Any) -> Task:
    """The task `name` with its constants overridden by `params` (docs/design.md's defaults otherwise)."""
    if name not in TASKS:
        raise TaskParamError(f"name: unknown task {name!r}; choose one of {', '.join(sorted(TASKS))}")
    cls = TASKS[name]
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in params.items():
        if key not in known:
            raise TaskParamError(f"{key}: not a parameter of {name}; known: {', '.join(known)}")
        default = known[key].default
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            continue
        if isinstance(default, int) and not isinstance(default, bool):
            if isinstance(value, float) and value.is_integer():
                params[key] = int(value)
            elif not isinstance(params[key], int) or isinstance(params[key], bool):
                raise TaskParamError(f"{key}: expected an integer for {name}, got {value!r}")
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                params[key] = float(value)
            except OverflowError:  # an int beyond the float range: inf, as config._coerce reads it, which
                params[key] = math.inf  # Task.__post_init__ then refuses by name unless the key may be infinite
        else:
            raise TaskParamError(f"{key}: expected a number for {name}, got {value!r}")
    return cls(**params)


def task_from_params(params: dict[str, Any]) -> Task:
    """Inverse of Task.params() plus the name, as written into artefact metadata."""
    p = dict(params)
    return get_task(p.pop("name"), **p)
