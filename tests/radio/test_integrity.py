"""RAIM / ARAIM-like integrity of radio-only fixes, against independent truth.

Measurements are built by hand from geometry (no ray tracer; :func:`synth` of
``test_locate``, which has its own geometry code). Faults are injected with known biases and
at known rates, so the known answers (which link is excluded, where the fix is) and the
coverage of the protection levels are checked against the truth, not against the code.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import ValidationError
from scipy.stats import binom

from isac_sim.geometry import sionna_rotation
from isac_sim.radio import nlos
from isac_sim.radio.locate import locate
from isac_sim.scenario import PositioningConfig

from .test_locate import synth

Z_UE = 1.5
ROOT = Path(__file__).resolve().parents[2]


def ring(nbs: int, radius: float = 120.0, z: float = 25.0):
    """Base stations on a circle around the origin, arrays facing the centre."""
    ang = 2 * np.pi * np.arange(nbs) / nbs + 0.3
    bs = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.full(nbs, z)])
    rot = np.stack([sionna_rotation(a + np.pi, 0.1, 0.0) for a in ang])
    return bs, rot


def ue_points(rng, n: int, spread: float = 40.0):
    return np.column_stack([rng.uniform(-spread, spread, (n, 2)), np.full(n, Z_UE)])


def herr(fix, ue):
    return np.linalg.norm(fix.pos_m[:, :2] - ue[:, :2], axis=1)


# --------------------------------------------------------------------------- known answers
def test_raim_detects_and_excludes_one_biased_link_known_answer():
    bs, rot = ring(5)
    rng = np.random.default_rng(1)
    ue = ue_points(rng, 50)
    bias = np.zeros((50, 5))
    bias[:, 2] = 25.0                                   # link 2 is NLOS: 25 m excess range
    meas = synth(ue, bs, rot, bias_m=bias)              # noise-free: the answer is exact
    fix = locate(meas, known_z=Z_UE, fault_prob=np.full((50, 5), 0.1), integrity_risk=1e-2)
    assert (fix.rejected[:, 2]).all() and fix.rejected.sum(1).max() == 1
    assert herr(fix, ue).max() < 1e-6
    assert fix.valid.all() and np.isfinite(fix.hpl_m).all() and not fix.alarm.any()
    naive = locate(meas, known_z=Z_UE, robust=False)
    assert herr(naive, ue).min() > 0.1                  # the bias does move the full solution


def test_raim_excludes_two_biased_links():
    bs, rot = ring(6)
    rng = np.random.default_rng(2)
    ue = ue_points(rng, 40)
    bias = np.zeros((40, 6))
    bias[:, 1], bias[:, 4] = 15.0, 40.0
    meas = synth(ue, bs, rot, bias_m=bias, std_toa_s=1e-10, std_theta=1e-3, std_phi=1e-3,
                 rng=rng)
    fix = locate(meas, known_z=Z_UE, fault_prob=np.full((40, 6), 0.1), integrity_risk=1e-2)
    # both biased links out at every epoch; a separation false alarm may exclude one more
    # (exclusion after an alarm), rarely
    assert (fix.rejected[:, [1, 4]]).all() and np.mean(fix.rejected.sum(1) == 2) >= 0.95
    assert herr(fix, ue).max() < 0.2


# --------------------------------------------------------------------------- coverage
def _coverage_case(rng, n, nbs, p_fault, solve_height=False):
    bs, rot = ring(nbs)
    ue = ue_points(rng, n)
    faulty = rng.random((n, nbs)) < p_fault             # NLOS at exactly the prior's rate
    bias = np.where(faulty, rng.uniform(0.0, 20.0, (n, nbs)), 0.0)
    meas = synth(ue, bs, rot, bias_m=bias, std_toa_s=3e-10, std_theta=0.004, std_phi=0.004,
                 rng=rng)
    # an NLOS angle is wrong too: a reflection arrives from elsewhere
    th = meas.aoa_theta_rad + np.where(faulty, rng.uniform(-0.05, 0.05, (n, nbs)), 0.0)
    ph = meas.aoa_phi_rad + np.where(faulty, rng.uniform(-0.1, 0.1, (n, nbs)), 0.0)
    import dataclasses
    meas = dataclasses.replace(meas, aoa_theta_rad=th, aoa_phi_rad=ph)
    return meas, ue


@pytest.mark.parametrize("p_fault, nbs", [(0.0, 4), (0.1, 5), (0.2, 4)])
def test_protection_levels_cover_the_error_at_their_rate(p_fault, nbs):
    """Share of epochs with a fix whose horizontal error exceeds its HPL: at most the
    integrity risk, within a one-sided binomial interval (0.1 % false-failure chance)."""
    risk, n = 1e-2, 3000
    rng = np.random.default_rng(10 + int(100 * p_fault) + nbs)
    meas, ue = _coverage_case(rng, n, nbs, p_fault)
    prior = np.full((n, nbs), max(p_fault, 1e-3))
    fix = locate(meas, known_z=Z_UE, fault_prob=prior, integrity_risk=risk)
    mi = fix.valid & (herr(fix, ue) > fix.hpl_m)
    assert mi.sum() <= binom.isf(1e-3, n, risk), (mi.sum(), fix.valid.mean())
    assert fix.valid.mean() > 0.5                       # coverage not bought by refusing
    assert np.isnan(fix.vpl_m).all()                    # height known: no VPL


def test_vertical_protection_level_covers_when_the_height_is_solved():
    risk, n, nbs = 1e-2, 2000, 5
    rng = np.random.default_rng(31)
    meas, ue = _coverage_case(rng, n, nbs, 0.1)
    fix = locate(meas, solve_height=True, fault_prob=np.full((n, nbs), 0.1),
                 integrity_risk=risk)
    v = fix.valid
    assert v.mean() > 0.5 and np.isfinite(fix.vpl_m[v]).all()
    mi = v & ((herr(fix, ue) > fix.hpl_m) | (np.abs(fix.pos_m[:, 2] - Z_UE) > fix.vpl_m))
    assert mi.sum() <= binom.isf(1e-3, n, risk)


def test_separation_test_false_alarm_rate_is_nominal_when_subsets_are_far_off():
    """Two fault-free LOS links with 3 cm ranges and 10 mrad angles at ~150 m: each
    single-link subset fix is metres off along its range circle, i.e. centimetres off the
    circle's tangent, while the all-in-view fix knows that axis to millimetres. The
    separation test must alarm at its nominal rate (it is built on the linearised subset
    solutions, whose separations have covariance P_m - P_0), not on most epochs."""
    n, p_fa = 2000, 1e-3
    # one link ranges along east, the other along north: the fix knows both axes to cm
    bs = np.array([[0.0, 150.0, 25.0], [150.0, 0.0, 25.0]])
    rot = np.stack([sionna_rotation(a, 0.1, 0.0) for a in (0.0, np.pi / 2)])
    rng = np.random.default_rng(5)
    ue = np.column_stack([rng.uniform(145.0, 155.0, (n, 2)), np.full(n, Z_UE)])
    meas = synth(ue, bs, rot, std_toa_s=1e-10, std_theta=0.01, std_phi=0.01, rng=rng)
    fix = locate(meas, known_z=Z_UE, fault_prob=np.full((n, 2), 1e-3), integrity_risk=1e-2,
                 false_alarm_probability=p_fa)
    # chi-square and separation tests each false-alarm at most p_fa (union bound: 2 p_fa)
    assert fix.alarm.sum() + (fix.rejected.any(1)).sum() <= binom.isf(1e-3, n, 2 * p_fa)
    assert fix.valid.mean() >= 0.99
    mi = fix.valid & (herr(fix, ue) > fix.hpl_m)
    assert mi.sum() <= binom.isf(1e-3, n, 1e-2)


# --------------------------------------------------------------------------- no fix
def test_single_nlos_link_gives_no_integrity_assured_fix():
    bs, rot = ring(4)
    ue = ue_points(np.random.default_rng(4), 10)
    valid = np.zeros((10, 4), bool)
    valid[:, 0] = True                                  # one link only
    bias = np.zeros((10, 4))
    bias[:, 0] = 12.0                                   # ... and it is NLOS
    meas = synth(ue, bs, rot, bias_m=bias, valid=valid)
    prior = nlos.fault_probability(meas, range_m=299792458.0 * meas.toa_s, ue_z_m=Z_UE)
    fix = locate(meas, known_z=Z_UE, fault_prob=prior)
    assert not fix.valid.any()                          # no fix the receiver can vouch for
    assert fix.solved.all() and np.isfinite(fix.pos_m).all()   # ... but the solution is kept
    assert np.isfinite(fix.cov_m2[:, :2, :2]).all()
    assert np.all(fix.p_unmonitored >= prior[:, 0] - 1e-12)
    # the same fix is integrity-assured only when its fault prior is below the budget
    clean = synth(ue, bs, rot, valid=valid)
    ok = locate(clean, known_z=Z_UE, fault_prob=np.full((10, 4), 1e-4), integrity_risk=1e-3)
    assert ok.valid.all()


def test_nlos_prior_is_the_3gpp_los_probability_and_never_reads_los():
    assert nlos.los_probability_umi(np.array([10.0, 18.0]))[1] == 1.0
    d = 100.0
    assert nlos.los_probability_umi(d) == pytest.approx(18 / d + np.exp(-d / 36) * (1 - 18 / d))
    bs, rot = ring(4)
    ue = ue_points(np.random.default_rng(5), 6)
    meas = synth(ue, bs, rot)
    import dataclasses
    flipped = dataclasses.replace(meas, los=~meas.los, bias_m=meas.bias_m + 7.0)
    a = nlos.fault_probability(meas, ue)
    b = nlos.fault_probability(flipped, ue)
    np.testing.assert_array_equal(a, b)
    d2 = np.linalg.norm(ue[:, None, :2] - bs[None, :, :2], axis=-1)
    np.testing.assert_allclose(a, np.clip(1 - nlos.los_probability_umi(d2), 0.01, 0.99))


def test_excess_loss_moves_the_prior_the_physical_way():
    bs, rot = ring(2)
    ue = np.array([[0.0, 0.0, Z_UE]])
    meas = synth(ue, bs, rot)
    d3 = np.linalg.norm(ue[:, None] - bs[None], axis=-1)
    fc = 28e9
    lex_los, lex_nlos = nlos.umi_excess_loss_means_db(d3, fc)
    # link 0 as free space predicts (LOS-like), link 1 25 dB weaker (NLOS-like)
    ref = meas.snr_db + 20 * np.log10(d3) + np.array([[0.0, 25.0]])
    import dataclasses
    m = dataclasses.replace(meas, los_snr_ref_db=ref, carrier_hz=fc)
    p = nlos.fault_probability(m, ue)
    p0 = nlos.fault_probability(meas, ue)                # range prior alone
    assert p[0, 0] < p0[0, 0] < p[0, 1]
    assert lex_nlos[0, 1] > lex_los[0, 1]


def test_multipath_features_known_answer():
    # link (0, 0): two equal paths 10 ns apart; link (0, 1): one path
    f = nlos.multipath_features(np.array([0, 0, 0]), np.array([0, 0, 1]),
                                np.array([100e-9, 110e-9, 50e-9]), np.array([100.0, 100.0, 50.0]),
                                np.array([[1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0]]), (1, 2), 1.0)
    assert f["first_to_strongest_db"][0, 0] == pytest.approx(0.0)
    assert f["k_factor_db"][0, 0] == pytest.approx(0.0)
    assert f["delay_spread_s"][0, 0] == pytest.approx(5e-9)
    assert f["angle_spread_rad"][0, 0] == pytest.approx(np.sqrt(2 * (1 - np.sqrt(0.5))))
    assert f["delay_spread_s"][0, 1] == 0.0 and f["k_factor_db"][0, 1] == pytest.approx(
        10 * np.log10(50.0))


# --------------------------------------------------------------------------- configuration
def test_alert_limit_must_be_positive():
    with pytest.raises(ValidationError, match="alert_limit_m"):
        PositioningConfig(alert_limit_m=0)
    assert PositioningConfig().alert_limit_m > 0


def test_alert_limit_zero_is_a_one_line_exit_2(tmp_path):
    data = yaml.safe_load((ROOT / "scenes" / "smoke.yaml").read_text())
    data.setdefault("positioning", {})["alert_limit_m"] = 0
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data))
    r = subprocess.run([sys.executable, "-m", "isac_sim.cli", "validate", str(f)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "positioning.alert_limit_m" in r.stderr
