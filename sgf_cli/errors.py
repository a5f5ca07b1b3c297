"""The one error type users see: the CLI prints its message on one line and exits non-zero."""


class SgfError(ValueError):
    """Bad input or a failed precondition; the message names what is wrong."""
