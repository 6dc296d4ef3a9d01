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
@pytest.mark.slow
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


# --- statistics of a study of one model: subjects are the units ------------------------------
@pytest.mark.slow
def test_one_model_study_uses_subjects_as_units(model, rig):
    res = run_study(model, rig, subjects=2, trials=2, modes=("human-only", "agent-sync"), seed=4, workers=1)
    st = res.statistics
    assert st["unit"] == "subject" and st["n_units"] == 2 and st["units"] == [0, 1]
    for mode in ("human-only", "agent-sync"):
        for k in (0, 1):
            mine = [r["execution_time"] for r in res.rows if r["mode"] == mode and r["subject"] == k]
            assert len(mine) == 2
            assert st["per_unit"][mode]["execution_time"][k] == pytest.approx(np.mean(mine))
        d = st["modes"][mode]["execution_time"]
        assert d["n"] == 2 and d["ci_low"] <= d["mean"] <= d["ci_high"]
    assert list(st["pairs"]) == ["human-only vs agent-sync"]
    assert st["pairs"]["human-only vs agent-sync"]["execution_time"]["t"]["df"] == 1


# --- teleprim study --datasets: options, then a real run through the command line --------------
def _cli(capsys, *args) -> tuple[int, str, str]:
    from teleprim.cli import main

    capsys.readouterr()
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize(("args", "needle"), [
    (["--datasets", "0"], "--datasets"),
    (["--datasets", "101"], "--datasets"),
    (["--datasets", "2.5"], "--datasets"),
    ([], "MODEL.json"),
    (["--data-seed", "3", "MODEL"], "--data-seed"),
    (["MODEL", "--datasets", "2"], "not both"),
    (["--datasets", "2", "--rig", "RIG"], "--rig"),
    (["--datasets", "40", "--subjects", "100", "--trials", "1"], "sessions"),
    (["--datasets", "3", "--seed", str(2**32 - 2)], "--seed"),
    (["--datasets", "3", "--data-seed", str(2**32 - 1)], "--data-seed"),
    (["--datasets", "2", "--subjects", "0"], "--subjects"),
    (["--datasets", "2", "--workers", "65"], "--workers"),
    (["--datasets", "2", "--operator-axes", "y,y"], "y"),
    (["--datasets", "2", "--operator-axes", "q"], "q"),
])
def test_study_datasets_bad_options(capsys, tmp_path, model, args, needle):
    model_path = tmp_path / "model.json"
    model.save(model_path)
    rig_path = tmp_path / "rig.json"
    rig_path.write_text(json.dumps(synth_rig().to_dict()))
    args = [str(model_path) if a == "MODEL" else str(rig_path) if a == "RIG" else a for a in args]
    out = tmp_path / "out"
    rc, stdout, err = _cli(capsys, "study", *args, "-o", out)
    assert rc == 2, (args, err)
    assert len(err.strip().splitlines()) == 1 and needle in err, err
    assert "Traceback" not in err and stdout == ""
    assert not out.exists()


