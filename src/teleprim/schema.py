"""A small declarative checker for the JSON files teleprim reads (model files, rigs).

A schema is a tree of specs: :class:`Number`, :class:`String`, :class:`Boolean`,
:class:`Null`, :class:`Either`, :class:`Array` (a list of one kind of item), :class:`Numbers`
(a nested list of numbers of a given shape, checked with numpy) and :class:`Object` (named
fields; unknown keys are refused). :func:`check` walks a parsed JSON value against a spec
and raises :class:`Invalid` with the path of the first field that does not fit, e.g.
``dmp.phase.duration must be a positive number <= 1e+06, got 1e+308``.

Why not ``jsonschema``: the constraints that matter here are mostly not expressible in JSON
Schema (lengths that depend on other fields, positive definite covariances, ranges relative
to the data), so those checks would be written by hand anyway; the type and range table is
what remains, and ~150 lines of it give messages in the project's one-line form without a
dependency.
"""

from __future__ import annotations

import itertools
import json
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Context for lengths that depend on other fields (``{"D": 3, "K": 80, ...}``).
Context = dict[str, Any]
Length = int | str | Callable[[Context], int] | None


class Invalid(Exception):
    """A value does not fit its spec; the message names its path."""

    def __init__(self, path: str, expected: str, got: Any = None, *, raw: bool = False,
                 message: str | None = None) -> None:
        self.path = path or "the file"
        got = got if raw else describe_value(got)
        super().__init__(message or f"{self.path} must be {expected}" + (f", got {got}" if got else ""))


def describe_value(v: Any) -> str:
    """A short text for a JSON value in a message (numbers in %g, long values cut)."""
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, numbers.Integral):
        s = str(int(v))
        return s if len(s) <= 20 else f"an integer of {len(s)} digits"
    if isinstance(v, numbers.Real):
        x = float(v)
        return repr(x) if x.is_integer() and abs(x) < 1e16 else f"{x:g}"  # 2.0 is not 2
    if isinstance(v, str):
        return json.dumps(v if len(v) <= 30 else v[:27] + "...")
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, Mapping):
        return "an object"
    return type(v).__name__


def is_number(v: Any) -> bool:
    """A JSON number (or a numpy scalar): not a boolean."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def _fmt(x: float) -> str:
    if float(x).is_integer() and abs(x) < 1e16:
        return str(int(x))  # 4294967295, not 4.29497e+09
    return f"{x:g}"


def _length(spec: Length, ctx: Context) -> int | None:
    if spec is None or isinstance(spec, int):
        return spec
    if isinstance(spec, str):
        return ctx[spec]
    return spec(ctx)


@dataclass(frozen=True)
class Number:
    """A finite number in ``[lo, hi]`` (open ends with ``lo_open``/``hi_open``)."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def describe(self) -> str:
        what = "an integer" if self.integer else "a number"
        if self.lo == 0 and self.lo_open and self.hi is None:
            return f"a positive {what[2:] if self.integer else 'number'}"
        if self.lo == 0 and self.lo_open and self.hi is not None:
            return f"a positive {'integer' if self.integer else 'number'} <= {_fmt(self.hi)}"
        if self.lo is not None and self.hi is not None:
            return (f"{what} in {'(' if self.lo_open else '['}{_fmt(self.lo)}, {_fmt(self.hi)}"
                    f"{')' if self.hi_open else ']'}")
        if self.lo is not None:
            return f"{what} {'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        if self.hi is not None:
            return f"{what} {'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        return f"a finite {what[2:] if not self.integer else 'integer'}"

    def ok(self, v: Any) -> bool:
        if not (is_int(v) if self.integer else is_number(v)):
            return False
        if self.integer:
            # Compare as integers: a 400-digit integer must not overflow a float.
            x: float = int(v)
        else:
            try:
                x = float(v)
            except OverflowError:  # an integer beyond float range
                return False
            if not math.isfinite(x):
                return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi))


@dataclass(frozen=True)
class String:
    choices: Sequence[str] | None = None
    max_len: int = 1000
    nonempty: bool = False

    def describe(self) -> str:
        if self.choices:
            return "one of " + ", ".join(json.dumps(c) for c in self.choices)
        return f"a {'non-empty ' if self.nonempty else ''}string of at most {self.max_len} characters"

    def ok(self, v: Any) -> bool:
        if not isinstance(v, str):
            return False
        if self.choices is not None:
            return v in self.choices
        return len(v) <= self.max_len and (bool(v) or not self.nonempty)


