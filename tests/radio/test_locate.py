"""Radio-only positioning: exact recovery without noise, efficiency (RMSE vs PEB) with noise,
NLOS rejection, degenerate epochs, batching and determinism.

``synth`` below makes measurements from a true position with its own geometry code
(arccos zenith, explicit local frame), independent of :mod:`isac_sim.radio.models`.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from isac_sim.geometry import sionna_rotation
from isac_sim.radio import crlb
from isac_sim.radio.locate import locate
from isac_sim.radio.measurements import SPEED_OF_LIGHT as C
from isac_sim.radio.measurements import RadioMeasurements

Z_UE = 1.5


def synth(p_true, bs_pos, bs_rot, *, std_toa_s=1e-9, std_theta=0.01, std_phi=0.01, corr=0.0,
          rng=None, clock_offset_s=0.0, bias_m=0.0, valid=None) -> RadioMeasurements:
    """LOS measurements of UEs at ``p_true (E, 3)``; Gaussian noise with the stated stds when
    ``rng`` is given (noise-free otherwise). Scalars broadcast to ``(E, B)``."""
    p = np.asarray(p_true, float)
    E, B = p.shape[0], bs_pos.shape[0]
    full = lambda v: np.broadcast_to(np.asarray(v, float), (E, B)).copy()  # noqa: E731
    std_toa, s_t, s_p, rho = full(std_toa_s), full(std_theta), full(std_phi), full(corr)
    bias = full(bias_m)
    clock = np.broadcast_to(np.asarray(clock_offset_s, float), (E,)).copy()
    d_world = p[:, None, :] - bs_pos[None]                                 # (E, B, 3)
    dist = np.sqrt(np.sum(d_world ** 2, axis=-1))
    d_loc = np.einsum("bji,ebj->ebi", bs_rot, d_world)                     # R^T d
    toa = (dist + bias) / C + clock[:, None]
    theta = np.arccos(d_loc[..., 2] / dist)
    phi = np.arctan2(d_loc[..., 1], d_loc[..., 0])
    if rng is not None:
        z = rng.standard_normal((3, E, B))
        toa = toa + std_toa * z[0]
        theta = theta + s_t * z[1]
        phi = phi + s_p * (rho * z[1] + np.sqrt(1 - rho ** 2) * z[2])
    phi = np.angle(np.exp(1j * phi))
    valid = np.ones((E, B), bool) if valid is None else np.asarray(valid, bool)
    nan = lambda a: np.where(valid, a, np.nan)  # noqa: E731
    return RadioMeasurements(
        t_s=np.arange(E) * 0.1, bs_names=tuple(f"bs{i}" for i in range(B)),
        bs_pos_m=bs_pos, bs_rot=bs_rot, valid=valid, toa_s=nan(toa),
        aoa_theta_rad=nan(theta), aoa_phi_rad=nan(phi),
        aod_theta_rad=np.full((E, B), np.nan), aod_phi_rad=np.full((E, B), np.nan),
        std_toa_s=nan(std_toa), std_aoa_theta_rad=nan(s_t), std_aoa_phi_rad=nan(s_p),
        corr_aoa=nan(rho), std_aod_theta_rad=np.full((E, B), np.nan),
        std_aod_phi_rad=np.full((E, B), np.nan), corr_aod=np.full((E, B), np.nan),
        snr_db=nan(np.full((E, B), 20.0)), los=valid.copy(), clock_offset_s=clock,
        bias_m=nan(bias))


def geometry(rng, nbs, n_ue=1, *, spread=150.0):
    """BS masts 10-35 m high with random yaw and a small tilt; UEs at least 25 m from every
    mast horizontally (so the angles stay away from the poles)."""
    bs = np.column_stack([rng.uniform(-spread, spread, (nbs, 2)), rng.uniform(10, 35, nbs)])
    rot = np.stack([sionna_rotation(rng.uniform(-np.pi, np.pi), rng.uniform(-0.2, 0.2), 0)
                    for _ in range(nbs)])
    ue = []
    while len(ue) < n_ue:
        q = rng.uniform(-100, 100, 2)
        if np.min(np.hypot(*(bs[:, :2] - q).T)) > 25:
            ue.append([q[0], q[1], Z_UE])
    return bs, rot, np.array(ue)


def ring_geometry(rng, nbs, n_ue=1, *, radius=(100.0, 150.0), ue_radius=50.0):
    """BS masts spread around a circle (well-conditioned geometry), UEs inside it."""
    ang = 2 * np.pi * (np.arange(nbs) + rng.uniform(-0.2, 0.2, nbs)) / nbs + rng.uniform(0, 6.3)
    r = rng.uniform(*radius, nbs)
    bs = np.column_stack([r * np.cos(ang), r * np.sin(ang), rng.uniform(10, 35, nbs)])
    rot = np.stack([sionna_rotation(a + np.pi + rng.uniform(-0.5, 0.5), rng.uniform(0, 0.2), 0)
                    for a in ang])                       # facing roughly inwards, tilted down
    rr = ue_radius * np.sqrt(rng.uniform(0, 1, n_ue))
    aa = rng.uniform(-np.pi, np.pi, n_ue)
    ue = np.column_stack([rr * np.cos(aa), rr * np.sin(aa), np.full(n_ue, Z_UE)])
    return bs, rot, ue


def _aoa_cov(meas):
    return crlb.angle_cov(meas.std_aoa_theta_rad, meas.std_aoa_phi_rad, meas.corr_aoa)


def _err(fix, ue, dims=(0, 1, 2)):
    return np.linalg.norm(fix.pos_m[:, list(dims)] - ue[:, list(dims)], axis=1)


# --------------------------------------------------------------------------- noise-free
@pytest.mark.parametrize("use, nbs, solve_height", [
    (("toa", "aoa"), 3, False), (("toa", "aoa"), 3, True),
    (("toa", "aoa"), 1, False), (("toa", "aoa"), 1, True),
    (("tdoa",), 4, False), (("tdoa",), 5, True), (("tdoa", "aoa"), 2, True),
    (("toa",), 3, False), (("toa",), 4, True), (("aoa",), 2, True), (("aoa",), 1, False)])
def test_noise_free_recovers_truth(use, nbs, solve_height):
    rng = np.random.default_rng(10 + nbs)
    for _ in range(4):                         # several geometries, 25 UEs each
        bs, rot, ue = geometry(rng, nbs, 25)
        clock = rng.normal(0, 1e-6, 25) if "tdoa" in use else 0.0
        meas = synth(ue, bs, rot, clock_offset_s=clock)
        fix = locate(meas, use=use, solve_height=solve_height, known_z=Z_UE)
        assert fix.valid.all()
        assert _err(fix, ue).max() < 1e-6
        if "tdoa" in use:
            np.testing.assert_allclose(fix.clock_bias_s, clock, atol=1e-14)
        else:
            assert np.isnan(fix.clock_bias_s).all()
        k = (3 if solve_height else 2) + ("tdoa" in use)
        rows = nbs * (("toa" in use or "tdoa" in use) + 2 * ("aoa" in use))
        assert (fix.dof == rows - k).all()
        assert (fix.num_bs == nbs).all() and not fix.rejected.any()
        assert np.all(fix.chi2 < 1e-6)


def test_covariance_layout_known_height():
    rng = np.random.default_rng(5)
    bs, rot, ue = geometry(rng, 3, 10)
    fix = locate(synth(ue, bs, rot), known_z=np.full(10, Z_UE))
    assert fix.cov_m2.shape == (10, 3, 3)
    assert np.all(fix.cov_m2[:, 2, :] == 0) and np.all(fix.cov_m2[:, :, 2] == 0)
    assert np.all(np.linalg.eigvalsh(fix.cov_m2[:, :2, :2]) > 0)
    np.testing.assert_allclose(fix.pos_m[:, 2], Z_UE)
    # at the truth the covariance is the CRLB: same matrix as the Fisher bound
    meas = synth(ue, bs, rot)
    cov_b = crlb.position_crlb_cov(ue, bs, rot, meas.std_toa_s, _aoa_cov(meas), meas.valid)
    np.testing.assert_allclose(fix.cov_m2[:, :2, :2], cov_b, rtol=1e-6)


# --------------------------------------------------------------------------- efficiency
CASES = [
    # use, number of BS, solve_height, std_toa [s], std_theta, std_phi, corr
    (("toa", "aoa"), 3, False, 1e-9, 0.01, 0.01, 0.0),
    (("toa", "aoa"), 3, True, 1e-9, 0.01, 0.02, 0.3),
    (("toa", "aoa"), 1, False, 0.5e-9, 0.005, 0.01, 0.0),
    (("toa",), 4, True, 1e-9, 0.01, 0.01, 0.0),
    (("tdoa",), 4, False, 1e-9, 0.01, 0.01, 0.0),
    (("tdoa", "aoa"), 4, True, 2e-9, 0.01, 0.01, -0.4),
    (("aoa",), 3, False, 1e-9, 0.004, 0.004, 0.0),
]


@pytest.mark.parametrize("icase", range(len(CASES)))
def test_monte_carlo_rmse_matches_peb(icase):
    use, nbs, solve_height, s_toa, s_t, s_p, corr = CASES[icase]
    rng = np.random.default_rng(100 + icase)
    n = 2000
    for g in range(2):                                    # two geometries per case
        bs, rot, ue1 = ring_geometry(rng, nbs, 1)
        ue = np.repeat(ue1, n, axis=0)
        clock = rng.normal(0, 1e-6, n) if "tdoa" in use else 0.0
        meas = synth(ue, bs, rot, std_toa_s=s_toa, std_theta=s_t, std_phi=s_p, corr=corr,
                     rng=rng, clock_offset_s=clock)
        fix = locate(meas, use=use, solve_height=solve_height, known_z=Z_UE, robust=False)
        assert fix.valid.all()
        dims = (0, 1, 2) if solve_height else (0, 1)
        rmse = np.sqrt(np.mean(_err(fix, ue, dims) ** 2))
        peb = crlb.peb_m(ue1, bs, rot, meas.std_toa_s[:1], _aoa_cov(meas)[:1],
                         meas.valid[:1], use=use, solve_height=solve_height)[0]
        assert rmse == pytest.approx(peb, rel=0.15), (g, rmse, peb)
        # the reported covariance is the bound too, and chi2 is chi-square with dof
        tr = np.trace(fix.cov_m2, axis1=1, axis2=2)
        assert np.sqrt(np.median(tr)) == pytest.approx(peb, rel=0.05)
        if fix.dof[0] > 0:
            assert np.mean(fix.chi2) == pytest.approx(fix.dof[0], rel=0.15)


def test_robust_gate_rarely_fires_on_clean_data():
    rng = np.random.default_rng(6)
    bs, rot, ue1 = geometry(rng, 4, 1)
    ue = np.repeat(ue1, 2000, axis=0)
    meas = synth(ue, bs, rot, rng=rng)
    clean = locate(meas, known_z=Z_UE, robust=False)
    fix = locate(meas, known_z=Z_UE, gate_chi2=0.99)
    rate = fix.rejected.any(axis=1).mean()
    assert rate < 0.03
    # and the accepted solutions stay as accurate as without rejection
    assert np.sqrt(np.mean(_err(fix, ue) ** 2)) < 1.1 * np.sqrt(np.mean(_err(clean, ue) ** 2))


# --------------------------------------------------------------------------- NLOS
@pytest.mark.parametrize("nbs, use", [(3, ("toa", "aoa")), (4, ("toa", "aoa")), (4, ("toa",)),
                                      (5, ("tdoa",))])
def test_nlos_bias_is_rejected(nbs, use):
    rng = np.random.default_rng(20 + nbs)
    bs, rot, ue = ring_geometry(rng, nbs, 200)
    bad = rng.integers(0, nbs, 200)
    bias = np.zeros((200, nbs))
    bias[np.arange(200), bad] = 20.0
    clock = rng.normal(0, 1e-6, 200) if "tdoa" in use else 0.0
    meas = synth(ue, bs, rot, std_toa_s=0.3e-9, std_theta=0.005, std_phi=0.005, rng=rng,
                 bias_m=bias, clock_offset_s=clock)
    fix = locate(meas, use=use, known_z=Z_UE)
    naive = locate(meas, use=use, known_z=Z_UE, robust=False)
    assert fix.valid.all()
    hit = fix.rejected[np.arange(200), bad]
    assert hit.mean() > 0.95
    # exclusion removes more than the biased link only where the rest fails its own test
    # (a false alarm at 1 - gate_chi2)
    assert (fix.rejected.sum(axis=1) == 1).mean() > 0.95
    assert (fix.num_bs == nbs - fix.rejected.sum(axis=1)).all()
    clean = np.zeros((200, nbs), bool)
    clean[np.arange(200), bad] = True
    peb = crlb.peb_m(ue, bs, rot, meas.std_toa_s, _aoa_cov(meas), ~clean, use=use)
    err = _err(fix, ue, (0, 1))
    one = hit & (fix.rejected.sum(axis=1) == 1)
    assert np.sqrt(np.mean(err[one] ** 2)) < 1.5 * np.sqrt(np.mean(peb[one] ** 2))
    assert np.nanmedian(_err(naive, ue, (0, 1))) > 5 * np.median(err)


def test_no_rejection_without_redundancy():
    # 3 BS, ToA only, known height: dof 1, and no leave-one-out subset can be checked
    rng = np.random.default_rng(7)
    bs, rot, ue = geometry(rng, 3, 20)
    bias = np.zeros((20, 3))
    bias[:, 0] = 20.0
    fix = locate(synth(ue, bs, rot, bias_m=bias), use=("toa",), known_z=Z_UE)
    assert fix.valid.all() and not fix.rejected.any()
    assert np.all(fix.chi2 > 10)


# --------------------------------------------------------------------------- degenerate epochs
@pytest.mark.filterwarnings("error")
def test_too_few_measurements_are_invalid():
    rng = np.random.default_rng(8)
    bs, rot, ue = geometry(rng, 3, 5)
    valid = np.array([[False, False, False], [True, False, False], [True, True, False],
                      [True, True, True], [False, True, False]])
    meas = synth(ue, bs, rot, valid=valid)
    fix = locate(meas, use=("toa",), known_z=Z_UE)
    assert list(fix.valid) == [False, False, False, True, False]   # 2 circles meet twice
    assert np.isnan(fix.pos_m[~fix.valid]).all() and np.isnan(fix.cov_m2[~fix.valid]).all()
    assert np.isnan(fix.chi2[~fix.valid]).all() and (fix.num_bs[~fix.valid] == 0).all()
    assert fix.dof[2] == 0 and fix.dof[3] == 1 and fix.dof[0] == -2
    fix = locate(meas, use=("toa", "aoa"), known_z=Z_UE)
    assert list(fix.valid) == [False, True, True, True, True]
    assert _err(fix, ue)[fix.valid].max() < 1e-6
    fix = locate(meas, use=("tdoa",), known_z=Z_UE)       # 3 unknowns: 4 links needed
    assert not fix.valid.any()


def test_bad_options():
    rng = np.random.default_rng(9)
    bs, rot, ue = geometry(rng, 3, 2)
    meas = synth(ue, bs, rot)
    with pytest.raises(ValueError, match="known_z"):
        locate(meas)
    with pytest.raises(ValueError, match="use"):
        locate(meas, use=("toa", "rssi"), known_z=Z_UE)
    # aod needs the UE attitude: ignored by radio-only positioning
    a = locate(meas, use=("toa", "aoa", "aod"), known_z=Z_UE)
    b = locate(meas, use=("toa", "aoa"), known_z=Z_UE)
    np.testing.assert_array_equal(a.pos_m, b.pos_m)


# --------------------------------------------------------------------------- batching
def _mixed_measurements(rng):
    bs, rot, ue = geometry(rng, 4, 60)
    valid = rng.random((60, 4)) > 0.3
    bias = np.where(rng.random((60, 4)) > 0.9, 15.0, 0.0)
    return synth(ue, bs, rot, std_toa_s=0.5e-9, rng=rng, valid=valid, bias_m=bias), ue


@pytest.mark.parametrize("use, solve_height", [(("toa", "aoa"), False), (("toa", "aoa"), True),
                                               (("tdoa", "aoa"), False), (("toa",), False)])
def test_batched_equals_per_epoch(use, solve_height):
    meas, ue = _mixed_measurements(np.random.default_rng(11))
    z = np.full(meas.num_epochs, Z_UE)
    fix = locate(meas, use=use, solve_height=solve_height, known_z=z)
    assert fix.valid.any() and not fix.valid.all()
    for e in range(meas.num_epochs):
        one = locate(meas.subset_epochs([e]), use=use, solve_height=solve_height, known_z=z[e])
        assert one.valid[0] == fix.valid[e]
        np.testing.assert_allclose(one.pos_m[0], fix.pos_m[e], rtol=0, atol=1e-9)
        np.testing.assert_allclose(one.cov_m2[0], fix.cov_m2[e], rtol=1e-9, atol=1e-15)
        np.testing.assert_array_equal(one.rejected[0], fix.rejected[e])
        assert one.dof[0] == fix.dof[e] and one.num_bs[0] == fix.num_bs[e]


def test_deterministic():
    meas, _ = _mixed_measurements(np.random.default_rng(12))
    a = locate(meas, known_z=Z_UE)
    b = locate(meas, known_z=Z_UE)
    for name in ("pos_m", "cov_m2", "valid", "num_bs", "rejected", "clock_bias_s", "chi2", "dof"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_default_scenario_size_is_fast():
    rng = np.random.default_rng(13)
    bs, rot, ue = geometry(rng, 3, 400)
    bias = np.where(rng.random((400, 3)) > 0.95, 20.0, 0.0)
    meas = synth(ue, bs, rot, rng=rng, bias_m=bias)
    locate(meas, known_z=Z_UE)                 # warm-up (imports, first-call overheads)
    t0 = time.perf_counter()
    fix = locate(meas, known_z=Z_UE)
    assert time.perf_counter() - t0 < 1.0
    assert fix.valid.all()


def test_a_planar_arrays_front_side_azimuths_locate_the_ue_behind_it():
    # two arrays facing +x; the UE is behind one of them. A planar array reports the mirror
    # (phi -> pi - phi); positioning that knows it (aoa_front_side) finds the UE, positioning
    # that takes the mirror as the true direction does not
    from dataclasses import replace

    from isac_sim.radio import models
    from isac_sim.radio.locate import locate
    from isac_sim.radio.measurements import RadioMeasurements, SPEED_OF_LIGHT

    ue = np.array([[-30.0, 20.0, 1.5]])
    s = np.array([[0.0, 0.0, 20.0], [-80.0, 60.0, 20.0]])
    R = np.stack([np.eye(3), np.eye(3)])
    th, ph = models.aoa_local(ue[:, None, :], s[None], R[None])
    th_f, ph_f = models.aoa_local(ue[:, None, :], s[None], R[None], np.array([True, True]))
    assert abs(ph[0, 0]) > np.pi / 2 and ph_f[0, 0] == pytest.approx(np.pi - ph[0, 0])
    assert ph_f[0, 1] == pytest.approx(ph[0, 1])              # the other one sees it in front
    one = np.ones((1, 2))
    dist = np.linalg.norm(ue[:, None] - s[None], axis=-1)
    meas = RadioMeasurements(
        t_s=np.zeros(1), bs_names=("a", "b"), bs_pos_m=s, bs_rot=R, valid=one.astype(bool),
        toa_s=dist / SPEED_OF_LIGHT, aoa_theta_rad=th_f, aoa_phi_rad=ph_f,
        aod_theta_rad=np.full((1, 2), np.nan), aod_phi_rad=np.full((1, 2), np.nan),
        std_toa_s=one * 1e-9, std_aoa_theta_rad=one * 0.01, std_aoa_phi_rad=one * 0.01,
        corr_aoa=0 * one, std_aod_theta_rad=np.full((1, 2), np.nan),
        std_aod_phi_rad=np.full((1, 2), np.nan), corr_aod=np.full((1, 2), np.nan),
        snr_db=30 * one, los=one.astype(bool), clock_offset_s=np.zeros(1), bias_m=0 * one)
    known = replace(meas, aoa_front_side=(True, True))
    fix = locate(known, use=("toa", "aoa"), solve_height=False, known_z=1.5, robust=False)
    assert np.linalg.norm(fix.pos_m[0] - ue[0]) < 1e-3
    assert fix.chi2[0] < 1e-6
    naive = locate(meas, use=("toa", "aoa"), solve_height=False, known_z=1.5, robust=False)
    assert naive.chi2[0] > 100                                 # the mirror does not fit
    # the Jacobian of the mirrored angles is the finite difference of aoa_local's
    J = models.aoa_jacobian(ue[:, None, :], s[None], R[None], np.array([True, True]))
    h = 1e-6
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = h
        t1, p1 = models.aoa_local((ue + dp)[:, None, :], s[None], R[None], np.array([True, True]))
        t0, p0 = models.aoa_local((ue - dp)[:, None, :], s[None], R[None], np.array([True, True]))
        np.testing.assert_allclose(J[0, :, 0, i], (t1 - t0)[0] / (2 * h), atol=1e-6)
        np.testing.assert_allclose(J[0, :, 1, i], (p1 - p0)[0] / (2 * h), atol=1e-6)
