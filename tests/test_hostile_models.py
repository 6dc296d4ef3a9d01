"""Hostile model files, rigs and arguments (issue 15, part C).

Every probe must hold the contract: through the CLI, exit status 2, one line on stderr that
names the file or the option, no traceback and no output file; through the API, a
:class:`~teleprim.errors.TeleprimError` naming the argument. The property tests mutate a
valid model file at random (bytes, and JSON values replaced, deleted, added or nested) and
require a TeleprimError or a finite reproduction, nothing else.
"""

from __future__ import annotations

import copy
import json
import random
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import teleprim
from teleprim import TeleprimError
from teleprim.cli import main
from teleprim.data.synth import synth_rig, synthesize, write_dataset
from teleprim.learning.model import Primitive, load_model
from teleprim.learning.reproduce import MAX_ROLLOUT_STEPS
from teleprim.numerics.gmm import MAX_COMPONENTS
from teleprim.sim.operators import ReplayOperator
from teleprim.sim.session import MAX_SESSION_STEPS, run_session
from teleprim.task.rig import Rig

from helpers import reaching_demos
from helpers import set_key as _set

# --- fixtures ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data")
    write_dataset(synthesize(4, seed=0), out)
    return out


@pytest.fixture(scope="module")
def rhythmic(data_dir) -> Primitive:
    demos = teleprim.load_demos(sorted(data_dir.glob("demo_*.csv")))
    return teleprim.learn(demos, n_samples=150, components=20, max_iter=3)


@pytest.fixture(scope="module")
def discrete() -> Primitive:
    return teleprim.learn(reaching_demos(), kind="discrete", n_samples=100, components=6, max_iter=3)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, rhythmic) -> Path:
    path = tmp_path_factory.mktemp("model") / "model.json"
    rhythmic.save(path)
    return path


def run_cli(capsys, *args) -> tuple[int, str]:
    rc = main([str(a) for a in args])
    _, err = capsys.readouterr()
    return rc, err


def assert_refused(capsys, args, outputs, needle: str, names: str | None = None) -> str:
    """Exit 2, one line naming ``names`` (a file or option) and holding ``needle``, no outputs."""
    rc, err = run_cli(capsys, *args)
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("teleprim: error: "), err
    assert "Traceback" not in err
    assert needle in lines[0], lines[0]
    if names is not None:
        assert names in lines[0], lines[0]
    for out in outputs:
        assert not Path(out).exists(), f"{out} was written"
    return lines[0]


# --- round trip over every method and kind ------------------------------------------------


@pytest.mark.parametrize("kind", ["rhythmic", "discrete"])
@pytest.mark.parametrize("method", ["em", "dtw-gmr", "dtw-dmp"])
def test_every_saved_model_loads_and_reproduces_the_same(tmp_path, data_dir, kind, method):
    demos = (teleprim.load_demos(sorted(data_dir.glob("demo_*.csv")))[:3] if kind == "rhythmic"
             else reaching_demos())
    model = teleprim.learn(demos, kind=kind, method=method, n_samples=100, components=6, max_iter=3)
    path = tmp_path / "m.json"
    model.save(path)
    loaded = load_model(path)
    assert loaded.to_json() == model.to_json()
    a, b = model.reproduce(dt=0.05), loaded.reproduce(dt=0.05)
    np.testing.assert_array_equal(a.X, b.X)
    assert np.all(np.isfinite(b.X))


def test_study_workers_rebuild_the_model_from_its_dict(rhythmic):
    """Worker processes get ``model.to_dict()`` (numpy types included): it validates."""
    assert Primitive.from_dict(rhythmic.to_dict()).to_json() == rhythmic.to_json()


# --- hostile model files through `teleprim reproduce` --------------------------------------


def _scale_variance(d):
    c = np.array(d["gmm"]["covariances"][0])
    s = np.ones(len(c))
    s[0] = 1e-6  # variance x 1e-12: correlations unchanged, the component absurdly sharp
    d["gmm"]["covariances"][0] = (c * s[:, None] * s[None, :]).tolist()


def _near_singular(d):
    n = len(d["gmm"]["covariances"][0])
    v = np.arange(1.0, n + 1.0)
    d["gmm"]["covariances"][0] = (np.outer(v, v) + 1e-13 * np.eye(n)).tolist()


