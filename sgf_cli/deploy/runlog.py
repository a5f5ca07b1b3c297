"""What a deploy run leaves: its log (one row per tick) and how it ended."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class RunLog:
    rows: dict[str, list] = field(default_factory=dict)

    def add(self, **cols: Any) -> None:
        for k, v in cols.items():
            self.rows.setdefault(k, []).append(v)

    def __len__(self) -> int:
        return len(next(iter(self.rows.values()), []))

    def table(self, metadata: dict[str, Any] | None = None):
        """The log as an Arrow table: scalars as columns, arrays as fixed-size float32 lists."""
        import json

        import pyarrow as pa

        cols = {}
        for k, vs in self.rows.items():
            first = np.asarray(vs[0])
            if first.ndim == 0:
                cols[k] = pa.array(np.asarray(vs))
            else:
                flat = np.asarray(vs, dtype=np.float32 if first.dtype.kind == "f" else first.dtype)
                flat = flat.reshape(len(vs), -1)
                cols[k] = pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel()), flat.shape[1])
        table = pa.table(cols)
        if metadata is not None:
            table = table.replace_schema_metadata({b"sgf.deploy": json.dumps(metadata, default=float)})
        return table


@dataclass
class RunResult:
    completed: bool
    reason: str
    log: RunLog
    preflight: dict[str, Any]
    events: list[dict]
    stopped_confirmed: bool = False
    interrupted: str = ""
