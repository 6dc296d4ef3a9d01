"""Shared fixtures (helper functions that tests import live in ``helpers.py``)."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import pytest

import teleprim

from helpers import reaching_demos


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


# --- shared-control models (tests/test_agents.py, test_clock.py, test_session.py, ...) ------
# Session-scoped: learning takes seconds, and no test changes a model.

@pytest.fixture(scope="session")
def synth1():
    """Five synthetic peg-in-hole demos (seed 1); the fifth is held out as an operator."""
    from teleprim.data.synth import synthesize

    return synthesize(5, seed=1)


@pytest.fixture(scope="session")
def rhythmic(synth1):
    """A rhythmic model learned from ``synth1``'s first four demos."""
    return teleprim.learn(synth1.demos[:4], kind="rhythmic")


@pytest.fixture(scope="session")
def reaching():
    """Three point-to-point demos (:func:`reaching_demos`)."""
    return reaching_demos(3)


@pytest.fixture(scope="session")
def discrete(reaching):
    """A discrete model learned from ``reaching``."""
    return teleprim.learn(reaching, kind="discrete")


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
