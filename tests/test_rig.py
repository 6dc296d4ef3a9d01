"""Tests of the peg-in-hole rig: its JSON file and the kinematic path evaluator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from teleprim.errors import TeleprimError
from teleprim.task.rig import PathReport, Rig, evaluate_path

HOLES = [[-40.0, -30.0], [40.0, -30.0], [40.0, 30.0], [-40.0, 30.0]]
GOOD = {
    "units": "mm",
    "plane_axes": ["x", "z"],
    "insert_axis": "y",
    "plate_height": 0,
    "hole_radius": 6,
    "hole_depth": 25,
    "peg_radius": 2,
    "holes": HOLES,
}


RIG = Rig(holes=np.array(HOLES))


@pytest.fixture
def rig() -> Rig:
    return RIG


def dip(x: float, z: float, bottom: float = -10.0, top: float = 10.0, n: int = 41) -> np.ndarray:
    """A vertical down-and-up stroke at (x, z), columns x, y, z; shape (2n, 3)."""
    y = np.concatenate([np.linspace(top, bottom, n), np.linspace(bottom, top, n)])
    return np.column_stack([np.full(y.size, x), y, np.full(y.size, z)])


def travel(a: tuple[float, float], b: tuple[float, float], y: float = 10.0, n: int = 30):
    s = np.linspace(0, 1, n)[:, None]
    xz = np.asarray(a) + s * (np.asarray(b) - np.asarray(a))
    return np.column_stack([xz[:, 0], np.full(n, y), xz[:, 1]])


# --- file format ---------------------------------------------------------------------


def test_json_round_trip(tmp_path, rig):
    path = tmp_path / "rig.json"
    rig.save(path)
    assert json.loads(path.read_text()) == GOOD
    assert Rig.load(path) == rig
    assert Rig.from_dict(GOOD) == rig


@settings(max_examples=30, deadline=None)
@given(
    holes=st.lists(
        st.tuples(*[st.floats(-1e3, 1e3, allow_nan=False)] * 2), min_size=1, max_size=6
    ),
    plate=st.floats(-100, 100),
    peg=st.floats(0.1, 5),
    extra=st.floats(0.01, 5),
    depth=st.floats(1, 50),
)
def test_json_round_trip_any_rig(tmp_path_factory, holes, plate, peg, extra, depth):
    H = np.array(holes)
    gaps = np.hypot(*(H[:, None, :] - H[None, :, :]).transpose(2, 0, 1))[np.triu_indices(len(H), 1)]
    assume(np.all(gaps >= 2 * (peg + extra)))  # overlapping holes are no rig (refused)
    rig = Rig(
        holes=np.array(holes), plate_height=plate, peg_radius=peg, hole_radius=peg + extra,
        hole_depth=depth, plane_axes=("a", "b"), insert_axis="c", units="cm",
    )
    path = tmp_path_factory.mktemp("rig") / "r.json"
    rig.save(path)
    back = Rig.load(path)
    assert back == rig
    np.testing.assert_array_equal(back.holes, rig.holes)
    assert back.plate_height == rig.plate_height and back.units == "cm"


def _with(**changes):
    d = dict(GOOD)
    for k, v in changes.items():
        if v is _DROP:
            d.pop(k)
        else:
            d[k] = v
    return d


_DROP = object()


@pytest.mark.parametrize(
    "content, words",
    [
        (_with(hole_radius=_DROP), "missing key"),
        (_with(holes=_DROP), "holes"),
        (_with(hole_radus=6), "unknown key"),
        (_with(hole_radius="6"), "hole_radius must be a positive number"),
        (_with(peg_radius=True), "peg_radius must be a positive number"),
        (_with(plane_axes=["x"]), "plane_axes"),
        (_with(plane_axes=["x", 3]), "plane_axes"),
        (_with(insert_axis=None), "insert_axis"),
        (_with(units=5), "units"),
        (_with(peg_radius=6), "smaller than hole_radius"),
        (_with(peg_radius=7), "smaller than hole_radius"),
        (_with(hole_depth=0), "hole_depth must be a positive number"),
        (_with(holes=[]), "holes must be a list of 1 to"),
        (_with(holes=[[1, 2], [3]]), "at [1]"),
        (_with(holes=[[1, "a"]]), "at [0][1]"),
        (_with(holes={"a": 1}), "holes must be a list"),
        (_with(insert_axis="x"), "duplicated"),
        (_with(plane_axes=["z", "z"]), "duplicated"),
        ([1, 2], "JSON object"),
    ],
)
def test_invalid_rig_files(tmp_path, content, words):
    path = tmp_path / "bad_rig.json"
    path.write_text(json.dumps(content))
    with pytest.raises(TeleprimError) as info:
        Rig.load(path)
    msg = str(info.value)
    assert str(path) in msg and words in msg and "\n" not in msg


@pytest.mark.parametrize(
    "text, words",
    [
        ('{"units": "mm",', "not a JSON file"),
        ("", "not a JSON file"),
        (json.dumps(GOOD).replace('"plate_height": 0', '"plate_height": NaN'), "NaN"),
        (json.dumps(GOOD).replace('"hole_depth": 25', '"hole_depth": 1e999'), "hole_depth must be"),
        (json.dumps(GOOD).replace("[40.0, 30.0]", "[40.0, 1e999]"), "finite numbers"),
    ],
)
def test_unparsable_rig_files(tmp_path, text, words):
    path = tmp_path / "broken.json"
    path.write_text(text)
    with pytest.raises(TeleprimError, match=words) as info:
        Rig.load(path)
    assert "broken.json" in str(info.value)


def test_binary_missing_and_directory(tmp_path):
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00\x81")
    for path in (tmp_path / "bin.json", tmp_path / "nope.json", tmp_path):
        with pytest.raises(TeleprimError) as info:
            Rig.load(path)
        assert str(path) in str(info.value)


def test_direct_construction_validates():
    with pytest.raises(TeleprimError, match="peg_radius"):
        Rig(holes=np.array(HOLES), peg_radius=6.0)
    with pytest.raises(TeleprimError, match="no holes"):
        Rig(holes=np.zeros((0, 2)))


# --- evaluate_path ---------------------------------------------------------------------


def test_clean_insertion(rig):
    report = evaluate_path(rig, ("x", "y", "z"), dip(-40.5, -29.0))
    assert report.holes_inserted == (0,)
    assert report.n_inserted == 1
    assert report.missed_holes == (1, 2, 3)
    assert report.collisions == 0 and report.collision_samples == 0
    assert report.max_penetration == 0.0
    assert report.min_clearance_margin == pytest.approx(4.0 - math.hypot(0.5, 1.0))
    assert not report.success


def test_descent_beside_a_hole_is_one_collision(rig):
    X = dip(-30.0, -30.0, bottom=-8.0)  # 10 mm from hole 0: on the plate
    report = evaluate_path(rig, ("x", "y", "z"), X)
    assert report.collisions == 1
    # The samples below the surface, plus the last one above: its step enters the plate.
    assert report.collision_samples == int(np.sum(X[:, 1] < 0)) + 1
    assert report.max_penetration == pytest.approx(8.0)
    assert report.n_inserted == 0 and math.isnan(report.min_clearance_margin)


def test_two_separate_contacts_are_two_collisions(rig):
    X = np.vstack([dip(0.0, 0.0), travel((0, 0), (10, 0)), dip(10.0, 0.0)])
    assert evaluate_path(rig, "xyz", X).collisions == 2


def test_touching_a_hole_wall(rig):
    # 5 mm off-centre: inside the 6 mm hole, but the 2 mm peg touches the wall.
    report = evaluate_path(rig, ["x", "y", "z"], dip(-35.0, -30.0))
    assert report.collisions == 1
    assert report.n_inserted == 0
    # Just inside the clearance is clean.
    report = evaluate_path(rig, ["x", "y", "z"], dip(-36.01, -30.0))
    assert report.collisions == 0 and report.holes_inserted == (0,)


def test_fast_step_through_the_plate(rig):
    # Two samples: above the plate 20 mm beside hole 0, then inside hole 0. Both samples are
    # clean, but the straight step between them goes through the plate.
    X = np.array([[-20.0, 1.0, -30.0], [-40.0, -10.0, -30.0], [-40.0, 10.0, -30.0]])
    report = evaluate_path(rig, "xyz", X)
    assert report.collisions == 1
    assert report.collision_samples == 1
    assert 0 < report.max_penetration < 10
    # Entering straight down is fine, however large the step.
    X = np.array([[-40.0, 30.0, -30.0], [-40.0, -10.0, -30.0], [-40.0, 30.0, -30.0]])
    assert evaluate_path(rig, "xyz", X).collisions == 0


def test_lateral_step_below_the_surface(rig):
    # From inside hole 0 to inside hole 3 in one step below the surface: through the plate.
    X = np.array([[-40.0, 5.0, -30.0], [-40.0, -10.0, -30.0], [-40.0, -10.0, 30.0]])
    report = evaluate_path(rig, "xyz", X)
    assert report.collisions == 1
    assert report.holes_inserted == (0, 3)


def test_path_missing_a_hole_and_order(rig):
    H = np.array(HOLES)
    X = np.vstack(
        [dip(*H[2]), travel(H[2], H[1]), dip(*H[1]), travel(H[1], H[3]), dip(*H[3])]
    )
    t = np.arange(X.shape[0]) / 100.0
    report = evaluate_path(rig, ("x", "y", "z"), X, t=t)
    assert report.holes_inserted == (2, 1, 3)
    assert report.missed_holes == (0,)
    assert report.collisions == 0
    assert report.insert_times[0] < report.insert_times[1] < report.insert_times[2]
    d = report.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert d["holes_inserted"] == [2, 1, 3]


def test_shallow_dip_does_not_insert(rig):
    report = evaluate_path(rig, "xyz", dip(-40.0, -30.0, bottom=-4.0))
    assert report.n_inserted == 0 and report.collisions == 0
    report = evaluate_path(rig, "xyz", dip(-40.0, -30.0, bottom=-4.0), insert_depth=3.0)
    assert report.holes_inserted == (0,)


def test_hole_bottom_is_contact(rig):
    report = evaluate_path(rig, "xyz", dip(-40.0, -30.0, bottom=-30.0))
    assert report.collisions == 1 and report.max_penetration == pytest.approx(30.0)
    assert report.holes_inserted == (0,)


def test_other_column_order_and_extra_columns(rig):
    X = dip(40.0, 30.0)
    Y = np.column_stack([X[:, 2], np.zeros(len(X)), X[:, 1], X[:, 0]])
    report = evaluate_path(rig, ("z", "gripper", "y", "x"), Y)
    assert report.holes_inserted == (2,)


def test_to_dict_nan_is_none(rig):
    d = evaluate_path(rig, "xyz", travel((0, 0), (10, 10))).to_dict()
    assert d["min_clearance_margin"] is None
    assert json.dumps(d)


@pytest.mark.parametrize(
    "names, X, t",
    [
        (("x", "y"), np.zeros((5, 2)), None),
        (("x", "y", "q"), np.zeros((5, 3)), None),
        (("x", "y", "z"), np.zeros((5, 2)), None),
        (("x", "y", "z"), np.full((5, 3), np.nan), None),
        (("x", "y", "z"), np.zeros((5, 3)), np.zeros(4)),
    ],
)
def test_bad_paths(rig, names, X, t):
    with pytest.raises(TeleprimError):
        evaluate_path(rig, names, X, t)


@settings(max_examples=60, deadline=None)
@given(
    r=st.floats(0.0, 20.0),
    angle=st.floats(0, 2 * np.pi),
    bottom=st.floats(-20.0, -0.5),
    n=st.integers(2, 60),
)
def test_vertical_stroke_collides_iff_outside_clearance(r, angle, bottom, n):
    rig = RIG
    assume(abs(r - rig.clearance) > 1e-6)  # round-off decides exactly at the boundary
    x, z = -40 + r * np.cos(angle), -30 + r * np.sin(angle)
    report = evaluate_path(rig, "xyz", dip(x, z, bottom=bottom, n=n))
    assert report.collisions == (0 if r <= rig.clearance else 1)
    inserted = r <= rig.clearance and -bottom >= 5.0
    assert report.holes_inserted == ((0,) if inserted else ())
    assert isinstance(report, PathReport)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-100, 100), st.floats(0, 50), st.floats(-100, 100)),
                min_size=1, max_size=30))
def test_paths_above_the_plate_are_harmless(points):
    rig = RIG
    report = evaluate_path(rig, "xyz", np.array(points))
    assert report.collisions == 0 and report.n_inserted == 0
    assert report.missed_holes == (0, 1, 2, 3)
