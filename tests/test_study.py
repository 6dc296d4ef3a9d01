"""The simulated user study, its figures, and the reactive operator's behaviour."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

import teleprim
from teleprim.data.synth import synth_rig, synthesize
from teleprim.evaluation.study import run_study
from teleprim.report.sharing_plots import clock_figure, session_figure, study_figures
from teleprim.sim.operators import ReactiveOperator, Subject
from teleprim.sim.session import run_session

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def model():
    return teleprim.learn(synthesize(3, seed=0).demos[:3], kind="rhythmic", seed=0)


@pytest.fixture(scope="module")
def rig():
    return synth_rig()


@pytest.fixture(scope="module")
def study(model, rig):
    calls = []
    res = run_study(model, rig, subjects=1, trials=1, seed=3, workers=1,
                    progress=lambda done, total: calls.append((done, total)))
    return res, calls


def steady(bias=(0.0, 0.0), noise=0.0) -> Subject:
    return Subject(speed=60.0, descend_speed=60.0, delay=0.2, bias=np.array(bias, float), noise=noise,
                   tolerance=1.5, depth=14.0, dwell=0.3, retries=4)


def png_size(b: bytes) -> tuple[int, int]:
    assert b[:8] == PNG
    assert b[12:16] == b"IHDR"
    return struct.unpack(">II", b[16:24])


# --- the operator on its own (human-only: no agent) ----------------------------------------
def human_only(model, rig, subject, seed=0):
    op = ReactiveOperator(rig, model.names, subject)
    res = run_session(model, "human-only", rig, op, seed=seed)
    return op, res


def test_perfect_operator_inserts_every_hole_and_finishes(model, rig):
    op, res = human_only(model, rig, steady())
    m = res.metrics()
    assert m["n_inserted"] == rig.n_holes and m["missed_holes"] == []
    assert op.done(res.execution_time) and op.missed == []
    assert res.execution_time < 0.6 * (3 * model.phase.duration + 5)


def test_larger_bias_gives_more_collisions(model, rig):
    _, clean = human_only(model, rig, steady(), seed=1)
    _, biased = human_only(model, rig, steady(bias=(5.0, 1.0)), seed=1)
    assert biased.events.collisions > clean.events.collisions


@pytest.mark.parametrize("k", range(3))
def test_drawn_subjects_end_well_before_max_time(model, rig, k):
    sub = Subject.draw(np.random.default_rng([7, k]))
    op, res = human_only(model, rig, sub, seed=k)
    max_time = 3 * model.phase.duration + 5
    assert op.done(res.execution_time)
    assert res.execution_time < 0.75 * max_time
    assert res.events.n_inserted >= rig.n_holes - 1


# --- the study ------------------------------------------------------------------------------
def test_study_is_deterministic_and_parallel_matches_in_process(model, rig):
    kw = {"subjects": 2, "trials": 1, "modes": ("human-only",), "seed": 5}
    a = run_study(model, rig, workers=1, **kw)
    b = run_study(model, rig, workers=1, **kw)
    c = run_study(model, rig, workers=2, **kw)
    assert a.rows == b.rows == c.rows
    assert [r["subject"] for r in a.rows] == [0, 1]
    assert a.subjects == c.subjects
    d = run_study(model, rig, workers=1, **{**kw, "seed": 6})
    assert d.rows != a.rows


def test_study_rows_summary_progress(study, rig):
    res, calls = study
    total = len(res.rows)
    assert total == 3
    assert calls == [(i, total) for i in range(1, total + 1)]
    assert {r["mode"] for r in res.rows} == {"human-only", "human-sync", "agent-sync"}
    for r in res.rows:
        assert r["n_inserted"] + r["missed_holes"] == rig.n_holes
        assert r["finished"]
    for mode, s in res.summary.items():
        for measure in ("execution_time", "collisions", "missed_holes"):
            assert s[measure]["min"] <= s[measure]["mean"] <= s[measure]["max"], (mode, measure)
    assert set(res.sessions) == {"human-only", "human-sync", "agent-sync"}
    json.dumps(res.to_json_dict())


def test_bad_arguments(model, rig):
    with pytest.raises(teleprim.TeleprimError):
        run_study(model, rig, subjects=0)
    with pytest.raises(teleprim.TeleprimError):
        run_study(model, rig, subjects=1, modes=("autonomous",))


# --- figures --------------------------------------------------------------------------------
def test_study_figures_are_pngs(study):
    res, _ = study
    figs = study_figures(res)
    assert set(figs) == {"study_time.png", "study_errors.png"}
    for b in figs.values():
        w, h = png_size(b)
        assert 300 <= w <= 4000 and 200 <= h <= 3000


def test_clock_and_session_figures_are_pngs(study, rig):
    res, _ = study
    runs = [res.sessions[m] for m in ("human-only", "human-sync", "agent-sync")]
    w, h = png_size(clock_figure(runs, ["H", "HS", "AS"]))
    assert 300 <= w <= 4000 and 200 <= h <= 4000
    for r in runs:
        w, h = png_size(session_figure(r, rig))
        assert 300 <= w <= 4000 and 200 <= h <= 3000
    with pytest.raises(teleprim.TeleprimError):
        clock_figure(runs, ["only one label"])
