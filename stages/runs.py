"""What `sgf train` and `sgf train-expert` share about a run folder: which checkpoint `--resume` continues, and
which keys may change when it does. (Both write OUT.partial and rename it to OUT when done: stages.io.)"""

from __future__ import annotations

import shutil
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from sgf_cli.errors import SgfError

CHECKPOINT = "checkpoint.pt"
REWARD = "disc.pt"  # a run's learned reward: the discriminator at the end, and at each kept snapshot


def snapshot(run: Path, round_: int) -> Path:
    """The folder of a train run's reward as it stood after `round_` (train.reward_snapshots)."""
    return run / "snapshots" / f"r{round_:03d}"


def snapshot_rounds(run: Path) -> list[int]:
    """The rounds whose reward the run kept."""
    names = (p.parent.name for p in (run / "snapshots").glob(f"r*/{REWARD}"))
    return sorted(int(n[1:]) for n in names if n[1:].isdigit())


def checkpoint_to_resume(out: Path, work: Path) -> Path:
    """The unfinished run's checkpoint in OUT.partial; else a finished run's in OUT, which is copied to a fresh
    OUT.partial first so that more rounds extend it without touching OUT until they are done."""
    if (work / CHECKPOINT).is_file():
        return work / CHECKPOINT
    if (out / CHECKPOINT).is_file():
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(out, work)
        return work / CHECKPOINT
    raise SgfError(f"resume: no checkpoint in {work} or {out} (nothing to resume; run without --resume)")


def check_resumable(section: str, before: Mapping[str, Any], now: Mapping[str, Any], resumable: Collection[str]
                    ) -> None:
    """A resumed run continues the same training: every key of the section but the resumable ones as saved."""
    for key in sorted(now):
        if key not in resumable and key in before and before[key] != now[key]:
            raise SgfError(f"resume: {section}.{key} is {now[key]!r}, the checkpoint's {before[key]!r} (only "
                           f"{', '.join(sorted(resumable))} may change on --resume)")
