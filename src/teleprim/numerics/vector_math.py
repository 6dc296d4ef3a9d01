"""Logarithm and exponential over arrays, in loops the compiler vectorises (numba, AVX2).

The default clock's filter (:func:`teleprim.numerics.compiled.filter_evidence` and
:func:`~teleprim.numerics.compiled.filter_weigh`) takes two logarithms and an exponential per
cell of its (progress, pace) grid, 8400 cells 50 times a second: most of a simulated
session's time. ``math.log``/``math.exp`` are calls into the C library, one element at a time
(4.3-5.6 ns each here); these are the C library's own algorithms (fdlibm's ``e_log.c`` and
``e_exp.c``, the ones glibc descends from) written branch-free on arrays, so that LLVM runs
them four elements at a time: 2.5-3 ns an element (``bench/vector_math.py``) with the same
accuracy (within 1 ulp of the correctly rounded result, as fdlibm's are). Written by hand because no maintained
library gives numba a vectorised ``log``/``exp`` whose results do not depend on what is
installed: numba's own vectorises them only through Intel's SVML, an optional library.

Their results differ from numpy's in the last bit for a fraction of the inputs (about 1 in
10,000 for the logarithm, 1 in 10 for the exponential); the tests
(``tests/test_vector_math.py``) hold them within 1 ulp of numpy's and check the special
values. Each function takes the length ``n`` to work on (checked against the arrays once: the
loops do not check their bounds) and a scratch array of shape (2, >= n) (the bit
manipulations go through memory, which is what lets the loops vectorise).

Special values are IEEE's: ``log`` of 0 is ``-inf``, of a negative number or NaN NaN, of
``inf`` ``inf``, of a subnormal number its logarithm; ``exp`` overflows to ``inf`` and
underflows through the subnormal numbers to 0, and ``exp(NaN)`` is NaN.
"""

from __future__ import annotations

import math

import numpy as np

from teleprim.numerics.jit import vector_kernel

# fdlibm e_log.c
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_LG1 = 6.666666666666735130e-01
_LG2 = 3.999999999940941908e-01
_LG3 = 2.857142874366239149e-01
_LG4 = 2.222219843214978396e-01
_LG5 = 1.818357216161805012e-01
_LG6 = 1.531383769920937332e-01
_LG7 = 1.479819860511658591e-01
_SQRT2 = 1.4142135623730951
# fdlibm e_exp.c
_INV_LN2 = 1.44269504088896338700e+00
_P1 = 1.66666666666666019037e-01
_P2 = -2.77777777770155933842e-03
_P3 = 6.61375632143793436117e-05
_P4 = -1.65339022054652515390e-06
_P5 = 4.13813679705723846039e-08
_EXP_OVER = 7.09782712893383973096e+02  # above it exp overflows
_EXP_CLAMP = -1100.0  # below it exp is 0 (2**-1587 after the split scaling)

_TINY = 2.2250738585072014e-308  # the smallest normal double
_TWO54 = 18014398509481984.0  # 2**54: scales a subnormal argument into the normal range
_MANTISSA = np.int64(0x000FFFFFFFFFFFFF)
_ONE_BITS = np.int64(0x3FF0000000000000)
# A double 2**52 + k has k in its low mantissa bits (0 <= k < 2**52): integer <-> exponent
# field without converting between float and int64, which AVX2 has no vector instruction for.
_MAGIC = 4503599627370496.0  # 2**52
_MAGIC_BITS = np.int64(0x4330000000000000)


@vector_kernel
def _check(x, out, scratch, n):
    """The loops do not check their bounds (numba's default): the lengths are checked once."""
    if n < 0 or n > x.shape[0] or n > out.shape[0] or scratch.shape[0] < 2 or n > scratch.shape[1]:
        raise ValueError("vector_math: n is longer than an array (x, out, or scratch's rows)")


