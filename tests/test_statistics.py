"""The study's statistics: against hand computations, pairing, degenerate data."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

from teleprim.errors import TeleprimError
from teleprim.evaluation.statistics import describe, paired_test, t_interval
from teleprim.evaluation.study import MEASURES, study_statistics, unit_means

#: Student t quantiles t_{0.975, df} from printed tables (e.g. NIST/SEMATECH e-Handbook 1.3.6.7.2).
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 9: 2.262}

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


# --- describe: a tiny table by hand -----------------------------------------------------------
def test_describe_matches_hand_computation():
    # 2, 4, 4, 5: mean 3.75, squared deviations 3.0625 + 0.0625 + 0.0625 + 1.5625 = 4.75
    d = describe([2.0, 4.0, 4.0, 5.0])
    sd = math.sqrt(4.75 / 3)
    assert d["n"] == 4 and d["status"] == "ok"
    assert d["mean"] == pytest.approx(3.75, abs=1e-12)
    assert d["sd"] == pytest.approx(sd, rel=1e-12)
    assert d["sem"] == pytest.approx(sd / 2, rel=1e-12)
    half = T975[3] * sd / 2  # the table's t, 3 decimals
    assert d["ci_low"] == pytest.approx(3.75 - half, abs=1e-3)
    assert d["ci_high"] == pytest.approx(3.75 + half, abs=1e-3)
    # and exactly with the quantile function
    exact = sps.t.ppf(0.975, 3) * sd / 2
    assert d["ci_high"] - d["mean"] == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("df", sorted(T975))
def test_t_interval_uses_the_t_quantile_not_the_normal(df):
    lo, hi = t_interval(0.0, 1.0, df + 1)
    assert (hi - lo) / 2 * math.sqrt(df + 1) == pytest.approx(T975[df], abs=6e-4)
    assert (hi - lo) / 2 * math.sqrt(df + 1) > 1.96


def test_describe_degenerate_inputs_are_reported_not_nan():
    one = describe([7.0])
    assert one["mean"] == 7.0 and one["sd"] is None and one["ci_low"] is None and one["status"] == "n too small"
    flat = describe([3.0, 3.0, 3.0])
    assert flat["sd"] == 0.0 and flat["ci_low"] == flat["ci_high"] == 3.0
    with pytest.raises(TeleprimError):
        describe([])
    with pytest.raises(TeleprimError, match="finite"):
        describe([1.0, float("nan")])


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=2, max_size=30), st.floats(0.1, 100), finite)
def test_describe_interval_contains_mean_and_is_affine(values, scale, shift):
    d = describe(values)
    assert d["ci_low"] <= d["mean"] <= d["ci_high"]
    assert all(math.isfinite(d[k]) for k in ("mean", "sd", "sem", "ci_low", "ci_high"))
    e = describe(np.asarray(values) * scale + shift)
    tol = 1e-9 * (1 + abs(shift) + scale * max(abs(v) for v in values))
    assert e["mean"] == pytest.approx(d["mean"] * scale + shift, abs=tol)
    assert e["sd"] == pytest.approx(d["sd"] * scale, abs=tol)
    assert e["ci_high"] - e["ci_low"] == pytest.approx((d["ci_high"] - d["ci_low"]) * scale, abs=4 * tol)


# --- paired tests ---------------------------------------------------------------------------
def test_paired_test_matches_hand_computation():
    a, b = [10.0, 12.0, 9.0, 14.0], [8.0, 11.0, 9.0, 10.0]
    # d = 2, 1, 0, 4: mean 1.75, squared deviations 0.0625 + 0.5625 + 3.0625 + 5.0625 = 8.75
    r = paired_test(a, b)
    sd = math.sqrt(8.75 / 3)
    t = 1.75 / (sd / 2)
    assert r["n"] == 4 and r["reported"] == "t"
    assert r["difference"]["mean"] == pytest.approx(1.75)
    assert r["difference"]["sd"] == pytest.approx(sd)
    assert r["t"]["statistic"] == pytest.approx(t, rel=1e-12)
    assert r["t"]["df"] == 3
    assert r["t"]["p"] == pytest.approx(2 * sps.t.sf(t, 3), rel=1e-10)
    # The mean difference's interval excludes 0 exactly when p < 0.05.
    assert (r["difference"]["ci_low"] > 0) == (r["t"]["p"] < 0.05)
    # Wilcoxon: the zero difference is dropped, |d| = 2, 1, 4 rank 2, 1, 3, all positive:
    # W- = 0, and P(W <= 0) = 1/8 of the 2^3 sign patterns, two-sided 0.25.
    w = r["wilcoxon"]
    assert w["n_zero"] == 1 and w["n_nonzero"] == 3 and w["method"] == "exact"
    assert w["statistic"] == 0.0 and w["p"] == pytest.approx(0.25)


def test_wilcoxon_exact_without_zeros_by_hand():
    d = np.array([1.5, -0.5, 2.0, 3.0, 2.5])
    # |d| ranks: 0.5 -> 1 (negative), others positive: W- = 1; sign patterns with W <= 1:
    # {} and {1}: 2 of 32, two-sided 4/32.
    r = paired_test(d, np.zeros(5))
    assert r["wilcoxon"]["statistic"] == 1.0
    assert r["wilcoxon"]["p"] == pytest.approx(4 / 32)


def test_wilcoxon_with_ties_uses_the_normal_approximation():
    r = paired_test([1.0, 1.0, 2.0, 3.0, 3.0, -1.0], np.zeros(6))
    w = r["wilcoxon"]
    assert w["method"] == "approx" and 0 < w["p"] < 1
    assert "ties" in w["status"]


def test_degenerate_pairs_are_reported_not_nan():
    same = paired_test([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert same["t"]["p"] is None and same["t"]["status"] == "all differences zero"
    assert same["wilcoxon"]["p"] is None and same["wilcoxon"]["status"] == "all differences zero"
    const = paired_test([2.0, 3.0, 4.0], [1.0, 2.0, 3.0])
    assert const["t"]["statistic"] is None and const["t"]["status"] == "constant differences"
    assert const["difference"]["mean"] == pytest.approx(1.0)
    one = paired_test([2.0], [1.0])
    assert one["t"]["status"] == "n too small" and one["wilcoxon"]["status"] == "n too small"
    assert one["difference"]["sd"] is None
    with pytest.raises(TeleprimError, match="pair"):
        paired_test([1.0, 2.0], [1.0])


def test_breaking_the_pairing_changes_the_result():
    # Units differ a lot from each other; within a unit, a is b + 1 with small noise.
    rng = np.random.default_rng(0)
    b = rng.normal(0, 10, 8)
    a = b + 1 + rng.normal(0, 0.2, 8)
    paired = paired_test(a, b)
    assert paired["t"]["p"] < 1e-4
    shuffled = paired_test(a, np.roll(b, 3))  # b's units moved: pairs broken
    assert shuffled["t"]["p"] > 0.05
    assert shuffled["difference"]["sd"] > 10 * paired["difference"]["sd"]
    # The unpaired test on the same numbers does not see the difference either.
    assert sps.ttest_ind(a, b).pvalue > 0.05


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite), min_size=2, max_size=20), st.randoms(use_true_random=False))
def test_permuting_whole_pairs_changes_nothing_and_swapping_flips_the_sign(pairs, rnd):
    a, b = (np.array(v) for v in zip(*pairs, strict=True))
    r = paired_test(a, b)
    order = list(range(len(pairs)))
    rnd.shuffle(order)
    p = paired_test(a[order], b[order])
    for key in ("t", "wilcoxon"):
        assert p[key]["status"] == r[key]["status"]
        if r[key]["p"] is not None:
            assert p[key]["p"] == pytest.approx(r[key]["p"], rel=1e-6, abs=1e-12)
    assert p["difference"]["mean"] == pytest.approx(r["difference"]["mean"], rel=1e-9, abs=1e-6)
    s = paired_test(b, a)
    if r["t"]["statistic"] is not None:
        assert s["t"]["statistic"] == pytest.approx(-r["t"]["statistic"], rel=1e-9)
        assert s["t"]["p"] == pytest.approx(r["t"]["p"], rel=1e-9)
    for res in (r, p, s):  # never NaN or infinity
        for part in (res["t"], res["wilcoxon"], res["difference"]):
            for v in part.values():
                assert not (isinstance(v, float) and not math.isfinite(v))


# --- the study's units ----------------------------------------------------------------------
def _rows(values: dict[tuple[int, int, str], float]) -> list[dict]:
    """Trial rows of a study over data sets: {(dataset, subject, mode): execution time}."""
    rows = []
    for (d, k, mode), v in values.items():
        for j in range(2):  # two trials: v - 1 and v + 1, mean v
            rows.append({"dataset": d, "subject": k, "trial": j, "mode": mode, "execution_time": v + (2 * j - 1),
                         "collisions": d + j, "missed_holes": 0})
    return rows


def test_units_average_trials_and_subjects_and_pair_by_unit():
    modes = ("human-only", "agent-sync")
    values = {(d, k, m): 10.0 + d + 2 * k + (3.0 if m == "human-only" else 0.0) + (0.1 * d if m == "agent-sync" else 0)
              for d in range(3) for k in range(2) for m in modes}
    rows = _rows(values)
    units, means = unit_means(rows, modes, "dataset")
    assert units == [0, 1, 2]
    # Data set d: subjects 10 + d and 12 + d (+ offsets), trials around them.
    assert means["human-only"]["execution_time"].tolist() == pytest.approx([14.0, 15.0, 16.0])
    assert means["agent-sync"]["execution_time"].tolist() == pytest.approx([11.0, 12.1, 13.2])
    assert means["human-only"]["collisions"].tolist() == pytest.approx([0.5, 1.5, 2.5])
    st_ = study_statistics(rows, modes, "dataset")
    assert st_["n_units"] == 3 and st_["unit"] == "dataset"
    pair = st_["pairs"]["human-only vs agent-sync"]["execution_time"]
    assert pair["difference"]["mean"] == pytest.approx(np.mean([3.0, 2.9, 2.8]))
    assert pair["t"]["df"] == 2
    assert st_["ordering"]["execution_time"]["by_mean"] == ["agent-sync", "human-only"]
    assert st_["ordering"]["execution_time"]["lowest_in_units"] == {"human-only": 0, "agent-sync": 3}
    assert st_["ordering"]["collisions"]["lowest_in_units"] == {"human-only": 3, "agent-sync": 3}  # ties
    by_subject = study_statistics(rows, modes, "subject")
    assert by_subject["n_units"] == 6  # subject k of data set d is its own person
    assert set(st_["modes"]["agent-sync"]) == set(MEASURES)


def test_a_unit_missing_a_mode_is_refused():
    rows = _rows({(0, 0, "human-only"): 1.0, (0, 0, "agent-sync"): 2.0, (1, 0, "human-only"): 3.0})
    with pytest.raises(TeleprimError, match="agent-sync"):
        study_statistics(rows, ("human-only", "agent-sync"), "dataset")
    with pytest.raises(TeleprimError, match="unit"):
        unit_means(rows, ("human-only",), "trial")