def _asymmetric(d):
    c = d["gmm"]["covariances"][0]
    c[0][1] += 0.1 * abs(c[0][0]) + 1.0


def _tile_components(d, k):
    g = d["gmm"]
    K = len(g["priors"])
    reps = -(-k // K)
    g["priors"] = (np.tile(g["priors"], reps)[:k] / np.tile(g["priors"], reps)[:k].sum()).tolist()
    g["means"] = (g["means"] * reps)[:k]
    g["covariances"] = (g["covariances"] * reps)[:k]


def _ragged_progress(d):
    d["training"]["progress"][1].pop()


MODEL_CASES = {
    # (mutation of the parsed file, text expected in the message)
    "duration-1e308": (_set(1e308, "dmp", "phase", "duration"), "dmp.phase.duration"),
    "duration-2e6": (_set(2e6, "dmp", "phase", "duration"), "dmp.phase.duration"),
    "duration-string": (_set("12", "dmp", "phase", "duration"), "dmp.phase.duration"),
    "phase-unknown-key": (_set(0.5, "dmp", "phase", "s_start"), "dmp.phase has an unknown key"),
    "phase-is-a-model": (lambda d: d["dmp"].__setitem__("phase", copy.deepcopy(d)), "dmp.phase"),
    "circular-string": (_set("6", "gmm", "circular"), "gmm.circular"),
    "circular-bool": (_set([True], "gmm", "circular"), "gmm.circular"),
    "alpha-1e308": (_set(1e308, "dmp", "alpha_x"), "dmp.alpha_x"),
    "alpha-true": (_set(True, "dmp", "alpha_x"), "dmp.alpha_x"),
    "beta-tiny": (_set(1e-300, "dmp", "beta_x"), "dmp.beta_x"),
    "beta-zero": (_set(0, "dmp", "beta_x"), "dmp.beta_x"),
    "goal-1e308": (lambda d: d["dmp"]["goal"].__setitem__(0, 1e308), "dmp.goal"),
    "goal-far-away": (lambda d: d["dmp"]["goal"].__setitem__(1, 1e6), "dmp.goal[1]"),
    "start-far-away": (lambda d: d["dmp"]["start"].__setitem__(2, -1e7), "dmp.start[2]"),
    "amplitude-1e308": (lambda d: d["dmp"]["amplitude"].__setitem__(0, 1e308), "dmp.amplitude"),
    "amplitude-huge": (lambda d: d["dmp"]["amplitude"].__setitem__(0, 1e9), "dmp.amplitude[0]"),
    "amplitude-zero": (lambda d: d["dmp"]["amplitude"].__setitem__(0, 0.0), "dmp.amplitude[0]"),
    "goal-bool": (lambda d: d["dmp"]["goal"].__setitem__(0, False), "dmp.goal"),
    "scaled-string": (lambda d: d["dmp"]["scaled"].__setitem__(0, "no"), "dmp.scaled[0]"),
    "mean-1e308": (lambda d: d["gmm"]["means"][2].__setitem__(1, 1e308), "gmm.means"),
    "mean-string": (lambda d: d["gmm"]["means"][2].__setitem__(1, "1.5"), "gmm.means"),
    "priors-negative": (lambda d: d["gmm"]["priors"].__setitem__(0, -d["gmm"]["priors"][0]), "gmm.priors"),
    "priors-sum-two": (lambda d: d["gmm"].__setitem__("priors", [2 * p for p in d["gmm"]["priors"]]), "sum to 1"),
    "priors-bool": (lambda d: d["gmm"]["priors"].__setitem__(0, True), "gmm.priors"),
    "covariance-asymmetric": (_asymmetric, "not symmetric"),
    "covariance-near-singular": (_near_singular, "covariance 0"),
    "covariance-absurdly-sharp": (_scale_variance, "covariance 0 has variance"),
    "components-over-the-bound": (lambda d: _tile_components(d, MAX_COMPONENTS + 1), "gmm.priors"),
    "dofs-numbers": (lambda d: d.__setitem__("dofs", [1, 2, 3]), "dofs"),
    "dofs-too-many": (lambda d: d.__setitem__("dofs", [f"q{i}" for i in range(40)]), "dofs"),
    "kind-bool": (_set(True, "kind"), "kind"),
    "method-list": (_set(["em"], "method"), "method"),
    "units-object": (_set({"mm": 1}, "units"), "units"),
    "top-unknown-key": (_set(1, "comment"), "has an unknown key \"comment\""),
    "dmp-unknown-key": (_set(1, "dmp", "gamma"), "dmp has an unknown key"),
    "gmm-unknown-key": (_set(1, "gmm", "weights"), "gmm has an unknown key"),
    "layout-wrong": (_set(0, "gmm", "layout", "phase"), "gmm.layout"),
    "training-unknown-key": (_set(1, "training", "note"), "training has an unknown key"),
    "settings-unknown-key": (_set(1, "training", "settings", "lr"), "training.settings has an unknown key"),
    "training-reference-string": (_set("0", "training", "reference"), "training.reference"),
    "training-reference-out-of-range": (_set(9, "training", "reference"), "training.reference"),
    "training-components-float": (_set(20.5, "training", "components"), "training.components"),
    "training-log-likelihood-strings": (_set(["a"], "training", "log_likelihood"), "training.log_likelihood"),
    "training-retimed-string": (_set("yes", "training", "retimed"), "training.retimed"),
    "training-progress-ragged": (_ragged_progress, "training.progress[1]"),
    "training-times-nested": (_set([[[1.0]]], "training", "times"), "training.times"),
    "training-a-list": (_set([1], "training"), "training"),
}


def _write_model(path: Path, d) -> Path:
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize("case", list(MODEL_CASES))
def test_hostile_model_file_is_refused_by_reproduce(capsys, tmp_path, model_file, case):
    mutate, needle = MODEL_CASES[case]
    d = json.loads(model_file.read_text())
    mutate(d)
    path = _write_model(tmp_path / "bad.json", d)
    out = tmp_path / "traj.csv"
    assert_refused(capsys, ["reproduce", path, "-o", out], [out], needle, names=f"{path}: ")


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace('"duration": ', '"duration": 1' + "0" * 400 + ", \"x\": ", 1), "digits"),
    (lambda t: t.replace('"priors": [', '"priors": [' + "1" * 400 + ", ", 1), "digits"),
    (lambda t: t.replace('"alpha_x": ', '"alpha_x": ' + "[" * 3000 + "1" + "]" * 3000 + ", \"y\": ", 1), "nested"),
    (lambda t: t.replace('"goal": [', '"goal": [NaN, ', 1), "NaN"),
], ids=["400-digit-duration", "400-digit-prior", "deep-nest", "nan-token"])
def test_hostile_model_text_is_refused(capsys, tmp_path, model_file, edit, needle):
    path = tmp_path / "bad.json"
    path.write_text(edit(model_file.read_text()))
    out = tmp_path / "traj.csv"
    assert_refused(capsys, ["reproduce", path, "-o", out], [out], needle, names=f"{path}: ")


