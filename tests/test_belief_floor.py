"""The gate's floor on the belief (``PhaseFilter(turn_floor=)``, docs/held_out_clock.md section 20).

A slow operator who hovers above the model's carry for seconds lets the belief's forward tail,
spread by the fast pace levels while y says nothing, reach the next cycle's return to the
start, where the mean path is high too. That copy is more than half a cycle ahead, so the
read-out reads it as behind and the filter's clock stops for good. The turn gate knows better:
the clock passed the last hole's bottom on the operator's rise. The belief is kept from where
the path came within the band above that bottom on. It is an option (``turn_floor=True``):
on never-run seeds it fixed nothing and lost one run.

The run is ``bench/sharing_quality.py --settings held``'s seed 478 (bench seed 378), y at 0.5x.
"""

from __future__ import annotations

import numpy as np
import pytest
from bench_cases import held_case
from hypothesis import given, settings
from hypothesis import strategies as st

from teleprim.numerics.compiled_filter import floor_belief
from teleprim.sharing.phase_filter import PhaseFilter, TurnGate

from helpers import floored_belief


@pytest.fixture(scope="module")
def held478():
    return held_case(478)


def _run(held, **filter_options):
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = held
    options = {"filter_options": filter_options} if filter_options else {}
    return run_session(model, "agent-sync", rig, ReplayOperator(op, 0.5), ("y",), agent_options=options).metrics()


def test_the_floor_keeps_the_clock_with_a_slow_hovering_operator(held478):
    m = _run(held478, turn_floor=True)
    assert m["success"] and m["holes_inserted"] == [0, 1, 2, 3] and m["collisions"] == 0


def test_without_the_floor_the_clock_stops_before_the_last_hole(held478):
    m = _run(held478)  # the default: no floor
    assert 3 not in m["holes_inserted"]


def test_the_floor_is_where_the_path_comes_within_the_band_above_each_bottom(held478):
    """Each gated bottom's entry lies before it, the path inside the band above the bottom from
    the entry's next bin to the bottom, and at least the band above it at the entry."""
    _rig, model, _op = held478
    f = PhaseFilter(model, [1])
    gate = f.gate
    G, du = f.grid.size, f.grid[1] - f.grid[0]
    checked = 0
    for d, (pos, _sg) in enumerate(gate.gated):
        for k, p in enumerate(pos):
            entered = gate.entered[d][k]
            assert entered < p
            b = int(round(p / du))
            n = int(round((p - entered) / du))
            bottom = f.mean[d, b]
            assert f.mean[d, (b - n) % G] >= bottom + gate.band[d]
            assert np.all(f.mean[d, (b - np.arange(n)) % G] < bottom + gate.band[d])
            checked += 1
    assert checked >= 4  # a bottom per hole at least


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), G=st.integers(2, 200), R=st.integers(1, 6), circular=st.booleans(),
       u=st.floats(-3.0, 3.0), back=st.floats(-0.7, 0.7))
def test_floor_belief_is_the_numpy_floor(seed, G, R, circular, u, back):
    """The kernel against numpy: the mass from the floor on (the copy of each bin nearest the
    clock), normalised; nothing kept leaves the belief as it was."""
    rng = np.random.default_rng(seed)
    grid = np.arange(G) / G if circular else np.linspace(0.0, 1.0, G)
    belief = rng.random((G, R)) * (rng.random((G, 1)) < 0.7)
    belief /= max(belief.sum(), 1e-300)
    want = floored_belief(belief, grid, circular, u, u - back)
    got = belief.copy()
    kept = floor_belief(got, grid, circular, u, u - back)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-300)
    assert 0.0 <= kept <= 1.0 + 1e-12
    if kept > 0:
        assert got.sum() == pytest.approx(1.0)


def test_a_gate_that_passed_no_bottom_has_no_floor():
    grid = np.arange(100) / 100
    mean = np.where(np.abs(grid - 0.5) < 0.02, -10.0, 10.0)[None, :]
    gate = TurnGate(mean, np.array([3.0]), grid, True, rising=np.array([1.0]))
    st_ = gate.new_state(0.1)
    gate.advance(st_, 0.45)
    assert st_.floor is None
    gate.advance(st_, 0.6)  # past the bottom at 0.48-0.52 (no rise: owed), the floor at its entry
    assert st_.floor is not None and st_.floor < 0.49
