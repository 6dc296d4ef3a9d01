"""The agent-synchronized clock chosen by name (``teleprim.sharing.clocks``; ``--clock`` of
simulate, study, console and serve): Table 1's window, as the paper has it, or the project's
default filter; only the agent that follows the operator takes it, through every door."""

from __future__ import annotations

import json

import numpy as np
import pytest

from teleprim.cli import main
from teleprim.data.synth import synth_rig, write_dataset
from teleprim.errors import ArgumentError, TeleprimError
from teleprim.evaluation.study import run_study
from teleprim.sharing.agents import AgentSynchronized, HumanSynchronized
from teleprim.sharing.clocks import CLOCKS, clock_options
from teleprim.sharing.controller import SharedController
from teleprim.sharing.loop import MODES

WINDOW = {"estimator": "window", "lead": None, "lead_pace": 4.0, "lead_descent": None, "start_noise": 0.0}


@pytest.fixture(scope="module")
def rig():
    return synth_rig()


def test_the_window_is_table_1_whatever_the_agent_defaults_to():
    """Every clock option the agent's default sets, the window sets back to the estimator's
    own default (Table 1's): a key added to CLOCK_DEFAULTS must be undone here too."""
    import inspect

    from teleprim.sharing.clock import ClockEstimator

    own = {k: p.default for k, p in inspect.signature(ClockEstimator).parameters.items()}
    window = clock_options("window")
    assert set(AgentSynchronized.CLOCK_DEFAULTS) <= set(window)
    assert {k: window[k] for k in window} == {k: own[k] for k in window}


def test_only_the_agent_that_follows_the_operator_takes_a_clock_setting():
    assert list(CLOCKS) == ["filter", "window"]
    sync = MODES["agent-sync"]
    assert sync.agent_options(clock="window") == WINDOW
    assert sync.agent_options(clock="filter") == AgentSynchronized.CLOCK_DEFAULTS
    assert clock_options("filter") is not AgentSynchronized.CLOCK_DEFAULTS  # a copy: nobody edits the default
    # The clock's own settings over the named ones, the agent's own options over both.
    assert sync.agent_options({"lead": 0.5, "velocity_limit": 9.0}, "window", {"window": 1000, "lead": 0.1}) == \
        {**WINDOW, "lead": 0.5, "window": 1000, "velocity_limit": 9.0}
    for name in ("human-sync", "autonomous", "human-only"):
        assert MODES[name].agent_options({"velocity_limit": 9.0}, "window", {"window": 1000}) == {"velocity_limit": 9.0}
    with pytest.raises(ArgumentError, match="clock must be one of filter, window, got 'kalman'"):
        MODES["human-sync"].agent_options(clock="kalman")  # checked even where it would not apply


def test_a_controller_keeps_its_clock_setting_across_mode_changes(rhythmic):
    start, zero = np.array(rhythmic.start, float), np.zeros(3)
    ctl = SharedController(rhythmic, "agent-sync", ("y",), clock="window")
    ctl.reset(start)
    ctl.step(start, zero, 1e-3)
    assert isinstance(ctl.agent, AgentSynchronized)
    assert {k: ctl.settings()[k] for k in WINDOW} == WINDOW
    ctl.configure(mode="human-sync")
    ctl.step(start, zero, 1e-3)  # the human-synchronized agent takes no clock options: no TypeError
    assert type(ctl.agent) is HumanSynchronized and "estimator" not in ctl.settings()
    ctl.configure(mode="agent-sync")
    ctl.step(start, zero, 1e-3)
    assert ctl.settings()["estimator"] == "window"
    default = SharedController(rhythmic, "agent-sync", ("y",))
    default.reset(start)
    assert {k: default.settings()[k] for k in AgentSynchronized.CLOCK_DEFAULTS} == AgentSynchronized.CLOCK_DEFAULTS
    with pytest.raises(ArgumentError, match="clock must be one of"):
        SharedController(rhythmic, "human-sync", ("y",), clock="Window")


@pytest.fixture(scope="module")
def files(tmp_path_factory, synth1, rhythmic):
    root = tmp_path_factory.mktemp("clock")
    write_dataset(synth1, root / "demos")
    rhythmic.save(root / "model.json")
    return root


