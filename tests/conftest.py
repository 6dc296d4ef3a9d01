"""Shared fixtures (helper functions that tests import live in ``helpers.py``)."""

from __future__ import annotations

import os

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
