"""The one exception type for bad input.

Anything a user can get wrong (a missing file, a negative baseline, an
unknown water type) raises :class:`InputError` with a message of one line.
The command line turns it into that line on stderr and exit code 2.
"""


class InputError(ValueError):
    """Bad input from the user; the message is shown as is, on one line."""


class RunError(RuntimeError):
    """A run that could not finish for a reason outside the input (a worker lost); one line, exit 1."""
