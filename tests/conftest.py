"""Shared test data."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

import teleprim


def reaching_demos(n_demos: int = 3, seed: int = 1, offsets: bool = False) -> list[teleprim.Demo]:
    """Point-to-point movements from about (0, 0) to about (10, 5) in DOFs ``a, b``.

    Each demo has its own duration, time warp and sampling rate; with ``offsets`` their
    clocks also start at different times (0, 5 and 0.25 s), as separate recordings would.
    """
    rng = np.random.default_rng(seed)
    demos = []
    for i, (T, rate, t0) in enumerate([(2.0, 100, 0.0), (2.6, 100, 5.0), (3.1, 50, 0.25)][:n_demos]):
        t0 = t0 if offsets else 0.0
        t = t0 + np.arange(int(T * rate) + 1) / rate
        v = (t - t0) / T
        w = v + 0.15 * (i - 1) * np.sin(np.pi * v) / np.pi  # a demo-specific time warp
        mj = w**3 * (10 - 15 * w + 6 * w**2)
        start = rng.normal(0.0, 0.2, 2)
        goal = np.array([10.0, 5.0]) + rng.normal(0.0, 0.2, 2)
        X = start + (goal - start) * mj[:, None]
        X[:, 1] += 2.0 * np.sin(np.pi * w) ** 2
        X += rng.normal(0.0, 0.005, X.shape)
        demos.append(teleprim.Demo(t=t, X=X, names=("a", "b"), source=f"reach-{i}"))
    return demos


@pytest.fixture
def make_unreadable(monkeypatch):
    """``make_unreadable(path)``: a file this process is refused when it opens it.

    ``chmod 0`` where that is enough; root reads anything, so there the refusal is
    simulated where the file is opened (``os.open`` raises ``PermissionError``).
    """

    def make(path):
        if os.geteuid() != 0:
            path.chmod(0)
            return path
        real_open = os.open

        def deny(name, *args, **kwargs):
            if os.fspath(name) == os.fspath(path):
                raise PermissionError(13, "Permission denied", os.fspath(name))
            return real_open(name, *args, **kwargs)

        monkeypatch.setattr(os, "open", deny)
        return path

    return make


@pytest.fixture(scope="session")
def reaching_demos_factory():
    """:func:`reaching_demos` as a fixture, for test files that must not import conftest."""
    return reaching_demos


_LEARN = """
import pickle, sys
import teleprim
demos, kwargs = pickle.load(open(sys.argv[1] + "/in.pkl", "rb"))
teleprim.learn(demos, **kwargs).save(sys.argv[1] + "/model.json")
"""


def jit_disabled() -> bool:
    """numba runs the kernels as plain Python in this process (``NUMBA_DISABLE_JIT=1``)."""
    return os.environ.get("NUMBA_DISABLE_JIT", "0").strip() not in ("", "0")


@pytest.fixture(scope="session")
def learn_model(tmp_path_factory):
    """``teleprim.learn``; under ``NUMBA_DISABLE_JIT=1`` (the kernels as Python, for coverage)
    in a subprocess with the JIT on, the model read back from its file: the EM's kernels as
    Python would take many minutes, and the tests of that run are about the 1 kHz kernels."""

    def learn(demos, **kwargs):
        if not jit_disabled():
            return teleprim.learn(demos, **kwargs)
        folder = tmp_path_factory.mktemp("learned")
        with open(folder / "in.pkl", "wb") as f:
            pickle.dump((list(demos), kwargs), f)
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
        subprocess.run([sys.executable, "-c", _LEARN, str(folder)], check=True, env=env)
        return teleprim.load_model(folder / "model.json")

    return learn
