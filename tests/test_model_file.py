"""Tests of the model file: ``Primitive.save`` / ``load_model`` round trip, format, atomic
writes and validation of corrupted files."""

from __future__ import annotations

import copy
import dataclasses
import errno
import json
import math
import os

import numpy as np
import pytest

import teleprim
from teleprim import TeleprimError
from teleprim.data.synth import synthesize
from teleprim.learning.model import FORMAT, SCHEMA_VERSION, TRAINING_SCHEMA, Primitive
from teleprim.learning.record import TrainingRecord, TrainingSettings

from helpers import reaching_demos
from helpers import set_key as _set

OLD = '{"old": "content"}\n'


def point_to_point_demos(n_demos: int = 3, seed: int = 1) -> list[teleprim.Demo]:
    """Reaching movements from about (0, 0) to about (10, 5) with their own timing."""
    return reaching_demos(n_demos, seed)


@pytest.fixture(scope="module")
def rhythmic() -> Primitive:
    ds = synthesize(4, seed=0)
    return teleprim.learn(ds.demos, n_samples=200, components=30, max_iter=5)


@pytest.fixture(scope="module")
def discrete() -> Primitive:
    return teleprim.learn(point_to_point_demos(), kind="discrete", n_samples=150, components=8,
                          max_iter=5)


@pytest.fixture(params=["rhythmic", "discrete"])
def model(request) -> Primitive:
    return request.getfixturevalue(request.param)


@pytest.fixture
def saved(tmp_path, model):
    path = tmp_path / "model.json"
    model.save(path)
    return path


def strict_json(text: str):
    """Parse as standard JSON: NaN and Infinity are not JSON."""

    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


# --- round trip -----------------------------------------------------------------------


def _rollout_differences(a, b) -> list[str]:
    """Fields in which two rollouts differ at all (bit for bit)."""
    diff = [k for k in ("t", "s", "X", "V")
            if getattr(a, k).shape != getattr(b, k).shape or not np.array_equal(getattr(a, k), getattr(b, k))]
    return diff + (["start_phase"] if a.start_phase != b.start_phase else [])


def test_reproduction_identical_after_loading(model, saved):
    loaded = teleprim.load_model(saved)
    assert _rollout_differences(model.reproduce(dt=0.02), loaded.reproduce(dt=0.02)) == []


def test_reproduction_identical_after_loading_with_new_start(model, saved):
    loaded = teleprim.load_model(saved)
    x0 = model.start + 0.5
    assert _rollout_differences(model.reproduce(start=x0, dt=0.05), loaded.reproduce(start=x0, dt=0.05)) == []


def test_parameters_survive_round_trip(model, saved):
    loaded = teleprim.load_model(saved)
    assert loaded.names == model.names
    assert loaded.kind == model.kind
    assert loaded.method == model.method
    assert loaded.phase == model.phase
    for attr in ("goal", "amplitude", "start", "scaled"):
        np.testing.assert_array_equal(getattr(loaded, attr), getattr(model, attr))
    assert (loaded.alpha_x, loaded.beta_x) == (model.alpha_x, model.beta_x)
    np.testing.assert_array_equal(loaded.gmm.priors, model.gmm.priors)
    np.testing.assert_array_equal(loaded.gmm.means, model.gmm.means)
    np.testing.assert_array_equal(loaded.gmm.covariances, model.gmm.covariances)
    assert loaded.gmm.circular == model.gmm.circular
    assert loaded.training.reference == model.training.reference
    assert loaded.training.log_likelihood == pytest.approx(model.training.log_likelihood)


def test_saving_a_loaded_model_gives_the_same_file(saved, tmp_path):
    again = tmp_path / "again.json"
    teleprim.load_model(saved).save(again)
    assert again.read_text() == saved.read_text()


def test_load_accepts_str_path(model, saved):
    assert teleprim.load_model(str(saved)).names == model.names


# --- the file format --------------------------------------------------------------------


