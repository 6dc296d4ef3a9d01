"""The paper's comparison (Sec. 2.4, Fig. 4): EM against the DTW baselines, its report and CLI.

::

    teleprim compare DEMO [DEMO ...] [--kind rhythmic|discrete] [--rig RIG.json]
                     [--truth DIR] [--components K] [--seed S] -o OUTDIR
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from teleprim.data.demos import load_demos
from teleprim.data.synth import load_truth, nominal_path, synthesize, write_dataset
from teleprim.errors import TeleprimError
from teleprim.evaluation.compare import (
    TABLE_COLUMNS,
    compare,
    demo_mean_path,
    metrics_table,
    parse_metrics_table,
    path_error,
    to_json_dict,
)
from teleprim.report.plots import plot_log_likelihood, plot_phases, plot_reproductions
from teleprim.task.rig import Rig

METHODS = ("em", "dtw-gmr", "dtw-dmp")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EXPECTED_FILES = ["metrics.json", "metrics.md", "reproductions.png", "phases_em.png",
                  "phases_dtw-gmr.png", "phases_dtw-dmp.png", "log_likelihood.png"]


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG_MAGIC
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    where = tmp_path_factory.mktemp("synth")
    paths = write_dataset(synthesize(4, 0), where)
    return where, paths, load_demos(paths), Rig.load(where / "rig.json"), load_truth(where)


@pytest.fixture(scope="module")
def comparison(dataset):
    """All three methods with the default K (the EM's rule), a rig and the ground truth."""
    _, _, demos, rig, truth = dataset
    return compare(demos, kind="rhythmic", rig=rig, truth=truth, seed=0)


# --- path_error --------------------------------------------------------------------------
def test_path_error_of_identical_paths_is_zero():
    P = nominal_path(501)[:, 1:]
    e = path_error(P, P)
    assert e["mean"] == pytest.approx(0.0, abs=1e-9)
    assert e["max"] == pytest.approx(0.0, abs=1e-9)


def test_path_error_does_not_depend_on_sampling():
    """A path sampled differently (and with pauses) is the same path."""
    dense = nominal_path(4001)[:, 1:]
    sparse = nominal_path(301)[:, 1:]
    e = path_error(sparse, dense)
    assert e["mean"] < 0.05 and e["max"] < 0.5


@pytest.mark.parametrize("c", [0.5, 3.0])
def test_path_error_of_an_offset_path_is_the_offset(c):
    # A circle offset along its axis: every point is exactly c from the other path.
    a = np.linspace(0, 2 * np.pi, 2000)
    circle = np.column_stack([40 * np.cos(a), np.zeros_like(a), 40 * np.sin(a)])
    e = path_error(circle + [0.0, c, 0.0], circle)
    assert e["mean"] == pytest.approx(c, rel=1e-3)
    assert e["max"] == pytest.approx(c, rel=1e-3)
    # A straight segment offset sideways.
    seg = np.column_stack([np.linspace(0, 100, 50), np.zeros(50), np.zeros(50)])
    e = path_error(seg + [0.0, 0.0, c], seg)
    assert e["mean"] == pytest.approx(c, rel=1e-6)


def test_path_error_of_a_path_missing_half_the_nominal_is_large():
    N = nominal_path()[:, 1:]
    half = N[: len(N) // 2]
    e = path_error(half, N)
    assert e["to_nominal_mean"] < 1e-4  # what it has is on the path
    assert e["from_nominal_mean"] > 10.0
    assert e["max"] > 50.0  # the far corner of the rig is never visited
    assert e["max"] > 5 * path_error(N + [0.0, 1.0, 0.0], N)["max"]


def test_path_error_rejects_bad_input():
    with pytest.raises(TeleprimError):
        path_error(np.zeros((5, 3)), np.zeros((5, 2)))
    with pytest.raises(TeleprimError):
        path_error(np.full((5, 3), np.nan), np.zeros((5, 3)))


# --- compare -----------------------------------------------------------------------------
def test_compare_runs_every_method_with_the_same_k(comparison):
    assert comparison.methods == list(METHODS)
    K = comparison.settings["components"]
    assert K == comparison["em"].model.training.components
    assert "EM default rule" in comparison.settings["components_rule"]
    for m in METHODS:
        res = comparison[m]
        assert res.model.method == m
        assert res.metrics["components"] == K
        assert res.rollout.X.shape[1] == 3


def test_compare_metrics(comparison):
    keys = {"fit_seconds", "components", "iterations", "holes_inserted", "holes_order",
            "missed_holes", "collisions", "path_error_mean", "path_error_max", "demo_mean_error",
            "alignment_error_mean", "alignment_error_percent", "alignment_error_per_demo"}
    for m in METHODS:
        met = comparison[m].metrics
        assert keys <= set(met), keys - set(met)
        assert 0 <= met["holes_inserted"] <= 4
        assert len(met["holes_order"]) == met["holes_inserted"]
        assert sorted(met["holes_order"] + met["missed_holes"]) == [0, 1, 2, 3]
        assert met["collisions"] >= 0 and met["fit_seconds"] > 0 and met["iterations"] >= 1
        assert 0 <= met["path_error_mean"] <= met["path_error_max"]
        per = met["alignment_error_per_demo"]
        ref = met["reference"]
        assert len(per) == 4 and per[ref] is None
        scored = [p for p in per if p is not None]
        assert met["alignment_error_mean"] == pytest.approx(np.mean(scored))
        assert met["alignment_error_percent"] == pytest.approx(100 * met["alignment_error_mean"])
    em = comparison["em"].metrics
    assert em["alignment_error_percent"] < 2.0
    assert em["holes_inserted"] == 4 and em["collisions"] == 0
    # Path errors are in mm and bounded by the demos' own spread about the nominal path.
    assert em["path_error_mean"] < 2 * max(comparison.settings["demo_path_error_mean"])


def test_em_is_at_least_as_good_as_the_better_baseline(comparison):
    """The issue's criterion on holes and path error, here on seed 0 (bench/comparison.py has
    seeds 0-9)."""
    em = comparison["em"].metrics
    for b in ("dtw-gmr", "dtw-dmp"):
        base = comparison[b].metrics
        assert em["holes_inserted"] >= base["holes_inserted"]
        assert em["collisions"] <= base["collisions"]
        assert em["path_error_mean"] <= base["path_error_mean"], b
        assert em["demo_mean_error"] <= base["demo_mean_error"], b
    # Seed 0 measured: 0.61 mm from the demos' mean path (dtw-dmp 1.02, dtw-gmr 1.10).
    assert em["demo_mean_error"] < 0.8 * min(comparison[b].metrics["demo_mean_error"]
                                             for b in ("dtw-gmr", "dtw-dmp"))


def test_retiming_brings_the_em_closer_to_the_demos_mean(dataset, comparison):
    """Forcing terms in each demo's own time average speeds, not shapes (features.retime)."""
    _, _, demos, rig, truth = dataset
    own = compare(demos, kind="rhythmic", rig=rig, truth=truth, seed=0, methods=("em",),
                  components=comparison.settings["components"], retimed=False)
    assert own["em"].model.training.retimed is False
    assert comparison["em"].model.training.retimed is True
    # The alignment is the same; only the encoding differs. Seed 0: 1.39 mm -> 0.61 mm.
    assert own["em"].metrics["alignment_error_mean"] == comparison["em"].metrics["alignment_error_mean"]
    assert comparison["em"].metrics["demo_mean_error"] < 0.6 * own["em"].metrics["demo_mean_error"]


def test_demo_mean_path_of_retimed_copies_is_the_path(dataset):
    """Copies of one path with different timings (and a hesitation) average to that path."""
    _, _, _, _, truth = dataset
    from teleprim.data.demos import Demo
    from teleprim.data.synth import Truth

    nominal = truth.nominal
    u_nom = nominal[:, 0]
    demos, progress = [], []
    for warp in (lambda v: v, lambda v: v**2, lambda v: np.minimum(1.0, np.where(v < 0.5, v, 0.5)
                                                                      + np.maximum(v - 0.7, 0) / 0.6)):
        t = np.linspace(0.0, 10.0, 1500)
        p = warp(t / t[-1])
        X = np.column_stack([np.interp(p, u_nom, nominal[:, c]) for c in (1, 2, 3)])
        demos.append(Demo(t=t, X=X, names=("x", "y", "z"), source="copy"))
        progress.append(p)
    mean = demo_mean_path(demos, Truth(progress=progress, times=[d.t for d in demos], nominal=nominal))
    assert mean.shape == (len(u_nom), 3)
    assert path_error(mean, nominal[:, 1:])["max"] < 0.05
    # A demo that is off by 3 mm in y moves the mean of three by 1 mm.
    demos[0] = Demo(t=demos[0].t, X=demos[0].X + [0.0, 3.0, 0.0], names=demos[0].names, source="off")
    mean = demo_mean_path(demos, Truth(progress=progress, times=[d.t for d in demos], nominal=nominal))
    assert np.median(mean[:, 1] - nominal[:, 2]) == pytest.approx(1.0, abs=1e-6)


def test_json_dict_is_plain_json(comparison):
    d = to_json_dict(comparison)
    assert set(d) == {"settings", *METHODS}
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    s = back["settings"]
    assert s["components"] == comparison.settings["components"]
    assert s["kind"] == "rhythmic" and s["seed"] == 0 and s["n_demos"] == 4
    assert len(s["sources"]) == 4
    assert back["em"]["holes_inserted"] == comparison["em"].metrics["holes_inserted"]


def test_markdown_table_matches_json(comparison):
    table = metrics_table(comparison)
    rows = parse_metrics_table(table)
    assert list(rows) == list(METHODS)
    d = to_json_dict(comparison)
    for method, cells in rows.items():
        for header, key, fmt in TABLE_COLUMNS:
            cell = next(v for h, v in cells.items() if h == header or h.startswith(header + " ("))
            value = d[method][key]
            if fmt == "list":
                assert cell == (" ".join(map(str, value)) if value else "none")
            elif fmt == "d":
                assert int(cell) == value
            else:
                decimals = int(fmt[1:-1])
                assert float(cell) == pytest.approx(value, abs=0.51 * 10.0**-decimals), (method, key)


def test_compare_without_the_em_still_uses_its_k(dataset, comparison):
    _, _, demos, _, _ = dataset
    only = compare(demos, methods=("dtw-gmr",))
    assert only.methods == ["dtw-gmr"]
    assert only.settings["components"] == comparison.settings["components"]
    met = only["dtw-gmr"].metrics
    assert "holes_inserted" not in met and "path_error_mean" not in met
    table = metrics_table(only)
    assert "holes" not in table and "dtw-gmr" in table


def test_compare_rejects_bad_input(dataset):
    _, _, demos, _, truth = dataset
    with pytest.raises(TeleprimError, match="unknown method"):
        compare(demos, methods=("em", "magic"))
    with pytest.raises(TeleprimError, match="order"):
        compare(demos[::-1], truth=truth)
    with pytest.raises(TeleprimError, match="4 demos"):
        compare(demos[:3], truth=truth)
    with pytest.raises(TeleprimError, match="at least two"):
        compare(demos[:1])


# --- plots -------------------------------------------------------------------------------
def _check_png(path, min_bytes=10_000):
    data = path.read_bytes()
    assert len(data) > min_bytes
    w, h = _png_size(data)
    assert w >= 400 and h >= 300
    return w, h


def test_plot_functions_write_pngs(dataset, comparison, tmp_path):
    _, _, demos, rig, _ = dataset
    p = plot_reproductions(demos, comparison, rig, path=tmp_path / "figs" / "rep.png")
    assert p == tmp_path / "figs" / "rep.png"
    w, h = _check_png(p)
    assert w > h  # a 2-row, 4-column panel
    p2 = plot_reproductions(demos, comparison, path=tmp_path / "rep_norig.png", units="cm")
    _check_png(p2)
    _check_png(plot_phases(demos, comparison["em"].model, tmp_path / "ph.png"))
    _check_png(plot_phases(demos, comparison["dtw-dmp"].model, tmp_path / "ph2.png"))
    _check_png(plot_log_likelihood(comparison["em"].model, tmp_path / "ll.png"))
    _check_png(plot_log_likelihood([r.model for r in comparison.results.values()], tmp_path / "ll3.png"))
    # Atomic: no temporary files are left behind.
    assert not [f for f in tmp_path.rglob("*") if f.name.startswith(".")]


def test_plot_phases_needs_the_training_demos(dataset, comparison, tmp_path):
    _, _, demos, _, _ = dataset
    with pytest.raises(TeleprimError):
        plot_phases(demos[:2], comparison["em"].model, tmp_path / "ph.png")
    assert not (tmp_path / "ph.png").exists()


# --- CLI ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_cli_compare_end_to_end(dataset, tmp_path, capsys):
    from teleprim.cli import main

    where, paths, _, _, _ = dataset
    out = tmp_path / "out"
    code = main(["compare", *map(str, paths), "--rig", str(where / "rig.json"), "--truth", str(where),
                 "--components", "40", "--seed", "1", "-o", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert sorted(f.name for f in out.iterdir()) == sorted(EXPECTED_FILES)
    for name in EXPECTED_FILES:
        if name.endswith(".png"):
            _check_png(out / name)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["settings"]["components"] == 40 and metrics["settings"]["seed"] == 1
    assert set(metrics) == {"settings", *METHODS}
    for m in METHODS:
        assert 0 <= metrics[m]["holes_inserted"] <= 4
        assert math.isfinite(metrics[m]["alignment_error_percent"])
    rows = parse_metrics_table((out / "metrics.md").read_text())
    assert list(rows) == list(METHODS)
    assert "| em |" in captured.out  # the table on stdout


@pytest.mark.parametrize("case", ["missing-rig", "bad-rig", "truth-order", "one-demo", "outdir-is-file"])
def test_cli_compare_bad_input(dataset, tmp_path, capsys, case):
    from teleprim.cli import main

    where, paths, _, _, _ = dataset
    out = tmp_path / "out"
    args = ["compare", *map(str, paths), "-o", str(out)]
    if case == "missing-rig":
        args += ["--rig", str(tmp_path / "nope.json")]
    elif case == "bad-rig":
        (tmp_path / "rig.json").write_text('{"units": "mm"}')
        args += ["--rig", str(tmp_path / "rig.json")]
    elif case == "truth-order":
        args = ["compare", *map(str, paths[::-1]), "--truth", str(where), "-o", str(out)]
    elif case == "one-demo":
        args = ["compare", str(paths[0]), "-o", str(out)]
    else:
        out.write_text("keep\n")
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("teleprim: error: ") and err.count("\n") == 1, err
    if case == "outdir-is-file":
        assert out.read_text() == "keep\n"
    else:
        assert not out.exists() or not any(out.iterdir())


def test_cli_compare_bad_rig_leaves_an_existing_outdir_empty(dataset, tmp_path, capsys):
    from teleprim.cli import main

    _, paths, _, _, _ = dataset
    out = tmp_path / "out"
    out.mkdir()
    code = main(["compare", *map(str, paths), "--rig", str(tmp_path / "missing.json"), "-o", str(out)])
    assert code == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert list(out.iterdir()) == []