def test_a_model_of_50000_components_is_refused_on_its_priors(model_file):
    """Refused by the length of its priors, before its means are even looked at."""
    d = json.loads(model_file.read_text())
    d["gmm"]["priors"] = [1.0 / 50_000] * 50_000
    d["gmm"]["means"] = "not looked at"
    with pytest.raises(TeleprimError, match=rf"gmm.priors must be a list of 1 to {MAX_COMPONENTS}"):
        Primitive.from_dict(d, "big.json")


def test_integers_beyond_float_range_through_the_api(model_file):
    d = json.loads(model_file.read_text())
    for mutate, needle in [(_set(10**400, "dmp", "phase", "duration"), "dmp.phase.duration"),
                           (lambda d: d["gmm"]["priors"].__setitem__(0, 10**400), "too large for a float"),
                           (_set(10**400, "training", "reference"), "training.reference")]:
        bad = copy.deepcopy(d)
        mutate(bad)
        with pytest.raises(TeleprimError, match=needle) as info:
            Primitive.from_dict(bad, "api")
        assert str(info.value).startswith("api: ")


def test_gmm_and_phase_from_dict_validate_on_their_own(rhythmic):
    from teleprim.dmp.phase import phase_from_dict
    from teleprim.numerics.gmm import GMM

    g = rhythmic.gmm.to_dict()
    assert GMM.from_dict(g).n_components == rhythmic.gmm.n_components
    for bad, needle in [({**g, "circular": "6"}, "circular"), ({**g, "extra": 1}, "extra"),
                        ({**g, "priors": [True] * len(g["priors"])}, "priors"),
                        ({**g, "means": [["1"] * len(g["means"][0])] * len(g["means"])}, "means")]:
        with pytest.raises(ValueError, match=needle):
            GMM.from_dict(bad)
    for bad, needle in [({"kind": "rhythmic", "duration": 1e308}, "duration"),
                        ({"kind": "rhythmic", "duration": 2.0, "s_end": 0.1}, "unknown key"),
                        ({"kind": "discrete", "duration": 2.0, "s_end": 0.0}, "s_end"),
                        ({"kind": "discrete", "duration": True}, "duration")]:
        with pytest.raises(ValueError, match=needle):
            phase_from_dict(bad)


