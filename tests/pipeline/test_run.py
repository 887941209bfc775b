"""One run end to end on the smoke scenario: the run-folder contract (radio, VO and fusion
blocks and files), each stage done once, and determinism."""

import json

import numpy as np
import pandas as pd
import pytest

from isac_sim.geometry import read_trajectory
from isac_sim.metrics import METRIC_KEYS
from isac_sim.pipeline import build_context, known_height, run_scenario, stage_rng
from isac_sim.scenario import load_scenario


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    # every epoch of this street has one LOS link, which integrity monitoring cannot vouch for
    # (no fix at all): radio-only is scored here as the plain least-squares positioning
    scn = load_scenario("scenes/smoke.yaml", [f"output.dir={d}", f"output.cache_dir={d / 'cache'}",
                                              "positioning.integrity=false", "comms={}"])
    lines: list[str] = []
    a = run_scenario(scn, out=d / "a", progress=False, log=lambda *x: lines.append(" ".join(x)))
    b = run_scenario(scn, out=d / "b", progress=False, log=lambda *a: None)
    return scn, a, b, lines


def test_run_folder_contract(two_runs):
    scn, a, _, _ = two_runs
    d = a.run_dir
    for f in ("scenario.yaml", "ground_truth.kitti", "ground_truth.tum",
              "radio_measurements.parquet", "metrics.json", "timings.json",
              "report.md", "plots/map.png", "plots/error_cdf.png", "plots/error_vs_time.png",
              "plots/error_cdf_hv.png"):
        assert (d / f).is_file(), f
    m = json.loads((d / "metrics.json").read_text())
    assert (d / "radio.kitti").is_file() and (d / "radio.tum").is_file()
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
    _, a, b, _ = two_runs
    for f in ("metrics.json", "radio_measurements.parquet", "gate_log.parquet", "fused.tum",
              "vo.kitti", "comms.parquet"):
        assert (a.run_dir / f).read_bytes() == (b.run_dir / f).read_bytes(), f
    tb = json.loads((b.run_dir / "timings.json").read_text())
    # the second run re-used the trace, the frames and the VO result
    assert tb["trace_cache_hit"] and tb["frames_cache_hit"] and tb["vo_cache_hit"]


def test_vo_and_fusion_blocks_and_files(two_runs):
    scn, a, _, _ = two_runs
    d = a.run_dir
    m = json.loads((d / "metrics.json").read_text())
    assert {"radio", "vo", "vo_sim3", "fused", "smoothed", "gating", "conditions"} <= set(m)
    for name in ("vo", "vo_sim3", "fused", "smoothed"):
        assert set(METRIC_KEYS) <= set(m[name]), name
    assert m["vo"]["method"] == scn.vo.method == "geometric_mono"
    assert m["fused"]["mode"] == "tight" and m["fused"]["vo_source"] == "geometric_mono"
    # the road height pins z (height aiding): the position NEES is the horizontal one, 2 dof
    assert m["fused"]["nees_pos_expected"] == m["fused"]["nees_pos_dof"] == 2
    assert m["fused"]["resets"] >= 0
    # fused beats VO on this LOS-dominated street and stays within 20 % of the plain
    # least-squares radio fixes, which integrity would not vouch for (measured 0.186 m against
    # 0.163 m, VO 0.69 m: the link test adds the NLOS part of each link's noise, q sigma_b^2,
    # docs/fusion.md)
    assert m["fused"]["p90_m"] < m["vo"]["p90_m"]
    assert m["fused"]["p90_m"] <= 1.2 * m["radio"]["p90_m"]
    for stem in ("vo", "fused", "smoothed"):
        assert (d / f"{stem}.kitti").is_file() and (d / f"{stem}.tum").is_file(), stem
    # the fused file holds the poses metrics.json scored
    gt = read_trajectory(d / "ground_truth.tum")
    est = read_trajectory(d / "fused.tum")
    e = np.linalg.norm(est.pos_m - gt.interpolate(est.t_s).pos_m, axis=1)
    assert np.percentile(e, 90) == pytest.approx(m["fused"]["p90_m"], rel=1e-6)
    g = pd.read_parquet(d / "gate_log.parquet")
    assert len(g) > 0 and set(g.kind) >= {"toa", "aoa"}
    labelled = g[g.los.notna()]
    assert m["gating"]["all"]["measurements"] == len(labelled)
    # every gate row names a link that was measured at its epoch
    df = pd.read_parquet(d / "radio_measurements.parquet")
    valid = set(zip(df.epoch[df.valid], df.bs[df.valid]))
    radio_rows = g[g.bs != "height"]
    assert set(zip(radio_rows.epoch, radio_rows.bs)) <= valid
    report = (d / "report.md").read_text()
    assert "## Fused vs VO-only vs radio-only" in report and "## Camera" in report
    # 3GPP reporting: which targets each estimate meets, from its horizontal/vertical percentiles
    assert "## 3GPP-style accuracy" in report and "- `fused` meets" in report
    t = m["targets_3gpp"]["fused"]
    assert t["Rel-17 commercial"] == (m["fused"]["p90_h_m"] <= 1.0 and m["fused"]["p90_v_m"] <= 3.0)
    assert "Acceptance" not in report
    assert (d / "plots" / "camera_preview.png").is_file() and (d / "plots" / "consistency.png").is_file()


