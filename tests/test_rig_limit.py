"""A recording replayed at 2x can outrun the rig's velocity limit on the operator's own axis
(docs/held_out_clock.md section 19): then the recording *alone*, on every axis, misses a hole,
and no agent can make the shared run succeed (``bench/sharing_quality.py``'s ``alone``).

The case is ``bench/sharing_quality.py --settings held``'s seed 102 (bench seed 2): its
recording is 0.39 of the learned cycle, so at 2x the operator lowers into hole 0 faster than
the rig's 250 mm/s.
"""

from __future__ import annotations

import numpy as np
import pytest
from bench_cases import held_case


@pytest.fixture(scope="module")
def held102():
    return held_case(102)


def _alone(held, speed, velocity_limit=None):
    from teleprim.sharing.loop import VELOCITY_LIMIT
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = held
    return run_session(model, "human-only", rig, ReplayOperator(op, speed), tuple(model.names),
                       velocity_limit=VELOCITY_LIMIT if velocity_limit is None else velocity_limit)


def test_the_recording_alone_at_2x_misses_a_hole_it_is_over_and_inserts_it_at_1x(held102):
    rig = held102[0]
    fast, slow = _alone(held102, 2.0), _alone(held102, 1.0)
    assert slow.metrics()["holes_inserted"] == [0, 1, 2, 3] and slow.metrics()["success"]
    missed = sorted(set(range(len(rig.holes))) - set(fast.metrics()["holes_inserted"]))
    assert missed == [0]
    # The slave was over hole 0 (its peg inside the bore's clearance) and went no deeper than
    # the hole's 5 mm threshold there: the operator's own y, not the lateral axes.
    hx, hz = rig.holes[0]
    over = np.hypot(fast.X[:, 0] - hx, fast.X[:, 2] - hz) < rig.hole_radius - rig.peg_radius
    assert over.any()
    assert fast.X[over, 1].min() > -5.0


def test_without_the_velocity_limit_the_recording_alone_at_2x_inserts_every_hole(held102):
    r = _alone(held102, 2.0, velocity_limit=1000.0)
    assert r.metrics()["holes_inserted"] == [0, 1, 2, 3]
