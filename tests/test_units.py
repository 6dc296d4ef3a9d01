"""A model's unit against the rig's (``teleprim.task.rig.check_units``) at every entry point.

A model learned from a ROS 2 bag in metres would otherwise run on the millimetre rig without
a word. The models here are learned from real bags (rosbags' writer) by ``teleprim learn``:
in metres (as in the bag), in mm (``--units mm``), and from the same demos as CSV (no unit,
"as recorded", which keeps working as before).
"""

from __future__ import annotations

import importlib

import pytest
from test_rosbag import FAST, pose_stamped, reaching, write_bag

import teleprim
from teleprim import io as tio
from teleprim.cli import main
from teleprim.data.synth import synth_rig
from teleprim.errors import InputFileError
from teleprim.task.rig import Rig, check_units, rig_label

SWEEP = """
[data]
source = "files"
models = ["{model}"]
[operator]
kind = "reactive"
[simulate]
max_time = 0.3
[grid]
mode = "autonomous"
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Three pose bags in metres, the models learned from them, a rig file and a 1 s operator."""
    d = tmp_path_factory.mktemp("units")
    bags = []
    for k in range(3):
        ns, X = reaching(100, seed=k)
        bags.append(write_bag(d / f"bag{k}", "mcap", {"/ee_pose": [(int(n), pose_stamped(int(n), x))
                                                                    for n, x in zip(ns, X)]}))
        tio.write_csv(d / f"demo{k}.csv", ["t", "x", "y", "z"], [(ns - ns[0]) / 1e9, *(1000 * X).T])
    learn = ["learn", *FAST]
    assert main([*learn, *map(str, bags), "--topic", "/ee_pose", "-o", str(d / "m.json")]) == 0
    assert main([*learn, *map(str, bags), "--topic", "/ee_pose", "--units", "mm", "-o", str(d / "mm.json")]) == 0
    assert main([*learn, *(str(d / f"demo{k}.csv") for k in range(3)), "-o", str(d / "none.json")]) == 0
    synth_rig().save(d / "rig.json")
    ns, X = reaching(100, seed=0)
    keep = ns - ns[0] <= 1e9
    tio.write_csv(d / "op.csv", ["t", "x", "y", "z"], [(ns[keep] - ns[0]) / 1e9, *(1000 * X[keep]).T])
    return d, bags


def test_models_carry_the_bags_unit(files):
    d, _ = files
    assert [teleprim.load_model(d / f"{u}.json").units for u in ("m", "mm", "none")] == ["m", "mm", "as recorded"]


@pytest.mark.parametrize("units, rig_units, refused", [
    ("m", "mm", True), ("cm", "mm", True), ("mm", "m", True), ("furlongs", "mm", True),
    ("mm", "mm", False), ("MM", "millimetres", False), ("metres", "m", False), ("furlongs", "Furlongs", False),
    ("as recorded", "mm", False), (None, "m", False),
])
def test_check_units(units, rig_units, refused):
    rig = Rig(holes=[[0.0, 0.0]], units=rig_units)
    if not refused:
        check_units(units, rig, "model.json", rig_label("rig.json"))
        return
    with pytest.raises(InputFileError) as err:
        check_units(units, rig, "model.json", rig_label("rig.json"))
    assert str(err.value) == (f"model.json is in {units}, the rig rig.json in {rig_units}: "
                              f"learn it in {rig_units} or give a rig in {units}")


