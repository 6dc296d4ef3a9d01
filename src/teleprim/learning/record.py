"""What learning records about itself: :class:`TrainingRecord`, a model's ``training`` entry.

Every field is optional in a model file (older files hold fewer; a hand-written one may
hold none), so every field here may be ``None``: not recorded. :meth:`TrainingRecord.to_dict`
writes the recorded fields only, in the order :func:`teleprim.learning.learn.learn` records
them; a record read from a file writes back the file's keys in the file's order, so a model
loaded and saved again is the same text. Values are kept as the file holds them (lists, not
arrays): the record is what is written, and readers convert what they compute with;
:meth:`TrainingRecord.recorded` gives a field a reader cannot do without, or a one-line error.

The file's schema (what a value may be) is
:data:`teleprim.learning.model.TRAINING_SCHEMA`; :func:`TrainingRecord.from_dict` takes a
``training`` entry that passed it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from teleprim.errors import TeleprimError


def _recorded(obj: Any, file_keys: tuple[str, ...] = ()) -> dict[str, Any]:
    """The fields of a record dataclass that are not None, in field order, nested records
    as dicts; the keys of ``file_keys`` first, in that order, even if None (a file's
    ``null``), so that a file read and written again is the same text."""
    out: dict[str, Any] = {}
    names = [f.name for f in fields(obj) if f.init and not f.name.startswith("_")]
    for name in list(file_keys) + [n for n in names if n not in file_keys]:
        v = getattr(obj, name)
        if v is not None or name in file_keys:
            out[name] = v.to_dict() if hasattr(v, "to_dict") else v
    return out


@dataclass(frozen=True)
class TrainingSettings:
    """The fit's settings as recorded (``training.settings``).

    Attributes
    ----------
    seed : int or None
        Recorded only: the initialisation is deterministic.
    tol : float or None
        The EM's stopping threshold per sample.
    max_iter : int or None
    window : float or None
        Savitzky–Golay window, seconds.
    reg_relative : float or None
        Covariance regularisation relative to each dimension's variance.
    """

    seed: int | None = None
    tol: float | None = None
    max_iter: int | None = None
    window: float | None = None
    reg_relative: float | None = None

    _file_keys: tuple[str, ...] = field(default=(), repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The recorded settings, in field order (read from a file: in the file's order)."""
        return _recorded(self, self._file_keys)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingSettings:
        """From a checked ``training.settings`` entry (its keys are this class's fields)."""
        return cls(**d, _file_keys=tuple(d))


@dataclass(frozen=True)
class TrainingRecord:
    """How a model was learned (a model file's ``training``).

    Attributes
    ----------
    reference : int or None
        Index of the reference demo.
    sources : list of str or None
        Each demo's file (or label), shape (n_demos,).
    durations : list of float or None
        Each demo's duration, seconds, shape (n_demos,).
    n_samples : int or None
        Samples per demo after re-sampling.
    components : int or None
        K.
    components_rule : str or None
        ``"given"`` or the rule that chose K.
    alignment : str or None
        ``"sequence"``, ``"literal"`` or ``"dtw"``.
    aligned_on : str or None
        What the phases were estimated from, in words.
    log_likelihood : list of float or None
        The objective per iteration (a file holds ``null`` where it was not finite).
    retimed : bool or None
        The demos were re-timed by their estimated phases before the final fit.
    encoding : str or None
        The final GMM's encoding, ``"tiled"`` or ``"em"``.
    retimed_log_likelihood : list of float or None
        The final fit's objective per iteration (empty when there was none).
    iterations : int or None
    converged : bool or None
    backward_steps : list of int or None
        Per demo, consecutive samples whose estimated phase decreases.
    fit_seconds : float or None
        Wall time of the fit.
    settings : TrainingSettings or None
    progress : list of list of float or None
        Per demo, the estimated progress at each re-sampled sample, shape (n_demos, n).
    times : list of list of float or None
        Per demo, its own time at each re-sampled sample, shape (n_demos, n).
    clock : list of float or None
        Discrete, re-timed: the model's clock against the reference's at
        ``linspace(0, 1, n)`` (:func:`teleprim.learning.features.common_clock`).
    """

    reference: int | None = None
    sources: list[str] | None = None
    durations: list[float] | None = None
    n_samples: int | None = None
    components: int | None = None
    components_rule: str | None = None
    alignment: str | None = None
    aligned_on: str | None = None
    log_likelihood: Sequence[float | None] | None = None
    retimed: bool | None = None
    encoding: str | None = None
    retimed_log_likelihood: Sequence[float | None] | None = None
    iterations: int | None = None
    converged: bool | None = None
    backward_steps: list[int] | None = None
    fit_seconds: float | None = None
    settings: TrainingSettings | None = None
    progress: list[list[float]] | None = None
    times: list[list[float]] | None = None
    clock: list[float] | None = None
    #: The keys of the file entry this record was read from, in the file's order
    #: (:meth:`from_dict`); :meth:`to_dict` writes them back so.
    _file_keys: tuple[str, ...] = field(default=(), repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """The model file's ``training`` entry: the recorded fields, in field order (a
        record read from a file: in the file's order, a ``null`` kept).

        A new dict each call (callers may change it).
        """
        return _recorded(self, self._file_keys)

    def recorded(self, name: str) -> Any:
        """The field ``name``, which a caller needs: a model file may lack any of them.

        Raises
        ------
        TeleprimError
            If the record does not hold it (naming ``training.<name>``).
        """
        value = getattr(self, name)
        if value is None:
            raise TeleprimError(f"the model's training record holds no {name} (training.{name}); "
                                "learn the model again to have it")
        return value

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingRecord:
        """From a ``training`` entry that passed
        :data:`~teleprim.learning.model.TRAINING_SCHEMA` (its keys are this class's fields).
        """
        values = dict(d)
        if "settings" in values:
            values["settings"] = TrainingSettings.from_dict(values["settings"])
        return cls(**values, _file_keys=tuple(d))
