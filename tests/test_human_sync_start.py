"""The human-synchronized agent's start allows for the operator's own deviation from the demos,
as the agent-synchronized default does (``start_noise``; docs/study.md, data set 8).

Study data seed 8's model begins its cycle in the descent into hole 0, and the study's
subjects start at the model's start position, 10 mm above the demos' mean path there. Table 1's
start likelihood (no allowance) ties only the lift out of hole 0 (0.087-0.108 of the cycle), so
the agent left hole 0 at once and every trial missed it."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from teleprim.data.synth import synth_rig
from teleprim.evaluation.study import MODES, draw_subject, learn_dataset, trial_seed
from teleprim.sharing.agents import START_NOISE, AgentSynchronized, HumanSynchronized
from teleprim.sim.operators import ReactiveOperator
from teleprim.sim.session import run_session


@pytest.fixture(scope="module")
def seed8():
    model, _ = learn_dataset(8)
    return model


def _start_progress(model, **options):
    agent = HumanSynchronized(model, ("y",), **options)
    s = agent.reset(np.asarray(model.start, float))
    return float(model.phase.to_progress(s)) % 1.0


def test_both_agents_default_to_the_same_start_allowance():
    assert AgentSynchronized.CLOCK_DEFAULTS["start_noise"] == START_NOISE > 0
    assert inspect.signature(HumanSynchronized).parameters["start_noise"].default == START_NOISE


def test_a_start_above_the_mean_path_begins_the_cycle_at_its_beginning(seed8):
    u = _start_progress(seed8)
    assert min(u, 1.0 - u) < 0.01  # at the start of the descent into hole 0
    assert 0.08 < _start_progress(seed8, start_noise=0.0) < 0.11  # Table 1's: the lift out of hole 0


@pytest.mark.parametrize("start_noise", [START_NOISE, 0.0])
def test_the_first_hole_is_inserted_only_with_the_allowance(seed8, start_noise):
    rig = synth_rig()
    op = ReactiveOperator(rig, seed8.names, draw_subject(8, 2))
    options = {**MODES["human-sync"].agent_options(), "start_noise": start_noise}
    res = run_session(seed8, "human-sync", rig, op, ("y",), seed=trial_seed(8, 2, 0), agent_options=options)
    if start_noise:
        assert 0 in res.events.holes_inserted and res.events.success
    else:
        assert 0 in res.events.missed_holes  # the failure