# --- hostile rigs through `teleprim simulate --rig` ----------------------------------------

GOOD_RIG = synth_rig().to_dict()


def _rig_with(**changes):
    d = copy.deepcopy(GOOD_RIG)
    d.update(changes)
    return json.dumps(d)


RIG_CASES = {
    "plate-400-digits": (json.dumps(GOOD_RIG).replace('"plate_height": 0', '"plate_height": 1' + "0" * 400),
                         "digits"),
    "plate-1e308": (_rig_with(plate_height=1e308), "plate_height"),
    "depth-1e308": (_rig_with(hole_depth=1e308), "hole_depth"),
    "nested-rig-in-holes": (_rig_with(holes=[GOOD_RIG]), "holes"),
    "nested-rig-in-units": (_rig_with(units=GOOD_RIG), "units"),
    "rig-under-a-key": (json.dumps({**GOOD_RIG, "rig": GOOD_RIG}), "unknown key"),
    "deep-nest": (_rig_with(holes="[" * 5000 + "]" * 5000).replace('"[', "[").replace(']"', "]"), "nested"),
    "overlapping-holes": (_rig_with(holes=[[0, 0], [5, 0], [60, 60]]), "overlap"),
    "coincident-holes": (_rig_with(holes=[[10, 10], [10, 10]]), "overlap"),
    "peg-wider-than-hole": (_rig_with(peg_radius=7), "smaller than hole_radius"),
    "peg-as-wide-as-hole": (_rig_with(peg_radius=6), "smaller than hole_radius"),
    "units-number": (_rig_with(units=5), "units"),
    "units-empty": (_rig_with(units=""), "units"),
    "too-many-holes": (_rig_with(holes=[[20.0 * i, 0.0] for i in range(1001)]), "holes"),
    "hole-far-away": (_rig_with(holes=[[1e7, 0.0]]), "holes"),
    "hole-radius-bool": (_rig_with(hole_radius=True), "hole_radius"),
    "axes-nested": (_rig_with(plane_axes=[["x"], "z"]), "plane_axes"),
}


@pytest.mark.parametrize("case", list(RIG_CASES))
def test_hostile_rig_is_refused_by_simulate(capsys, tmp_path, model_file, case):
    text, needle = RIG_CASES[case]
    rig = tmp_path / "rig.json"
    rig.write_text(text)
    out, metrics = tmp_path / "run.csv", tmp_path / "m.json"
    assert_refused(capsys, ["simulate", model_file, "--mode", "autonomous", "--rig", rig, "-o", out,
                            "--metrics", metrics], [out, metrics], needle, names=f"{rig}: ")


def test_overlapping_holes_refused_by_direct_construction():
    with pytest.raises(TeleprimError, match="overlap"):
        Rig(holes=np.array([[0.0, 0.0], [11.0, 0.0]]), hole_radius=6.0)
    # Just apart (a diameter) is a rig.
    assert Rig(holes=np.array([[0.0, 0.0], [12.0, 0.0]]), hole_radius=6.0).n_holes == 2


# --- bounded work and options, through the CLI ---------------------------------------------


@pytest.fixture
def demo_files(data_dir) -> list[Path]:
    return sorted(data_dir.glob("demo_*.csv"))


