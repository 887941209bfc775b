"""Sweep statistics against independent truth: t tables, a hand-written bootstrap, coverage,
and position errors of hand-made trajectory files."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.sweep.aggregate import (aggregate, bootstrap_interval, markdown_tables,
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
    from isac_sim.poses import Trajectory, pose_from_xyz_yaw
    from isac_sim.trajio import write_trajectory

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