def _simulate(files, name, *extra):
    run, met = files / f"{name}.csv", files / f"{name}.json"
    assert main(["simulate", str(files / "model.json"), "--operator", str(files / "demos" / "demo_04.csv"),
                 "--rig", str(files / "demos" / "rig.json"), "--speed", "3", *extra,
                 "-o", str(run), "--metrics", str(met)]) == 0
    s = np.loadtxt(run, delimiter=",", skiprows=1, usecols=1)
    return json.loads(met.read_text())["settings"], s


def test_simulate_runs_the_clock_it_is_told(files):
    window, s_window = _simulate(files, "window", "--clock", "window")
    default, s_default = _simulate(files, "default")
    assert {k: window[k] for k in WINDOW} == WINDOW
    assert {k: default[k] for k in AgentSynchronized.CLOCK_DEFAULTS} == AgentSynchronized.CLOCK_DEFAULTS
    # The two estimators put the agent's clock elsewhere on the same replay.
    n = min(s_window.size, s_default.size)
    assert np.abs(np.angle(np.exp(1j * (s_window[:n] - s_default[:n])))).max() > 0.05


def test_simulate_refuses_an_unknown_clock_in_one_line(files, capsys):
    out = files / "never.csv"
    assert main(["simulate", str(files / "model.json"), "--mode", "autonomous", "--clock", "table1",
                 "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--clock" in err and "table1" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_a_study_runs_agent_sync_on_the_clock_it_is_told(rhythmic, rig):
    result = run_study(rhythmic, rig, 1, 1, modes=("human-sync", "agent-sync"), workers=1, max_time=1.0,
                       clock="window")
    assert result.settings["clock"] == "window"
    assert result.sessions["agent-sync"].settings["estimator"] == "window"
    assert "estimator" not in result.sessions["human-sync"].settings
    with pytest.raises(ArgumentError, match="clock must be one of"):
        run_study(rhythmic, rig, 1, 1, modes=("agent-sync",), workers=1, clock="paper")


def test_a_console_trial_runs_on_the_clock_it_is_told(rig, rhythmic):
    from teleprim.interfaces.console.runtime import SteppedSession

    with SteppedSession(rig, rhythmic, agent_clock="window") as session:
        session.operator_present()
        session.handle({"type": "trial", "action": "start"})
        session.run(0.2)
        session.handle({"type": "trial", "action": "stop"})
        assert session.last_trial.settings["mode"] == "agent-sync"
        assert {k: session.last_trial.settings[k] for k in WINDOW} == WINDOW
    with pytest.raises(TeleprimError, match="clock must be one of"):
        SteppedSession(rig, rhythmic, agent_clock="fast")


def test_serve_builds_its_controller_on_the_clock_it_is_told(rhythmic):
    pytest.importorskip("cyclonedds")
    from teleprim.interfaces.ros2.serve import Ros2Server, ServeOptions

    with pytest.raises(ArgumentError, match="clock must be one of"):
        ServeOptions(clock="slow")
    from ros2_procs import new_domain, use_loopback_here

    use_loopback_here()
    server = Ros2Server(rhythmic, ServeOptions(clock="window", domain_id=new_domain()))
    try:
        assert server.controller.clock == "window"
        assert server.controller.start_request(np.array(rhythmic.start, float)).clock == "window"
    finally:
        server.close()


# -- the clock's own settings over the named one (--clock-option) ------------------------------

def test_clock_settings_parse_as_json_and_are_checked_by_name():
    from teleprim.sharing.clocks import FILTER_KEYS, parse_clock_settings

    assert parse_clock_settings(["lead=0.3", "estimator=window", "lead_pace=null",
                                 'filter_options={"bins": 800, "turn_follow": false}']) == \
        {"lead": 0.3, "estimator": "window", "lead_pace": None,
         "filter_options": {"bins": 800, "turn_follow": False}}
    assert "turn_after_descent" in FILTER_KEYS and "model" not in FILTER_KEYS
    for pair, why in (("lead", "KEY=VALUE"), ("=3", "KEY=VALUE"), ("leed=0.3", "unknown clock setting 'leed'"),
                      ('filter_options={"bin": 8}', "unknown filter option 'bin'"),
                      ("filter_options=8", "must be an object"), ("lead=NaN", "must be finite"),
                      ('filter_options={"paces": [1, Infinity]}', "must be finite"),
                      ("lead=a b", "not a JSON value")):
        with pytest.raises(ArgumentError, match=why):
            parse_clock_settings([pair])


def test_simulate_runs_the_clock_settings_it_is_told_and_records_them(files):
    told, s_told = _simulate(files, "told", "--clock-option", "lead=0.05",
                             "--clock-option", 'filter_options={"turn_band": null}')
    default, s_default = _simulate(files, "default2")
    assert told["lead"] == 0.05 and default["lead"] == AgentSynchronized.CLOCK_DEFAULTS["lead"]
    assert told["filter_options"] == {"turn_band": None} and default["filter_options"] == {}
    n = min(s_told.size, s_default.size)
    assert not np.array_equal(s_told[:n], s_default[:n])  # the settings reached the agent's clock


def test_a_bad_clock_setting_is_refused_in_one_line_before_anything_runs(files, capsys):
    out = files / "never2.csv"
    for pair, why in (("lead=-1", "lead must be a positive number"), ("window=x y", "not a JSON value"),
                      ('filter_options={"bins": 3}', "bins must be an integer >= 16")):
        assert main(["simulate", str(files / "model.json"), "--operator", str(files / "demos" / "demo_04.csv"),
                     "--rig", str(files / "demos" / "rig.json"), "--clock-option", pair, "-o", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert why in err and len(err.splitlines()) == 1 and "Traceback" not in err
        assert not out.exists()
    study = files / "study_never"
    assert main(["study", str(files / "model.json"), "--rig", str(files / "demos" / "rig.json"), "--subjects", "1",
                 "--trials", "1", "--workers", "1", "--clock-option", 'filter_options={"nu": -2}',
                 "-o", str(study)]) == 2
    err = capsys.readouterr().err.strip()
    assert "nu" in err and len(err.splitlines()) == 1
    assert not study.exists()


def test_a_study_carries_its_clock_settings_to_every_agent_sync_trial(rhythmic, rig):
    result = run_study(rhythmic, rig, 1, 2, modes=("human-sync", "agent-sync"), workers=1, max_time=1.0,
                       clock_settings={"lead": 0.1, "filter_options": {"evidence_weight": 0.5}})
    assert result.settings["clock_settings"] == {"lead": 0.1, "filter_options": {"evidence_weight": 0.5}}
    sync = result.sessions["agent-sync"].settings
    assert sync["lead"] == 0.1 and sync["filter_options"] == {"evidence_weight": 0.5}
    assert "lead" not in result.sessions["human-sync"].settings
    with pytest.raises(ArgumentError, match="evidence_weight"):
        run_study(rhythmic, rig, 1, 1, modes=("agent-sync",), workers=1, clock_settings={"filter_options": {
            "evidence_weight": -1.0}})


def test_a_console_trial_runs_the_clock_settings_it_is_told_with_the_real_time_ones(rig, rhythmic):
    from teleprim.interfaces.console.runtime import SteppedSession

    told = {"lead": 0.1, "filter_options": {"evidence_weight": 0.5, "spread_update": False}}
    with SteppedSession(rig, rhythmic, agent_clock_settings=told) as session:
        session.operator_present()
        session.handle({"type": "trial", "action": "start"})
        session.run(0.2)
        session.handle({"type": "trial", "action": "stop"})
        s = session.last_trial.settings
        assert s["lead"] == 0.1
        # The loop is paced to the wall clock: its update is spread whatever the settings say.
        assert s["filter_options"] == {"evidence_weight": 0.5, "spread_update": True}
    with pytest.raises(ArgumentError, match="unknown filter option 'nuu'"):
        SteppedSession(rig, rhythmic, agent_clock_settings={"filter_options": {"nuu": 3}})
    with pytest.raises(ArgumentError, match="nu must be a positive number"):  # the value, on the model
        SteppedSession(rig, rhythmic, agent_clock_settings={"filter_options": {"nu": -3}})


def test_serve_builds_its_controller_with_the_clock_settings_it_is_told(rhythmic):
    pytest.importorskip("cyclonedds")
    from teleprim.interfaces.ros2.serve import Ros2Server, ServeOptions

    with pytest.raises(ArgumentError, match="unknown clock setting 'leed'"):
        ServeOptions(clock_settings={"leed": 0.1})
    from ros2_procs import new_domain, use_loopback_here

    use_loopback_here()
    with pytest.raises(ArgumentError, match="lead must be a positive number"):
        Ros2Server(rhythmic, ServeOptions(clock_settings={"lead": -1.0}, domain_id=new_domain()))
    server = Ros2Server(rhythmic, ServeOptions(clock_settings={"lead": 0.1}, domain_id=new_domain()))
    try:
        assert server.controller.clock_settings == {"lead": 0.1, "filter_options": {"spread_update": True}}
    finally:
        server.close()