def _no_nan(text: str) -> dict:
    def refuse(name: str):
        raise AssertionError(f"study.json holds {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def cli_study(tmp_path_factory):
    from teleprim.cli import main

    out = tmp_path_factory.mktemp("study") / "out"
    rc = main(["study", "--datasets", "2", "--data-seed", "7", "--subjects", "1", "--trials", "1",
               "--seed", "11", "--workers", "2", "-o", str(out)])
    assert rc == 0
    return out


@pytest.mark.slow
def test_study_datasets_through_the_cli(cli_study):
    out = cli_study
    assert {p.name for p in out.iterdir()} == {"study.json", "study.md", "study_time.png", "study_errors.png",
                                               "study_clock.png"}
    for name in ("study_time.png", "study_errors.png", "study_clock.png"):
        png_size((out / name).read_bytes())
    res = _no_nan((out / "study.json").read_text())
    modes = res["settings"]["modes"]
    assert res["settings"]["datasets"] == 2 and res["settings"]["unit"] == "dataset"
    assert [d["data_seed"] for d in res["datasets"]] == [7, 8]
    assert [d["study_seed"] for d in res["datasets"]] == [11, 12]
    rows = res["rows"]
    assert len(rows) == 2 * 1 * 1 * len(modes)
    assert {(r["dataset"], r["subject"]) for r in rows} == {(0, 0), (1, 0)}
    st = res["statistics"]
    assert st["unit"] == "dataset" and st["n_units"] == 2 and st["units"] == [0, 1]
    for mode in modes:
        assert res["summary"][mode]["n"] == 2
        for m in ("execution_time", "collisions", "missed_holes"):
            per = [np.mean([r[m] for r in rows if r["mode"] == mode and r["dataset"] == d]) for d in (0, 1)]
            assert st["per_unit"][mode][m] == pytest.approx(per)
            d = st["modes"][mode][m]
            assert d["n"] == 2 and d["mean"] == pytest.approx(np.mean(per))
            assert d["ci_low"] <= d["mean"] <= d["ci_high"]
            # Balanced design: the mean over units is the mean over trials.
            assert d["mean"] == pytest.approx(res["summary"][mode][m]["mean"])
    assert set(st["pairs"]) == {f"{a} vs {b}" for i, a in enumerate(modes) for b in modes[i + 1:]}
    for pair in st["pairs"].values():
        for m in ("execution_time", "collisions", "missed_holes"):
            r = pair[m]
            assert r["n"] == 2 and r["t"]["df"] == 1
            diff = np.subtract(st["per_unit"][pair["a"]][m], st["per_unit"][pair["b"]][m])
            assert r["difference"]["mean"] == pytest.approx(diff.mean())
            assert (r["t"]["p"] is None) == (r["t"]["status"] != "ok")
    md = (out / "study.md").read_text()
    assert "95 % t interval" in md and "paired t" in md and "| data set |" in md
    assert "\n| 7 | " in md and "\n| 8 | " in md   # the per-data-set rows by generator seed


def test_the_per_data_set_rows_are_labelled_by_generator_seed():
    """With ``--data-seed 10`` the first data set is seed 10 in study.md (it was row 0)."""
    from types import SimpleNamespace

    from teleprim.evaluation.study import study_statistics, summarize
    from teleprim.report.study_text import study_markdown

    modes = ("human-only", "agent-sync")
    rng = np.random.default_rng(0)
    rows = [{"mode": mo, "dataset": d, "subject": k, "execution_time": float(rng.uniform(10, 20)),
             "collisions": int(rng.integers(0, 3)), "missed_holes": 0, "success": True, "finished": True}
            for mo in modes for d in range(3) for k in range(2)]
    summary, per_subject = summarize(rows, modes)
    result = SimpleNamespace(modes=modes, summary=summary, per_subject=per_subject,
                             statistics=study_statistics(rows, modes, unit="dataset"),
                             settings={"data_seed": 10, "subjects": 2, "trials": 1})
    table = [line.split(" | ")[0] for line in study_markdown(result).splitlines() if line.startswith("| 1")]
    assert table == ["| 10", "| 11", "| 12"]
    result.settings["data_seed"] = 0
    assert "\n| 0 | " in study_markdown(result) and "\n| 10 | " not in study_markdown(result)


@pytest.mark.slow
def test_each_data_set_is_the_study_of_its_own_model(cli_study):
    """Data set d's rows are run_study on learn_dataset(data_seed + d) with seed + d."""
    from teleprim.evaluation.study import learn_dataset

    res = json.loads((cli_study / "study.json").read_text())
    model1, info = learn_dataset(8)
    assert info["K"] == res["datasets"][1]["K"]
    one = run_study(model1, synth_rig(), subjects=1, trials=1, seed=12, workers=1)
    mine = [{k: v for k, v in r.items() if k != "dataset"} for r in res["rows"] if r["dataset"] == 1]
    assert mine == one.rows