@dataclass(frozen=True)
class Boolean:
    def describe(self) -> str:
        return "true or false"

    def ok(self, v: Any) -> bool:
        return isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class Null:
    def describe(self) -> str:
        return "null"

    def ok(self, v: Any) -> bool:
        return v is None


@dataclass(frozen=True)
class Either:
    """One of several scalar specs (e.g. a number or null)."""

    options: tuple[Any, ...]

    def describe(self) -> str:
        return " or ".join(o.describe() for o in self.options)

    def ok(self, v: Any) -> bool:
        return any(o.ok(v) for o in self.options)


@dataclass(frozen=True)
class Array:
    """A list of ``item``, of exactly ``length`` (or at most ``max_len``) entries."""

    item: Any
    length: Length = None
    max_len: int = 100_000
    min_len: int = 0
    what: str = ""


@dataclass(frozen=True)
class Numbers:
    """A nested list of numbers of ``shape``, e.g. ``("K", "n")``, read into a float array.

    Shape entries are ints, context names or None. A name not yet in the context binds the
    length found (1 to ``max_len``) for the fields checked after; None allows any length up
    to ``max_len``. ``lo``/``hi`` bound every entry; entries are always finite.
    """

    shape: tuple[Length, ...]
    lo: float | None = None
    hi: float | None = None
    max_len: int = 100_000

    def describe(self, shape: tuple[int, ...]) -> str:
        rng = ""
        if self.lo is not None and self.hi is not None:
            rng = f" in [{_fmt(self.lo)}, {_fmt(self.hi)}]"
        if len(shape) == 1:
            return f"{shape[0]} finite number{'s' if shape[0] != 1 else ''}{rng}"
        return f"a {' x '.join(str(n) for n in shape)} array of finite numbers{rng}"


@dataclass(frozen=True)
class Field:
    spec: Any
    required: bool = True


@dataclass(frozen=True)
class Object:
    """A JSON object with the given fields; any other key is refused."""

    fields: Mapping[str, Field] = field(default_factory=dict)


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def check(value: Any, spec: Any, path: str = "", ctx: Context | None = None) -> Any:
    """Check ``value`` against ``spec``; return it (``Numbers`` as a float array).

    Raises
    ------
    Invalid
        At the first field that does not fit, with its path.
    """
    ctx = {} if ctx is None else ctx
    if isinstance(spec, Object):
        if not isinstance(value, Mapping):
            raise Invalid(path, "an object", value)
        unknown = [str(k) for k in value if k not in spec.fields]
        if unknown:
            # Usually a typo of a known key; ignoring it would silently use a default.
            raise Invalid(path, "", message=f"{path or 'the file'} has an unknown key "
                          f"{describe_value(min(unknown))} (known: {', '.join(spec.fields)})")
        out = {}
        for key, fld in spec.fields.items():
            if key not in value:
                if fld.required:
                    raise Invalid(_join(path, key), "present", "nothing", raw=True)
                continue
            out[key] = check(value[key], fld.spec, _join(path, key), ctx)
        return out
    if isinstance(spec, Array):
        if not isinstance(value, list):
            raise Invalid(path, _array_words(spec, ctx), value)
        n = _length(spec.length, ctx)
        if (n is not None and len(value) != n) or not spec.min_len <= len(value) <= spec.max_len:
            raise Invalid(path, _array_words(spec, ctx), value)
        return [check(v, spec.item, _join(path, i), ctx) for i, v in enumerate(value)]
    if isinstance(spec, Numbers):
        return _check_numbers(value, spec, path, ctx)
    if not spec.ok(value):
        raise Invalid(path, spec.describe(), value)
    return value


def _array_words(spec: Array, ctx: Context) -> str:
    n = _length(spec.length, ctx)
    what = f" {spec.what}" if spec.what else ""
    if n is not None:
        return f"a list of {n}{what}"
    if spec.min_len:
        return f"a list of {spec.min_len} to {spec.max_len}{what}"
    return f"a list of at most {spec.max_len}{what}"


