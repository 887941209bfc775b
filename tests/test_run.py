"""One run end to end on the smoke scenario: the run-folder contract and determinism."""

import json

import numpy as np
import pandas as pd
import pytest

from isac_sim.run import run_scenario, stage_rng
from isac_sim.scenario import load_scenario
from isac_sim.trajio import read_trajectory


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    scn = load_scenario("scenes/smoke.yaml", [f"output.dir={d}", f"output.cache_dir={d / 'cache'}"])
    a = run_scenario(scn, out=d / "a", progress=False, log=lambda *a: None)
    b = run_scenario(scn, out=d / "b", progress=False, log=lambda *a: None)
    return scn, a, b


def test_run_folder_contract(two_runs):
    scn, a, _ = two_runs
    d = a.run_dir
    for f in ("scenario.yaml", "ground_truth.kitti", "ground_truth.tum", "radio.kitti",
              "radio.tum", "radio_measurements.parquet", "metrics.json", "timings.json",
              "report.md", "plots/map.png", "plots/error_cdf.png", "plots/error_vs_time.png"):
        assert (d / f).is_file(), f
    m = json.loads((d / "metrics.json").read_text())
    for key in ("ate_rmse_m", "p50_m", "p90_m", "p95_m", "max_m", "t_rel_pct",
                "r_rel_deg_per_100m", "availability", "crlb_rmse_m"):
        assert key in m["radio"], key
    assert m["radio"]["availability"] > 0.5
    assert 0 < m["radio"]["ate_rmse_m"] < 5.0
    df = pd.read_parquet(d / "radio_measurements.parquet")
    gt = read_trajectory(d / "ground_truth.tum")
    assert len(df) == len(gt) * len(scn.radio.base_stations)  # radio at the GT rate here
    assert set(df.bs) == {b.name for b in scn.radio.base_stations}
    # the KITTI ground truth re-reads into the same poses as the TUM one
    gk = read_trajectory(d / "ground_truth.kitti", rate_hz=scn.trajectory.rate_hz)
    np.testing.assert_allclose(gk.T_world_body, gt.T_world_body, atol=1e-9)
    # the errors in metrics.json are those of the trajectory files
    est = read_trajectory(d / "radio.tum")
    gi = gt.interpolate(est.t_s)
    e = np.linalg.norm(est.pos_m - gi.pos_m, axis=1)
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(m["radio"]["ate_rmse_m"], rel=1e-6)


def test_same_scenario_and_seed_give_identical_metrics(two_runs):
    _, a, b = two_runs
    assert (a.run_dir / "metrics.json").read_bytes() == (b.run_dir / "metrics.json").read_bytes()
    tb = json.loads((b.run_dir / "timings.json").read_text())
    assert tb["trace_cache_hit"]  # the second run re-used the trace


def test_stage_generators_are_independent():
    a = stage_rng(7, "radio").standard_normal(3)
    assert np.array_equal(a, stage_rng(7, "radio").standard_normal(3))
    assert not np.array_equal(a, stage_rng(7, "trajectory").standard_normal(3))
    assert not np.array_equal(a, stage_rng(8, "radio").standard_normal(3))