@vector_kernel
def _log(x, out, scratch, n, plus_one):
    """``log(x)``, or with ``plus_one`` ``log1p(x)``, into ``out[:n]`` (see the callers)."""
    _check(x, out, scratch, n)
    mant = scratch[0]
    expo = scratch[1]
    mb = mant.view(np.int64)
    eb = expo.view(np.int64)
    for i in range(n):  # subnormals scaled into the normal range (corrected below)
        xi = x[i] + 1.0 if plus_one else x[i]
        mant[i] = xi * _TWO54 if xi < _TINY else xi
    for i in range(n):
        b = mb[i]
        eb[i] = _MAGIC_BITS | ((b >> 52) & 0x7FF)
        mb[i] = (b & _MANTISSA) | _ONE_BITS
    for i in range(n):
        x0 = x[i]
        xi = x0 + 1.0 if plus_one else x0
        e = expo[i] - (_MAGIC + 1023.0)
        e = e - 54.0 if xi < _TINY else e
        m = mant[i]
        big = m > _SQRT2
        m = m * 0.5 if big else m
        e = e + 1.0 if big else e
        f = m - 1.0
        s = f / (2.0 + f)
        z = s * s
        w = z * z
        t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
        t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
        hfsq = 0.5 * f * f
        r = e * _LN2_HI - ((hfsq - (s * (hfsq + (t2 + t1)) + e * _LN2_LO)) - f)
        if plus_one:  # the rounding of 1 + x, corrected to first order
            r += (x0 - (xi - 1.0)) / xi if xi < math.inf else 0.0
        r = r if xi < math.inf else xi  # inf, and NaN
        r = -math.inf if xi == 0.0 else r
        r = math.nan if xi < 0.0 else r
        out[i] = x0 if plus_one and x0 == 0.0 else r  # log1p(-0.0) is -0.0


@vector_kernel
def log_into(x, out, scratch, n):
    """``out[:n] = log(x[:n])``.

    Parameters
    ----------
    x, out : array, shape (>= n,)
        Contiguous float64, not overlapping (where they do, LLVM's run-time check sends the
        loop to its one-at-a-time version: the same results, at the C library's speed).
    scratch : array, shape (2, >= n)
        Contiguous float64 work space.
    n : int
    """
    _log(x, out, scratch, n, False)


@vector_kernel
def log1p_into(x, out, scratch, n):
    """``out[:n] = log1p(x[:n])``: ``log(w) + (x - (w - 1)) / w`` with ``w = 1 + x`` rounded,
    the rounding's error corrected to first order, so a tiny ``x`` gives ``x``, not 0 (the
    idea of Goldberg 1991, Theorem 4); within 1 ulp like :func:`log_into`. Arguments as
    there."""
    _log(x, out, scratch, n, True)


@vector_kernel
def exp_into(x, out, scratch, n):
    """``out[:n] = exp(x[:n])``; arguments as :func:`log_into`.

    ``2**k`` is applied as two factors ``2**(k // 2)`` and ``2**(k - k // 2)``, each a normal
    double, so the result is rounded once into the subnormal range rather than flushed to 0.
    """
    _check(x, out, scratch, n)
    lo_scale = scratch[0]
    hi_scale = scratch[1]
    lb = lo_scale.view(np.int64)
    hb = hi_scale.view(np.int64)
    for i in range(n):
        xi = x[i]
        xc = xi if xi > _EXP_CLAMP else _EXP_CLAMP
        xc = xc if xc < _EXP_OVER else _EXP_OVER
        k = np.floor(xc * _INV_LN2 + 0.5)
        hi = xc - k * _LN2_HI
        lo = k * _LN2_LO
        r = hi - lo
        t = r * r
        c = r - t * (_P1 + t * (_P2 + t * (_P3 + t * (_P4 + t * _P5))))
        out[i] = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
        k1 = np.floor(k * 0.5)
        lo_scale[i] = k1 + (_MAGIC + 1023.0)
        hi_scale[i] = (k - k1) + (_MAGIC + 1023.0)
    for i in range(n):
        lb[i] = lb[i] << 52
        hb[i] = hb[i] << 52
    for i in range(n):
        xi = x[i]
        y = out[i] * lo_scale[i] * hi_scale[i]
        y = math.inf if xi > _EXP_OVER else y
        out[i] = y if xi == xi else xi
