"""User-facing errors: the CLI prints their message on one line and exits non-zero."""


class CofineError(Exception):
    """Bad input or a state the user must fix. The message names the input and the fix."""
