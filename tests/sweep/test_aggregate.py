"""Sweep statistics against independent truth: t tables, a hand-written bootstrap, coverage,
and position errors of hand-made trajectory files."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.geometry import Trajectory, pose_from_xyz_yaw, write_trajectory
from isac_sim.sweep.aggregate import (aggregate, bootstrap_interval, log_mean_interval,
                                      markdown_tables, mean_interval, metric_support,
                                      run_errors, select_metrics, t_interval)
from isac_sim.sweep.summary import flatten


def test_t_interval_matches_the_t_table():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    lo, hi = t_interval(x, 0.95)
    # t_{0.975, 4} = 2.776445105 (any t table); s = sqrt(2.5)
    half = 2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5)
    assert lo == pytest.approx(3 - half, rel=1e-12)
    assert hi == pytest.approx(3 + half, rel=1e-12)
    lo, hi = t_interval(x, 0.90)  # t_{0.95, 4} = 2.131847
    assert hi - 3 == pytest.approx(2.1318467863266495 * math.sqrt(0.5), rel=1e-9)
    assert all(math.isnan(v) for v in t_interval(np.array([1.0])))


def test_t_interval_covers_the_true_mean_95_percent_of_the_time():
    rng = np.random.default_rng(11)
    hits = 0
    trials = 4000
    for _ in range(trials):
        lo, hi = t_interval(rng.normal(7.0, 3.0, size=4), 0.95)
        hits += lo <= 7.0 <= hi
    # binomial sd at p = 0.95 is 0.0034: 4 sd either side
    assert abs(hits / trials - 0.95) < 0.014


def test_bootstrap_interval_matches_a_plain_resampling_implementation():
    rng = np.random.default_rng(3)
    x = rng.lognormal(0.0, 0.7, size=15)
    lo, hi = bootstrap_interval(x, np.median, 0.9, 20000, np.random.default_rng(0))
    # second implementation: resample with replacement, percentiles of the medians
    idx = np.random.default_rng(1).integers(0, len(x), size=(20000, len(x)))
    meds = np.median(x[idx], axis=1)
    want_lo, want_hi = np.percentile(meds, [5, 95])
    spread = np.std(meds)
    assert lo == pytest.approx(want_lo, abs=0.1 * spread)
    assert hi == pytest.approx(want_hi, abs=0.1 * spread)
    assert bootstrap_interval(np.array([2.0, 2.0, 2.0]), np.median, 0.95, 100,
                              np.random.default_rng(0)) == (2.0, 2.0)
    assert all(math.isnan(v) for v in bootstrap_interval(np.array([1.0]), np.median, 0.95, 100,
                                                         np.random.default_rng(0)))


def _summary(rng, points=3, seeds=5):
    rows = []
    for p in range(points):
        for s in range(seeds):
            rows.append(dict(point=p, **{"radio.bandwidth_hz": 1e8 * (p + 1)}, seed=s,
                             run_id=f"r{p}-{s}", status="ok", error=None,
                             **{"radio.ate_rmse_m": rng.gamma(2.0, 0.1 * (p + 1)),
                                "exec.wall_s": 1.0}))
    df = pd.DataFrame(rows)
    df.loc[1, ["status", "radio.ate_rmse_m"]] = ["failed", np.nan]
    df.loc[2, "status"] = "pending"  # a value left in a pending row must not count
    return df


def test_aggregate_per_point_against_pandas():
    df = _summary(np.random.default_rng(5))
    agg = aggregate(df, ["radio.bandwidth_hz"], ["radio.ate_rmse_m"], n_resamples=500)
    ok = df[df["status"] == "ok"].groupby("point")["radio.ate_rmse_m"]
    a = agg.set_index("point")
    np.testing.assert_allclose(a["mean"], ok.mean(), rtol=1e-12)
    np.testing.assert_allclose(a["median"], ok.median(), rtol=1e-12)
    np.testing.assert_allclose(a["p90"], ok.quantile(0.9), rtol=1e-12)
    np.testing.assert_allclose(a["std"], ok.std(), rtol=1e-12)
    assert list(a["n"]) == [3, 5, 5] and list(a["n_failed"]) == [1, 0, 0]
    for s in ("mean", "median", "p90"):
        assert (a[f"{s}_lo"] <= a[s] + 1e-12).all() and (a[s] <= a[f"{s}_hi"] + 1e-12).all()
    # reproducible: seeded per grid point
    again = aggregate(df, ["radio.bandwidth_hz"], ["radio.ate_rmse_m"], n_resamples=500)
    pd.testing.assert_frame_equal(agg, again)
    md = markdown_tables(agg, ["radio.bandwidth_hz"], 0.95)
    assert md.count("\n| 1e+08 |") == 1 and "(1 failed)" in md


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.001, 100.0), min_size=2, max_size=12))
def test_intervals_contain_the_estimate(values):
    x = np.array(values)
    lo, hi = t_interval(x)
    assert lo <= x.mean() + 1e-9 and x.mean() <= hi + 1e-9
    blo, bhi = bootstrap_interval(x, np.median, 0.95, 200, np.random.default_rng(0))
    assert x.min() - 1e-12 <= blo <= bhi <= x.max() + 1e-12


def test_select_metrics_keeps_the_users_order():
    cols = ["radio.ate_rmse_m", "radio.p90_m", "fused.ate_rmse_m", "fused.p90_m"]
    assert select_metrics(cols, ["*.p90_m", "radio.ate_rmse_m"]) == [
        "radio.p90_m", "fused.p90_m", "radio.ate_rmse_m"]
    assert select_metrics(cols, []) == cols


def test_flatten_nested_metric_blocks():
    m = {"radio": {"ate_rmse_m": 1.5, "t_rel_pct": None}, "fused": {"nees": {"mean": 2.0}},
         "tags": [1, 2]}
    assert flatten(m) == {"radio.ate_rmse_m": 1.5, "radio.t_rel_pct": None,
                          "fused.nees.mean": 2.0, "tags": "[1, 2]"}


def test_run_errors_from_trajectory_files(tmp_path):
    t = np.arange(20) / 10.0
    gt_p = np.column_stack([3.0 * t, np.zeros_like(t), np.full_like(t, 1.5)])
    gt = Trajectory(t, pose_from_xyz_yaw(gt_p, np.zeros_like(t)))
    off = np.linspace(0.1, 2.0, 20)
    est_T = pose_from_xyz_yaw(gt_p + np.column_stack([off * 0.6, off * 0.8, 0 * off]),
                              np.zeros_like(t))
    est_T[[3, 7]] = np.nan  # missing epochs are not errors
    write_trajectory(tmp_path, "ground_truth", gt)
    write_trajectory(tmp_path, "radio", Trajectory(t, est_T))
    out = run_errors(tmp_path)
    keep = np.ones(20, bool)
    keep[[3, 7]] = False
    t_s, e = out["radio"]
    np.testing.assert_allclose(t_s, t[keep])
    np.testing.assert_allclose(e, off[keep], rtol=1e-9)
    assert set(out) == {"radio"}


def test_metric_support_from_the_name():
    for m in ("radio.ate_rmse_m", "fused.p90_m", "vo.t_rel_pct", "vo.r_rel_deg_per_100m",
              "fused.nees_pos_mean", "smoothed.nis_mean", "conditions.los.fused.p50_m",
              "fused.resets", "radio.crlb_rmse_m"):
        assert metric_support(m) == "positive", m
    for m in ("radio.availability", "radio.los_share", "conditions.nlos_only.share",
              "fused.gate_false_rejection_rate", "fused.nees_pos_inside95",
              "gating.all.precision", "gating.toa.recall"):
        assert metric_support(m) == "unit", m
    assert metric_support("fused.scale_final") == "real"


def test_log_interval_of_a_lognormal_mean_is_positive_and_covers_at_the_nominal_rate():
    """Known lognormal: true mean exp(mu + sigma^2 / 2). Over many 4-seed samples the interval
    is always positive and covers the true mean close to 95 % of the time (the modified Cox
    interval is near nominal, not exact: Olsson 2005 reports 93-95 % at small n)."""
    rng = np.random.default_rng(7)
    mu, sigma = np.log(20.0), 0.8
    true_mean = math.exp(mu + sigma ** 2 / 2)
    trials, hits, t_neg = 4000, 0, 0
    for _ in range(trials):
        x = rng.lognormal(mu, sigma, size=4)
        lo, hi = log_mean_interval(x, 0.95)
        assert 0.0 < lo < hi
        hits += lo <= true_mean <= hi
        t_neg += t_interval(x, 0.95)[0] < 0
    assert 0.92 <= hits / trials <= 0.97, hits / trials
    assert t_neg > 0.05 * trials          # what it replaces: the t interval goes negative


def test_log_interval_matches_the_closed_form():
    x = np.array([1.0, math.e, math.e ** 2])        # y = 0, 1, 2: ybar 1, s^2 1
    half = 4.302652729749464 * math.sqrt(1 / 3 + 1 / 4)   # t_{0.975, 2}
    lo, hi = log_mean_interval(x, 0.95)
    assert lo == pytest.approx(math.exp(1.5 - half), rel=1e-12)
    assert hi == pytest.approx(math.exp(1.5 + half), rel=1e-12)


def test_mean_interval_respects_the_support():
    rng = np.random.default_rng(0)
    p90 = np.array([2.0, 4.0, 9.0, 180.0])          # a skewed 4-seed p90 [m]
    assert t_interval(p90)[0] < 0                     # the complaint
    lo, hi, how = mean_interval(p90, "positive", 0.95, 2000, rng)
    assert how == "log-t (Cox)" and 0 < lo < p90.mean() < hi
    # a zero: log undefined, the bootstrap of the mean stays within the values
    lo, hi, how = mean_interval(np.array([0.0, 1.0, 3.0]), "positive", 0.95, 2000, rng)
    assert how == "bootstrap" and 0.0 <= lo <= hi <= 3.0
    # shares stay in [0, 1]
    lo, hi, how = mean_interval(np.array([0.05, 1.0, 1.0]), "unit", 0.95, 2000, rng)
    assert how.startswith("t, clipped") and 0.0 <= lo and hi == 1.0
    assert t_interval(np.array([0.05, 1.0, 1.0]))[1] > 1.0
    # real metrics keep the t interval; equal values give a point; out-of-support falls back
    x = np.array([-1.0, 0.5, 2.0])
    assert mean_interval(x, "real", 0.95, 100, rng)[:2] == t_interval(x)
    assert mean_interval(x, "positive", 0.95, 100, rng)[2] == "t"
    assert mean_interval(np.array([1.0, 1.0]), "unit", 0.95, 100, rng) == \
        (1.0, 1.0, "none (all values equal)")


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.001, 1e4), min_size=2, max_size=12))
def test_positive_intervals_are_positive_and_contain_the_mean(values):
    x = np.array(values)
    lo, hi, _ = mean_interval(x, "positive", 0.95, 200, np.random.default_rng(0))
    assert 0.0 <= lo <= x.mean() * (1 + 1e-12) and x.mean() <= hi * (1 + 1e-12)


def test_aggregate_intervals_respect_each_metrics_support():
    rng = np.random.default_rng(2)
    rows = [dict(point=p, seed=s, run_id=f"r{p}{s}", status="ok", error=None,
                 **{"radio.p90_m": rng.lognormal(0.0, 1.5), "radio.availability":
                    rng.choice([0.2, 1.0]), "fused.scale_final": rng.normal(1.0, 0.1)})
            for p in range(4) for s in range(4)]
    df = pd.DataFrame(rows)
    metrics = ["radio.p90_m", "radio.availability", "fused.scale_final"]
    agg = aggregate(df, [], metrics, n_resamples=300).set_index(["metric", "point"])
    p90 = agg.loc["radio.p90_m"]
    assert (p90["mean_lo"] > 0).all() and set(p90["mean_ci"]) <= {"log-t (Cox)", "bootstrap"}
    av = agg.loc["radio.availability"]
    assert ((av["mean_lo"] >= 0) & (av["mean_hi"] <= 1)).all()
    sc = agg.loc["fused.scale_final"]
    for p, g in df.groupby("point"):
        assert (sc.loc[p, "mean_lo"], sc.loc[p, "mean_hi"]) == t_interval(g["fused.scale_final"])
    # the median's and the p90's bootstrap draws do not depend on the mean's method
    alone = aggregate(df, [], ["radio.p90_m"], n_resamples=300).set_index("point")
    np.testing.assert_array_equal(alone["median_lo"], p90["median_lo"])
    md = markdown_tables(agg.reset_index(), [], 0.95)
    assert "Interval of the mean: " in md
