"""A fast operator's short hover between two holes (docs/held_out_clock.md section 19): the
agent-synchronized default leads at up to 16 times the learned pace and closes on its DMP's
position at 30/s (``lead_pace=16``, ``AgentSynchronized.TRACKING_GAIN``; 8 and 10 until stop 29).

The case is ``bench/sharing_quality.py --settings held``'s seed 107 (bench seed 7), y at 2x:
after lifting out of hole 2 the operator hovers 0.25 s and lowers into hole 3, 80 mm away on x,
which takes the agent's x 0.32 s at the rig's 250 mm/s. With stop 28's agent the lead had the
clock 0.11 of a cycle behind at the contact; with the faster lead alone the DMP's x is at the
hole in time but the slave, 24 mm behind it at the limit, closed the rest at 10/s and met the
plate 4.3 mm off the centre (the bore's clearance is 4 mm).
"""

from __future__ import annotations

import pytest
from bench_cases import held_case


@pytest.fixture(scope="module")
def held107():
    return held_case(107)


def _run(held, **options):
    from teleprim.sim.operators import ReplayOperator
    from teleprim.sim.session import run_session

    rig, model, op = held
    return run_session(model, "agent-sync", rig, ReplayOperator(op, 2.0), ("y",), agent_options=options).metrics()


def test_the_default_inserts_hole_3_after_the_hover(held107):
    m = _run(held107)
    assert m["success"] and m["holes_inserted"] == [0, 1, 2, 3] and m["collisions"] == 0
    assert m["settings"]["lead_pace"] == 16.0 and m["settings"]["tracking_gain"] == 30.0


@pytest.mark.parametrize("former", [{"lead_pace": 8.0, "tracking_gain": 10.0}, {"lead_pace": 8.0},
                                    {"tracking_gain": 10.0}])
def test_stop_28s_lead_pace_or_tracking_gain_meets_the_plate_short_of_hole_3(held107, former):
    """Either of the two former values alone is enough to miss hole 3 with a collision."""
    m = _run(held107, **former)
    assert 3 not in m["holes_inserted"] and m["collisions"] >= 1