def test_each_stage_runs_once(two_runs):
    _, a, _, lines = two_runs
    t = json.loads((a.run_dir / "timings.json").read_text())
    assert not t["trace_cache_hit"] and not t["frames_cache_hit"] and not t["vo_cache_hit"]
    assert t["solver_calls"] >= 1
    # one render (the VO's frames serve the preview), one trace, one VO estimate
    assert sum("camera: rendering" in x for x in lines) == 1
    assert sum(x.startswith("ray tracing:") for x in lines) == 1
    for k in ("world_s", "trajectory_s", "trace_s", "radio_s", "render_s", "vo_s", "fusion_s",
              "write_s", "total_s"):
        assert k in t, k


def test_report_without_plots_has_the_tables(tmp_path):
    scn = load_scenario("scenes/smoke.yaml", [f"output.dir={tmp_path}", "output.plots=false",
                                              f"output.cache_dir={tmp_path / 'cache'}",
                                              "vo.method=file", "vo.path=/nonexistent.tum"])
    with pytest.raises(Exception, match="vo.path"):
        run_scenario(scn, out=tmp_path / "r", progress=False, log=lambda *a: None)
    assert not (tmp_path / "r").exists()   # bad input: nothing written
    scn = load_scenario("scenes/smoke.yaml", [f"output.dir={tmp_path}", "output.plots=false",
                                              f"output.cache_dir={tmp_path / 'cache'}",
                                              "camera=null", "vo=null"])
    r = run_scenario(scn, out=tmp_path / "r", progress=False, log=lambda *a: None)
    report = (r.run_dir / "report.md").read_text()
    assert "## Metrics" in report and "| radio" in report and "![" not in report
    assert not (r.run_dir / "plots").exists()
    t = json.loads((r.run_dir / "timings.json").read_text())
    assert "render_s" not in t    # no camera stage without a camera


def test_known_height_is_the_road_plus_the_antenna(tmp_path):
    scn = load_scenario("scenes/smoke.yaml", [f"output.cache_dir={tmp_path}",
                                              "positioning.solve_height=false"])
    ctx = build_context(scn, progress=False, log=lambda *a: None)
    # the procedural road is flat at z = 0 and the antenna height_m above it
    assert ctx.known_z == pytest.approx(scn.trajectory.height_m)
    assert known_height(scn, ctx.world, ctx.gt) == ctx.known_z
    np.testing.assert_allclose(ctx.gt.pos_m[:, 2], scn.trajectory.height_m)
    assert ctx.ue.t_s[1] - ctx.ue.t_s[0] == pytest.approx(1 / scn.radio.rate_hz)


def test_stage_generators_are_independent():
    a = stage_rng(7, "radio").standard_normal(3)
    assert np.array_equal(a, stage_rng(7, "radio").standard_normal(3))
    assert not np.array_equal(a, stage_rng(7, "trajectory").standard_normal(3))
    assert not np.array_equal(a, stage_rng(8, "radio").standard_normal(3))


