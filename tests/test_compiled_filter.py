"""The compiled rest of the filter's update (teleprim.numerics.compiled_filter) against its
Python reference: the turn gate as it was written (tests/gate_reference.py), the velocity's
history as a list; the same floats in the same order, so the same bits."""

from __future__ import annotations

import numpy as np
import pytest
from gate_reference import ReferenceGate
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.numerics.compiled_filter import measure_velocity
from teleprim.sharing.phase_filter import GateState, TurnGate


def _paths(seed: int, D: int, G: int) -> np.ndarray:
    """Mean paths with holes: a carry height per axis, Gaussian dips of random depth and width."""
    rng = np.random.default_rng(seed)
    grid = np.arange(G) / G
    y = np.zeros((D, G))
    for d in range(D):
        y[d] = rng.uniform(10, 40)
        for c in rng.uniform(0, 1, rng.integers(1, 5)):
            gap = (grid - c + 0.5) % 1.0 - 0.5
            y[d] -= rng.uniform(15, 60) * np.exp(-0.5 * (gap / rng.uniform(0.005, 0.04)) ** 2)
        y[d] += rng.normal(0, 0.3, G)
    return y


def _same_state(gate: TurnGate, st: GateState, ref: ReferenceGate, rs) -> None:
    assert list(st.taken) == rs.taken
    assert list(st.owed) == rs.owed
    assert list(st.owed_at) == rs.owed_at
    assert st.passed_u == rs.passed_u
    assert st.floor == rs.floor
    for d, z in enumerate(rs.seen):
        assert list(st.turns[d, :st.nturns[d]]) == z.turns
        assert np.array_equal(st.zig[d, [1, 4, 5]], [z.ext, z.start, z.first], equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), D=st.integers(1, 3), follow=st.booleans(), after=st.booleans(),
       deep=st.booleans(), reach=st.sampled_from([1.0, 2.0, np.inf]), circular=st.booleans())
def test_the_compiled_gate_is_the_python_gate(seed, D, follow, after, deep, reach, circular):
    """Random operators (sinusoids with pauses, jitter and unknown velocities) and a clock that
    runs, holds and jumps: every cap, and the whole state after every call, as the Python gate's."""
    G = 120
    rng = np.random.default_rng(seed)
    mean = _paths(seed, D, G)
    band = rng.uniform(3.0, 12.0, D)
    grid = np.arange(G) / G if circular else np.linspace(0.0, 1.0, G)
    gate = TurnGate(mean, band, grid, circular, rising=rng.uniform(1.0, 10.0, D), follow=follow, reach=reach,
                    after_descent=after, gate_deep=deep)
    ref = ReferenceGate(gate)
    u = float(rng.uniform(0, 1))
    start = None if rng.random() < 0.2 else u
    st_, rs = gate.new_state(start), ref.new_state(start)
    phase = rng.uniform(0, 2 * np.pi, D)
    for i in range(300):
        x = mean.mean(axis=1) + 25 * np.sin(0.05 * i * rng.uniform(0.5, 2.0) + phase) + rng.normal(0, 1.0, D)
        if rng.random() < 0.1:
            x = x * 0 + rng.uniform(-40, 40, D)  # a jump
        v = None if rng.random() < 0.2 else rng.normal(0, 20, D)
        gate.observe(st_, x, v)
        ref.observe(rs, x, v)
        step = rng.choice([0.0, rng.uniform(0, 0.02), rng.uniform(0, 0.3)])
        u = u + step if circular else min(u + step, 1.0)
        gate.advance(st_, u)
        ref.advance(rs, u)
        r = float(rng.choice([0.1, 0.5, 0.9]))
        assert gate.cap(st_, u, r) == ref.cap(rs, u, r)
        _same_state(gate, st_, ref, rs)


def test_the_gate_state_grows_its_turns():
    """More turns than a new state has room for: observe makes room, nothing is lost."""
    grid = np.arange(100) / 100
    mean = 30 - 45 * np.exp(-0.5 * ((grid - 0.5) / 0.03) ** 2)
    gate = TurnGate(mean[None, :], np.array([5.0]), grid, True)
    ref = ReferenceGate(gate)
    st_, rs = gate.new_state(0.0), ref.new_state(0.0)
    for i in range(4 * GateState.ROOM):
        x = np.array([20.0 if i % 2 else -20.0])
        gate.observe(st_, x, None)
        ref.observe(rs, x, None)
    assert st_.nturns[0] == len(rs.seen[0].turns) > GateState.ROOM
    assert list(st_.turns[0, :st_.nturns[0]]) == rs.seen[0].turns


def _velocity_reference(h: list, time: float, x: np.ndarray, span: float):
    """PhaseFilter._measure_velocity as it was (a list of (time, position))."""
    h.append((time, x.copy()))
    while len(h) > 2 and time - h[1][0] >= span * (1.0 - 1e-9):
        h.pop(0)
    t0, x0 = h[0]
    elapsed = time - t0
    return (h[-1][1] - x0) / elapsed if elapsed >= 0.5 * span else None


@pytest.mark.parametrize("span", [0.02, 0.1, 0.35])
def test_the_velocity_history_is_the_list(span):
    """The ring of measure_velocity against the list it replaced, at irregular update times."""
    rng = np.random.default_rng(int(span * 100))
    period = 0.02
    hist = np.zeros((int(np.ceil(span / period)) + 8, 3))
    meta = np.zeros(2, dtype=np.int64)
    vel = np.zeros(2)
    h: list = []
    time = 0.0
    for _ in range(500):
        time += period * rng.choice([1.0, 1.0 + 1e-12, rng.uniform(1.0, 3.0)])
        x = rng.normal(0, 10, 2)
        want = _velocity_reference(h, time, x, span)
        known = measure_velocity(hist, meta, time, x, span, vel)
        assert known == (want is not None)
        if known:
            assert np.array_equal(vel, want)
        assert meta[1] == len(h)
