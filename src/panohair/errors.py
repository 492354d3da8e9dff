"""One way of reporting bad input.

Library code raises :class:`InputError` with a message that names the problem; the CLI turns it
into a single line on stderr and a non-zero exit status. Keep messages to one line: what is wrong
and, where it helps, what would be accepted.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input from a user: a file, an option value, an image, a checkpoint.

    Raised by library code; ``panohair.cli`` prints ``panohair <command>: error: <message>`` and
    exits with status 2. Subclasses ValueError so that library callers can catch it generically.
    """

    exit_code = 2

    def __init__(self, message: str):
        # One line only: a multi-line message would break the CLI contract.
        super().__init__(" ".join(str(message).split()))


def require(condition: bool, message: str) -> None:
    """Raise :class:`InputError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise InputError(message)
