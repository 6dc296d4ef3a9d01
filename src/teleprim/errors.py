"""The exceptions meant for users.

Anything raised as :class:`TeleprimError` carries a one-line message that names the file or
the parameter at fault; the CLI prints it and exits with status 2. Any other exception is a bug.

The subclasses say what was wrong, for callers that react differently (a file dialog asks
for another file, a form marks a field, a controller retries later):

============================  ==============================================================
:class:`InputFileError`       an input file is missing, unreadable, too large, not valid
                              JSON, CSV or NPZ, or (demos, recordings) holds invalid data
:class:`ModelFileError`       a model file (or dict) that is JSON but not a valid model: a
                              foreign format, a schema version, a field out of its domain;
                              an :class:`InputFileError` too
:class:`ArgumentError`        an argument of a public function (or a CLI option) is out of
                              its domain; ``parameter`` names it
:class:`OutputError`          an output is refused (it is an input, another output, a link
                              or a special file) or cannot be written; nothing was changed
============================  ==============================================================

Library messages name parameters (``seed``), never CLI options (``--seed``): the CLI
translates an :class:`ArgumentError`'s ``parameter`` into its option when it prints.
"""

from __future__ import annotations


class TeleprimError(ValueError):
    """A problem with the user's input: a file, an argument or a model.

    A :class:`ValueError` too, so that callers catching ``ValueError`` for bad arguments keep
    working.

    Parameters
    ----------
    message : str
        What is wrong, naming the file or the parameter; folded onto one line.
    """

    def __init__(self, message: str) -> None:
        # One line, always: the CLI prints exactly this.
        super().__init__(" ".join(str(message).split()))


class InputFileError(TeleprimError):
    """An input file is missing, unreadable, too large or its contents are invalid."""


class ModelFileError(InputFileError):
    """A model file (or a model's dict) is readable JSON but not a valid teleprim model.

    Raised by :func:`teleprim.learning.model.load_model` and
    :meth:`~teleprim.learning.model.Primitive.from_dict`, naming the file (or the dict's
    source) and the field at fault. A file that cannot be read or is not JSON is an
    :class:`InputFileError`, as for any input.
    """


class ArgumentError(TeleprimError):
    """An argument of a public function is out of its domain.

    Parameters
    ----------
    message : str
        What is wrong; it names the parameter as the library spells it (``n_samples``).
    parameter : str or None
        That name, for a caller that maps it to its own (the CLI: ``--samples``).
    """

    def __init__(self, message: str, parameter: str | None = None) -> None:
        super().__init__(message)
        self.parameter = parameter

    def __reduce__(self):
        # Keep ``parameter`` across processes (study and sweep workers raise these).
        return type(self), (self.args[0], self.parameter)


class OutputError(TeleprimError):
    """An output path is refused before any work, or writing it failed; nothing was changed."""
