"""The one writer and reader of demo files (design: Demo files).

Tensor columns use Arrow's fixed_shape_tensor extension type (stored as fixed-size lists), so the
file opens with plain `pyarrow.parquet.read_table` and keeps its shapes. Reading returns torch
tensors that are views of the Arrow buffers when the rows lie in one row group.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from sgf_cli.data.demos import Demos
from sgf_cli.data.schema import (
    FLOAT_COLUMNS,
    META_KEY,
    OPTIONAL,
    REQUIRED,
    SCALAR_TYPES,
    SOURCE_MAJOR,
    DemoMeta,
    check_against,
    check_layouts,
    shapes,
)
from sgf_cli.envs import Task
from sgf_cli.errors import SgfError

ROW_GROUP = 131072
# The content checksum: sha256 of every CHECK_BLOCK rows, column by column, in the file's key-value metadata.
# Parquet's own page checksums are optional and were off, so 4000 flipped bytes in a data page changed 51
# states by up to 21 unnoticed. Blocks, not one digest, so that reading M rows verifies only what it reads.
CHECK_BLOCK = 4096
ACTION_BOX = 1.0  # every task clips its actions to [-1, 1]
CHECKSUM_KEY = b"sgf:content_sha256"
_WRITE_OPTS: dict[str, Any] = {"compression": "snappy", "use_dictionary": False,
                               "write_statistics": ["episode", "step", "g", "source"]}


# -- writing ----------------------------------------------------------------------------------


def _tensor_array(x: torch.Tensor | np.ndarray) -> pa.Array:
    a = np.ascontiguousarray(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x)
    if a.ndim == 1:
        return pa.array(a)
    return pa.FixedShapeTensorArray.from_numpy_ndarray(a)


def to_table(demos: Demos) -> pa.Table:
    """The Arrow table of a Demos, its metadata in the schema, checked against that metadata."""
    meta = demos.meta
    _check_batch(demos)
    assert demos.g is not None and demos.source is not None  # Demos.__post_init__ fills them in
    cols: dict[str, pa.Array] = {
        "episode": pa.array(demos.episode.numpy().astype(np.int64, copy=False)),
        "step": pa.array(demos.step.numpy().astype(np.int32, copy=False)),
        "state": _tensor_array(demos.state),
        "action": _tensor_array(demos.action),
        "reward": _tensor_array(demos.reward),
        "next_state": _tensor_array(demos.next_state),
        "terminated": pa.array(demos.terminated.numpy()),
        "truncated": pa.array(demos.truncated.numpy()),
        "g": pa.array(demos.g.numpy().astype(np.int8, copy=False)),
        "source": pa.array(demos.source.numpy().astype(np.int64, copy=False)),
    }
    if demos.obs is not None and demos.next_obs is not None:  # as meta.with_obs says (_check_batch)
        cols["obs"], cols["next_obs"] = _tensor_array(demos.obs), _tensor_array(demos.next_obs)
    for name, x in demos.extra.items():
        if name in cols or name in OPTIONAL:
            raise SgfError(f"demos: extra column {name!r} clashes with a standard column")
        cols[name] = _tensor_array(x) if isinstance(x, (torch.Tensor, np.ndarray)) else pa.array(x)
    table = pa.table(cols)
    return table.replace_schema_metadata({META_KEY: meta.to_json()})


def _check_batch(demos: Demos) -> None:
    meta, r = demos.meta, len(demos)
    if meta.with_obs != (demos.obs is not None and demos.next_obs is not None):
        raise SgfError("demos: metadata with_obs does not match the obs/next_obs columns")
    for name, shape in shapes(meta).items():
        x = getattr(demos, name)
        if tuple(x.shape) != (r, *shape):
            raise SgfError(f"demos: column {name} has shape {list(x.shape)}, expected {[r, *shape]}")
        if x.dtype != torch.float32:
            raise SgfError(f"demos: column {name} is {x.dtype}, expected float32")
        _check_finite(name, x)
    for name in ("episode", "step", "terminated", "truncated", "g", "source"):
        if tuple(getattr(demos, name).shape) != (r,):
            raise SgfError(f"demos: column {name} has shape {list(getattr(demos, name).shape)}, expected [{r}]")


def _check_finite(name: str, x: torch.Tensor) -> None:
    if x.numel() == 0 or bool(torch.isfinite(x.sum())):  # one pass; NaN and inf propagate into the sum
        return
    bad = ~torch.isfinite(x.reshape(x.shape[0], -1)).all(dim=1)
    if bool(bad.any()):
        row = int(bad.nonzero()[0, 0])
        what = "NaN" if bool(torch.isnan(x[row]).any()) else "an infinite value"
        raise SgfError(f"demos: column {name} holds {what} (row {row})")


class _Blocks:
    """Digests of consecutive `block`-row blocks (CHECK_BLOCK unless told) of a table fed in order, however
    it is batched."""

    def __init__(self, block: int | None = None) -> None:
        self.block = CHECK_BLOCK if block is None else block  # read when made, not when defined
        self.digests: list[str] = []
        self._h: dict[str, Any] | None = None
        self._n = 0

    def add(self, table: pa.Table) -> None:
        cols = {n: _column_numpy(table.column(n)) for n in table.column_names}
        start = 0
        while start < table.num_rows:
            if self._h is None:
                self._h = {n: hashlib.sha256() for n in cols}
            take = min(self.block - self._n, table.num_rows - start)
            for n, x in cols.items():
                seg = x[start:start + take]
                if seg.dtype == object:  # strings: their text, not the pointers
                    self._h[n].update(b"".join(str(v).encode() + b"\0" for v in seg))
                else:
                    self._h[n].update(np.ascontiguousarray(seg).tobytes())
            self._n += take
            start += take
            if self._n == self.block:
                self._seal()

    def _seal(self) -> None:
        assert self._h is not None
        h = hashlib.sha256()
        for n in sorted(self._h):
            h.update(n.encode() + b"\0" + self._h[n].digest())
        self.digests.append(h.hexdigest()[:32])
        self._h, self._n = None, 0

    def finish(self) -> list[str]:
        if self._n:
            self._seal()
        return self.digests


class DemoWriter:
    """Streams Demos batches into one file; the metadata is fixed when the file is opened and the
    row count is checked against it on close (a file never claims rows it does not hold)."""

    def __init__(self, path: str | Path, meta: DemoMeta, row_group_size: int = ROW_GROUP):
        self.path, self.meta, self.row_group_size = Path(path), meta, row_group_size
        self._writer: pq.ParquetWriter | None = None
        self._blocks = _Blocks()
        self.rows = 0

    def write(self, demos: Demos) -> None:
        if demos.meta != self.meta:
            raise SgfError("demos: a batch's metadata differs from the file's")
        table = to_table(demos)
        if self._writer is None:
            self._writer = pq.ParquetWriter(self.path, table.schema, **_WRITE_OPTS)
        elif not table.schema.equals(self._writer.schema, check_metadata=False):
            raise SgfError("demos: a batch's columns differ from the file's")
        self._writer.write_table(table, row_group_size=self.row_group_size)
        self._blocks.add(table)
        self.rows += table.num_rows

    def close(self) -> None:
        if self._writer is None:
            raise SgfError("demos: nothing was written")
        check = {"block": self._blocks.block, "sha256": self._blocks.finish()}
        self._writer.add_key_value_metadata({CHECKSUM_KEY: json.dumps(check)})
        self._writer.close()
        if self.rows != self.meta.rows:
            raise SgfError(f"demos: wrote {self.rows} rows, the metadata says {self.meta.rows}")

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif self._writer is not None:
            self._writer.close()


def write_demos(path: str | Path, demos: Demos) -> None:
    """One Demos (all the file's rows) to `path`. Callers write to a temporary name and rename."""
    if demos.meta.rows != len(demos):
        raise SgfError(f"demos: {len(demos)} rows, the metadata says {demos.meta.rows}")
    with DemoWriter(path, demos.meta) as w:
        w.write(demos)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- reading ----------------------------------------------------------------------------------


def _open(path: str | Path) -> tuple[pq.ParquetFile, DemoMeta]:
    p = Path(path)
    if not p.exists():
        raise SgfError(f"demos: no such file {str(p)!r}")
    if not p.is_file():
        raise SgfError(f"demos: {p} is not a file")
    size = p.stat().st_size
    with open(p, "rb") as f:
        head = f.read(4)
        f.seek(max(size - 4, 0))
        tail = f.read(4)
    if head != b"PAR1":
        raise SgfError(f"demos: {p} is not a Parquet file")
    if size < 12 or tail != b"PAR1":
        raise SgfError(f"demos: {p} is truncated (no Parquet footer)")
    try:
        pf = pq.ParquetFile(p, memory_map=False)
        schema = pf.schema_arrow
    except (pa.ArrowException, OSError) as e:
        raise SgfError(f"demos: {p} is truncated or corrupt ({_first_line(e)})") from None
    md = schema.metadata or {}
    if META_KEY not in md:
        raise SgfError(f"demos: {p} has no sgf metadata (not a demo file written by sgf)")
    meta = DemoMeta.from_json(md[META_KEY])
    check_layouts(meta, meta.make_task())  # the file agrees with this sgf's definition of its own task
    _check_schema(schema, meta, pf.metadata.num_rows)
    return pf, meta


def _first_line(e: Exception) -> str:
    return (str(e).strip().splitlines() or [type(e).__name__])[0]


def _check_schema(schema: pa.Schema, meta: DemoMeta, num_rows: int) -> None:
    if num_rows != meta.rows:
        raise SgfError(f"demos: the file holds {num_rows} rows, its metadata says {meta.rows}")
    names = set(schema.names)
    for name in REQUIRED + (OPTIONAL if meta.with_obs else ()):
        if name not in names:
            raise SgfError(f"demos: column {name} missing")
    for name, want in SCALAR_TYPES.items():
        if str(schema.field(name).type) != want:
            raise SgfError(f"demos: column {name} is {schema.field(name).type}, expected {want}")
    for name, shape in shapes(meta).items():
        t = schema.field(name).type
        if isinstance(t, pa.FixedShapeTensorType):
            ok, got = t.value_type == pa.float32() and tuple(t.shape) == shape, f"{t.value_type}{list(t.shape)}"
        elif pa.types.is_fixed_size_list(t):  # a tool that dropped the extension type: the size must match
            ok, got = t.value_type == pa.float32() and t.list_size == int(np.prod(shape)), str(t)
        else:
            ok, got = False, str(t)
        if not ok:
            raise SgfError(f"demos: column {name} is {got}, expected float{list(shape)}")


def read_meta(path: str | Path, task: Task | None = None, augmented: bool | None = None) -> DemoMeta:
    """The metadata of a demo file, checked like `read_demos` checks it, without reading the rows."""
    _, meta = _open(path)
    check_against(meta, task if task is not None else meta.make_task(), augmented)
    return meta


def read_demos(path: str | Path, task: Task | None = None, *, augmented: bool | None = None,
               transitions: int | None = None, episodes: int | None = None) -> Demos:
    """Rows of a demo file as torch tensors, the file validated against what the caller expects.

    task: the task the caller works on; the file's task, every task parameter, N and the layouts
    must match it (None: the file's own task, whose layouts must still be this sgf's).
    augmented: True/False to require an augmented / an original file (None: either).
    transitions=M: the first M source transitions of the file, episode after episode (design: Demo files
    "What M counts"); episodes=M: the first M episodes. With an augmented file, every image of each
    selected source row comes with it (|G|·M rows for transitions=M). Neither: the whole file.
    """
    pf, meta = _open(path)
    check_against(meta, task if task is not None else meta.make_task(), augmented)
    if transitions is not None and episodes is not None:
        raise SgfError("demos: select transitions or episodes, not both")
    for name, v in (("transitions", transitions), ("episodes", episodes)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise SgfError(f"demos: {name} must be a positive integer, got {v!r}")
    if meta.augmented and meta.augmented.get("order") != SOURCE_MAJOR:
        raise SgfError(f"demos: augmented rows in unknown order {meta.augmented.get('order')!r}")
    stop = _stop_row(pf, meta, transitions, episodes)
    table = _read_prefix(pf, stop, path)
    return _to_demos(table, meta)


def _stop_row(pf: pq.ParquetFile, meta: DemoMeta, transitions: int | None, episodes: int | None) -> int:
    """Rows [0, stop) hold the selection: files are written episode after episode, and an augmented
    file keeps each source row's images together in source order."""
    if transitions is not None:
        if transitions > meta.source_rows:
            raise SgfError(f"demos: the file has {meta.source_rows} transitions, {transitions} requested")
        return transitions * meta.images
    if episodes is not None:
        if episodes > meta.episodes:
            raise SgfError(f"demos: the file has {meta.episodes} episodes, {episodes} requested")
        ep = _column_numpy(pf.read(columns=["episode"]).column("episode"))
        starts = np.flatnonzero(np.diff(ep, prepend=ep[0] - 1) != 0)
        return int(starts[episodes]) if episodes < len(starts) else meta.rows
    return meta.rows


def _read_prefix(pf: pq.ParquetFile, stop: int, path: str | Path) -> pa.Table:
    """Rows [0, stop), decoding no further than needed (a few rows of a big file cost a few pages), checked
    against the content checksum (read to the end of the last block touched, then cut)."""
    raw = (pf.metadata.metadata or {}).get(CHECKSUM_KEY)
    check = json.loads(raw) if raw else None  # files written before the checksum have none
    end, block = stop, 0
    if check:
        # The file's own block size, whatever this sgf's CHECK_BLOCK is: the digests are of its blocks.
        file_block = check.get("block") if isinstance(check, dict) else None
        if isinstance(file_block, bool) or not isinstance(file_block, int) or file_block < 1:
            raise SgfError(f"demos: {path} has a malformed content checksum: its block size is {file_block!r}, "
                           f"expected a positive integer")
        block = file_block
        end = min(pf.metadata.num_rows, -(-stop // block) * block)
    batches, rows = [], 0
    try:
        for batch in pf.iter_batches(batch_size=max(end, 1), use_threads=True):
            batches.append(batch.slice(0, end - rows))
            rows += batches[-1].num_rows
            if rows >= end:
                break
    except (pa.ArrowException, OSError) as e:
        raise SgfError(f"demos: {path} is corrupt ({_first_line(e)})") from None
    table = pa.Table.from_batches(batches, schema=pf.schema_arrow)
    if check:
        blocks = _Blocks(block)
        blocks.add(table)
        got, want = blocks.finish(), check["sha256"][: -(-end // block) if end else 0]
        bad = next((i for i, (a, b) in enumerate(zip(got, want, strict=False)) if a != b), None)
        if bad is not None or len(got) != len(want):
            first = (bad if bad is not None else min(len(got), len(want))) * block
            raise SgfError(f"demos: {path} is corrupt: its content checksum fails at rows {first}-"
                           f"{first + block - 1} (the file changed after it was written)")
    return table.slice(0, stop)


def _column_numpy(col: pa.ChunkedArray) -> np.ndarray:
    """A column as numpy: a view of the Arrow buffer when it is one chunk (bool columns, bit-packed
    in Arrow, are the exception), one concatenation otherwise."""
    arr = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
    if isinstance(arr, pa.ExtensionArray) and isinstance(arr.type, pa.FixedShapeTensorType):
        return arr.to_numpy_ndarray()
    if pa.types.is_fixed_size_list(arr.type):
        return arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), -1)
    return arr.to_numpy(zero_copy_only=False)


def _tensor(x: np.ndarray) -> torch.Tensor:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(x)


def _to_demos(table: pa.Table, meta: DemoMeta) -> Demos:
    sh = shapes(meta)
    cols: dict[str, Any] = {}
    for name in table.column_names:
        col = table.column(name)
        if col.null_count:
            raise SgfError(f"demos: column {name} has missing values")
        try:
            x = _column_numpy(col)
        except (pa.ArrowException, TypeError, ValueError):
            cols[name] = col.to_pylist()  # a non-numeric extra column: plain Python values
            continue
        if name in sh:
            x = x.reshape(len(x), *sh[name])
        cols[name] = _tensor(x) if x.dtype != object else x.tolist()  # non-numeric: a list
    for name in FLOAT_COLUMNS:
        if name in cols and name in sh:
            _check_finite(name, cols[name])
    if "action" in cols and len(cols["action"]):
        a = cols["action"].abs().amax(dim=tuple(range(1, cols["action"].dim())))
        if float(a.max()) > ACTION_BOX + 1e-6:  # collect and record store the clipped action: this is not theirs
            row = int(a.argmax())
            raise SgfError(f"demos: column action holds {float(a[row]):.3g} (row {row}), outside every task's action "
                           f"box [-{ACTION_BOX:g}, {ACTION_BOX:g}]")
    known = set(REQUIRED) | (set(OPTIONAL) if meta.with_obs else set())
    demos = Demos(meta=meta, **{k: v for k, v in cols.items() if k in known},
                  extra={k: v for k, v in cols.items() if k not in known})
    g = demos.g
    assert g is not None  # Demos.__post_init__ fills it in
    if len(demos) and (int(g.min()) < 0 or int(g.max()) >= (meta.images if meta.augmented else 1)):
        raise SgfError(f"demos: column g holds {int(g.max())}, outside the file's group {meta.group.get('name')}")
    return demos


__all__ = ["DemoWriter", "file_sha256", "read_demos", "read_meta", "to_table", "write_demos"]