def test_bounded_reproduce(capsys, tmp_path, model_file):
    out = tmp_path / "traj.csv"
    for opts, needle in [(["--dt", "1e-9"], "--dt"), (["--cycles", "1e9"], "--cycles"),
                         (["--cycles", "100", "--dt", "1e-4"], "steps"), (["--tau", "1e-9"], "tau"),
                         (["--tau", "1e9"], "tau"), (["--start", "1e308,0,0"], "start"),
                         (["--goal", "0,1e12,0"], "goal")]:
        assert_refused(capsys, ["reproduce", model_file, *opts, "-o", out], [out], needle)


def test_bounded_simulate(capsys, tmp_path, model_file, demo_files):
    out = tmp_path / "run.csv"
    base = ["simulate", model_file, "-o", out]
    # --speed 1e-6 stretched a 12 s replay to 140 days: 220 GiB of run arrays.
    assert_refused(capsys, [*base, "--operator", demo_files[0], "--speed", "1e-6"], [out], "--speed", "1e-06")
    assert_refused(capsys, [*base, "--operator", demo_files[0], "--operator-axes", "y,y"], [out], "more than once")
    assert_refused(capsys, [*base, "--mode", "autonomous", "--seed", "-1"], [out], "--seed")
    assert_refused(capsys, [*base, "--mode", "autonomous", "--seed", str(2**32)], [out], "--seed")


def test_bounded_study(capsys, tmp_path, model_file):
    out = tmp_path / "study"
    base = ["study", model_file, "-o", out, "--workers", "1"]
    assert_refused(capsys, [*base, "--operator-axes", "y,y"], [out], "more than once")
    assert_refused(capsys, [*base, "--seed", "-1"], [out], "--seed")
    assert_refused(capsys, [*base, "--subjects", "100000"], [out], "subjects")


def test_bounded_learn_and_synth(capsys, tmp_path, demo_files):
    out = tmp_path / "m.json"
    for opts, needle in [(["--samples", "1000000"], "--samples"), (["--components", "50000"], "--components"),
                         (["--seed", "-1"], "--seed"), (["--reference", "-1"], "--reference")]:
        assert_refused(capsys, ["learn", *demo_files[:2], *opts, "-q", "-o", out], [out], needle)
    folder = tmp_path / "synth"
    for opts, needle in [(["--demos", "10000000"], "--demos"), (["--seed", "-1"], "--seed"),
                         (["--seed", str(2**32)], "--seed")]:
        assert_refused(capsys, ["synth", folder, *opts], [folder], needle)


# --- the API -------------------------------------------------------------------------------


def test_teleprim_error_is_a_value_error():
    assert issubclass(TeleprimError, ValueError)


def test_learn_loads_paths_given_instead_of_demos(demo_files):
    model = teleprim.learn([str(p) for p in demo_files[:2]], n_samples=60, components=4, max_iter=2)
    assert model.training.sources == [str(p) for p in demo_files[:2]]


@pytest.mark.parametrize("kwargs, needle", [
    ({"components": 2.5}, "components"), ({"components": True}, "components"),
    ({"components": MAX_COMPONENTS + 1}, "components"), ({"n_samples": 10**6}, "n_samples"),
    ({"n_samples": 100.0}, "n_samples"), ({"seed": -1}, "seed"), ({"seed": 2**32}, "seed"),
    ({"max_iter": 0}, "max_iter"), ({"tol": float("nan")}, "tol"), ({"alpha_x": 1e308}, "alpha_x"),
    ({"window": -1.0}, "window"), ({"reference": 1.5}, "reference"), ({"retimed": "yes"}, "retimed"),
])
def test_learn_arguments(kwargs, needle):
    with pytest.raises(TeleprimError, match=needle):
        teleprim.learn(reaching_demos(), kind="discrete", **kwargs)


@pytest.mark.parametrize("demos, needle", [
    ("a.csv", "list"), (["a.csv", 3], r"demos\[1\]"), (42, "list"), ([None, None], r"demos\[0\]"),
])
def test_learn_demos_argument(tmp_path, demos, needle):
    with pytest.raises(TeleprimError, match=needle):
        teleprim.learn(demos)


