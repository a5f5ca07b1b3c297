"""Outputs that are safe to write: atomic, claimed, and never in place of something sgf did not make.

A failed or killed run leaves earlier outputs untouched and no half-written file behind (everything is
written under a temporary name beside the target and renamed at the end). Before any work, a stage claims
its output (`claim`): a folder is replaced only if sgf wrote it (it holds MARKER) or is empty, never when it
is, or holds, one of the stage's inputs, never when it is a file; and one run at a time writes it (an
exclusive lock on a hidden `.NAME.lock` beside it).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sgf_cli.errors import SgfError

MARKER = ".sgf-output"  # in every folder sgf writes: a later run may replace that folder, and only such a one
MARKER_TEXT = "written by sgf; a later sgf run may replace this folder whole\n"


@contextlib.contextmanager
def atomic_file(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success it replaces `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=(suffix or path.suffix) + ".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes owner-only files; outputs are ordinary files
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside `path`; on success it replaces `path` whole (see replace_dir)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes owner-only folders; outputs are ordinary ones
        replace_dir(tmp, path, force=force)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def partial_dir(out: Path) -> Path:
    """Where an unfinished run of `out` keeps its checkpoints (resumable with --resume)."""
    return out.with_name(out.name + ".partial")


def replace_dir(src: Path, dst: Path, force: bool = False) -> None:
    """Move the finished folder `src` to `dst`, marked as sgf's. An existing `dst` is replaced only if it is
    a folder sgf wrote or an empty one (or with `force`): the same rule `claim` checks before the work."""
    src, dst = Path(src), Path(dst)
    _refuse_foreign(dst, force)
    (src / MARKER).write_text(MARKER_TEXT)
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)


def _refuse_foreign(out: Path, force: bool) -> None:
    if out.is_file() or (out.exists() and not out.is_dir()):
        raise SgfError(f"out: {out} is a file, not a folder; name a new folder (nothing was written)")
    if out.is_dir() and not force and not (out / MARKER).is_file() and any(out.iterdir()):
        raise SgfError(f"out: {out} is a folder sgf did not write (no {MARKER} in it); refusing to replace it "
                       "(name a new folder, or --force to replace it)")


def check_out(out: str | Path, inputs: tuple[str | Path, ...] = (), *, folder: bool = True,
              force: bool = False) -> Path:
    """Refuse an output that a run would destroy something with: the folder it runs in (or one above it),
    one of its inputs or a folder holding one, a file where a folder goes (or the reverse), and, unless
    `force`, a non-empty folder sgf did not write. Raises SgfError naming it; touches nothing."""
    out = Path(out)
    if out.is_symlink():
        raise SgfError(f"out: {out} is a symbolic link; name the folder itself")
    where = out.resolve()
    here = Path.cwd().resolve()
    if where == here or where in here.parents:
        raise SgfError(f"out: {out} is the folder this runs in (or holds it); name a new folder below it")
    for inp in inputs:
        src = Path(inp).resolve()
        if src == where or where in src.parents:
            raise SgfError(f"out: {out} is, or holds, the input {inp}; writing it would delete that input "
                           "(name another output)")
    if folder:
        _refuse_foreign(out, force)
    elif out.is_dir():
        raise SgfError(f"out: {out} is a folder; name a file")
    return out


@contextlib.contextmanager
def claim(out: str | Path, inputs: tuple[str | Path, ...] = (), *, folder: bool = True,
          force: bool = False) -> Iterator[Path]:
    """check_out, then hold an exclusive lock on the output for the whole run: a second run into the same
    output is refused at once, not interleaved with the first. The lock file's creation also proves the
    output's folder is writable before any work (a deploy finds out before the robots move)."""
    out = check_out(out, inputs, folder=folder, force=force)
    lock = out.parent / f".{out.name}.lock"
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as e:
        raise SgfError(f"out: cannot write {out} ({e.strerror or e})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise SgfError(f"out: {out} is being written by another sgf run (pid {holder}); wait for it, or "
                           "name another output") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the holder finished and removed it as we opened it
            raise SgfError(f"out: {out} was being written by another sgf run just now; run again")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield out
        finally:
            with contextlib.suppress(OSError):
                lock.unlink()
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def finite_json(x: Any) -> Any:
    """NaN (no value) as JSON null: json.dumps writes NaN, which is not JSON, and never asks `default` about
    a float."""
    if isinstance(x, float) and x != x:
        return None
    if isinstance(x, dict):
        return {k: finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_json(v) for v in x]
    return x


def write_json(path: str | Path, obj: Any) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_jsonable) + "\n")


SCORES = "scores.json"  # beside every metrics.json a DVC stage writes: what dvc.yaml declares as its metrics


def scores(metrics: dict[str, Any]) -> dict[str, float | int]:
    """The numbers of a metrics record, for `dvc metrics show/diff`: every finite int or float, nested keys
    flattened as 'a.b'. Strings (task, algo, paths, hashes), booleans, lists (curves, events), None and NaN
    stay in metrics.json only, the full record that sgf report, sgf study and the sweep read."""
    out: dict[str, float | int] = {}

    def walk(x: Any, key: str) -> None:
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{key}.{k}" if key else str(k))
        elif getattr(x, "ndim", None) == 0 and hasattr(x, "item"):  # a numpy or torch scalar
            walk(x.item(), key)
        elif isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x):
            out[key] = x

    walk(metrics, "")
    return dict(sorted(out.items()))


def write_metrics(folder: str | Path, metrics: dict[str, Any]) -> None:
    """FOLDER/scores.json (the numbers, see `scores`), then FOLDER/metrics.json (the full record): a reader
    that takes metrics.json as the sign of a complete output finds its scores beside it."""
    folder = Path(folder)
    write_json(folder / SCORES, scores(metrics))
    write_json(folder / "metrics.json", metrics)


def _jsonable(x: Any) -> Any:
    if hasattr(x, "item"):
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
