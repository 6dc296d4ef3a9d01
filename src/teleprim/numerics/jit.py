"""The one way the project compiles a kernel: ``numba.njit(cache=True)``, degrading gracefully.

Numba caches a compiled kernel next to its module when that folder is writable (an editable
install, a virtualenv the user owns), else in its user-wide cache (``~/.cache/numba``), or under
``NUMBA_CACHE_DIR`` when that is set. It picks the folder when the decorator runs and raises
``RuntimeError`` there if none is writable (a read-only installation run by a user without a
home); :func:`kernel` then compiles in memory on every run instead: a slower first call is
better than a package that cannot be imported.
"""

from __future__ import annotations

from numba import njit


def _compile(fn, **options):
    try:
        return njit(cache=True, **options)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        return njit(**options)(fn)


def kernel(fn):
    """``numba.njit(cache=True)(fn)``, or ``numba.njit(fn)`` where numba cannot cache."""
    return _compile(fn)


def vector_kernel(fn):
    """:func:`kernel` with numpy's error model: a float division by zero gives ``inf``/NaN
    instead of raising ``ZeroDivisionError``. Python's model tests every divisor, a branch that
    keeps LLVM from vectorising a loop; only for loops written to vectorise
    (:mod:`teleprim.numerics.vector_math`), whose divisors cannot be 0 or whose special values
    are handled as IEEE's."""
    return _compile(fn, error_model="numpy")