def test_learn_with_missing_demo_files_names_them(tmp_path):
    with pytest.raises(TeleprimError, match="no such file"):
        teleprim.learn([tmp_path / "a.csv", tmp_path / "b.csv"])


@pytest.mark.parametrize("kwargs, needle", [
    ({"start": [np.nan, 0.0, 0.0]}, "start"), ({"start": [1e308, 0.0, 0.0]}, r"start\[0\]"),
    ({"start": [0.0, 0.0]}, "start"), ({"goal": [0.0, 0.0, 0.0, 0.0]}, "goal"), ({"goal": "0,0,0"}, "goal"),
    ({"start": [True, 0.0, 0.0]}, "start"), ({"dt": 0.0}, "dt"), ({"dt": float("inf")}, "dt"),
    ({"dt": 1e-7}, "steps"), ({"cycles": 1e7}, "steps"), ({"cycles": -1.0}, "cycles"),
    ({"tau": 0.0}, "tau"), ({"amplitude": 0.0}, "amplitude"), ({"amplitude": float("nan")}, "amplitude"),
    ({"start_phase": float("inf")}, "start_phase"), ({"start_samples": 10**9}, "start_samples"),
    ({"feedback": "no"}, "feedback"),
])
def test_reproduce_arguments(rhythmic, kwargs, needle):
    with pytest.raises(TeleprimError, match=needle):
        rhythmic.reproduce(**kwargs)


def test_reproduce_step_bound_is_exact(discrete):
    """A discrete rollout runs for 3 x its duration: just under the bound runs, over is refused."""
    T = discrete.phase.duration
    dt = 3 * T / MAX_ROLLOUT_STEPS
    with pytest.raises(TeleprimError, match="steps"):
        discrete.reproduce(dt=dt * 0.999)
    r = discrete.reproduce(dt=3 * T / 100)
    assert np.all(np.isfinite(r.X)) and len(r.t) <= 101


def test_reproduce_accepts_a_new_start_and_goal_in_range(discrete):
    r = discrete.reproduce(start=discrete.start + 0.5, goal=discrete.goal - 0.5, dt=0.02)
    assert np.all(np.isfinite(r.X))
    np.testing.assert_allclose(r.X[-1], discrete.goal - 0.5, atol=0.2)


def test_run_session_arguments(rhythmic, demo_files):
    rig = synth_rig()
    replay = ReplayOperator(teleprim.load_demos(demo_files[:1])[0])
    slow = ReplayOperator(teleprim.load_demos(demo_files[:1])[0], speed=1e-6)
    for call, needle in [
        (lambda: run_session(rhythmic, "agent-sync", rig, replay, ("y", "y")), "repeat"),
        (lambda: run_session(rhythmic, "agent-sync", rig, replay, ("w",)), "operator axes"),
        (lambda: run_session(rhythmic, "agent-sync", rig, replay, "y"), "operator_axes"),
        (lambda: run_session(rhythmic, "agent-sync", rig, slow, ("y",)), str(MAX_SESSION_STEPS)),
        (lambda: run_session(rhythmic, "autonomous", rig, None, max_time=1e9), str(MAX_SESSION_STEPS)),
        (lambda: run_session(rhythmic, "autonomous", rig, None, seed=-1), "seed"),
        (lambda: run_session(rhythmic, "autonomous", rig, None, dt=0.0), "dt"),
        (lambda: run_session(rhythmic, "autonomous", rig, None, start=[np.nan, 0, 0]), "start"),
        (lambda: run_session(rhythmic, "autonomous", rig, None, autonomous_after=2.0), "autonomous_after"),
        (lambda: run_session(rhythmic, "autonomous", "rig.json", None), "rig"),
    ]:
        with pytest.raises(TeleprimError, match=needle):
            call()
    with pytest.raises(TeleprimError, match="speed"):
        ReplayOperator(replay.recording, speed=0.0)


def test_agents_refuse_repeated_axes(rhythmic):
    with pytest.raises(TeleprimError, match="repeat"):
        teleprim.AgentSynchronized(rhythmic, ["y", "y"])


