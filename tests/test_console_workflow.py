"""The console's workflow in one session, driven from Python: record demos (saved as
``teleprim learn`` reads them), learn in a worker process while the loop runs on, share
control with the new model, and the user-study mode with its counterbalanced order and
``teleprim study``'s files. No network."""

from __future__ import annotations

import itertools
import json
import time
from collections import Counter

import numpy as np
import pytest

from teleprim.data.demos import load_demo
from teleprim.data.synth import synth_rig, synthesize
from teleprim.errors import TeleprimError
from teleprim.evaluation.study import STUDY_MODES
from teleprim.interfaces.console.runtime import ConsoleSession, SteppedSession
from teleprim.interfaces.console.workflow import (
    RECORD_EVERY,
    DemoRecorder,
    balanced_latin_square,
    subject_order,
)
from teleprim.learning.model import load_model
from teleprim.numerics.series import interp_columns
from teleprim.task.rig import Rig

NAMES = ("x", "y", "z")


@pytest.fixture(scope="module")
def rig():
    return synth_rig()


def position(session) -> np.ndarray:
    p = session.state()["position"]
    return np.array([p[n] for n in NAMES])


def track(session: SteppedSession, t: np.ndarray, X: np.ndarray, axes=(0, 1, 2), gain: float = 30.0,
          every: float = 0.01, until=None) -> None:
    """A scripted operator at 100 Hz: on ``axes``, the path's velocity plus ``gain`` times
    the error to it (the slave follows ``X(t)``, array shape (n, 3)); the other axes 0."""
    t = t - t[0]
    V = np.gradient(X, t, axis=0)
    mask = np.zeros(3, bool)
    mask[list(axes)] = True
    for tk in np.arange(0.0, t[-1], every):
        xd = interp_columns(np.array([tk]), t, X)[0]
        vd = interp_columns(np.array([tk]), t, V)[0]
        cmd = np.where(mask, vd + gain * (xd - position(session)), 0.0)
        assert session.operator_command(cmd.tolist())
        session.run(every)
        if until is not None and until(session):
            return


def go_to(session: SteppedSession, x: np.ndarray, seconds: float = 1.0) -> None:
    """Drive the peg to ``x`` (not recorded)."""
    for _ in range(int(seconds / 0.01)):
        session.operator_command((20.0 * (x - position(session))).tolist())
        session.run(0.01)


def short_path(offset: float, duration: float = 1.2) -> tuple[np.ndarray, np.ndarray]:
    """A small reaching movement above the plate, 100 Hz."""
    t = np.linspace(0.0, duration, int(duration * 100) + 1)
    u = t / duration
    mj = u**3 * (10 - 15 * u + 6 * u**2)
    start, goal = np.array([-40.0, 30.0, -30.0]), np.array([-20.0 + offset, 40.0, -10.0])
    return t, start + (goal - start) * mj[:, None]