def test_a_registered_measurement_model_is_chosen_from_the_scenario(tmp_path):
    """A user's model, registered by name, runs from YAML; one that wraps the geometric model
    gives the geometric model's numbers. An unknown name fails before anything is traced."""
    from isac_sim.radio import measurement_model as mm
    from isac_sim.radio.geometric import GeometricModel

    calls = []

    class Wrapped(GeometricModel):
        def __call__(self, table, rng):
            calls.append(len(table.paths))
            return super().__call__(table, rng)

    saved = dict(mm._REGISTRY)
    mm.register_measurement_model("geometric-wrapped")(Wrapped)
    try:
        base = [f"output.dir={tmp_path}", f"output.cache_dir={tmp_path / 'cache'}",
                "camera=null", "vo=null", "output.plots=false"]
        quiet = dict(progress=False, log=lambda *a: None)
        ref = run_scenario(load_scenario("scenes/smoke.yaml", base), out=tmp_path / "ref", **quiet)
        got = run_scenario(load_scenario("scenes/smoke.yaml", base + [
            "radio.measurement.model=geometric-wrapped"]), out=tmp_path / "got", **quiet)
        assert len(calls) == 1 and calls[0] > 0
        assert got.metrics["radio"] == ref.metrics["radio"]
        with pytest.raises(Exception, match="radio.measurement.model"):
            run_scenario(load_scenario("scenes/smoke.yaml", base + [
                "radio.measurement.model=nonesuch"]), out=tmp_path / "bad", **quiet)
        t = json.loads((tmp_path / "got" / "timings.json").read_text())
        assert t["trace_cache_hit"]          # the wrapped model re-used the geometric run's trace
        assert not (tmp_path / "bad").exists()
    finally:
        mm._REGISTRY.clear()
        mm._REGISTRY.update(saved)


def test_comms_block_files_and_no_strategy_beats_the_sweep(two_runs):
    """In the city every position-aided choice is one of the swept beams: its (wideband) SNR is
    never above the exhaustive sweep's (its rate can be, on a frequency-selective channel: the
    sweep maximises the received power); the block, table and report section are there."""
    scn, a, _, lines = two_runs
    d = a.run_dir
    m = json.loads((d / "metrics.json").read_text())["comms"]
    assert m["strategies"] == ["exhaustive", "fused", "radio"]
    for name in m["strategies"]:
        for key in ("mean_se_bps_hz", "outage", "training_overhead", "mean_nr_se_bps_hz",
                    "mean_effective_se_bps_hz", "median_snr_db", "beam_agreement"):
            assert key in m[name], (name, key)
        assert 0 <= m[name]["outage"] <= 1 and 0 <= m[name]["training_overhead"] < 1
    t = pd.read_parquet(d / "comms.parquet")
    E = len(read_trajectory(d / "ground_truth.tum"))
    assert len(t) == 3 * E
    ex = t[t.strategy == "exhaustive"].set_index("epoch")
    for name in ("fused", "radio"):
        s = t[t.strategy == name].set_index("epoch")
        assert (s.snr_db <= ex.snr_db.loc[s.index] + 1e-9).all(), name
        # the same beam as the sweep gives exactly the sweep's link
        same = s.same_as_exhaustive.to_numpy()
        np.testing.assert_array_equal(s.snr_db[same], ex.snr_db.loc[s.index][same])
    # the full sweep costs the codebook's share of the air time
    assert m["exhaustive"]["training_overhead"] == pytest.approx(
        max(m["full_sweep_overhead"].values()))
    assert m["exhaustive"]["mean_beams_swept"] == max(m["codebook_size"].values())
    # position-aided strategies sweep fewer beams; on this LOS street the fused one is close
    assert m["fused"]["mean_beams_swept"] < m["exhaustive"]["mean_beams_swept"]
    assert m["fused"]["beam_agreement"] > 0.5
    assert m["fused"]["pos_err_p50_m"] < 2.0
    rep = (d / "report.md").read_text()
    assert "## Communication" in rep and (d / "plots" / "comms_rate_cdf.png").is_file()
    assert (d / "plots" / "comms_rate_vs_error.png").is_file()
    assert any(line.startswith("comms: exhaustive") for line in lines)