def _command(entry: str, d, bags, model: str) -> list[str]:
    """The command line of ``entry`` running ``model`` (``compare``: the bags) on the mm rig."""
    if entry == "sweep":
        (d / f"sweep-{model}.toml").write_text(SWEEP.format(model=d / f"{model}.json"))
        return ["sweep", str(d / f"sweep-{model}.toml"), "--workers", "1", "-o", str(d / f"out-sweep-{model}")]
    if entry == "compare":
        units = [] if model == "m" else ["--units", model]
        return ["compare", *map(str, bags), "--topic", "/ee_pose", *units, "--kind", "discrete", "--components",
                "5", "--rig", str(d / "rig.json"), "-q", "-o", str(d / f"out-compare-{model}")]
    common = {
        "simulate": ["simulate", "-o", str(d / f"run-{model}.csv"), "--operator", str(d / "op.csv")],
        "simulate --rig": ["simulate", "--rig", str(d / "rig.json"), "-o", str(d / f"run-{model}.csv"),
                           "--operator", str(d / "op.csv")],
        "study": ["study", "--subjects", "1", "--trials", "1", "--workers", "1", "-o", str(d / f"out-study-{model}")],
    }[entry]
    return [common[0], str(d / f"{model}.json"), *common[1:]]


ENTRIES = ["simulate", "simulate --rig", "study", "sweep", "compare"]


@pytest.mark.parametrize("entry", ENTRIES)
def test_metres_model_on_the_mm_rig_is_refused(files, capsys, entry):
    d, bags = files
    args = _command(entry, d, bags, "m")
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    source = f"{bags[0]}:/ee_pose" if entry == "compare" else str(d / "m.json")
    rig = "teleprim synth's rig" if entry in ("simulate", "study", "sweep") else f"the rig {d / 'rig.json'}"
    assert f"{source} is in m, {rig} in mm: learn it in mm or give a rig in m" in err
    assert not list(d.glob("run-m.csv")) and not list(d.glob("out-*-m"))


@pytest.mark.parametrize("model", ["mm", "none"])
@pytest.mark.parametrize("entry", ["simulate", "simulate --rig", "sweep"])
def test_mm_and_unitless_models_run(files, entry, model):
    d, bags = files
    assert main(_command(entry, d, bags, model)) == 0
    out = d / f"run-{model}.csv" if entry.startswith("simulate") else d / f"out-sweep-{model}" / "results.csv"
    assert out.is_file()


@pytest.mark.parametrize("model", ["mm", "none"])
def test_study_reaches_the_run(files, capsys, monkeypatch, model):
    """study checks as simulate does (one function); its run (a minute) is replaced here by
    one that says it was reached, with the model and the rig the command checked."""
    d, bags = files
    reached = []

    def run_study(model, rig, *args, **kwargs):
        reached.append((model.units, rig.units))
        raise InputFileError("the study's run was reached")

    monkeypatch.setattr("teleprim.evaluation.study.run_study", run_study)
    capsys.readouterr()
    assert main(_command("study", d, bags, model)) == 2
    assert "the study's run was reached" in capsys.readouterr().err
    assert reached == [({"mm": "mm", "none": "as recorded"}[model], "mm")]


@pytest.mark.parametrize("units", ["mm", "none"])
def test_compare_reaches_the_run(files, capsys, monkeypatch, units):
    """compare --rig with the bags in mm (or as CSV, no unit) passes the check; its run (the
    methods and their figures, half a minute) is replaced by one that says it was reached."""
    d, bags = files
    reached = []

    def compare(demos, rig=None, **kwargs):
        reached.append(({demo.units for demo in demos}, rig.units))
        raise InputFileError("the comparison was reached")

    # The module, not teleprim.evaluation's function of the same name.
    monkeypatch.setattr(importlib.import_module("teleprim.evaluation.compare"), "compare", compare)
    args = _command("compare", d, bags, "mm")
    if units == "none":
        args = ["compare", *(str(d / f"demo{k}.csv") for k in range(3)), *args[args.index("--kind"):]]
    capsys.readouterr()
    assert main(args) == 2
    assert "the comparison was reached" in capsys.readouterr().err
    assert reached == [({"mm": {"mm"}, "none": {None}}[units], "mm")]


def test_serve_refuses_a_metres_model_on_the_mm_rig_before_any_dds(files, capsys):
    d, _ = files
    capsys.readouterr()
    assert main(["serve", str(d / "m.json"), "--ros2", "--rig", str(d / "rig.json")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert f"{d / 'm.json'} is in m, the rig {d / 'rig.json'} in mm" in err
