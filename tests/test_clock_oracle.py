"""The diagnostic clock handed the operator's true phase (sharing/clock.py's TrueProgressClock,
``bench/sharing_quality.py --clock oracle``) and the map of the generator's true progress onto
the model's clock it is built from."""

from __future__ import annotations

import numpy as np
import pytest

from teleprim.errors import ArgumentError
from teleprim.learning.phases import demo_progress, model_progress
from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.clock import ESTIMATORS, TrueProgressClock, reference_progress_map


def _map(model, data):
    ref = int(model.training.recorded("reference"))
    return reference_progress_map(model, data.demos[ref].t, data.progress[ref])


def test_the_map_is_monotone_and_spans_the_cycle(rhythmic, synth1):
    nominal, u = _map(rhythmic, synth1)
    assert np.all(np.diff(nominal) > 0) and np.all(np.diff(u) >= 0)
    assert nominal[0] == pytest.approx(0.0, abs=1e-3) and nominal[-1] == pytest.approx(1.0, abs=1e-3)
    assert u[0] == pytest.approx(0.0, abs=0.01) and u[-1] == pytest.approx(1.0, abs=0.01)


def test_the_map_agrees_with_the_em_alignment_of_the_other_demos(rhythmic, synth1):
    """An independent cross-check: the EM aligned every training demo onto the reference's clock
    without the truth; the map applied to a demo's true progress must land where the EM put it
    (within a few hundredths of a cycle: the EM's alignment error on this generator)."""
    nominal, u = _map(rhythmic, synth1)
    ref = int(rhythmic.training.recorded("reference"))
    for j in range(4):
        d = synth1.demos[j]
        mapped = np.interp(synth1.progress[j], nominal, u)
        em = model_progress(rhythmic, demo_progress(rhythmic, j, d.t))
        err = np.abs((mapped - em + 0.5) % 1.0 - 0.5)
        assert np.median(err) < 0.02, (j, ref, np.median(err))
    # A wrong map (the true progress taken as the model's) is told apart: the check can fail.
    wrong = [np.median(np.abs(synth1.progress[j] - model_progress(rhythmic, demo_progress(rhythmic, j,
                                                                                          synth1.demos[j].t))))
             for j in range(4) if j != ref]
    assert max(wrong) > 0.02


def test_the_oracle_follows_the_replay_at_its_speed_and_holds_when_observing(rhythmic, synth1):
    nominal, u = _map(rhythmic, synth1)
    d = synth1.demos[4]
    t = d.t - d.t[0]
    clock = TrueProgressClock.from_truth(rhythmic, t, synth1.progress[4], nominal, u, speed=2.0)
    s0 = clock.start(d.X[0])
    assert s0 == pytest.approx(2 * np.pi * np.interp(synth1.progress[4][0], nominal, u))
    for _ in range(1000):
        clock.update(d.X[0], 1e-3)
    # 1 s of session at 2x is 2 s of the recording.
    expect = 2 * np.pi * np.interp(np.interp(2.0, t, synth1.progress[4]), nominal, u)
    assert clock.s == pytest.approx(expect, rel=1e-9)
    held = clock.s
    for _ in range(500):
        assert clock.observe(d.X[0], 1e-3) == held  # a tracking halt: the clock holds...
    clock.update(d.X[0], 1e-3)  # ...and the next update is at the truth again
    assert clock.s == pytest.approx(float(clock.truth(1.501)), rel=1e-9)
    assert clock.advance_learned(0.5) == pytest.approx(clock.truth(1.501) + 0.5 * rhythmic.phase.omega)


def test_the_oracle_is_no_estimator_and_refuses_bad_arrays(rhythmic):
    assert "oracle" not in ESTIMATORS
    with pytest.raises(ArgumentError):
        TrueProgressClock(rhythmic, np.arange(3.0), np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ArgumentError):
        TrueProgressClock(rhythmic, np.arange(3.0), np.arange(3.0), speed=0.0)


def test_an_agent_runs_on_the_oracle(rhythmic, synth1):
    """The agent takes the oracle as its clock: its own clock is the truth wherever it is not halted."""
    nominal, u = _map(rhythmic, synth1)
    d = synth1.demos[4]
    t = d.t - d.t[0]
    oracle = TrueProgressClock.from_truth(rhythmic, t, synth1.progress[4], nominal, u)
    agent = AgentSynchronized(rhythmic, ["y"], clock=oracle, velocity_limit=400.0)
    agent.reset(d.X[0])
    for k in range(1, 3001):
        x = np.array([np.interp(k * 1e-3, t, d.X[:, j]) for j in range(3)])
        agent.step(x, 1e-3)
    assert agent.settings()["estimator"] == "oracle"
    assert agent.s == pytest.approx(float(oracle.truth(3.0)), abs=1e-9)
