"""The one error type users see: the CLI prints its message on one line and exits non-zero."""


class SgfError(ValueError):
    """Bad input or a failed precondition; the message names what is wrong."""


class Interrupted(Exception):
    """Ctrl-C during a long run, with how to continue it (the CLI prints it and exits 130; typer would turn a
    KeyboardInterrupt into a silent 130)."""
