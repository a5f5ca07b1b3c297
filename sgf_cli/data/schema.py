"""What a demo file must hold: its columns and the metadata block, and the checks against a task.

The metadata is one JSON document under the Parquet schema key `sgf.demos`, so that any Parquet
reader can see which task, agent count, layouts and group element indexing the numbers belong to.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

from sgf_cli.envs import Task, TaskParamError, task_from_params
from sgf_cli.errors import SgfError
from sgf_cli.symmetry import DihedralGroup, dihedral

SCHEMA_VERSION = 1
META_KEY = b"sgf.demos"
FORMAT = "sgf.demos"

# Row order of an augmented file: the |G| images of each source row are consecutive, g = 0..|G|-1,
# so the images of the first M source rows are the first M*|G| rows.
SOURCE_MAJOR = "source-major"

# Columns every demo file has (name -> what it holds); anything else is an extra column.
REQUIRED = ("episode", "step", "state", "action", "reward", "next_state", "terminated", "truncated", "g", "source")
OPTIONAL = ("obs", "next_obs")
FLOAT_COLUMNS = ("state", "action", "reward", "next_state", "obs", "next_obs")


@dataclass(frozen=True)
class DemoMeta:
    """The metadata block of a demo file. `rows` and `episodes` count the whole file."""

    task: str
    task_params: dict[str, Any]  # Task.params(), n_agents included
    n_agents: int
    layouts: dict[str, list]  # Layouts.to_json()
    group: dict[str, Any]  # DihedralGroup.describe() of the group whose indices the g column holds
    producer: dict[str, Any]  # sgf_version, expert, expert_sha256, seed, ...
    episodes: int
    rows: int
    with_obs: bool = False
    augmented: dict[str, Any] | None = None  # source_sha256, group, exact, images, order, ...
    recorded: dict[str, Any] | None = None  # sgf record: rate, scale, extra columns' meaning, ...
    schema_version: int = SCHEMA_VERSION

    @classmethod
    def for_task(cls, task: Task, producer: dict[str, Any], episodes: int, rows: int, with_obs: bool = False,
                 recorded: dict[str, Any] | None = None) -> DemoMeta:
        """The metadata of original (not augmented) demonstrations of `task`."""
        return cls(task=task.name, task_params=dict(task.params()), n_agents=task.n_agents,
                   layouts=task.layouts.to_json(), group=task.group.describe(), producer=dict(producer),
                   episodes=int(episodes), rows=int(rows), with_obs=bool(with_obs), recorded=recorded)

    # -- derived ------------------------------------------------------------------------------
    @property
    def images(self) -> int:
        """Rows per source row: |G| in an augmented file, else 1."""
        return int(self.augmented["images"]) if self.augmented else 1

    @property
    def source_rows(self) -> int:
        return self.rows // self.images

    @property
    def group_obj(self) -> DihedralGroup:
        return dihedral(int(self.group["n"]))

    def make_task(self) -> Task:
        """The task the file was produced on, rebuilt from its parameters."""
        try:
            return task_from_params({"name": self.task, **self.task_params})
        except TaskParamError as e:
            raise SgfError(f"demos: the file's task cannot be rebuilt ({e})") from None

    # -- JSON ---------------------------------------------------------------------------------
    def to_json(self) -> str:
        d = {"format": FORMAT, **dataclasses.asdict(self)}
        return json.dumps(_encode(d), sort_keys=True, allow_nan=False)

    @classmethod
    def from_json(cls, text: str | bytes) -> DemoMeta:
        try:
            d = json.loads(text)
        except (ValueError, UnicodeDecodeError) as e:
            raise SgfError(f"demos: the sgf metadata is not valid JSON ({e})") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise SgfError("demos: the sgf metadata is not a demo-file block")
        version = d.get("schema_version")
        if not isinstance(version, int) or version > SCHEMA_VERSION:
            raise SgfError(f"demos: schema version {version!r} is not one this sgf reads (up to {SCHEMA_VERSION})")
        names = {f.name for f in dataclasses.fields(cls)}
        missing = [f.name for f in dataclasses.fields(cls)
                   if f.name not in d and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        if missing:
            raise SgfError(f"demos: metadata field {missing[0]} missing")
        kw = {k: v for k, v in d.items() if k in names}
        kw["task_params"] = _decode_params(kw["task_params"])
        for key, kind in (("task", str), ("n_agents", int), ("rows", int), ("episodes", int), ("layouts", dict),
                          ("group", dict), ("producer", dict), ("with_obs", bool)):
            if not isinstance(kw.get(key), kind):
                raise SgfError(f"demos: metadata field {key} is malformed ({kw.get(key)!r})")
        for key in ("augmented", "recorded"):
            if kw.get(key) is not None and not isinstance(kw[key], dict):
                raise SgfError(f"demos: metadata field {key} is malformed ({kw[key]!r})")
        if not isinstance(kw["group"].get("n"), int) or kw["group"]["n"] < 1:
            raise SgfError(f"demos: metadata field group is malformed ({kw['group'].get('n')!r})")
        if kw.get("augmented") and not isinstance(kw["augmented"].get("images"), int):
            raise SgfError("demos: metadata field augmented.images is malformed")
        return cls(**kw)


def _encode(x: Any) -> Any:
    """JSON without NaN/Infinity tokens (strict readers reject them): non-finite floats as strings."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, dict):
        return {k: _encode(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_encode(v) for v in x]
    return x


def _decode_params(p: Any) -> dict[str, Any]:
    if not isinstance(p, dict):
        raise SgfError("demos: metadata field task_params is not a mapping")
    return {k: float(v) if v in ("inf", "-inf", "nan") else v for k, v in p.items()}


# -- checks -----------------------------------------------------------------------------------


def check_against(meta: DemoMeta, task: Task, augmented: bool | None = None) -> None:
    """Refuse demonstrations that are not of `task` (name, every constant, N, layouts), naming the field."""
    if meta.task != task.name:
        raise SgfError(f"demos: task is {meta.task}, expected {task.name}")
    if meta.n_agents != task.n_agents:
        raise SgfError(f"demos: n_agents is {meta.n_agents}, expected {task.n_agents}")
    want = task.params()
    for key, value in want.items():
        if key not in meta.task_params:
            raise SgfError(f"demos: task parameter {key} missing from the file, expected {value!r}")
        if meta.task_params[key] != value:
            raise SgfError(f"demos: {key} is {meta.task_params[key]!r}, expected {value!r}")
    for key in meta.task_params:
        if key not in want:
            raise SgfError(f"demos: task parameter {key} is not a parameter of {task.name}")
    check_layouts(meta, task)
    if augmented is True and not meta.augmented:
        raise SgfError("demos: the file is not augmented, expected an augmented file (sgf augment)")
    if augmented is False and meta.augmented:
        raise SgfError(f"demos: the file is augmented ({meta.augmented.get('group')}), expected original demos")


def check_layouts(meta: DemoMeta, task: Task) -> None:
    """The file's layouts must be the ones this sgf's task declares (a file from another layout is refused)."""
    ours = task.layouts.to_json()
    for part in ("state", "obs", "action"):
        theirs = meta.layouts.get(part) if isinstance(meta.layouts, dict) else None
        if theirs != ours[part]:
            raise SgfError(f"demos: {part} layout {_layout_difference(theirs, ours[part])}")
    g = meta.group_obj.describe()
    if meta.group.get("matrices") != g["matrices"]:
        raise SgfError(f"demos: group {meta.group.get('name')} element indexing differs from this sgf's")


def _layout_difference(theirs: Any, ours: list[dict]) -> str:
    if not isinstance(theirs, list):
        return "missing from the file"

    def show(d: Any) -> str:
        return f"{d.get('name')} ({d.get('kind')} x{d.get('count')})" if isinstance(d, dict) else "nothing"

    for k in range(max(len(theirs), len(ours))):
        a = theirs[k] if k < len(theirs) else None
        b = ours[k] if k < len(ours) else None
        if a != b:
            return f"differs at feature {k}: the file has {show(a)}, expected {show(b)}"
    return "differs"


def shapes(meta: DemoMeta) -> dict[str, tuple[int, ...]]:
    """Per-row shape of every tensor column, from the layouts in the metadata."""
    def dim(part: str) -> int:
        return sum({"vector": 2}.get(d["kind"], 1) * int(d["count"]) for d in meta.layouts[part])

    n = meta.n_agents
    out = {"state": (dim("state"),), "next_state": (dim("state"),), "action": (n, dim("action")), "reward": (n,)}
    if meta.with_obs:
        out["obs"] = out["next_obs"] = (n, dim("obs"))
    return out


SCALAR_TYPES = {"episode": "int64", "step": "int32", "terminated": "bool", "truncated": "bool", "g": "int8",
                "source": "int64"}