# --- the counterbalanced order -----------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_the_balanced_latin_square_balances_positions_and_carry_over(n):
    rows = balanced_latin_square(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    for row in rows:
        assert sorted(row) == list(range(n))
    for position_ in range(n):
        assert Counter(row[position_] for row in rows) == {c: len(rows) // n for c in range(n)}
    if n > 1:
        follows = Counter((a, b) for row in rows for a, b in itertools.pairwise(row))
        assert set(follows.values()) == {len(rows) * (n - 1) // (n * (n - 1))}
        assert len(follows) == n * (n - 1)      # every ordered pair, equally often


def test_subjects_take_the_rows_of_the_square_in_turn():
    orders = [subject_order(STUDY_MODES, k) for k in range(6)]
    assert len({tuple(o) for o in orders}) == 6        # 3 modes: 6 rows, all different
    assert Counter(o[0] for o in orders) == {m: 2 for m in STUDY_MODES}
    assert subject_order(STUDY_MODES, 6) == orders[0]


# --- recording -------------------------------------------------------------------------------

def test_demos_are_recorded_discarded_and_re_recorded_as_teleprim_learn_reads_them(rig, tmp_path):
    data = tmp_path / "data"
    with SteppedSession(rig, data_dir=data) as session:
        assert session.state()["demos"] == 0
        for k in range(3):
            t, X = short_path(5.0 * k)
            go_to(session, X[0])
            assert session.handle({"type": "record", "action": "start"})["recording"]
            assert session.state()["recording"]
            track(session, t, X)
            reply = session.handle({"type": "record", "action": "stop"})
            assert reply["demo"] == str(data / f"demo_{k:02d}.csv") and reply["demos"] == k + 1
        assert session.state()["demos"] == 3 and not session.state()["recording"]
        demo = load_demo(data / "demo_02.csv")
        assert demo.names == NAMES
        assert np.median(np.diff(demo.t)) == pytest.approx(RECORD_EVERY * 1e-3)
        assert demo.duration == pytest.approx(1.2, abs=0.02)
        t, X = short_path(10.0)
        assert np.abs(demo.X[-1] - X[-1]).max() < 1.5          # it followed the scripted path
        assert Rig.load(data / "rig.json") == rig              # the rig beside the demos

        assert session.handle({"type": "record", "action": "discard"})["discarded"] == str(data / "demo_02.csv")
        assert not (data / "demo_02.csv").exists() and session.state()["demos"] == 2
        session.handle({"type": "record", "action": "start"})
        track(session, *short_path(12.0))
        assert session.handle({"type": "record", "action": "stop"})["demo"] == str(data / "demo_02.csv")

        # Refusals: nothing to stop, twice started, too short, and nothing saved for them.
        with pytest.raises(TeleprimError, match="no recording"):
            session.handle({"type": "record", "action": "stop"})
        session.handle({"type": "record", "action": "start"})
        with pytest.raises(TeleprimError, match="running"):
            session.handle({"type": "record", "action": "start"})
        session.run(0.02)
        with pytest.raises(TeleprimError, match="fewer than"):
            session.handle({"type": "record", "action": "stop"})
        assert session.state()["demos"] == 3 and sorted(p.name for p in data.glob("*.csv")) == [
            "demo_00.csv", "demo_01.csv", "demo_02.csv"]
        assert not list(data.glob(".*tmp"))                     # written atomically
        assert session.stats()["errors"] == 0


def test_recording_is_refused_without_a_data_folder_or_beside_another_rig(rig, tmp_path):
    with SteppedSession(rig) as session, pytest.raises(TeleprimError, match="--data"):
        session.handle({"type": "record", "action": "start"})
    other = tmp_path / "other"
    other.mkdir()
    Rig(holes=[[0.0, 0.0], [50.0, 0.0]]).save(other / "rig.json")
    with SteppedSession(rig, data_dir=other) as session, pytest.raises(TeleprimError, match="another rig"):
        session.handle({"type": "record", "action": "start"})


# --- learning in the worker --------------------------------------------------------------------

def test_learning_runs_in_a_worker_while_the_loop_runs_on_and_loads_the_model(rig, tmp_path):
    data = tmp_path / "data"
    recorder = DemoRecorder(data, rig, NAMES)
    (data / "demo_00.csv").parent.mkdir()
    (data / "demo_00.csv").write_text("t,p,q,r\n" + "".join(f"{k / 100},0,{k},0\n" for k in range(20)))
    recorder.save(*short_path(0.0, 1.0))
    with ConsoleSession(rig, data_dir=data) as session:
        session.start()
        # A failed learn reports its one-line error; the session goes on.
        session.handle({"type": "learn"})
        failed = _wait_learn(session)
        assert failed["learn"]["status"] == "failed" and "\n" not in failed["learn"]["message"]
        assert "demo_0" in failed["learn"]["message"] and failed["mode"] == "human-only"

        (data / "demo_00.csv").unlink()
        for k in (1, 2):
            recorder.save(*short_path(3.0 * k, 1.0 + 0.2 * k))
        reply = session.handle({"type": "learn", "kind": "discrete", "components": 6})
        assert reply["ok"] and reply["demos"] == 3
        with pytest.raises(TeleprimError, match="running"):
            session.handle({"type": "learn"})
        seen, answers = [], []
        start, w0 = session.state(), time.monotonic()
        while True:
            asked = time.monotonic()
            st = session.state()
            answers.append(time.monotonic() - asked)
            if st["learn"]["status"] != "running":
                break
            seen.append(st["learn"]["progress"])
            if not st["learn"]["message"].startswith("writing"):   # installing the model is not learning
                running, w1 = st, asked
            time.sleep(0.05)
        assert st["learn"]["status"] == "done", st["learn"]
        # The page stayed live: state() answered at once (a thread of a loaded machine may
        # wait for a core), and while the worker learned the loop kept the wall clock's pace:
        # no time skipped, its real-time factor 1 (its own count of
        # cycles against the wall time since it started, learning most of it).
        assert max(answers) < 0.25
        before, during = start["stats"], running["stats"]
        cycles = during["cycles"] - before["cycles"]
        assert cycles > 500 * (w1 - w0)
        # The overrun target (<= 1 %) is bench/console.py's to measure: as a test it
        # failed on CI's idle-but-noisy host (1.4 %) with the loop otherwise on time.
        assert during["skipped"] == 0.0, during
        assert during["real_time_factor"] == pytest.approx(1.0, abs=0.01)
        assert seen == sorted(seen) and seen[-1] > 0.1
        assert st["learn"]["model"] == str(data / "model.json")
        model = load_model(data / "model.json")
        assert model.kind == "discrete" and model.training.recorded("components") == 6
        after = _wait(lambda: (s := session.state())["mode"] == "agent-sync" and s)
        assert session.model is not None and session.scene()["model"]["kind"] == "discrete"
        assert after["stats"]["errors"] == 0 and after["t"] > start["t"]


def _wait(predicate, timeout: float = 10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if value := predicate():
            return value
        time.sleep(0.01)
    raise AssertionError("condition not met in time")


def _wait_learn(session, timeout: float = 120.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        st = session.state()
        if st["learn"]["status"] != "running":
            return st
        time.sleep(0.05)
    raise AssertionError("the learn job did not end")


# --- the whole workflow ---------------------------------------------------------------------------

@pytest.mark.slow
def test_record_four_demos_learn_then_an_agent_synchronized_trial_inserts_a_hole(rig, tmp_path):
    data = tmp_path / "data"
    demos = synthesize(5, seed=1).demos
    with SteppedSession(rig, data_dir=data) as session:
        # Four demonstrations: the scripted operator drives all three axes through the holes.
        for demo in (demos[0], demos[1], demos[3], demos[4]):
            go_to(session, demo.X[0])
            session.handle({"type": "record", "action": "start"})
            track(session, demo.t, demo.X)
            session.handle({"type": "record", "action": "stop"})
        assert session.state()["demos"] == 4
        # Learn in the worker; the stepped loop keeps running and the state answers.
        session.handle({"type": "learn"})
        cycles = session.state()["stats"]["cycles"]
        while session.state()["learn"]["status"] == "running":
            session.run(0.05)
            time.sleep(0.02)
        state = session.state()
        assert state["learn"]["status"] == "done", state["learn"]
        assert state["stats"]["cycles"] > cycles
        session.run(0.01)
        assert session.state()["mode"] == "agent-sync" and session.state()["operator_axes"] == ["y"]

        # One agent-synchronized trial: the script drives only y (the held-out demo's), the
        # agent x and z.
        session.handle({"type": "trial", "action": "reset"})
        session.handle({"type": "trial", "action": "start"})
        held_out = demos[2]
        track(session, held_out.t, held_out.X, axes=(1,), until=lambda s: len(s.state()["holes_inserted"]) >= 2)
        state = session.state()
        assert len(state["holes_inserted"]) >= 1 and state["holes_inserted"][0] == 0
        assert state["collisions"] == 0
        reply = session.handle({"type": "trial", "action": "stop"})
        assert reply["metrics"]["collisions"] == 0 and reply["metrics"]["holes_inserted"][:1] == [0]
        run = session.last_trial
        assert np.isfinite(run.s).all() and np.all(run.v_operator[:, [0, 2]] == 0.0)
        assert np.abs(run.v_agent[:, [0, 2]]).max() > 1.0     # the agent moved x and z


# --- the user study ------------------------------------------------------------------------------

def test_the_study_runs_the_modes_in_counterbalanced_order_and_writes_teleprim_study_files(
        rig, rhythmic, tmp_path):
    data = tmp_path / "data"
    with SteppedSession(rig, rhythmic, data_dir=data) as session:
        for bad in ({"subject": "../x", "trials": 1}, {"subject": "S01", "trials": 0},
                    {"subject": "S01", "trials": 1, "modes": ["agent-sync", "agent-sync"]},
                    {"subject": "S01", "trials": 1, "modes": ["autonomous"]}):
            with pytest.raises(TeleprimError):
                session.handle({"type": "study", "action": "start", **bad})
        for subject, index in (("S01", 0), ("S02", 1)):
            reply = session.handle({"type": "study", "action": "start", "subject": subject, "trials": 1})
            order = subject_order(STUDY_MODES, index)
            assert reply["study"]["order"] == order
            with pytest.raises(TeleprimError, match="study"):
                session.handle({"type": "mode", "mode": "human-only"})
            for k, mode in enumerate(order):
                state = session.state()
                assert state["study"]["mode"] == mode and state["mode"] == mode
                assert state["trial"]["running"] and state["study"]["trial"] == k + 1
                assert state["position"] == dict(zip(NAMES, session.start_position.tolist()))  # reset first
                for _ in range(30):
                    session.operator_command([0.0, -10.0, 0.0])
                    session.run(0.01)
                session.handle({"type": "study", "action": "next"})
            state = session.state()
            assert state["study"]["done"] and state["study"]["output"] == str(data / f"study-{subject}")
            out = data / f"study-{subject}"
            result = json.loads((out / "study.json").read_text())
            assert [r["mode"] for r in result["rows"]] == order
            assert result["settings"]["order"] == order and result["settings"]["order_index"] == index
            assert all(r["execution_time"] == pytest.approx(0.3, abs=0.02) for r in result["rows"])
            assert set(result["statistics"]["modes"]) == set(STUDY_MODES)
            assert "human-sync" in (out / "study.md").read_text()
            for png in ("study_time.png", "study_errors.png", "study_clock.png"):
                assert (out / png).read_bytes()[:4] == b"\x89PNG"
        # Two subjects of the same modes: every row pooled, the subjects as units.
        pooled = json.loads((data / "study-all" / "study.json").read_text())
        assert session.state()["study"]["pooled"] == str(data / "study-all")
        assert len(pooled["rows"]) == 6 and pooled["statistics"]["n_units"] == 2
        assert pooled["statistics"]["units"] == ["S01", "S02"]
        assert pooled["statistics"]["modes"]["agent-sync"]["execution_time"]["sd"] is not None
        assert (data / "study-all" / "study_time.png").exists()
        assert "S02" in (data / "study-all" / "study.md").read_text()
        with pytest.raises(TeleprimError, match="exists"):
            session.handle({"type": "study", "action": "start", "subject": "S01", "trials": 1})
        with pytest.raises(TeleprimError, match="pooled"):
            session.handle({"type": "study", "action": "start", "subject": "all", "trials": 1})
        session.handle({"type": "study", "action": "start", "subject": "S03", "trials": 2,
                        "modes": ["human-only", "agent-sync"]})
        assert session.state()["study"]["of"] == 4
        assert session.handle({"type": "study", "action": "abort"})["study"] is None
        assert not (data / "study-S03").exists() and not session.state()["trial"]["running"]
        assert session.stats()["errors"] == 0


def test_agent_modes_of_a_study_need_a_model(rig, tmp_path):
    with SteppedSession(rig, data_dir=tmp_path) as session:
        with pytest.raises(TeleprimError, match="needs a model"):
            session.handle({"type": "study", "action": "start", "subject": "S01", "trials": 1})
        (tmp_path / "study-S01").write_text("in the way\n")
        session.handle({"type": "study", "action": "start", "subject": "S01", "trials": 1,
                        "modes": ["human-only"]})
        assert session.state()["study"]["mode"] == "human-only"
        session.run(0.1)
        # The results cannot be written (a file where their folder goes): said, not lost silently.
        with pytest.raises(TeleprimError, match="study-S01"):
            session.handle({"type": "study", "action": "next"})
        study = session.state()["study"]
        assert study["done"] and study["output"] is None and "study-S01" in study["error"]
        assert (tmp_path / "study-S01").read_text() == "in the way\n"
