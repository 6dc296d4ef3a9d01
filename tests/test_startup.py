"""What ``teleprim learn`` loads, and the Savitzky–Golay filter that keeps scipy.signal out."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import savgol_filter as scipy_savgol

from teleprim.data.synth import synthesize
from teleprim.numerics.series import savgol_filter

#: Modules ``learn`` has no use for (plotting, simulation, DTW, the references of the tests and
#: scipy's heavy subpackages); each cost from 0.03 to 0.8 s of start-up.
NOT_FOR_LEARN = ("scipy.signal", "scipy.stats", "scipy.optimize", "scipy.interpolate", "sklearn",
                 "matplotlib", "mujoco", "dtaidistance", "rich")

_RUN = """
import atexit, json, sys
atexit.register(lambda: print(json.dumps(sorted(sys.modules))))
from teleprim.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _learn_modules(tmp_path, demos: list[str]) -> list[str]:
    out = subprocess.run([sys.executable, "-c", _RUN, "learn", *demos, "-o", str(tmp_path / "m.json"),
                          "--samples", "200", "--components", "10", "--quiet"],
                         capture_output=True, text=True, check=True)
    assert (tmp_path / "m.json").exists()
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_learn_loads_nothing_it_does_not_use(tmp_path):
    ds = synthesize(2, 3)
    paths = []
    for i, demo in enumerate(ds.demos):
        p = tmp_path / f"demo_{i}.npz"
        np.savez(p, t=demo.t, X=demo.X, names=np.array(demo.names))
        paths.append(str(p))
    loaded = set(_learn_modules(tmp_path, paths))
    heavy = [m for m in NOT_FOR_LEARN if m in loaded]
    assert not heavy, f"learn imported {heavy}"
    # NPZ demos: the CSV parser is not needed either.
    assert "pyarrow" not in loaded
    assert "numba" in loaded  # the check would pass vacuously if learn had not run


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(5, 200), half=st.integers(2, 20),
       polyorder=st.integers(0, 5), deriv=st.integers(0, 4), delta=st.floats(1e-3, 10.0),
       dofs=st.integers(0, 3))
def test_savgol_matches_scipy_signal(seed, n, half, polyorder, deriv, delta, dofs):
    window = min(2 * half + 1, n if n % 2 else n - 1)
    if polyorder >= window:
        polyorder = window - 1
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(size=(n, dofs) if dofs else n), axis=0)
    ours = savgol_filter(X, window, polyorder, deriv=deriv, delta=delta, axis=0, mode="interp")
    ref = scipy_savgol(X, window, polyorder, deriv=deriv, delta=delta, axis=0, mode="interp")
    assert ours.shape == ref.shape
    np.testing.assert_allclose(ours, ref, rtol=1e-8, atol=1e-8 * max(1.0, float(np.abs(ref).max())))


def test_savgol_refuses_what_it_does_not_implement():
    for window in (4, 11):  # even; longer than the series
        with pytest.raises(ValueError):
            savgol_filter(np.zeros(10), window, 2)
    with pytest.raises(ValueError):
        savgol_filter(np.zeros((10, 2)), 5, 2, axis=1)
    with pytest.raises(ValueError):
        savgol_filter(np.zeros(10), 5, 2, mode="nearest")


_KERNEL = """
import sys
import numpy as np
if sys.argv[1] == "no-cache-folder":  # what numba meets on a read-only install without a home
    import numba.core.caching as caching
    caching.CacheImpl._locator_classes = []
from teleprim.numerics import compiled as c, compiled_em as ce
print(ce.isotonic_increasing(np.array([3.0, 1.0, 2.0])).tolist(), type(ce.isotonic_increasing._cache).__name__)
print(type(c.all_far._cache).__name__)  # the 1 kHz kernels compile through the same decorator
"""


@pytest.mark.parametrize("where", ["no-cache-folder", "NUMBA_CACHE_DIR"])
def test_kernels_cache_where_they_can_and_compile_in_memory_where_they_cannot(tmp_path, where):
    import os

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}  # caching is the point
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    out = subprocess.run([sys.executable, "-c", _KERNEL, where], capture_output=True, text=True,
                         check=True, env=env).stdout.split()
    assert out[:3] == ["[2.0,", "2.0,", "2.0]"]
    cached = any(p.suffix == ".nbi" for p in tmp_path.rglob("*"))
    if where == "no-cache-folder":
        assert out[3] == out[4] == "NullCache" and not cached
    else:
        assert out[3] == out[4] == "FunctionCache" and cached