def test_file_is_standard_json_with_the_documented_fields(model, saved):
    d = strict_json(saved.read_text())
    D = model.n_dofs
    assert d["format"] == FORMAT == "teleprim.primitive"
    assert d["schema_version"] == SCHEMA_VERSION and isinstance(d["schema_version"], int)
    assert d["kind"] == model.kind
    assert d["dofs"] == list(model.names)
    dmp = d["dmp"]
    assert dmp["phase"]["kind"] == model.kind and dmp["phase"]["duration"] > 0
    for key in ("goal", "amplitude", "start"):
        assert len(dmp[key]) == D and all(math.isfinite(v) for v in dmp[key])
    assert dmp["alpha_x"] > 0 and dmp["beta_x"] > 0
    gmm = d["gmm"]
    K = len(gmm["priors"])
    assert K == model.gmm.n_components
    assert sum(gmm["priors"]) == pytest.approx(1.0)
    assert np.shape(gmm["means"]) == (K, 2 * D + 1)
    assert np.shape(gmm["covariances"]) == (K, 2 * D + 1, 2 * D + 1)
    assert gmm["circular"] == ([2 * D] if model.kind == "rhythmic" else [])
    training = d["training"]
    assert isinstance(training["log_likelihood"], list) and training["log_likelihood"]
    assert all(isinstance(v, float) for v in training["log_likelihood"])
    n_demos = len(training["sources"])
    assert isinstance(training["reference"], int) and 0 <= training["reference"] < n_demos


def test_rhythmic_file_names_the_synth_dofs(rhythmic, tmp_path):
    path = tmp_path / "m.json"
    rhythmic.save(path)
    d = json.loads(path.read_text())
    assert d["kind"] == "rhythmic" and d["dofs"] == ["x", "y", "z"]


def test_saved_file_has_ordinary_permissions(saved):
    mask = os.umask(0)
    os.umask(mask)
    assert saved.stat().st_mode & 0o777 == 0o666 & ~mask


# --- atomic writes ---------------------------------------------------------------------


def _dir_listing(directory):
    return sorted(p.name for p in directory.iterdir())


def _boom(*args, **kwargs):
    raise RuntimeError("simulated failure")


