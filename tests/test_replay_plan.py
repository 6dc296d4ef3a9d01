"""The replay operator's block-interpolated plan (what the session loop uses) against its
per-cycle ``command``: the same bits, across blocks, past the end, in any order of cycles."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.data.demos import Demo
from teleprim.sim.operators import PLAN_BLOCK, ReplayOperator


def _recording(gaps, values) -> Demo:
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    X = np.asarray(values, dtype=float)[: t.size]
    return Demo(t=t, X=X, names=("x", "y", "z"), source="test")


@st.composite
def replays(draw):
    n = draw(st.integers(8, 40))
    gaps = draw(st.lists(st.floats(1e-3, 0.5), min_size=n - 1, max_size=n - 1))
    values = draw(st.lists(st.lists(st.floats(-200, 200), min_size=3, max_size=3), min_size=n, max_size=n))
    speed = draw(st.floats(0.05, 20.0))
    dt = draw(st.sampled_from([1e-3, 5e-4, 2e-3, 1e-2]))
    return _recording(gaps, values), speed, dt


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()  # signed zeros count


@settings(max_examples=60, deadline=None)
@given(replays(), st.integers(0, 2**32 - 1))
def test_plan_is_command_bit_for_bit(replay, seed):
    demo, speed, dt = replay
    op = ReplayOperator(demo, speed)
    plan = op.plan(dt)
    rng = np.random.default_rng(seed)
    last = int(np.ceil(1.2 * op.duration / dt)) + 2  # beyond the replay's end
    # Forward runs, a block boundary, and jumps back and forth.
    cycles = [*range(min(last, 50)), PLAN_BLOCK - 1, PLAN_BLOCK, PLAN_BLOCK + 1, last,
              *rng.integers(0, last + PLAN_BLOCK, 30).tolist(), 0]
    for i in cycles:
        pos = rng.normal(0.0, 50.0, 3)
        expected = op.command(i * dt, pos)
        got = plan.command(i, pos.tolist())
        assert _bits(np.array(got)) == _bits(expected), (i, got, expected)


def test_plan_holds_the_last_position_after_the_end():
    demo = _recording([0.1] * 9, [[float(k), 2.0 * k, -k] for k in range(10)])
    op = ReplayOperator(demo, 1.0, gain=20.0)
    plan = op.plan(1e-3)
    end = demo.X[-1]
    out = plan.command(5 * PLAN_BLOCK, end.tolist())  # far past the end, at the last position
    assert out == [0.0, 0.0, 0.0]
    out = plan.command(5 * PLAN_BLOCK, (end - 1.0).tolist())
    assert np.allclose(out, 20.0)  # only the correction toward the last position remains
