"""Shared fixtures (helper functions that tests import live in ``helpers.py``)."""

from __future__ import annotations

import os

import pytest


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
