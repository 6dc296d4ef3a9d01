"""The one exception type meant for users.

Anything raised as :class:`TeleprimError` carries a one-line message that names the file or
the option at fault; the CLI prints it and exits with status 2. Any other exception is a bug.
"""

from __future__ import annotations


class TeleprimError(ValueError):
    """A problem with the user's input: a file, an option or a model.

    A :class:`ValueError` too, so that callers catching ``ValueError`` for bad arguments keep
    working.
    """

    def __init__(self, message: str) -> None:
        # One line, always: the CLI prints exactly this.
        super().__init__(" ".join(str(message).split()))