class _HalfWriter:
    """A file wrapper that writes half of the first chunk, then fails like a full disk."""

    def __init__(self, handle, exc):
        self._handle = handle
        self._exc = exc

    def write(self, text):
        self._handle.write(text[: len(text) // 2])
        self._handle.flush()
        raise self._exc

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._handle.__exit__(*exc)

    def __getattr__(self, name):
        return getattr(self._handle, name)


@pytest.mark.parametrize("existing", [False, True], ids=["new", "overwrite"])
@pytest.mark.parametrize("failure", ["dumps", "half-write", "half-write-interrupt", "replace"])
def test_save_is_atomic(rhythmic, tmp_path, monkeypatch, failure, existing):
    import teleprim.io as tio
    import teleprim.learning.model as model_mod

    path = tmp_path / "model.json"
    if existing:
        path.write_text(OLD)
    before = _dir_listing(tmp_path)

    if failure == "dumps":
        monkeypatch.setattr(model_mod.json, "dumps", _boom)
        expected = RuntimeError
    elif failure.startswith("half-write"):
        exc = KeyboardInterrupt() if failure.endswith("interrupt") else OSError(errno.ENOSPC, "No space left on device")
        # A full disk is the user's problem to fix: a one-line TeleprimError naming the file.
        expected = KeyboardInterrupt if failure.endswith("interrupt") else TeleprimError
        real_fdopen = os.fdopen
        monkeypatch.setattr(tio.os, "fdopen", lambda *a, **k: _HalfWriter(real_fdopen(*a, **k), exc))
    else:
        monkeypatch.setattr(tio.os, "replace", _boom)
        expected = RuntimeError

    with pytest.raises(expected):
        rhythmic.save(path)
    monkeypatch.undo()

    assert _dir_listing(tmp_path) == before, "a temporary or partial file was left behind"
    if existing:
        assert path.read_text() == OLD
    else:
        assert not path.exists()


def test_save_replaces_an_existing_file(rhythmic, tmp_path):
    path = tmp_path / "model.json"
    path.write_text(OLD)
    rhythmic.save(path)
    assert teleprim.load_model(path).names == rhythmic.names
    assert _dir_listing(tmp_path) == ["model.json"]


def test_save_creates_missing_directories(rhythmic, tmp_path):
    path = tmp_path / "a" / "b" / "model.json"
    rhythmic.save(path)
    assert teleprim.load_model(path).kind == "rhythmic"


# --- corrupted files -----------------------------------------------------------------------


def _del(*keys):
    def go(d):
        node = d
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]

    return go


def _drop_gmm_dim(d):
    g = d["gmm"]
    g["means"] = [m[1:] for m in g["means"]]
    g["covariances"] = [[row[1:] for row in c[1:]] for c in g["covariances"]]
    g["circular"] = [c - 1 for c in g.get("circular", [])]


def _not_pd(d):
    c = d["gmm"]["covariances"][0]
    c[0][0] = -abs(c[0][0]) - 1.0


def _not_pd_singular(d):
    c = d["gmm"]["covariances"][1]
    n = len(c)
    for i in range(n):
        for j in range(n):
            c[i][j] = 1.0  # rank one


def _nan_in(*keys, index=0):
    def go(d):
        node = d
        for k in keys:
            node = node[k]
        while isinstance(node[index], list):
            node = node[index]
        node[index] = float("nan")

    return go


def _priors_off(d):
    d["gmm"]["priors"] = [2.0 * p for p in d["gmm"]["priors"]]


def _wrong_kind_for_phase(d):
    other = "discrete" if d["kind"] == "rhythmic" else "rhythmic"
    d["kind"] = other


def _both_kinds_swapped(d):
    """Kind and phase claim the other kind; the GMM's circular dims then do not match."""
    other = "discrete" if d["kind"] == "rhythmic" else "rhythmic"
    d["kind"] = other
    d["dmp"]["phase"] = {"kind": other, "duration": d["dmp"]["phase"]["duration"]}


def _circular_mismatch(d):
    D = len(d["dofs"])
    d["gmm"]["circular"] = [] if d["kind"] == "rhythmic" else [2 * D]


def _circular_on_position(d):
    d["gmm"]["circular"] = [len(d["dofs"])]


CORRUPTIONS = {
    # removed keys
    "no-format": _del("format"),
    "no-schema-version": _del("schema_version"),
    "no-kind": _del("kind"),
    "no-dofs": _del("dofs"),
    "no-dmp": _del("dmp"),
    "no-gmm": _del("gmm"),
    "no-dmp-phase": _del("dmp", "phase"),
    "no-phase-duration": _del("dmp", "phase", "duration"),
    "no-goal": _del("dmp", "goal"),
    "no-amplitude": _del("dmp", "amplitude"),
    "no-start": _del("dmp", "start"),
    "no-alpha": _del("dmp", "alpha_x"),
    "no-beta": _del("dmp", "beta_x"),
    "no-priors": _del("gmm", "priors"),
    "no-means": _del("gmm", "means"),
    "no-covariances": _del("gmm", "covariances"),
    # foreign or other versions
    "other-format": _set("something.else", "format"),
    "schema-version-2": _set(2, "schema_version"),
    "schema-version-string": _set("1", "schema_version"),
    "schema-version-true": _set(True, "schema_version"),
    # wrong dims and types
    "goal-too-short": lambda d: d["dmp"]["goal"].pop(),
    "start-too-long": lambda d: d["dmp"]["start"].append(0.0),
    "scaled-too-short": lambda d: d["dmp"]["scaled"].pop(),
    "extra-dof": lambda d: d["dofs"].append("w"),
    "gmm-dim-missing": _drop_gmm_dim,
    "priors-too-long": lambda d: d["gmm"]["priors"].append(0.0),
    "covariance-missing-row": lambda d: d["gmm"]["covariances"][0].pop(),
    "means-ragged": lambda d: d["gmm"]["means"][0].pop(),
    "no-dofs-at-all": _set([], "dofs"),
    "duplicate-dofs": lambda d: d["dofs"].__setitem__(1, d["dofs"][0]),
    "dofs-a-string": lambda d: d.__setitem__("dofs", "".join(d["dofs"])),
    "dmp-a-string": _set("dmp", "dmp"),
    "dmp-phase-a-list": _set([1.0], "dmp", "phase"),
    "gmm-a-list": _set([1, 2, 3], "gmm"),
    "goal-strings": lambda d: d["dmp"].__setitem__("goal", ["a"] * len(d["dofs"])),
    # NaN, inf and other bad numbers
    "nan-goal": _nan_in("dmp", "goal"),
    "nan-start": _nan_in("dmp", "start"),
    "nan-mean": _nan_in("gmm", "means"),
    "nan-covariance": _nan_in("gmm", "covariances"),
    "nan-prior": _nan_in("gmm", "priors"),
    "nan-alpha": _set(float("nan"), "dmp", "alpha_x"),
    "inf-alpha": _set(float("inf"), "dmp", "alpha_x"),
    "null-beta": _set(None, "dmp", "beta_x"),
    "negative-alpha": _set(-1.0, "dmp", "alpha_x"),
    "zero-duration": _set(0.0, "dmp", "phase", "duration"),
    "negative-duration": _set(-3.0, "dmp", "phase", "duration"),
    "nan-duration": _set(float("nan"), "dmp", "phase", "duration"),
    "inf-duration": _set(float("inf"), "dmp", "phase", "duration"),
    "string-duration": _set("long", "dmp", "phase", "duration"),
    "priors-do-not-sum-to-one": _priors_off,
    "covariance-not-positive-definite": _not_pd,
    "covariance-singular": _not_pd_singular,
    # kinds
    "unknown-kind": _set("oscillating", "kind"),
    "kind-does-not-match-phase": _wrong_kind_for_phase,
    "unknown-phase-kind": _set("oscillating", "dmp", "phase", "kind"),
    "kind-and-phase-swapped": _both_kinds_swapped,
    "unknown-method": _set("magic", "method"),
    # circular dims
    "circular-mismatch": _circular_mismatch,
    "circular-on-a-position": _circular_on_position,
    "circular-out-of-range": _set([99], "gmm", "circular"),
}

# Corruptions of the discrete canonical system's parameter (a discrete model only).
DISCRETE_CORRUPTIONS = {
    "s_end-zero": _set(0.0, "dmp", "phase", "s_end"),
    "s_end-negative": _set(-0.5, "dmp", "phase", "s_end"),
    "s_end-one": _set(1.0, "dmp", "phase", "s_end"),
    "s_end-above-one": _set(2.0, "dmp", "phase", "s_end"),
    "s_end-null": _set(None, "dmp", "phase", "s_end"),
    "s_end-string": _set("small", "dmp", "phase", "s_end"),
}


def _write_corrupted(saved, mutate):
    d = json.loads(saved.read_text())
    mutate(d)
    path = saved.with_name("corrupted.json")
    path.write_text(json.dumps(d, allow_nan=True))  # NaN/Infinity tokens: json.loads reads them
    return path


def _refused(path) -> str:
    """The one-line message with which loading ``path`` is refused."""
    with pytest.raises(TeleprimError) as info:
        teleprim.load_model(path)
    return str(info.value)


def _names_file_on_one_line(message: str, path) -> bool:
    return "\n" not in message and message.startswith(f"{path}: ")


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupted_model_is_refused_naming_the_file(saved, case):
    path = _write_corrupted(saved, CORRUPTIONS[case])
    assert _names_file_on_one_line(_refused(path), path)


@pytest.mark.parametrize("case", list(DISCRETE_CORRUPTIONS))
def test_corrupted_discrete_phase_is_refused(tmp_path, discrete, case):
    path = tmp_path / "model.json"
    discrete.save(path)
    path = _write_corrupted(path, DISCRETE_CORRUPTIONS[case])
    message = _refused(path)
    assert _names_file_on_one_line(message, path)
    assert "phase" in message or "s_end" in message, message


@pytest.mark.parametrize("case", ["no-format", "no-dmp-phase", "no-gmm"])
def test_a_broken_model_file_raises_model_file_error(saved, case):
    """Invalid contents are a ModelFileError, which is an InputFileError, a TeleprimError and
    a ValueError; a file that is not JSON at all is an InputFileError only."""
    path = _write_corrupted(saved, CORRUPTIONS[case])
    with pytest.raises(teleprim.ModelFileError) as info:
        teleprim.load_model(path)
    assert isinstance(info.value, teleprim.InputFileError)
    assert isinstance(info.value, TeleprimError) and isinstance(info.value, ValueError)
    assert _names_file_on_one_line(str(info.value), path)
    not_json = saved.with_name("not_json.json")
    not_json.write_text("{")
    with pytest.raises(teleprim.InputFileError) as info:
        teleprim.load_model(not_json)
    assert not isinstance(info.value, teleprim.ModelFileError)


def test_the_error_classes_are_exported_lazily():
    import teleprim.errors as errors

    for name in ("TeleprimError", "ArgumentError", "InputFileError", "ModelFileError", "OutputError"):
        assert getattr(teleprim, name) is getattr(errors, name)
        assert name in teleprim.__all__


def test_valid_file_is_accepted_by_the_corruption_harness(saved):
    """The harness itself does not break a file: an identity 'corruption' loads."""
    path = _write_corrupted(saved, lambda d: None)
    assert teleprim.load_model(path).names


def test_optional_entries_may_be_absent(saved):
    path = _write_corrupted(saved, lambda d: [d.pop(k) for k in ("method", "units", "training")])
    model = teleprim.load_model(path)
    assert model.method == "em" and model.training == TrainingRecord()


def test_training_record_holds_exactly_the_schemas_keys():
    assert [f.name for f in dataclasses.fields(TrainingRecord) if f.init and not f.name.startswith("_")] \
        == list(TRAINING_SCHEMA.fields)
    assert [f.name for f in dataclasses.fields(TrainingSettings) if not f.name.startswith("_")] \
        == list(TRAINING_SCHEMA.fields["settings"].spec.fields)


def test_training_record_is_typed(model):
    tr = model.training
    assert isinstance(tr, TrainingRecord) and isinstance(tr.settings, TrainingSettings)
    assert tr.n_samples == len(tr.times[tr.reference]) and tr.settings.reg_relative > 0
    assert tr.clock is None or len(tr.clock) == tr.n_samples  # discrete re-timed only
    assert TrainingRecord.from_dict(tr.to_dict()) == tr


def test_a_file_with_training_in_another_order_and_a_null_is_saved_as_it_was(saved, tmp_path):
    """Older or hand-written files: their training entry is written back key for key."""
    d = json.loads(saved.read_text())
    d["training"] = {k: d["training"][k] for k in reversed(list(d["training"]))}
    d["training"]["fit_seconds"] = None
    d["training"]["settings"] = {"window": d["training"]["settings"]["window"], "seed": 5}
    d["training"].pop("progress")
    d["training"].pop("times")
    path = tmp_path / "other_order.json"
    path.write_text(json.dumps(d, indent=1) + "\n")
    model = teleprim.load_model(path)
    assert model.training.fit_seconds is None and model.training.progress is None
    assert model.training.settings == TrainingSettings(seed=5, window=d["training"]["settings"]["window"])
    again = tmp_path / "again.json"
    model.save(again)
    assert again.read_text() == path.read_text()


@pytest.mark.parametrize("content", [b"", b"   \n", b'{"format": "teleprim.primitive", ', b"\xff\xfe\x00garbage",
                                     b"NaN", b"null", b'"a string"', b"[1, 2]"])
def test_unreadable_or_non_model_json(tmp_path, content):
    path = tmp_path / "model.json"
    path.write_bytes(content)
    assert _names_file_on_one_line(_refused(path), path)


def test_truncated_file(saved):
    text = saved.read_text()
    path = saved.with_name("truncated.json")
    path.write_text(text[: len(text) // 2])
    message = _refused(path)
    assert _names_file_on_one_line(message, path) and "JSON" in message


def test_missing_file(tmp_path):
    path = tmp_path / "nope.json"
    assert _refused(path) == f"{path}: no such file"


def test_directory(tmp_path):
    path = tmp_path / "model.json"
    path.mkdir()
    message = _refused(path)
    assert _names_file_on_one_line(message, path) and "directory" in message


def test_from_dict_refuses_with_source_label(saved):
    d = json.loads(saved.read_text())
    bad = copy.deepcopy(d)
    bad["schema_version"] = 99
    with pytest.raises(TeleprimError, match="my-source"):
        Primitive.from_dict(bad, source="my-source")
    assert Primitive.from_dict(d).names
