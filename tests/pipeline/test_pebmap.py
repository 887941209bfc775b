"""PEB map on the tiny smoke city (real Sionna trace), and the signal model end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from isac_sim.radio import crlb, models
from isac_sim.radio.measure import noise_power_dbm
from isac_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def pmap(tmp_path_factory):
    from isac_sim.pipeline.pebmap import peb_map

    d = tmp_path_factory.mktemp("pm")
    scn = load_scenario(ROOT / "scenes" / "smoke.yaml",
                        [f"output.dir={d / 'runs'}", "radio.measurement.model=signal"])
    summary = peb_map(scn, out=d / "map", spacing_m=6.0, progress=False, log=lambda *a: None)
    return scn, d / "map", summary


def test_outputs_and_summary(pmap):
    scn, out, summary = pmap
    for f in ("peb_map.png", "peb_map.csv", "peb_map.parquet", "summary.json"):
        assert (out / f).is_file()
    tab = pd.read_parquet(out / "peb_map.parquet")
    assert len(tab) == summary["num_points"] > 50
    assert json.loads((out / "summary.json").read_text())["num_points"] == len(tab)
    # every point is on a street, at the drive's antenna height
    assert np.allclose(tab.z_m, 1.5)
    fin = np.isfinite(tab.peb_m)
    assert summary["coverage"] == pytest.approx(fin.mean())
    assert fin.mean() > 0.8
    # hardware floors only add: the bound alone is never larger
    assert np.all(tab.peb_crlb_only_m[fin] <= tab.peb_m[fin] * (1 + 1e-9))


def test_bound_matches_an_independent_assembly_at_los_points(pmap):
    # Recompute the PEB from geometry alone where every link is LOS: delay std from the
    # flat-grid formula (toa_std_s), angles from the positions (not the traced angles), SNR
    # from the traced LOS power in dB, and compare with the map.
    scn, out, _ = pmap
    from isac_sim.geometry import Trajectory, pose_from_xyz_yaw
    from isac_sim.radio.signal.model import detection_threshold
    from isac_sim.radio.signal.grid import pilot_grid
    from isac_sim.radio.trace import trace
    from isac_sim.world import build_world

    tab = pd.read_parquet(out / "peb_map.parquet")
    r = scn.radio
    world = build_world(scn.scene, seed=scn.seed, cache_dir=Path(scn.output.dir) / ".cache")
    pts = tab[["x_m", "y_m", "z_m"]].to_numpy()
    ue = Trajectory(np.arange(len(pts), dtype=float), pose_from_xyz_yaw(pts, np.zeros(len(pts))))
    paths, stats = trace(world, r, ue, cache_dir=Path(scn.output.dir) / ".cache", progress=False)
    assert stats["cache_hit"]                          # the map's one batched trace
    df = paths.paths
    E, B = len(pts), len(r.base_stations)
    n0 = noise_power_dbm(r.bandwidth_hz, r.noise_figure_db, r.temperature_k)
    snr = np.full((E, B), np.nan)
    los = df[df.los]
    snr[los.epoch, los.bs] = 10 ** ((r.tx_power_dbm + los.power_db - n0) / 10) \
        * r.num_subcarriers * 64
    gamma = detection_threshold(r, pilot_grid(r))
    first_is_los = df.groupby(["epoch", "bs"]).head(1)
    all_los = np.zeros((E, B), bool)
    all_los[first_is_los.epoch, first_is_los.bs] = first_is_los.los.to_numpy()
    valid = all_los & (snr >= gamma)
    sel = valid.all(axis=1)
    assert sel.sum() > 10
    std_toa = crlb.toa_std_s(snr, r.bandwidth_hz, num_subcarriers=r.num_subcarriers)
    th, ph = models.aoa_local(pts[:, None, :], paths.bs_pos_m[None], paths.bs_rot[None])
    cov = crlb.upa_angle_cov(th, ph, 8, 8, 0.5, snr / 64)
    peb = crlb.peb_m(pts[sel], paths.bs_pos_m, paths.bs_rot, std_toa[sel], cov[sel],
                     valid[sel], use=("toa", "aoa"))
    assert np.allclose(tab.peb_crlb_only_m.to_numpy()[sel], peb, rtol=2e-3)


def test_cli_peb_map_and_bad_spacing(tmp_path):
    def cli(*a):
        return subprocess.run([sys.executable, "-m", "isac_sim.cli", *a], capture_output=True,
                              text=True, cwd=ROOT, timeout=600)

    p = cli("peb-map", "scenes/smoke.yaml", "--out", str(tmp_path / "m"), "--spacing-m", "-1",
            "--set", f"output.dir={tmp_path / 'runs'}")
    assert p.returncode == 2 and "spacing" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_signal_model_runs_end_to_end(tmp_path):
    from isac_sim.pipeline import run_scenario

    # one LOS link an epoch on this street: integrity would refuse every fix, so the plain
    # least-squares fixes of the two models are compared
    base = [f"output.dir={tmp_path / 'runs'}", "output.plots=false", "camera=null", "vo=null",
            "positioning.integrity=false"]
    geo = run_scenario(load_scenario(ROOT / "scenes" / "smoke.yaml", base), progress=False,
                       log=lambda *a: None)
    sig = run_scenario(load_scenario(ROOT / "scenes" / "smoke.yaml",
                                     base + ["radio.measurement.model=signal"]),
                       progress=False, log=lambda *a: None)
    # the radio blocks are comparable: same keys, same epochs
    assert set(sig.metrics["radio"]) == set(geo.metrics["radio"])
    assert sig.metrics["radio"]["num_epochs"] == geo.metrics["radio"]["num_epochs"]
    assert sig.metrics["radio"]["availability"] > 0.8
    assert sig.metrics["radio"]["p50_m"] < 0.5
    frame = pd.read_parquet(sig.run_dir / "radio_measurements.parquet")
    for col in ("k_factor_db", "los_hint", "crlb_std_toa_s"):
        assert col in frame
    # the same links are detected as by the geometric model (the LOS links are strong here)
    gframe = pd.read_parquet(geo.run_dir / "radio_measurements.parquet")
    assert (frame.valid == gframe.valid).mean() > 0.95