def test_run_study_and_synthesize_arguments(rhythmic):
    from teleprim.evaluation.study import run_study

    rig = synth_rig()
    for call, needle in [
        (lambda: run_study(rhythmic, rig, 2.5), "subjects"), (lambda: run_study(rhythmic, rig, 10**6), "subjects"),
        (lambda: run_study(rhythmic, rig, 1, 1, seed=-1), "seed"),
        (lambda: run_study(rhythmic, rig, 1, 1, operator_axes=["y", "y"]), "repeat"),
        (lambda: run_study(rhythmic, rig, 1, 1, modes=["agent-sync", "agent-sync"]), "distinct"),
        (lambda: run_study(rhythmic, rig, 1, 1, workers=0), "workers"),
        (lambda: synthesize(10**7), "n_demos"), (lambda: synthesize(2.0), "n_demos"),
        (lambda: synthesize(2, seed=-1), "seed"), (lambda: synthesize(2, rate=1e9), "rate"),
    ]:
        with pytest.raises(TeleprimError, match=needle):
            call()


# --- random mutations of a valid model file --------------------------------------------------


def _paths(node, prefix=()):
    """Every (path, value) in a JSON tree, containers included."""
    yield prefix, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node[:3]):  # a few entries of each list are enough
            yield from _paths(v, (*prefix, i))


HOSTILE_VALUES = [None, True, "6", "", [], {}, 0, -1, 1e308, -1e308, 1e-320, 10**25, 2.5,
                  [[[[1.0]]]], {"kind": "rhythmic"}, [1e308] * 3, "NaN"]


def _check_contract(text: str, tmp_path: Path) -> None:
    path = tmp_path / "mutant.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", "surrogatepass"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning on stderr breaks the contract too
        try:
            model = load_model(path)
        except TeleprimError as exc:
            assert "\n" not in str(exc) and str(exc).startswith(f"{path}: "), str(exc)
            event("refused on loading")
            return
        try:
            r = model.reproduce(dt=0.1)
        except TeleprimError as exc:  # bounded work: a valid model whose rollout is too long
            assert "\n" not in str(exc) and "steps" in str(exc), str(exc)
            event("refused on reproducing")
            return
    event("loaded and reproduced")
    assert np.all(np.isfinite(r.X)) and np.all(np.isfinite(r.t)) and np.all(np.isfinite(r.s))


@pytest.fixture(scope="module")
def small_model_text(discrete) -> str:
    return discrete.to_json()


@pytest.fixture(scope="module")
def model_texts(discrete, rhythmic) -> dict[str, str]:
    return {"discrete": discrete.to_json(), "rhythmic": rhythmic.to_json()}


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["discrete", "rhythmic"]), seed=st.integers(0, 2**31),
       op=st.sampled_from(["replace", "delete", "add", "nest"]), value=st.sampled_from(HOSTILE_VALUES))
def test_structured_mutations_hold_the_contract(tmp_path, model_texts, kind, seed, op, value):
    d = json.loads(model_texts[kind])
    rng = random.Random(seed)
    paths = [p for p, _ in _paths(d) if p]
    path = paths[rng.randrange(len(paths))]
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    if op == "replace":
        parent[key] = copy.deepcopy(value)
    elif op == "delete":
        del parent[key]
    elif op == "add":
        if isinstance(parent, dict):
            parent[f"extra_{seed % 7}"] = copy.deepcopy(value)
        else:
            parent.append(copy.deepcopy(value))
    else:
        parent[key] = [[[parent[key]]]]
    _check_contract(json.dumps(d), tmp_path)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["discrete", "rhythmic"]),
       flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True),
                                # digits and signs as often as any byte: a changed number still parses
                                st.one_of(st.integers(0, 255), st.sampled_from(b"0123456789-+.eE"))),
                      min_size=1, max_size=8))
def test_byte_mutations_hold_the_contract(tmp_path, model_texts, kind, flips):
    data = bytearray(model_texts[kind].encode())
    for where, byte in flips:
        data[int(where * len(data))] = byte
    _check_contract(bytes(data), tmp_path)


# --- the depth pre-scan of JSON text (teleprim.inputs.json_depth, vectorised) -----------------


def test_json_depth_of_a_model_file(small_model_text):
    from teleprim.inputs import json_depth

    # {gmm: {covariances: [[[...]]]}} is the deepest: 5 levels.
    assert json_depth(small_model_text) == 5
