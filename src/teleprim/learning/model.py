"""The learned motion primitive: DMP parameters, the GMM over forcing terms, positions and
phase, and training metadata; its JSON file format.

The GMM's dimensions are ``[F_1 .. F_D, x_1 .. x_D, s]``. The per-DOF ``(F_d, x_d, s)``
marginals drive reproduction; the ``(x_d, s)`` marginals are what a clock estimator uses.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teleprim import io as tio
from teleprim.dmp.phase import KINDS, Phase, phase_from_dict
from teleprim.errors import TeleprimError
from teleprim.numerics.gmm import GMM
from teleprim.numerics.stacked import StackedRegressor

FORMAT = "teleprim.primitive"
SCHEMA_VERSION = 1
METHODS = ("em", "dtw-gmr", "dtw-dmp")


@dataclass
class Primitive:
    """A learned agent.

    Attributes
    ----------
    names : tuple of str
        DOF names from the recordings' headers.
    phase : DiscretePhase or RhythmicPhase
        Canonical system at the learned pace (``tau = 1``).
    gmm : GMM
        Over ``[F_1..F_D, x_1..x_D, s]`` for method ``"em"``, ``[F_1..F_D, s]`` for
        ``"dtw-dmp"`` and ``[x_1..x_D, s]`` for ``"dtw-gmr"`` (see :func:`layout`).
    goal, amplitude, start : array, shape (n_dofs,)
        DMP goal (rhythmic: mean position), amplitude ``a`` and the reference's start.
    scaled : array of bool, shape (n_dofs,)
        DOFs whose amplitude follows a new start/goal (discrete).
    alpha_x, beta_x : float
    method : str
    units : str
    training : dict
        Reference demo, sources, settings, log-likelihood history.
    """

    names: tuple[str, ...]
    phase: Phase
    gmm: GMM
    goal: np.ndarray
    amplitude: np.ndarray
    start: np.ndarray
    scaled: np.ndarray
    alpha_x: float
    beta_x: float
    method: str = "em"
    units: str = "as recorded"
    training: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._forcing: StackedRegressor | None = None
        self._envelope: StackedRegressor | None = None

    @property
    def kind(self) -> str:
        return self.phase.kind

    @property
    def n_dofs(self) -> int:
        return len(self.names)

    @property
    def layout(self) -> dict[str, Any]:
        """Where the GMM keeps forcing terms, positions and the phase."""
        return layout(self.method, self.n_dofs)

    @property
    def phase_index(self) -> int:
        return self.layout["phase"]

    def dof_index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise TeleprimError(f"unknown DOF {name!r}; the model has {', '.join(self.names)}") from None

    def dof_marginal(self, d: int, with_forcing: bool = True, with_position: bool = True) -> GMM:
        """Marginal of DOF ``d`` over ``(F_d, x_d, s)``, leaving out what is asked or absent."""
        lay = self.layout
        idx = ([lay["forcing"][d]] if with_forcing and lay["forcing"] else []) + \
              ([lay["position"][d]] if with_position and lay["position"] else []) + [lay["phase"]]
        return self.gmm.marginal(idx)

    @property
    def has_position(self) -> bool:
        return bool(self.layout["position"])

    @property
    def forcing_regressor(self) -> StackedRegressor:
        """Per-DOF GMR of ``F_d`` given ``(x_d, s)``, or given ``s`` for ``"dtw-dmp"``."""
        if self._forcing is None:
            marg = [self.dof_marginal(d) for d in range(self.n_dofs)]
            inputs = [1, 2] if self.has_position else [1]
            self._forcing = StackedRegressor(marg, inputs, [0])
        return self._forcing

    @property
    def envelope_regressor(self) -> StackedRegressor:
        """Per-DOF GMR of ``x_d`` given ``s``: the demonstrated position band at each phase."""
        if self._envelope is None:
            self._envelope = StackedRegressor(
                [self.dof_marginal(d, with_forcing=False) for d in range(self.n_dofs)], [1], [0])
        return self._envelope

    def reproduce(self, **kwargs: Any):
        """Autonomous rollout; see :func:`teleprim.learning.reproduce.rollout`."""
        from teleprim.learning.reproduce import rollout

        return rollout(self, **kwargs)

    # --- file format -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "schema_version": SCHEMA_VERSION,
            "kind": self.kind,
            "method": self.method,
            "dofs": list(self.names),
            "units": self.units,
            "dmp": {
                "phase": self.phase.to_dict(),
                "alpha_x": self.alpha_x,
                "beta_x": self.beta_x,
                "goal": self.goal.tolist(),
                "amplitude": self.amplitude.tolist(),
                "start": self.start.tolist(),
                "scaled": [bool(b) for b in self.scaled],
            },
            "gmm": {
                **self.gmm.to_dict(),
                "layout": self.layout,
            },
            "training": self.training,
        }

    def to_json(self) -> str:
        """The model file's text (strict JSON: no NaN or infinity)."""
        return json.dumps(tio.json_ready(self.to_dict()), indent=1, allow_nan=False) + "\n"

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model as JSON, atomically."""
        tio.write_text(path, self.to_json())

    @classmethod
    def from_dict(cls, d: Any, source: str = "<dict>") -> Primitive:
        return _from_dict(d, source)


def layout(method: str, n_dofs: int) -> dict[str, Any]:
    """GMM dimensions of each kind of variable for a learning method.

    ``em``: forcing terms, positions, phase; ``dtw-dmp``: forcing terms, phase;
    ``dtw-gmr``: positions, phase.
    """
    D = n_dofs
    forcing = list(range(D)) if method in ("em", "dtw-dmp") else []
    position = list(range(len(forcing), len(forcing) + D)) if method in ("em", "dtw-gmr") else []
    return {"forcing": forcing, "position": position, "phase": len(forcing) + len(position)}


def load_model(path: str | os.PathLike[str]) -> Primitive:
    """Load and validate a model file.

    Raises
    ------
    TeleprimError
        If the file is missing, not JSON, not a teleprim model, of another schema version or
        inconsistent.
    """
    path = Path(path)
    if not path.exists():
        raise TeleprimError(f"{path}: no such file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TeleprimError(f"{path}: cannot read model file ({exc.__class__.__name__})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TeleprimError(f"{path}: not a JSON file (line {exc.lineno}: {exc.msg})") from None
    return _from_dict(data, str(path))


def _finite(v: Any) -> float | None:
    """``v`` as a finite float, or None (bools and non-numbers are not numbers here)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _from_dict(d: Any, src: str) -> Primitive:
    def fail(msg: str) -> TeleprimError:
        return TeleprimError(f"{src}: {msg}")

    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise fail("not a teleprim model file (no 'format': 'teleprim.primitive')")
    version = d.get("schema_version")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise fail(f"schema version {d.get('schema_version')!r} is not supported (this teleprim reads {SCHEMA_VERSION})")
    try:
        kind = d["kind"]
        if kind not in KINDS:
            raise fail(f"unknown kind {kind!r}")
        method = d.get("method", "em")
        if method not in METHODS:
            raise fail(f"unknown method {method!r}")
        dofs = d["dofs"]
        if not isinstance(dofs, list) or not all(isinstance(n, str) for n in dofs):
            raise fail("'dofs' must be a list of names")
        names = tuple(dofs)
        D = len(names)
        if D == 0 or len(set(names)) != D:
            raise fail("'dofs' must be distinct names")
        dmp = d["dmp"]
        if not isinstance(dmp, dict) or not isinstance(dmp.get("phase"), dict):
            raise fail("'dmp' and 'dmp.phase' must be objects")
        ph = dmp["phase"]
        if ph.get("kind") != kind:
            raise fail("'dmp.phase' does not match the model kind")
        duration = _finite(ph.get("duration"))
        if not (duration is not None and duration > 0):
            raise fail("'dmp.phase.duration' must be a positive number")
        if kind == "discrete":
            s_end = _finite(ph.get("s_end", 0.01))
            if not (s_end is not None and 0 < s_end < 1):
                raise fail("'dmp.phase.s_end' must be a number in (0, 1)")
        phase = phase_from_dict(ph)
        vec = {}
        for key in ("goal", "amplitude", "start"):
            v = np.asarray(dmp[key], dtype=float)
            if v.shape != (D,) or not np.all(np.isfinite(v)):
                raise fail(f"'dmp.{key}' must be {D} finite numbers")
            vec[key] = v
        scaled = np.asarray(dmp.get("scaled", [False] * D), dtype=bool)
        if scaled.shape != (D,):
            raise fail(f"'dmp.scaled' must have {D} entries")
        g = d["gmm"]
        gmm = GMM.from_dict(g)
        lay = layout(method, D)
        if gmm.n_dims != lay["phase"] + 1:
            raise fail(f"GMM has {gmm.n_dims} dims, expected {lay['phase'] + 1} for {D} DOFs and method {method}")
        expect_circ = (lay["phase"],) if kind == "rhythmic" else ()
        if gmm.circular != expect_circ:
            raise fail("GMM circular dims do not match the model kind")
        alpha_x, beta_x = _finite(dmp["alpha_x"]), _finite(dmp["beta_x"])
        if not (alpha_x is not None and beta_x is not None and alpha_x > 0 and beta_x > 0):
            raise fail("'dmp.alpha_x' and 'dmp.beta_x' must be positive numbers")
    except TeleprimError:
        raise
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        what = f"missing entry {exc}" if isinstance(exc, KeyError) else str(exc).split("\n")[0]
        raise fail(f"malformed model ({what})") from None
    training = d.get("training", {})
    return Primitive(
        names=names, phase=phase, gmm=gmm, goal=vec["goal"], amplitude=vec["amplitude"],
        start=vec["start"], scaled=scaled, alpha_x=alpha_x, beta_x=beta_x, method=method,
        units=str(d.get("units", "as recorded")), training=training if isinstance(training, dict) else {},
    )
