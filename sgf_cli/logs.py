"""Diagnostics through `logging`, set up once by the CLI (`sgf -v | -q`, `--log-file`).

Results (the `wrote OUT: ...` summaries, tables) go to stdout with typer.echo; everything else (progress
notes, warnings) is a log record on stderr, so `sgf ... > out.txt` keeps only the results. Library and
stage modules log to `logging.getLogger(__name__)` and never configure handlers: `configure` does, on the
root logger, writing through tqdm.write so that a line under a progress bar does not garble it.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sgf_cli.errors import SgfError

if TYPE_CHECKING:
    from tqdm import tqdm

PACKAGES = ("sgf_cli", "stages")  # the loggers whose INFO and DEBUG records are shown (others: warnings only)
FILE_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"

_installed: list[logging.Handler] = []
_quiet = False
exit_log = logging.getLogger("sgf.exit")  # the CLI's final error line, for the log file only (stderr has it)
exit_log.propagate = False
exit_log.addHandler(logging.NullHandler())


class TqdmHandler(logging.Handler):
    """Each record on the current sys.stderr (looked up per record: a sweep worker redirects it into its
    job's log) through tqdm.write, which clears any progress bar there, writes the line and redraws it."""

    def emit(self, record: logging.LogRecord) -> None:
        from tqdm import tqdm

        try:
            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:
            self.handleError(record)


class ConsoleFormatter(logging.Formatter):
    """INFO as the bare message; other levels prefixed like the CLI's errors ('warning: ...', 'debug: ...');
    a record from outside sgf names its logger ('warning: matplotlib: ...')."""

    PREFIX = {logging.DEBUG: "debug: ", logging.INFO: "", logging.WARNING: "warning: ", logging.ERROR: "error: ",
              logging.CRITICAL: "error: "}

    def format(self, record: logging.LogRecord) -> str:
        msg = super().format(record)
        ours = record.name.split(".")[0] in PACKAGES
        return self.PREFIX.get(record.levelno, "") + ("" if ours else f"{record.name}: ") + msg


def configure(verbosity: int = 0, log_file: str | Path | None = None) -> None:
    """verbosity 1: DEBUG records on stderr too; 0: INFO and above; -1: warnings and errors only, and no
    progress bars. log_file: every record (DEBUG and above) with its time, in addition to stderr (appended).
    Calling it again replaces the earlier setup."""
    global _quiet
    shutdown()
    _quiet = verbosity < 0
    console = TqdmHandler()
    console.setLevel(logging.DEBUG if verbosity > 0 else logging.WARNING if verbosity < 0 else logging.INFO)
    console.setFormatter(ConsoleFormatter())
    handlers: list[logging.Handler] = [console]
    if log_file is not None:
        try:
            Path(log_file).parent.mkdir(parents=True, exist_ok=True)
            f = logging.FileHandler(log_file, encoding="utf-8")
        except OSError as e:
            raise SgfError(f"--log-file: cannot write {log_file} ({e.strerror or e})") from None
        f.setLevel(logging.DEBUG)
        f.setFormatter(logging.Formatter(FILE_FORMAT))
        handlers.append(f)
        exit_log.addHandler(f)
    root = logging.getLogger()
    for h in handlers:
        root.addHandler(h)
    _installed.extend(handlers)
    level = min(h.level for h in handlers)
    for name in PACKAGES:
        logging.getLogger(name).setLevel(level)


def shutdown() -> None:
    """Remove (and close: the log file is flushed) what `configure` installed."""
    global _quiet
    for h in _installed:
        logging.getLogger().removeHandler(h)
        exit_log.removeHandler(h)
        h.close()
    _installed.clear()
    _quiet = False
    for name in PACKAGES:
        logging.getLogger(name).setLevel(logging.NOTSET)


def progress(iterable: Any = None, **kwargs: Any) -> tqdm:
    """A tqdm progress bar on stderr, hidden under `sgf -q`."""
    from tqdm import tqdm

    kwargs.setdefault("file", sys.stderr)
    kwargs["disable"] = kwargs.get("disable", False) or _quiet
    return tqdm(iterable, **kwargs)
