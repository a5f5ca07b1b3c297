"""The one error type users see: the CLI prints its message on one line and exits non-zero."""


class SgfError(ValueError):
    """Bad input or a failed precondition; the message names what is wrong."""


class SafetyStop(SgfError):
    """A run on a fleet that the safety layer stopped (a fault, the e-stop, a failed preflight): the robots
    were sent zeros. Its own exit code (3), so a script can tell it from bad input (2)."""


class Interrupted(Exception):
    """Ctrl-C during a long run, with how to continue it (the CLI prints it and exits 130; typer would turn a
    KeyboardInterrupt into a silent 130)."""
