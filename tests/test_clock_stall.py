"""Data set 4 of the study (docs/study.md): the clock "froze" at the end of a still stretch
the lead had parked the agent at. Traced, the freeze was the subject's (a false bias learned at
a skipped hole, tests/test_clock_turn.py's ``after_descent`` cases), not the clock's: this is
the guard that the clock itself follows an operator who moves on from where the lead parked
the agent."""

from __future__ import annotations

import numpy as np

from teleprim.sharing.agents import AgentSynchronized
from teleprim.sharing.clock import ClockEstimator

from helpers import hole_bottoms, hole_crossing

BINS = 240  # coarse: the filter runs as Python in the NUMBA_DISABLE_JIT step


def _mean_y(model, s):
    S = np.broadcast_to(np.asarray(s, float).reshape(1, -1, 1), (model.n_dofs, np.size(s), 1))
    return model.envelope_regressor.predict(np.ascontiguousarray(S))[..., 0][1]


def test_the_clock_follows_an_operator_who_moves_on_from_where_the_lead_parked_the_agent(rhythmic):
    model = rhythmic
    u = np.linspace(0.0, 1.0, 4001)
    y = _mean_y(model, 2 * np.pi * u)
    i = hole_bottoms(u, y, gap=0.08)[2]
    _h, lo, hi = hole_crossing(y, i, 0.3)
    # The former lead, which parks where the path departs (the default's goes on through a
    # descent to the hole's bottom, tests/test_clock_lead_descent.py): the operator then
    # moves on from a carry, which is what this tests.
    clock = ClockEstimator(model, [1], **{**AgentSynchronized.CLOCK_DEFAULTS, "filter_options": {"bins": BINS},
                                          "lead_descent": None})
    clock.start(model.start)
    u0 = u[lo] - 0.08  # on the carry before hole 2's descent
    clock.s = 2 * np.pi * u0
    clock.filter.relocate(clock.state.s)
    y0 = float(_mean_y(model, [2 * np.pi * u0])[0])
    dt = 1e-3
    for _ in range(1000):  # the operator hovers: the lead parks the agent at the stretch's end
        parked = clock.update(np.array([0.0, y0, 0.0]), dt)
    assert parked / (2 * np.pi) > u0 + 0.02  # the lead moved the agent on
    assert parked / (2 * np.pi) < u[lo]  # not into the descent
    # The operator moves on from where the agent waits, along the mean path at the learned pace.
    rate = abs(float(model.phase.rate(parked)))
    s_op = parked
    for _ in range(int(round((2 * np.pi * (u[hi] + 0.03) - parked) / rate / dt))):
        s_op += rate * dt
        out = clock.update(np.array([0.0, float(np.interp(s_op / (2 * np.pi) % 1.0, u, y)), 0.0]), dt)
    assert out / (2 * np.pi) > u[hi]  # past the withdrawal: no freeze
    assert clock.state.s / (2 * np.pi) > u[i]  # the estimate itself passed the bottom
