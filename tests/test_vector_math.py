"""The vectorised logarithm and exponential (teleprim.numerics.vector_math) against numpy's.

numpy's ``log``/``log1p``/``exp`` are the reference: within 1 ulp of them for every finite
result, and the same special values. ``.ci/run`` runs this file again with
``NUMBA_DISABLE_JIT=1`` (the same loops as Python).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from teleprim.numerics.vector_math import exp_into, log1p_into, log_into

FUNCTIONS = {"log": (log_into, np.log), "log1p": (log1p_into, np.log1p), "exp": (exp_into, np.exp)}


def _apply(fn, x: np.ndarray) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=float)
    out = np.full(x.size + 3, 7.0)  # longer than n: the tail must stay untouched
    fn(x, out, np.empty((2, max(x.size, 1))), x.size)
    assert np.all(out[x.size:] == 7.0)
    return out[:x.size]


def _assert_within_one_ulp(got: np.ndarray, ref: np.ndarray) -> None:
    special = ~np.isfinite(ref)
    assert np.array_equal(got[special], ref[special], equal_nan=True)
    finite = ~special
    err = np.abs(got[finite] - ref[finite])
    # 1 ulp of the reference; a reference of 0 (log(1), log1p(0)) must be met exactly
    assert np.all(err <= np.spacing(np.abs(ref[finite]))), (got[finite][err > 0], ref[finite][err > 0])


any_double = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True, width=64)


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
@settings(max_examples=200, deadline=None)
@given(x=arrays(np.float64, st.integers(0, 37), elements=any_double))
def test_within_one_ulp_of_numpy_on_any_double(name, x):
    """Any double (NaN, infinities, subnormals, negatives), any length (the loops' remainders)."""
    fn, ref = FUNCTIONS[name]
    with np.errstate(all="ignore"):
        _assert_within_one_ulp(_apply(fn, x), ref(x))


@pytest.mark.parametrize("name,lo,hi", [("log", -745.0, 709.0), ("log1p", -40.0, 40.0), ("exp", -746.0, 710.0)])
def test_within_one_ulp_over_the_whole_range(name, lo, hi):
    """100,000 arguments over every binade (log: exp of uniform; exp: uniform, through the
    subnormal results and the overflow)."""
    fn, ref = FUNCTIONS[name]
    u = np.random.default_rng(0).uniform(lo, hi, 100_000)
    x = u if name == "exp" else np.exp(u)
    if name == "log1p":
        x = np.concatenate([x, -x[x < 1.0]])  # (-1, 0] too
    with np.errstate(all="ignore"):
        _assert_within_one_ulp(_apply(fn, x), ref(x))


def test_special_values_are_ieee():
    x = np.array([0.0, -0.0, -1.0, -np.inf, np.inf, np.nan, 5e-324, 1.0])
    with np.errstate(all="ignore"):
        assert np.array_equal(_apply(log_into, x), [-np.inf, -np.inf, np.nan, np.nan, np.inf, np.nan,
                                                      np.log(5e-324), 0.0], equal_nan=True)
        got = _apply(log1p_into, np.array([-1.0, -2.0, -0.0, 0.0, np.inf, np.nan, 1e-300]))
        assert np.array_equal(got, [-np.inf, np.nan, -0.0, 0.0, np.inf, np.nan, 1e-300], equal_nan=True)
        assert np.signbit(got[2]) and not np.signbit(got[3])
        got = _apply(exp_into, np.array([-np.inf, np.inf, np.nan, 0.0, -745.2, 709.79, -744.0]))
    assert np.array_equal(got[:6], [0.0, np.inf, np.nan, 1.0, 0.0, np.inf], equal_nan=True)
    assert got[6] == np.exp(-744.0) and 0 < got[6] < np.finfo(float).tiny  # a subnormal, not flushed


def test_a_tiny_log1p_argument_is_not_lost_to_the_rounding_of_one_plus_it():
    """``log(1 + x)`` would give 0 below 1.1e-16, the correction gives ``x``."""
    x = np.array([1e-17, 3e-20, 2.0 ** -60, 1e-10])
    assert np.array_equal(_apply(log1p_into, x), np.log1p(x))
    assert np.all(np.log(1.0 + x[:3]) == 0.0)


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_a_length_past_an_array_is_refused(name):
    """The loops do not check their bounds, so the length is checked before them."""
    fn = FUNCTIONS[name][0]
    x, out = np.ones(5), np.empty(5)
    for args in ((x, out, np.empty((2, 5)), 6), (x, np.empty(4), np.empty((2, 5)), 5),
                 (x, out, np.empty((2, 4)), 5), (x, out, np.empty((1, 5)), 5)):
        with pytest.raises(ValueError, match="longer than an array"):
            fn(*args)
    fn(x, out, np.empty((2, 5)), 5)
    _assert_within_one_ulp(out, FUNCTIONS[name][1](x))


def test_filter_stages_refuse_a_work_space_too_small():
    from teleprim.numerics.compiled import filter_weigh, filter_work

    out, ev = np.full((20, 3), 0.1), np.zeros((20, 3))
    with pytest.raises(ValueError, match="work space smaller"):
        filter_weigh(out, ev, 0.0, 0, 20, 0.0, filter_work(10, 3))
    total = filter_weigh(out, ev, 0.0, 0, 20, 0.0, filter_work(20, 3))
    assert total == pytest.approx(6.0) and np.allclose(ev, 0.1)
