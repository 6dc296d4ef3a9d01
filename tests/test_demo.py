"""`teleprim demo`: the main job end to end at a reduced size, and its report."""

from __future__ import annotations

import copy
import html as htmllib
import json
import re

import pytest

from teleprim.cli import main
from teleprim.report import html


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    assert main(["demo", "-o", str(out), "--subjects", "1", "--trials", "1", "--workers", "1"]) == 0
    return out


@pytest.mark.slow
def test_demo_writes_report_figures_metrics_and_data(demo_dir):
    assert (demo_dir / "report.html").is_file()
    pngs = list(demo_dir.rglob("*.png"))
    assert len(pngs) >= 4
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (demo_dir / "report.html").read_text()
    for src in re.findall(r'<img src="([^"]+)"', page):
        assert (demo_dir / src).is_file(), src  # the page opens from disk: every figure is there
    m = json.loads((demo_dir / "metrics.json").read_text())
    assert set(m) >= {"settings", "comparison", "shared_teleoperation", "study", "timings"}
    assert set(m["comparison"]["methods"]) == {"em", "dtw-gmr", "dtw-dmp"}
    assert m["settings"]["N"] == 4000 and m["settings"]["N2"] == 1300
    assert m["settings"]["delta"] == 2e-4 and m["settings"]["Delta"] == 1e-3
    assert sorted(p.name for p in (demo_dir / "data").glob("*.csv")) == [
        "demo_00.csv", "demo_01.csv", "demo_02.csv", "demo_03.csv", "operator.csv"]


@pytest.mark.slow
def test_every_number_in_the_report_is_the_one_in_metrics_json(demo_dir):
    m = json.loads((demo_dir / "metrics.json").read_text())
    page = (demo_dir / "report.html").read_text()
    spans = re.findall(r'<span data-key="([^"]+)" data-fmt="([^"]*)">([^<]*)</span>', page)
    assert len(spans) > 60
    for key, fmt, shown in spans:
        assert htmllib.unescape(shown) == html.num(html.lookup(m, htmllib.unescape(key)), fmt), key


@pytest.mark.slow
def test_report_conclusions_follow_the_numbers(demo_dir):
    m = json.loads((demo_dir / "metrics.json").read_text())
    methods = m["comparison"]["methods"]
    worse = copy.deepcopy(m)
    worse["comparison"]["methods"]["em"]["path_error_mean"] = 2 * max(
        methods["dtw-gmr"]["path_error_mean"], methods["dtw-dmp"]["path_error_mean"])
    assert "is <b>not</b> better than" in html.render(worse)
    better = copy.deepcopy(m)
    better["comparison"]["methods"]["em"]["path_error_mean"] = 0.0
    assert "the closest to the nominal path" in html.render(better)
    assert "mean path the EM is the closest" in html.render(better)  # seed 0: 0.6 vs 1.0 mm
    far = copy.deepcopy(m)
    far["comparison"]["methods"]["em"]["demo_mean_error"] = 10.0
    assert "mean path the EM is <b>not</b> the closest" in html.render(far)
    flipped = copy.deepcopy(m)
    sm = flipped["study"]["summary"]
    sm["agent-sync"]["execution_time"]["mean"] = 10 * max(v["execution_time"]["mean"] for v in sm.values())
    assert "differs from the paper's ordering" in html.render(flipped)


def test_demo_refuses_bad_options(tmp_path, capsys):
    assert main(["demo", "-o", str(tmp_path / "x"), "--subjects", "0"]) == 2
    assert "--subjects must be in [1, 1000], not 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_real_motion_section_follows_the_numbers(demo_dir):
    m = json.loads((demo_dir / "metrics.json").read_text())
    rm = m["real_motion"]
    assert rm["available"] and len(rm["shapes"]) == 3
    assert (demo_dir / "real_motion.png").is_file()
    for r in rm["shapes"].values():
        assert set(r["methods"]) == {"em", "dtw-gmr", "dtw-dmp"}
        for v in r["methods"].values():  # every rollout converges to the goal
            assert v["end_error_percent"] <= 1.0 and v["end_error_start_only_percent"] <= 1.0
    shape = next(iter(rm["shapes"]))
    far = copy.deepcopy(m)
    em = far["real_motion"]["shapes"][shape]["methods"]["em"]
    em["chamfer_percent"], em["ratio_to_dtw_average"] = 100.0, 50.0
    page = html.render(far)
    assert f"{shape}: the EM is <b>farther</b> than" in page and "<b>beyond</b> the 2x target" in page
    missing = copy.deepcopy(m)
    missing["real_motion"] = {"available": False, "note": "LASA shapes need the optional package"}
    assert "Skipped: LASA shapes need" in html.render(missing)
