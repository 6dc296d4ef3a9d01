"""The learned motion primitive: DMP parameters, the GMM over forcing terms, positions and
phase, and training metadata; its JSON file format.

The GMM's dimensions are ``[F_1 .. F_D, x_1 .. x_D, s]``. The per-DOF ``(F_d, x_d, s)``
marginals drive reproduction; the ``(x_d, s)`` marginals are what a clock estimator uses.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from teleprim import io as tio
from teleprim import schema as S
from teleprim.dmp.phase import (
    KINDS,
    MAX_DURATION,
    MIN_DURATION,
    MIN_S_END,
    Phase,
    phase_class,
    phase_from_dict,
)
from teleprim.errors import ModelFileError, TeleprimError
from teleprim.learning.record import TrainingRecord
from teleprim.numerics.gmm import GMM, MAX_COMPONENTS
from teleprim.numerics.stacked import StackedRegressor

if TYPE_CHECKING:
    from teleprim.learning.reproduce import Rollout

FORMAT = "teleprim.primitive"
SCHEMA_VERSION = 1
#: The learning methods a model file may name (their GMM layouts: :data:`LAYOUTS`).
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
    training : TrainingRecord
        Reference demo, sources, settings, log-likelihood history, estimated phases.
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
    training: TrainingRecord = field(default_factory=TrainingRecord)

    def __post_init__(self) -> None:
        self._forcing: StackedRegressor | None = None
        self._envelope: StackedRegressor | None = None
        self._envelope_memo: dict[tuple[bytes, bool], Any] = {}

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
    def has_forcing(self) -> bool:
        """The GMM holds forcing terms: the model is a DMP (not ``dtw-gmr``'s positions)."""
        return bool(self.layout["forcing"])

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

    def __getstate__(self) -> dict:
        # The band kept on the clock's grids (envelope_on) is recomputed where it is needed: a
        # model sent to a worker process does not carry it.
        state = self.__dict__.copy()
        state["_envelope_memo"] = {}
        return state

    #: Phase grids whose band :meth:`envelope_on` keeps (the oldest goes first).
    ENVELOPE_MEMO = 16

    def envelope_on(self, s: np.ndarray, return_var: bool = False) -> Any:
        """:attr:`envelope_regressor`'s prediction at the phases ``s`` (shape (G,)) on every DOF:
        the mean, shape (n_dofs, G, 1), and with ``return_var`` the variance too, as read-only
        arrays, computed once per grid and kept: the clock and the phase filter of every session
        on this model ask for the same few grids (~25 ms each)."""
        s = np.ascontiguousarray(s, dtype=float).reshape(-1)
        key = (s.tobytes(), bool(return_var))
        hit = self._envelope_memo.get(key)
        if hit is None:
            S = np.ascontiguousarray(np.broadcast_to(s.reshape(1, -1, 1), (self.n_dofs, s.size, 1)))
            out = self.envelope_regressor.predict(S, return_var=return_var)
            hit = tuple(out) if return_var else (out,)
            for a in hit:
                a.flags.writeable = False
            if len(self._envelope_memo) >= self.ENVELOPE_MEMO:
                self._envelope_memo.pop(next(iter(self._envelope_memo)))
            self._envelope_memo[key] = hit
        return hit if return_var else hit[0]

    def reproduce(self, **kwargs: Any) -> Rollout:
        """Autonomous rollout; see :func:`teleprim.learning.reproduce.rollout`.

        The arguments are checked first (:func:`check_reproduce_arguments`): a bad one raises
        :class:`~teleprim.errors.TeleprimError` naming it, and so does a rollout of more than
        :data:`~teleprim.learning.reproduce.MAX_ROLLOUT_STEPS` steps, before any work.
        """
        from teleprim.learning.reproduce import rollout

        return rollout(self, **check_reproduce_arguments(self, kwargs))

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
            "training": self.training.to_dict(),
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


#: Temporal scaling accepted by :meth:`Primitive.reproduce`: ``tau`` in ``[1/MAX_TAU, MAX_TAU]``.
MAX_TAU = 1e3
#: Largest rhythmic amplitude scaling (and smallest, as 1 / this) of a reproduction.
MAX_AMPLITUDE_SCALE = 1e3


def check_reproduce_arguments(model: Primitive, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Check the arguments of :meth:`Primitive.reproduce`; return them, converted.

    ``start`` and ``goal``: ``n_dofs`` finite numbers within :func:`argument_range`; ``tau`` in
    ``[1/MAX_TAU, MAX_TAU]``; ``dt``, ``cycles``, ``max_duration`` positive and finite, ``dt``
    at most the movement's duration / tau, and
    together at most :data:`~teleprim.learning.reproduce.MAX_ROLLOUT_STEPS` steps;
    ``amplitude`` non-zero within ``MAX_AMPLITUDE_SCALE``; ``start_phase`` finite (discrete:
    in ``(0, 1]``); ``start_samples`` an integer in [2, 100000]; ``feedback`` a boolean.
    Other names are passed on unchanged.

    Raises
    ------
    TeleprimError
        Naming the argument.
    """
    from teleprim.learning.reproduce import MAX_ROLLOUT_STEPS

    out = dict(kwargs)
    D = model.n_dofs
    low, high = argument_range(model)
    for key in ("start", "goal"):
        if out.get(key) is not None:
            out[key] = S.vector(key, out[key], D, low, high)
    positive = S.Number(0, lo_open=True)
    for key, spec in (("tau", S.Number(1.0 / MAX_TAU, MAX_TAU)), ("dt", positive), ("cycles", positive),
                      ("start_samples", S.Number(2, 100_000, integer=True)), ("feedback", S.Boolean())):
        if key in out:
            out[key] = S.argument(key, out[key], spec)
    if out.get("max_duration") is not None:
        out["max_duration"] = S.argument("max_duration", out["max_duration"], positive)
    if out.get("start_phase") is not None:
        # A cycle's phase may be given unwrapped; a movement's lies in (0, 1].
        spec = S.Number(-1e6, 1e6) if model.phase.circular else S.Number(0, 1, lo_open=True)
        out["start_phase"] = float(S.argument("start_phase", out["start_phase"], spec))
    if "amplitude" in kwargs:
        a = out["amplitude"]
        scalar = np.ndim(a) == 0
        amp = S.vector("amplitude", [a] * D if scalar else a, D, -MAX_AMPLITUDE_SCALE, MAX_AMPLITUDE_SCALE)
        if np.any(np.abs(amp) < 1.0 / MAX_AMPLITUDE_SCALE):
            raise TeleprimError(f"amplitude must be non-zero, at least {1.0 / MAX_AMPLITUDE_SCALE:g} in size")
        out["amplitude"] = float(amp[0]) if scalar else amp
    tau, dt = float(out.get("tau", 1.0)), float(out.get("dt", 0.01))
    T = model.phase.duration / tau
    if model.phase.circular:
        span, what = float(out.get("cycles", 1.0)) * T, f"{out.get('cycles', 1.0):g} cycles of {T:g} s"
    else:
        span = float(out["max_duration"]) if out.get("max_duration") else 3.0 * T
        what = f"up to {span:g} s"
    if dt > T:
        raise TeleprimError(f"dt {dt:g} s is longer than the movement ({T:g} s at tau {tau:g})")
    steps = span / dt
    if not steps <= MAX_ROLLOUT_STEPS:
        raise TeleprimError(f"the reproduction would take {steps:.3g} steps ({what} at dt {dt:g} s), more than "
                            f"the {MAX_ROLLOUT_STEPS} allowed: raise dt or lower cycles/duration")
    return out


#: Per method, which blocks of ``n_dofs`` dimensions its GMM holds before the phase, in order.
LAYOUTS: dict[str, tuple[str, ...]] = {
    "em": ("forcing", "position"), "dtw-gmr": ("position",), "dtw-dmp": ("forcing",)}


def layout(method: str, n_dofs: int) -> dict[str, Any]:
    """GMM dimensions of each kind of variable for a learning method (:data:`LAYOUTS`).

    ``em``: forcing terms, positions, phase; ``dtw-dmp``: forcing terms, phase;
    ``dtw-gmr``: positions, phase.
    """
    blocks = LAYOUTS[method]
    out: dict[str, Any] = {"forcing": [], "position": []}
    for i, name in enumerate(blocks):
        out[name] = list(range(i * n_dofs, (i + 1) * n_dofs))
    return {**out, "phase": len(blocks) * n_dofs}


def load_model(path: str | os.PathLike[str]) -> Primitive:
    """Load and validate a model file (see :data:`MODEL_SCHEMA` and :func:`validate_model`).

    Raises
    ------
    ModelFileError
        If the file is JSON but not a teleprim model, of another schema version, or fails
        validation; the message names the file and the field.
    InputFileError
        If the file is missing, not a regular file, too large or not JSON (both are
        :class:`~teleprim.errors.TeleprimError`).
    """
    from teleprim.inputs import read_json

    return _from_dict(read_json(path, "model"), str(path))


# --- the schema --------------------------------------------------------------------------

#: Most DOFs of a model.
MAX_DOFS = 32
#: Most training demos recorded in a model.
MAX_DEMOS = 10_000
#: Largest magnitude of any position, goal, amplitude or GMM mean (model units): far beyond any
#: workspace, and small enough that squares and products with the gains stay in float range.
MAX_MAGNITUDE = 1e12
#: Goals and starts in a model file lie within the range of its positions (the GMM's
#: position means) widened by this many times that range on each side.
FILE_MARGIN = 1.0
#: New starts and goals given to :meth:`Primitive.reproduce` may lie this many ranges out.
ARGUMENT_MARGIN = 100.0
#: Transformation-system gains: ``alpha_x`` and ``beta_x`` in ``[MIN_GAIN, MAX_GAIN]``. Below
#: it the spring (``alpha_x * beta_x``, 2500 here) is too weak to reach the goal within a bounded
#: rollout: a beta_x of 1e-300 was accepted and reproduced a movement that never converged.
MIN_GAIN, MAX_GAIN = 1e-2, 1e4

_GAIN = S.Number(MIN_GAIN, MAX_GAIN)
_DURATION = S.Number(MIN_DURATION, MAX_DURATION)
_VEC = S.Numbers(("D",), -MAX_MAGNITUDE, MAX_MAGNITUDE)
_SERIES = S.Array(S.Either((S.Number(), S.Null())), max_len=1_000_000)
_INT = S.Number(0, 10**9, integer=True)
_PER_DEMO = S.Array(S.Numbers((None,), -1e12, 1e12, max_len=10_000_000), max_len=MAX_DEMOS)

#: What :func:`learn` records in ``training``; every key optional, nothing else allowed.
TRAINING_SCHEMA = S.Object({k: S.Field(v, required=False) for k, v in {
    "reference": S.Number(0, MAX_DEMOS - 1, integer=True),
    "sources": S.Array(S.String(max_len=4096), max_len=MAX_DEMOS),
    "durations": S.Array(S.Number(0, MAX_DURATION, lo_open=True), max_len=MAX_DEMOS),
    "n_samples": S.Number(1, 10_000_000, integer=True),
    "components": S.Number(1, MAX_COMPONENTS, integer=True),
    "components_rule": S.String(),
    "alignment": S.String(("sequence", "literal", "dtw")),
    "aligned_on": S.String(),
    "log_likelihood": _SERIES,
    "retimed": S.Boolean(),
    "encoding": S.String(("tiled", "em")),
    "retimed_log_likelihood": _SERIES,
    "iterations": _INT,
    "converged": S.Boolean(),
    "backward_steps": S.Array(_INT, max_len=MAX_DEMOS),
    "fit_seconds": S.Either((S.Number(0), S.Null())),
    "settings": S.Object({k: S.Field(v, required=False) for k, v in {
        "seed": S.Number(integer=True),  # recorded only; older versions took any integer
        "tol": S.Number(0),
        "max_iter": _INT,
        "window": S.Number(0, lo_open=True),
        "reg_relative": S.Number(0),
    }.items()}),
    "progress": _PER_DEMO,
    "times": _PER_DEMO,
    "clock": S.Numbers((None,), 0, 1, max_len=10_000_000),
}.items()})

_PHASE_SCHEMAS = {
    "rhythmic": S.Object({"kind": S.Field(S.String(("rhythmic",))),
                          "duration": S.Field(_DURATION)}),
    "discrete": S.Object({"kind": S.Field(S.String(("discrete",))),
                          "duration": S.Field(_DURATION),
                          "s_end": S.Field(S.Number(MIN_S_END, 1, hi_open=True), required=False)}),
}


def model_schema(kind: str) -> S.Object:
    """The model file's schema for ``kind``; lengths ``D`` (DOFs), ``K`` (components) and
    ``n`` (GMM dims) are bound while checking."""
    return S.Object({
        "format": S.Field(S.String((FORMAT,))),
        "schema_version": S.Field(S.Number(SCHEMA_VERSION, SCHEMA_VERSION, integer=True)),
        "kind": S.Field(S.String(KINDS)),
        "method": S.Field(S.String(METHODS), required=False),
        "dofs": S.Field(S.Array(S.String(max_len=200, nonempty=True), min_len=1, max_len=MAX_DOFS,
                                what="DOF names")),
        "units": S.Field(S.String(max_len=200), required=False),
        "dmp": S.Field(S.Object({
            "phase": S.Field(_PHASE_SCHEMAS[kind]),
            "alpha_x": S.Field(_GAIN),
            "beta_x": S.Field(_GAIN),
            "goal": S.Field(_VEC),
            "amplitude": S.Field(_VEC),
            "start": S.Field(_VEC),
            "scaled": S.Field(S.Array(S.Boolean(), "D", what="booleans"), required=False),
        })),
        "gmm": S.Field(S.Object({
            # The length K of the priors is bound first and bounds the rest.
            "priors": S.Field(S.Numbers(("K",), 0, 1, max_len=MAX_COMPONENTS)),
            "means": S.Field(S.Numbers(("K", "n"), -MAX_MAGNITUDE, MAX_MAGNITUDE)),
            "covariances": S.Field(S.Numbers(("K", "n", "n"), -MAX_MAGNITUDE**2, MAX_MAGNITUDE**2)),
            "circular": S.Field(S.Array(S.Number(0, integer=True), max_len=1, what="dimension index"),
                                required=False),
            "layout": S.Field(S.Object({
                "forcing": S.Field(S.Array(S.Number(0, integer=True), max_len=MAX_DOFS)),
                "position": S.Field(S.Array(S.Number(0, integer=True), max_len=MAX_DOFS)),
                "phase": S.Field(S.Number(0, integer=True)),
            }), required=False),
        })),
        "training": S.Field(TRAINING_SCHEMA, required=False),
    })


#: The schema of a rhythmic model file (a discrete one's phase also has ``s_end``).
MODEL_SCHEMA = model_schema("rhythmic")


def extent(model: Primitive, with_parameters: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """The positions a model covers: per-DOF low and high, and the widest DOF's range.

    From the GMM's position components, mean ± 3 standard deviations (methods ``em``,
    ``dtw-gmr``); ``dtw-dmp`` has no positions in its GMM and uses its start and goal.
    ``with_parameters`` widens it to the model's start and goal. The width has a floor so
    that a model whose positions barely move still has a scale.

    Returns
    -------
    low, high : array, shape (n_dofs,)
    width : float
    """
    pos = model.layout["position"]
    if pos:
        mu = model.gmm.means[:, pos]
        sd = np.sqrt(model.gmm.covariances[:, pos, pos])
        low, high = (mu - 3.0 * sd).min(axis=0), (mu + 3.0 * sd).max(axis=0)
    else:
        P = np.vstack([model.start, model.goal])
        low, high = P.min(axis=0), P.max(axis=0)
    if with_parameters:
        low = np.minimum(low, np.minimum(model.start, model.goal))
        high = np.maximum(high, np.maximum(model.start, model.goal))
    width = float(np.max(high - low))
    scale = float(np.max(np.abs(np.concatenate([low, high]))))
    if not pos and not model.phase.circular:
        width = max(width, float(np.max(np.abs(model.amplitude))))
    return low, high, max(width, 1e-9 * scale, 1e-12)


def argument_range(model: Primitive) -> tuple[np.ndarray, np.ndarray]:
    """Where new starts and goals may lie: the :func:`extent` (with the model's start and
    goal) widened by :data:`ARGUMENT_MARGIN` times the larger of its width, its distance
    from the origin and 1 (a DOF that never moved still accepts a new goal).

    Returns
    -------
    low, high : array, shape (n_dofs,)
    """
    low, high, width = extent(model, with_parameters=True)
    scale = max(width, float(np.max(np.abs(np.concatenate([low, high])))), 1.0)
    return low - ARGUMENT_MARGIN * scale, high + ARGUMENT_MARGIN * scale


def _outside(v: np.ndarray, low: np.ndarray, high: np.ndarray, margin: float) -> int | None:
    """Index of the first entry of ``v`` outside ``[low - margin, high + margin]``, or None."""
    bad = (v < low - margin) | (v > high + margin)
    return int(np.argmax(bad)) if bad.any() else None


def validate_model(model: Primitive) -> str | None:
    """What is inconsistent in a model's values beyond their types and shapes, or None.

    Goals and starts must lie within the model's :func:`extent` widened by
    :data:`FILE_MARGIN` ranges; amplitudes must be non-zero and at most the widened range
    (or 1, the rhythmic default).
    """
    low, high, width = extent(model)
    margin = FILE_MARGIN * width
    if model.layout["position"]:
        for key in ("goal", "start"):
            i = _outside(getattr(model, key), low, high, margin)
            if i is not None:
                return (f"dmp.{key}[{i}] = {getattr(model, key)[i]:g} is outside the model's positions "
                        f"[{low[i]:g}, {high[i]:g}] widened by {FILE_MARGIN:g} x their range")
    amp = np.abs(model.amplitude)
    # Learned amplitudes are 1 or a demo's start-to-goal distance, far above this floor.
    floor, limit = min(1.0, 1e-6 * width), max(1.0, (1.0 + 2.0 * FILE_MARGIN) * width)
    if np.any(amp < floor) or np.any(amp > limit):
        i = int(np.argmax((amp < floor) | (amp > limit)))
        return (f"dmp.amplitude[{i}] must be between {floor:g} and {limit:g} in size, "
                f"got {model.amplitude[i]:g}")
    return None


def _training_problem(tr: dict[str, Any]) -> str | None:
    """Cross-field consistency of ``training``: lengths per demo and the reference index."""
    per_demo = [k for k in ("sources", "durations", "progress", "times", "backward_steps") if k in tr]
    counts = {k: len(tr[k]) for k in per_demo}
    if len(set(counts.values())) > 1:
        return "training: " + ", ".join(f"{k} has {n}" for k, n in counts.items()) + " entries; they must agree"
    if "reference" in tr and counts and tr["reference"] >= next(iter(counts.values())):
        return f"training.reference {tr['reference']} is not one of the {next(iter(counts.values()))} demos"
    if "progress" in tr and "times" in tr:
        for j, (p, t) in enumerate(zip(tr["progress"], tr["times"], strict=True)):
            if len(p) != len(t):
                return f"training.progress[{j}] has {len(p)} entries and training.times[{j}] {len(t)}"
    return None


def _from_dict(d: Any, src: str) -> Primitive:
    def fail(msg: str) -> ModelFileError:
        return ModelFileError(f"{src}: {msg}")

    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise fail("not a teleprim model file (no 'format': 'teleprim.primitive')")
    version = d.get("schema_version")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise fail(f"schema version {S.describe_value(version)} is not supported "
                   f"(this teleprim reads {SCHEMA_VERSION})")
    try:
        # The header first: it fixes the lengths the rest is checked against.
        kind = S.check(d.get("kind"), S.String(KINDS), "kind")
        method = S.check(d.get("method", "em"), S.String(METHODS), "method")
        names = tuple(S.check(d.get("dofs"), model_schema(kind).fields["dofs"].spec, "dofs"))
        D = len(names)
        if len(set(names)) != D:
            raise fail("dofs must be distinct names")
        dmp = d.get("dmp")
        ph = dmp.get("phase") if isinstance(dmp, dict) else None
        if isinstance(ph, dict) and ph.get("kind") != kind and ph.get("kind") in KINDS:
            raise fail(f"dmp.phase.kind {ph.get('kind')!r} does not match the model's kind {kind!r}")
        lay = layout(method, D)
        ctx: S.Context = {"D": D, "n": lay["phase"] + 1}
        v = S.check(d, model_schema(kind), "", ctx)
    except S.Invalid as exc:
        raise fail(str(exc)) from None
    dmp, g = v["dmp"], v["gmm"]
    if "layout" in g and g["layout"] != lay:
        raise fail(f"gmm.layout {g['layout']} is not the layout of method {method} with {D} DOFs ({lay})")
    expect_circ = [lay["phase"]] if phase_class(kind).circular else []
    if list(g.get("circular", [])) != expect_circ:
        raise fail(f"gmm.circular must be {expect_circ} for a {kind} model, got {list(g.get('circular', []))}")
    try:
        phase = phase_from_dict(dmp["phase"])
    except (TypeError, ValueError) as exc:
        raise fail(f"dmp.phase: {exc}") from None
    try:
        gmm = GMM.from_dict({k: g[k] for k in ("priors", "means", "covariances", "circular") if k in g})
    except (TypeError, ValueError) as exc:
        raise fail(f"gmm: {exc}") from None
    scaled = np.asarray(dmp.get("scaled", [False] * D), dtype=bool)
    training = v.get("training", {})
    problem = _training_problem(training)
    if problem:
        raise fail(problem)
    model = Primitive(
        names=names, phase=phase, gmm=gmm, goal=dmp["goal"], amplitude=dmp["amplitude"],
        start=dmp["start"], scaled=scaled, alpha_x=float(dmp["alpha_x"]), beta_x=float(dmp["beta_x"]),
        method=method, units=v.get("units", "as recorded"),
        # The file's own values (the schema's check turns some into arrays).
        training=TrainingRecord.from_dict(d.get("training", {})),
    )
    problem = validate_model(model)
    if problem:
        raise fail(problem)
    return model
