"""`sgf augment`: SGDA, a demo file under every element of a group, with its provenance."""

from __future__ import annotations

import logging
import resource
import sys
import time
from pathlib import Path

import torch
import typer

from sgf_cli.config import AugmentConfig, TaskConfig, make_task
from sgf_cli.data import DemoWriter, augment, augmented_meta, concat, file_sha256, read_demos, read_meta, replay
from sgf_cli.envs import TaskParamError
from sgf_cli.errors import SgfError
from sgf_cli.logs import progress
from sgf_cli.symmetry import parse_group
from stages.io import atomic_file, claim

CHUNK = 16384  # source rows per written batch (x |G| rows: one row group)
EXACT_TOLERANCE = 1e-3  # an exact symmetry's images replay to rounding (~1e-5 at most); more is a bug
logger = logging.getLogger(__name__)


def run(cfg: AugmentConfig, src: str | Path, out: str | Path, expect: TaskConfig | None = None) -> dict:
    with claim(out, (src,), folder=False):
        return _run(cfg, Path(src), Path(out), expect)


def _run(cfg: AugmentConfig, src: Path, out: Path, expect: TaskConfig | None) -> dict:
    try:
        group = parse_group(cfg.group)
    except ValueError as e:
        raise SgfError(f"augment.{e}") from None
    meta = read_meta(src)
    task = make_task(expect) if expect is not None else meta.make_task()
    if meta.augmented:
        raise SgfError(f"demos: {src} is already augmented ({meta.augmented.get('group')})")
    try:
        task.require_symmetry(group, cfg.approximate)
    except TaskParamError as e:
        raise SgfError(f"augment.{e}") from None
    t0 = time.perf_counter()
    demos = read_demos(src, task, augmented=False)
    dropped = sorted(demos.extra)
    exact = task.is_exact_symmetry(group)
    out_meta = augmented_meta(meta, group, exact, file_sha256(src), src.name)
    # The rows --check replays, drawn up front and picked from each batch as it is written.
    gen = torch.Generator().manual_seed(cfg.seed)
    picks = torch.randperm(out_meta.rows, generator=gen)[: cfg.check].sort().values
    checked, sources = [], []
    with atomic_file(out) as tmp, DemoWriter(tmp, out_meta) as writer:
        for start in progress(range(0, len(demos), CHUNK), desc=f"augment {group.name}", unit="batch", leave=False):
            part = augment(demos.rows(slice(start, start + CHUNK)), task, group, out_meta)
            writer.write(part)
            lo = start * group.order
            mine = picks[(picks >= lo) & (picks < lo + len(part))] - lo
            if mine.numel():
                checked.append(part.rows(mine))
                sources.append(part.rows(mine - mine % group.order))  # each source row leads its images
        check = replay(task, concat(checked), concat(sources)) if checked else None
        # With the source rows given, replay measures source_state and excess: neither is None here.
        if (check is not None and check.source_state is not None and meta.producer.get("stage") == "collect"
                and check.source_state > EXACT_TOLERANCE):
            raise SgfError(f"augment: the demos' own rows deviate by {check.source_state:.3g} from the simulator "
                           f"they were collected in (~1e-6 expected): the file is corrupt or not of this task; "
                           "no file written")
        if check is not None and check.excess is not None and exact and check.excess > EXACT_TOLERANCE:
            raise SgfError(f"augment: replayed images deviate by {check.excess:.3g} more than their source rows "
                           f"(exact {group.name} should give ~1e-6); no file written")
    seconds = time.perf_counter() - t0
    peak = _peak_rss_mib()
    typer.echo(f"wrote {out}: {out_meta.rows} transitions ({len(demos)} x {group.order}, {group.name} "
               f"{'exact' if exact else 'approximate'}) in {seconds:.1f} s, peak memory {peak:.0f} MiB")
    if dropped:
        logger.warning("augment: extra columns %s are not transformable and were left out", ", ".join(dropped))
    if check is not None:
        typer.echo(f"check: {check.rows} random augmented transitions replayed: max |step(s,a) - s'| "
                   f"{check.state:.3g} ({check.source_state:.3g} for their source rows, at most "
                   f"{check.excess:.3g} beyond them), max |reward diff| {check.reward:.3g}, "
                   f"{check.flags} flag mismatches")
    return {"rows": out_meta.rows, "seconds": seconds, "peak_rss_mib": peak,
            "check": check.summary() if check else None}


def _peak_rss_mib() -> float:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / (1024 * 1024) if sys.platform == "darwin" else kb / 1024