def _check_numbers(value: Any, spec: Numbers, path: str, ctx: Context) -> np.ndarray:
    dims: list[int] = []
    v = value
    for n in spec.shape:
        # Free lengths are taken from the first row at each depth, then checked throughout.
        if n is None or (isinstance(n, str) and n not in ctx):
            if not isinstance(v, list) or not 1 <= len(v) <= spec.max_len:
                raise Invalid(path, f"a list of 1 to {spec.max_len} numbers or rows", v)
            if isinstance(n, str):
                ctx[n] = len(v)
            dims.append(len(v))
        else:
            dims.append(_length(n, ctx))  # type: ignore[arg-type]
        v = v[0] if isinstance(v, list) and v else None
    shape = tuple(dims)
    words = spec.describe(shape)

    def walk(v: Any, depth: int, where: str) -> None:
        # The slow path, for a message: where the first misfit is.
        if not isinstance(v, list) or len(v) != shape[depth]:
            raise Invalid(path, words, f"{describe_value(v)} at {where or 'the top'}", raw=True)
        for i, x in enumerate(v):
            if depth + 1 < len(shape):
                walk(x, depth + 1, f"{where}[{i}]")
            elif not is_number(x):
                raise Invalid(path, words, f"{describe_value(x)} at {where}[{i}]", raw=True)

    # Fast path: every level a list of the right length, the leaves plain ints and floats
    # (numpy would turn true into 1.0 and "2" into 2.0); checked level by level in C loops.
    level, fits = [value], True
    for n in shape:
        if not all(type(v) is list and len(v) == n for v in level):
            fits = False
            break
        level = list(itertools.chain.from_iterable(level))
    if not fits or not set(map(type, level)) <= {float, int}:
        walk(value, 0, "")
    try:
        arr = np.array(value, dtype=float)
    except OverflowError:  # an integer too large for a float
        arr = None
    if arr is None or arr.shape != shape:
        raise Invalid(path, words, "an integer too large for a float", raw=True)
    bad = ~np.isfinite(arr)
    if spec.lo is not None:
        bad |= arr < spec.lo
    if spec.hi is not None:
        bad |= arr > spec.hi
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), shape)
        at = "".join(f"[{i}]" for i in idx)
        raise Invalid(path, words, f"{arr[idx]:g} at {at}", raw=True)
    return arr


# --- arguments of the library's public functions --------------------------------------------

#: Seeds of ``numpy.random.default_rng`` and ``SeedSequence`` that the CLI and API accept.
SEED = Number(0, 2**32 - 1, integer=True)


def argument(name: str, value: Any, spec: Any) -> Any:
    """Check one argument of a public function against ``spec``; return it.

    Raises
    ------
    ArgumentError
        ``<name> must be <spec>, got <value>``; its ``parameter`` is ``name``.
    """
    from teleprim.errors import ArgumentError

    try:
        return check(value, spec, name)
    except Invalid as exc:
        raise ArgumentError(str(exc), name) from None


def vector(name: str, value: Any, n: int, lo: float | np.ndarray, hi: float | np.ndarray) -> np.ndarray:
    """``value`` as ``n`` finite numbers in ``[lo, hi]`` (a list, tuple or array), else raise.

    ``lo`` and ``hi`` are scalars or arrays of shape (n,).

    Raises
    ------
    ArgumentError
        Naming ``name``.
    """
    from teleprim.errors import ArgumentError

    words = f"{name} must be {n} finite numbers"
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ArgumentError(f"{words}, got {describe_value(value)}", name) from None
    if isinstance(value, (str, bytes)) or (isinstance(value, np.ndarray) and value.dtype.kind not in "iuf"):
        raise ArgumentError(f"{words}, got {describe_value(value)}", name)
    if isinstance(value, (list, tuple)):
        for i, x in enumerate(value):
            if not is_number(x):
                raise ArgumentError(f"{words}, got {describe_value(x)} at [{i}]", name)
    if arr.shape != (n,):
        raise ArgumentError(f"{words}, got shape {arr.shape}", name)
    if not np.all(np.isfinite(arr)):
        first = int(np.argmax(~np.isfinite(arr)))
        raise ArgumentError(f"{words}, got {arr[first]:g} at [{first}]", name)
    lo, hi = np.broadcast_to(lo, (n,)), np.broadcast_to(hi, (n,))
    bad = (arr < lo) | (arr > hi)
    if bad.any():
        i = int(np.argmax(bad))
        raise ArgumentError(f"{name}[{i}] = {arr[i]:g} is outside [{lo[i]:g}, {hi[i]:g}]", name)
    return arr
