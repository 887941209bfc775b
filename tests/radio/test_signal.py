"""Signal-level model: estimators against the CRLB (Monte Carlo), resolution, the joint
Fisher information against finite differences, determinism, and the end-to-end model on
hand-built path tables (closed-form geometry, no ray tracer)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from isac_sim.geometry import InputError, rot_z
from isac_sim.radio import crlb
from isac_sim.radio.measurements import SPEED_OF_LIGHT as C
from isac_sim.radio.signal import measure_signal
from isac_sim.radio.signal.beams import angles_to_k, extract_angles
from isac_sim.radio.signal.delay import cfar_threshold, extract_esprit, extract_ml
from isac_sim.radio.signal.estimate import estimate_links
from isac_sim.radio.signal.grid import PilotGrid
from isac_sim.radio.signal.model import SignalModelWarning
from isac_sim.radio.signal.synth import element_yz, synthesize
from isac_sim.radio.trace import PathTable, bs_rotation
from isac_sim.scenario import ArrayConfig, BaseStation, RadioConfig, SignalConfig, parse_scenario

UE1 = ArrayConfig()


def _links(L, grid, arr, snr_pilot_bf_db, tau_s, theta, phi, rng, ua=UE1):
    """``L`` single-path links whose per-pilot SNR after beamforming both arrays is given."""
    M, Mu = arr.num_elements, ua.num_elements
    snr_sample = 10 ** (snr_pilot_bf_db / 10) / (M * Mu)
    amp = np.full((L, 1), np.sqrt(snr_sample) * np.exp(1j * rng.uniform(-np.pi, np.pi)))
    k = angles_to_k(np.full((L, 1), theta), np.full((L, 1), phi))
    q = angles_to_k(np.full((L, 1), 1.4), np.full((L, 1), -0.3))
    return synthesize(amp, np.full((L, 1), tau_s), k, q, grid,
                      element_yz(arr.rows, arr.cols, arr.spacing_wavelengths),
                      element_yz(ua.rows, ua.cols, ua.spacing_wavelengths), rng)


@pytest.mark.parametrize("estimator, snr_db", [("ml", 10.0), ("ml", 20.0), ("esprit", 10.0)])
def test_single_path_is_unbiased_and_efficient(estimator, snr_db):
    # 4 x 4 BS, comb-2 grid of 64 pilots over 100 MHz; an angle between codebook beams
    grid = PilotGrid(128, 100e6, 2)
    arr = ArrayConfig(rows=4, cols=4)
    # P_fa 1e-6 per beam: a false alarm would be an outlier far outside any CRLB
    sig = SignalConfig(estimator=estimator, false_alarm_prob=1e-6)
    rng = np.random.default_rng(11)
    L, tau, th, ph = (400 if estimator == "ml" else 250), 311.7e-9, 1.37, 0.23
    Y = _links(L, grid, arr, snr_db, tau, th, ph, rng)
    gamma = cfar_threshold(grid.num_pilots * sig.delay_beams, sig.false_alarm_prob)
    r = estimate_links(Y, grid, arr, UE1, sig, gamma, -10e-9)
    assert r["valid"].all()
    K, M = grid.num_pilots, arr.num_elements
    snr_post = K * 10 ** (snr_db / 10)
    s_tau = crlb.pilot_delay_std_s(10 ** (snr_db / 10), grid.freqs_hz)
    cov = crlb.upa_angle_cov(th, ph, 4, 4, 0.5, snr_post / M)
    for est, truth, s in ((r["tau"], tau, s_tau), (r["theta_bs"], th, np.sqrt(cov[0, 0])),
                          (r["phi_bs"], ph, np.sqrt(cov[1, 1]))):
        err = est - truth
        rmse = np.sqrt(np.mean(err ** 2))
        assert abs(err.mean()) < 4 * rmse / np.sqrt(L)          # unbiased
        assert rmse < 1.5 * s                                   # efficient
        assert rmse > 0.7 * s                                   # ... and not impossibly good
    # the estimated post-processing SNR is that of the link
    assert 10 * np.log10(np.median(r["snr_post"])) == pytest.approx(10 * np.log10(snr_post),
                                                                    abs=0.5)


def test_ue_array_angles_and_full_gain():
    grid = PilotGrid(64, 100e6, 1)
    arr, ua = ArrayConfig(rows=4, cols=4), ArrayConfig(rows=2, cols=2)
    rng = np.random.default_rng(5)
    Y = _links(200, grid, arr, 15.0, 100e-9, 1.3, 0.4, rng, ua=ua)
    r = estimate_links(Y, grid, arr, ua, SignalConfig(), 20.0, -10e-9)
    assert r["valid"].all()
    assert np.median(np.abs(r["theta_ue"] - 1.4)) < 0.05
    assert np.median(np.abs(r["phi_ue"] + 0.3)) < 0.05
    assert 10 * np.log10(np.median(r["snr_post"])) == pytest.approx(15 + 10 * np.log10(64),
                                                                    abs=0.5)


@pytest.mark.parametrize("extract", [extract_ml, extract_esprit])
def test_two_paths_beyond_the_delay_resolution_are_resolved(extract):
    B, K = 200e6, 128
    grid = PilotGrid(K, B, 1)
    rng = np.random.default_rng(3)
    L = 50
    f = (np.arange(K) - (K - 1) / 2) * grid.pilot_spacing_hz
    t1, t2 = 200e-9, 200e-9 + 1.3 / B                  # 1.3 resolution cells apart
    a1, a2 = 10 ** (25 / 20) / np.sqrt(K), 10 ** (22 / 20) / np.sqrt(K)  # 25 / 22 dB SNR_post
    z = (a1 * np.exp(-2j * np.pi * f * t1) + a2 * np.exp(1j - 2j * np.pi * f * t2)
         + (rng.standard_normal((L, K)) + 1j * rng.standard_normal((L, K))) / np.sqrt(2))
    tau, amp = extract(z, grid.pilot_spacing_hz, threshold=np.log(K / 1e-6), max_paths=4,
                       tau_start_s=0.0)
    for l in range(L):
        t = np.sort(tau[l][np.isfinite(tau[l])])
        assert len(t) == 2
        assert abs(t[0] - t1) < 0.15 / B and abs(t[1] - t2) < 0.15 / B


def test_two_sources_a_beamwidth_apart_are_resolved():
    rows = cols = 8
    yz = element_yz(rows, cols, 0.5)
    rng = np.random.default_rng(8)
    L = 50
    # one beamwidth in u for 8 elements at half a wavelength: 2 / (8 * 0.5 * 2) = 0.25
    u = np.array([0.10, 0.10 + 0.25])
    v = np.array([0.05, -0.02])
    g = np.array([1.0, 0.7 * np.exp(2j)])
    A = np.exp(2j * np.pi * (u[:, None] * yz[:, 0] + v[:, None] * yz[:, 1]))
    noise_var = 0.01
    s = (g @ A)[None] + np.sqrt(noise_var / 2) * (rng.standard_normal((L, 64))
                                                  + 1j * rng.standard_normal((L, 64)))
    U, V, G = extract_angles(s, yz, rows, cols, 0.5, noise_var=np.full(L, noise_var),
                             threshold=np.log(1024 / 1e-3), max_sources=3)
    for l in range(L):
        k = np.isfinite(U[l])
        assert k.sum() == 2
        order = np.argsort(U[l][k])
        assert np.allclose(U[l][k][order], u, atol=0.01)
        assert np.allclose(V[l][k][order], v, atol=0.01)


# --------------------------------------------------------------------------- joint CRLB
def _fd_fim(mu, xi, steps):
    D = []
    for i, h in enumerate(steps):
        e = np.zeros(len(xi))
        e[i] = h
        D.append(((mu(xi + e) - mu(xi - e)) / (2 * h)).ravel())
    D = np.stack(D, -1)
    return 2.0 * np.real(D.conj().T @ D)


@pytest.mark.parametrize("comb, rows, cols, urows, ucols", [(1, 3, 4, 1, 1), (4, 4, 2, 2, 2),
                                                             (3, 1, 5, 1, 2)])
def test_signal_fim_equals_finite_difference_fisher(comb, rows, cols, urows, ucols):
    grid = PilotGrid(48, 200e6, comb)
    f = grid.freqs_hz + 3e9                         # an offset carrier must not matter
    byz, uyz = element_yz(rows, cols, 0.5), element_yz(urows, ucols, 0.6)
    th, ph, thu, phu, tau = 1.2, 0.35, 1.7, -0.5, 87e-9
    alpha = 0.8 * np.exp(0.4j)
    with_ue = urows * ucols > 1

    def mu(x):
        a = x[-2] + 1j * x[-1]
        kb = angles_to_k(np.array(x[1]), np.array(x[2]))
        ku = angles_to_k(np.array(x[3]), np.array(x[4])) if with_ue else np.array([1., 0, 0])
        sb = np.exp(2j * np.pi * (byz @ kb[1:]))
        su = np.exp(2j * np.pi * (uyz @ ku[1:]))
        d = np.exp(-2j * np.pi * f * x[0])
        return a * d[:, None, None] * sb[None, :, None] * su[None, None, :]

    xi = np.array([tau, th, ph, thu, phu, alpha.real, alpha.imag]) if with_ue else \
        np.array([tau, th, ph, alpha.real, alpha.imag])
    steps = [1e-13, 1e-6, 1e-6] + ([1e-6, 1e-6] if with_ue else []) + [1e-7, 1e-7]
    F = _fd_fim(mu, xi, steps)
    q = len(xi) - 2
    Jfd = F[:q, :q] - F[:q, q:] @ np.linalg.solve(F[q:, q:], F[q:, :q])
    J = crlb.signal_fim(abs(alpha) ** 2, f, byz, th, ph, uyz if with_ue else None, thu, phu)
    scale = np.sqrt(np.outer(np.diag(Jfd), np.diag(Jfd)))
    assert np.allclose(J / scale, Jfd / scale, atol=2e-5)
    # the model's std formulas are this FIM's inverse
    snr_pilot = abs(alpha) ** 2 * rows * cols * urows * ucols
    assert crlb.pilot_delay_std_s(snr_pilot, f) == pytest.approx(1 / np.sqrt(J[0, 0]),
                                                                 rel=1e-9)
    if rows > 1 and cols > 1:
        cov = crlb.upa_angle_cov(th, ph, rows, cols, 0.5,
                                 abs(alpha) ** 2 * grid.num_pilots * urows * ucols)
        assert np.allclose(cov, np.linalg.inv(J[1:3, 1:3]), rtol=1e-9)


# --------------------------------------------------------------------------- the whole model
BS = [BaseStation(name="a", position=(0.0, 0.0, 20.0), yaw_deg=30.0, tilt_deg=10.0,
                  array=ArrayConfig(rows=4, cols=4)),
      BaseStation(name="b", position=(100.0, 50.0, 15.0), yaw_deg=200.0,
                  array=ArrayConfig(rows=4, cols=4))]


def _angles(v):
    return np.arctan2(np.hypot(v[..., 0], v[..., 1]), v[..., 2]), np.arctan2(v[..., 1], v[..., 0])


def _table(ue_pos, *, los_db=-100.0, refl_db=None, refl_extra_m=6.0, refl_dphi=0.5):
    rows = []
    for e in range(len(ue_pos)):
        for b, bs in enumerate(BS):
            s = np.array(bs.position)
            d = ue_pos[e] - s
            dist = np.linalg.norm(d)
            th_t, ph_t = _angles(d / dist)
            th_r, ph_r = _angles(-d / dist)
            if los_db is not None:
                rows.append(dict(epoch=e, bs=b, tau_s=dist / C, theta_t=th_t, phi_t=ph_t,
                                 theta_r=th_r, phi_r=ph_r, gain_re=10 ** (los_db / 20),
                                 gain_im=0.0, power_db=los_db, depth=0, los=True, kinds=""))
            if refl_db is not None:
                rows.append(dict(epoch=e, bs=b, tau_s=(dist + refl_extra_m) / C, theta_t=th_t,
                                 phi_t=ph_t + refl_dphi, theta_r=th_r, phi_r=ph_r,
                                 gain_re=0.0, gain_im=10 ** (refl_db / 20), power_db=refl_db,
                                 depth=1, los=False, kinds="1"))
    df = pd.DataFrame(rows).sort_values(["epoch", "bs", "tau_s"]).reset_index(drop=True)
    E = len(ue_pos)
    return PathTable(paths=df, t_s=np.arange(E) * 0.1, ue_pos_m=ue_pos,
                     ue_rot=rot_z(np.zeros(E)), bs_names=("a", "b"),
                     bs_pos_m=np.array([b.position for b in BS]),
                     bs_rot=np.stack([bs_rotation(b) for b in BS]), frequency_hz=28e9,
                     materials={})


def _radio(**sig):
    return RadioConfig(base_stations=BS, bandwidth_hz=100e6, num_subcarriers=128,
                       measurement=dict(model="signal", signal=sig))


def _ue(n, seed=1):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(20, 80, n), rng.uniform(-30, 30, n), np.full(n, 1.5)])


def test_model_measures_geometry_in_the_array_frames():
    ue = _ue(60)
    tab = _table(ue, los_db=-105.0)
    m = measure_signal(tab, _radio(), np.random.default_rng(2))
    assert m.valid.all() and m.los.all() and m.los_hint.all()
    true_tau = np.linalg.norm(ue[:, None] - tab.bs_pos_m[None], axis=-1) / C
    z = (m.toa_s - true_tau) / m.std_toa_s
    assert abs(z.mean()) < 0.4 and 0.6 < z.std() < 1.5
    for b in range(2):
        d_loc = (ue - tab.bs_pos_m[b]) @ tab.bs_rot[b]
        th, ph = _angles(d_loc)
        zt = (m.aoa_theta_rad[:, b] - th) / m.std_aoa_theta_rad[:, b]
        zp = (m.aoa_phi_rad[:, b] - ph) / m.std_aoa_phi_rad[:, b]
        assert np.sqrt(np.mean(zt ** 2)) < 1.5 and np.sqrt(np.mean(zp ** 2)) < 1.5
    # single-antenna UE: no AoD; the CRLB fields equal the bound at the true SNR
    assert np.isnan(m.aod_theta_rad).all()
    snr_true = np.median(m.snr_db)
    assert np.median(10 * np.log10(1 / (8 * np.pi ** 2 * m.crlb_std_toa_s ** 2 * np.sum(
        (np.arange(128) - 63.5) ** 2 * (100e6 / 128) ** 2) / 128))) == pytest.approx(
        snr_true, abs=0.5)


def test_weak_los_behind_a_strong_reflection_is_found_or_missed():
    ue = _ue(30)
    # LOS 15 dB below a reflection 6 m later: found while its own SNR clears the threshold
    found = measure_signal(_table(ue, los_db=-118.0, refl_db=-103.0), _radio(),
                           np.random.default_rng(4))
    assert found.los.mean() > 0.95
    assert np.all(np.abs(found.bias_m[found.valid]) < 0.1)
    assert np.all(found.k_factor_db[found.valid] < -10)
    assert not found.los_hint.any()
    # 45 dB below, under the receiver's dynamic range: the reflection is taken as first path
    missed = measure_signal(_table(ue, los_db=-148.0, refl_db=-103.0), _radio(),
                            np.random.default_rng(4))
    assert missed.valid.all() and not missed.los.any()
    assert np.allclose(missed.bias_m, 6.0, atol=0.1)


def test_deterministic_for_a_seed():
    tab = _table(_ue(8), los_db=-110.0, refl_db=-112.0)
    radio = _radio(bs_sync_error_std_s=1e-9, element_phase_error_std_rad=0.1,
                   phase_noise_linewidth_hz=1e4)
    a = measure_signal(tab, radio, np.random.default_rng(9))
    b = measure_signal(tab, radio, np.random.default_rng(9))
    c = measure_signal(tab, radio, np.random.default_rng(10))
    for f in ("toa_s", "aoa_theta_rad", "aoa_phi_rad", "snr_db", "std_toa_s"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
    assert not np.array_equal(a.toa_s, c.toa_s)


def test_sync_error_biases_each_base_station_and_enters_the_std():
    ue = _ue(40)
    tab = _table(ue, los_db=-100.0)
    m = measure_signal(tab, _radio(bs_sync_error_std_s=2e-9), np.random.default_rng(1))
    true_tau = np.linalg.norm(ue[:, None] - tab.bs_pos_m[None], axis=-1) / C
    off = np.median(m.toa_s - true_tau, axis=0)        # one offset per BS, constant in time
    assert np.all(np.abs(off) > 1e-11)
    assert np.allclose(m.toa_s - true_tau, off, atol=1e-10)
    assert np.all(m.std_toa_s >= 2e-9)
    # reported as the ToA std's persistent part (the filter keeps a range-bias state for it)
    assert np.allclose(m.bias_std_toa_s[m.valid], 2e-9)
    assert measure_signal(tab, _radio(), np.random.default_rng(1)).bias_std_toa_s is None


def test_phase_noise_costs_snr_but_keeps_the_estimate():
    ue = _ue(20)
    tab = _table(ue, los_db=-95.0)
    clean = measure_signal(tab, _radio(), np.random.default_rng(1))
    noisy = measure_signal(tab, _radio(phase_noise_linewidth_hz=2e3), np.random.default_rng(1))
    assert noisy.valid.all()
    # ICI (about -18 dB at 2 kHz over 781 kHz subcarriers) raises the disturbance floor
    assert np.median(noisy.snr_db) < np.median(clean.snr_db) - 6
    assert np.all(noisy.std_toa_s > clean.std_toa_s)
    true_tau = np.linalg.norm(ue[:, None] - tab.bs_pos_m[None], axis=-1) / C
    e_clean, e_noisy = clean.toa_s - true_tau, noisy.toa_s - true_tau
    assert np.sqrt(np.mean(e_noisy ** 2)) > 2 * np.sqrt(np.mean(e_clean ** 2))
    assert np.max(np.abs(e_noisy)) < 0.05 / 100e6
    # the larger reported std still covers the error
    assert np.sqrt(np.mean((e_noisy / noisy.std_toa_s) ** 2)) < 2.0


# --------------------------------------------------------------------------- bad input
def _scn(**sig):
    return dict(name="t", radio=dict(bandwidth_hz=400e6, num_subcarriers=1024,
                                     base_stations=[dict(name="a", position=[0, 0, 10])],
                                     measurement=dict(model="signal", signal=sig)))


def test_pilot_grid_that_cannot_resolve_the_max_delay_is_an_error():
    parse_scenario(_scn(pilot_comb=2, max_delay_s=1e-6))
    with pytest.raises(InputError, match="pilot_comb"):
        parse_scenario(_scn(pilot_comb=4, max_delay_s=1e-6))   # window 640 ns
    with pytest.raises(InputError, match="too few"):
        parse_scenario(_scn(pilot_comb=48) | {"radio": dict(
            num_subcarriers=128, base_stations=[dict(name="a", position=[0, 0, 10])],
            measurement=dict(model="signal", signal=dict(pilot_comb=48)))})
    # traced paths beyond the window are caught at measurement time
    tab = _table(_ue(3) * [40, 1, 1], los_db=-100.0)           # 800 m .. 3.2 km away
    with pytest.raises(InputError, match="unambiguous"):
        measure_signal(tab, _radio(pilot_comb=4), np.random.default_rng(0))


def test_array_too_large_for_memory_is_an_error():
    big = _scn(max_memory_mb=8)
    big["radio"]["base_stations"][0]["array"] = dict(rows=32, cols=32)
    with pytest.raises(InputError, match="MiB"):
        parse_scenario(big)
    big["radio"]["measurement"]["signal"]["max_memory_mb"] = 1024
    parse_scenario(big)


def test_undetectable_everywhere_warns_and_says_so():
    tab = _table(_ue(5), los_db=-200.0)
    with pytest.warns(SignalModelWarning, match="no link"):
        m = measure_signal(tab, _radio(), np.random.default_rng(0))
    assert not m.valid.any() and np.isnan(m.toa_s).all()
    assert m.notes and "no link" in m.notes[0]


def test_cfar_threshold_gives_the_false_alarm_rate_on_noise():
    # the ML search maximises over continuous delay: the threshold accounts for it
    K, L = 128, 3000
    rng = np.random.default_rng(0)
    z = (rng.standard_normal((L, K)) + 1j * rng.standard_normal((L, K))) / np.sqrt(2)
    tau, _ = extract_ml(z, 1e6, threshold=cfar_threshold(K, 1e-2), max_paths=2,
                        tau_start_s=0.0)
    assert 0.005 < np.isfinite(tau[:, 0]).mean() < 0.017     # 1e-2 within ~2 sigma


def test_link_power_counts_unresolved_paths_against_the_thermal_floor():
    # LOS and a ground bounce 0.3 resolution cells apart, 45 + 43 dB post-processing: whether
    # the fit separates them or leaves a residual (which raises the disturbance behind the
    # stds), the link's received power (the NLOS prior's observable) is that of both paths
    # over the thermal noise
    grid, arr = PilotGrid(256, 400e6, 2), ArrayConfig(rows=4, cols=4)
    sig = SignalConfig(false_alarm_prob=1e-4)
    rng = np.random.default_rng(2)
    L, K, M = 100, grid.num_pilots, arr.num_elements
    s = 10 ** (45.0 / 10) / (K * M)
    amp = np.sqrt(s) * np.exp(1j * rng.uniform(-np.pi, np.pi, (L, 2))) * np.array([1.0, 0.8])
    tau = np.stack([np.full(L, 300e-9), np.full(L, 300e-9 + 0.3 / 400e6)], 1)
    k = angles_to_k(np.full((L, 2), 1.5), np.full((L, 2), 0.2))
    q = angles_to_k(np.full((L, 2), 1.4), np.full((L, 2), -0.3))
    Y = synthesize(amp, tau, k, q, grid, element_yz(4, 4, 0.5), element_yz(1, 1, 0.5), rng)
    r = estimate_links(Y, grid, arr, UE1, sig, cfar_threshold(K * sig.delay_beams, 1e-4), -10e-9)
    assert r["valid"].all()
    total_db = 45.0 + 10 * np.log10(1 + 0.8 ** 2)
    p_db = 10 * np.log10(r["power_post"])
    assert np.median(p_db) == pytest.approx(total_db, abs=1.0)
    assert np.percentile(p_db, 10) > total_db - 3.0
    assert np.all(r["power_post"] >= r["snr_post"])


def test_first_delay_std_is_the_crlb_with_the_other_paths_as_nuisance():
    from isac_sim.radio.signal.delay import centred_freqs, joint_refine
    from isac_sim.radio.signal.delay import first_delay_std_s
    K, df = 128, 200e6 / 128
    f = centred_freqs(K, df)
    # one component: the single-path bound
    a = np.array([[10 ** (30 / 20) / np.sqrt(K)]])
    s1 = first_delay_std_s(f, np.array([[100e-9]]), a, np.array([0]), np.array([1.0]))
    assert s1[0] == pytest.approx(crlb.pilot_delay_std_s(np.abs(a[0, 0]) ** 2, f), rel=1e-9)
    # a second one 0.6 cells later: the ML estimate's spread (Monte Carlo, started at the truth)
    # matches the bound with it as a nuisance, twice the single-path one
    tau = np.array([100e-9, 100e-9 + 0.6 / (K * df)])
    amp = np.array([1.0, 0.8 * np.exp(2.0j)]) * 10 ** (35 / 20) / np.sqrt(K)
    rng = np.random.default_rng(4)
    L = 400
    z = np.tile(np.exp(-2j * np.pi * f[:, None] * tau[None, :]) @ amp, (L, 1))
    z = z + (rng.standard_normal((L, K)) + 1j * rng.standard_normal((L, K))) / np.sqrt(2)
    t_hat, _ = joint_refine(z, f, np.tile(tau, (L, 1)), iterations=20)
    bound = first_delay_std_s(f, tau[None], amp[None], np.array([0]), np.array([1.0]))[0]
    single = crlb.pilot_delay_std_s(np.abs(amp[0]) ** 2, f)
    assert bound > 1.5 * single
    assert np.std(t_hat[:, 0]) == pytest.approx(bound, rel=0.15)


def test_element_phase_errors_are_in_the_reported_aoa_std_and_flagged_as_persistent():
    # strong LOS (calibration dominates the noise), a new phase-error draw per run: over runs the
    # angle errors scale with the reported std, whose persistent part is the calibration term
    ue = _ue(10)
    tab = _table(ue, los_db=-85.0)
    zt, zp = [], []
    for seed in range(24):
        m = measure_signal(tab, _radio(element_phase_error_std_rad=0.2),
                           np.random.default_rng(100 + seed))
        assert m.valid.all()
        assert np.all(m.bias_std_aoa_theta_rad <= m.std_aoa_theta_rad)
        assert np.all(m.bias_std_aoa_phi_rad <= m.std_aoa_phi_rad)
        assert np.median(m.bias_std_aoa_theta_rad / m.std_aoa_theta_rad) > 0.8  # it dominates
        for b in range(2):
            th, ph = _angles((ue - tab.bs_pos_m[b]) @ tab.bs_rot[b])
            zt.append((m.aoa_theta_rad[:, b] - th) / m.std_aoa_theta_rad[:, b])
            zp.append((m.aoa_phi_rad[:, b] - ph) / m.std_aoa_phi_rad[:, b])
    for z in (np.concatenate(zt), np.concatenate(zp)):
        assert 0.7 < np.sqrt(np.mean(z ** 2)) < 1.3
    clean = measure_signal(tab, _radio(), np.random.default_rng(1))
    assert np.all(clean.bias_std_aoa_theta_rad == 0)


def test_noise_alone_crosses_the_detection_threshold_at_the_configured_rate():
    # P_fa is per link over its whole search: K delay cells x the orthogonal beams the sweep
    # maximises over (a threshold over K x delay_beams cells let ~8x P_fa through here)
    from types import SimpleNamespace

    from isac_sim.radio.signal.beams import angles_to_k
    from isac_sim.radio.signal.estimate import estimate_links
    from isac_sim.radio.signal.grid import PilotGrid, detection_threshold
    from isac_sim.radio.signal.synth import element_yz, synthesize
    from isac_sim.scenario import ArrayConfig, MeasurementConfig, SignalConfig

    pfa, L = 1e-2, 2000
    grid = PilotGrid(256, 400e6, 1)
    arr, ua = ArrayConfig(rows=4, cols=4), ArrayConfig()
    sig = SignalConfig(false_alarm_prob=pfa)
    radio = SimpleNamespace(measurement=MeasurementConfig(signal=sig), ue_array=ua,
                            base_stations=[SimpleNamespace(array=arr)])
    gamma = detection_threshold(radio, grid)
    rng = np.random.default_rng(11)
    k = angles_to_k(np.full((L, 1), np.pi / 2), np.zeros((L, 1)))
    Y = synthesize(np.zeros((L, 1), complex), np.full((L, 1), 3e-7), k,
                   np.zeros((L, 1, 3)) + [1, 0, 0], grid, element_yz(4, 4, 0.5),
                   element_yz(1, 1, 0.5), rng)
    rate = estimate_links(Y, grid, arr, ua, sig, gamma, -1e-8)["valid"].mean()
    assert pfa / 5 <= rate <= 2 * pfa, rate


def test_the_geometric_realistic_receiver_detects_as_the_signal_chain_does():
    # the same links (a lone path; LOS with a ground bounce 9 dB down 0.7 cells later, in
    # antiphase) through the whole signal chain and through the geometric model's emulation
    from isac_sim.radio.receiver import emulate_links
    from isac_sim.radio.signal.beams import angles_to_k
    from isac_sim.radio.signal.delay import cfar_threshold
    from isac_sim.radio.signal.estimate import estimate_links
    from isac_sim.radio.signal.grid import PilotGrid
    from isac_sim.radio.signal.synth import element_yz, synthesize
    from isac_sim.scenario import ArrayConfig, SignalConfig

    grid = PilotGrid(512, 400e6, 2)
    K = grid.num_pilots
    sig = SignalConfig(false_alarm_prob=1e-3)
    arr, ua = ArrayConfig(rows=8, cols=8), ArrayConfig()
    gamma = cfar_threshold(K * arr.num_elements * sig.delay_beams, sig.false_alarm_prob)
    rng = np.random.default_rng(12)
    L = 400
    for rel_db, sep in ((-300.0, 0.0), (-9.0, 0.7)):
        th = rng.uniform(np.radians(85), np.radians(95), L)
        ph = rng.uniform(-0.7, 0.7, L)
        k = angles_to_k(np.stack([th, th + 0.02], 1), np.stack([ph, ph], 1))
        t1 = rng.uniform(2e-7, 6e-7, L)
        tau = np.stack([t1, t1 + sep / grid.bandwidth_hz], 1)
        p0 = rng.uniform(-np.pi, np.pi, L)
        a = np.sqrt(10 ** (14.0 / 10) / K) * np.stack(
            [np.exp(1j * p0), 10 ** (rel_db / 20) * np.exp(1j * (p0 + np.pi))], 1)
        Y = synthesize(a / np.sqrt(arr.num_elements), tau, k, np.zeros((L, 2, 3)) + [1, 0, 0],
                       grid, element_yz(8, 8, 0.5), element_yz(1, 1, 0.5), rng)
        chain = estimate_links(Y, grid, arr, ua, sig, gamma, -1e-8)["valid"].mean()
        emu = emulate_links(tau, a, k, k, np.ones((L, 2), bool), grid=grid, arr=arr, ua=ua,
                            sig=sig, threshold=gamma, tau_start_s=-1e-8, rng=rng).valid.mean()
        assert 0.2 < chain < 0.95                     # on the threshold's slope
        assert abs(emu - chain) <= 0.1, (rel_db, chain, emu)


# a recorded link of scenes/default_signal.yaml's route (gnb-se, epoch 267): LOS, a facade
# reflection of equal power 30 cm later and their ground bounces (5 dB down), all inside 1.5
# resolution cells and one beamwidth; (delays [s], gains, local directions at the BS)
CROWDED_TAU = np.array([7.565781174889707e-07, 7.575857239316974e-07, 7.576802545372630e-07,
                        7.586864967379370e-07])
CROWDED_AMP = np.array([2.5579214437784232 + 5.2264470098484647e-06j,
                        -2.529185361145074 + 6.8494759869776886e-03j,
                        -1.3857364082155987 - 2.6534688554128435e-02j,
                        1.371283547322889 + 2.2507162946256116e-02j])
CROWDED_K = np.array([[0.7297669676376891, 0.6825156003629292, -0.04015754233170443],
                      [0.7500643376559013, 0.6602582351208645, -0.0382433305544352],
                      [0.7298564923097736, 0.6815227364811448, -0.05325655163945603],
                      [0.7501253914020658, 0.6593008219701414, -0.0513256595027668]])
CROWDED_SIG = SignalConfig(pilot_comb=2, false_alarm_prob=1e-3)


def _estimate_crowded(seed: int) -> dict:
    """The chain's estimate of the recorded crowded link at one noise draw (8 x 8 BS array,
    one UE antenna, 1024 subcarriers over 400 MHz, comb 2)."""
    from isac_sim.radio.signal.estimate import estimate_links
    from isac_sim.radio.signal.grid import PilotGrid
    from isac_sim.radio.signal.synth import element_yz, synthesize

    grid = PilotGrid(1024, 400e6, 2)
    arr = ArrayConfig(rows=8, cols=8, pattern="tr38901")
    Y = synthesize(CROWDED_AMP[None], CROWDED_TAU[None], CROWDED_K[None],
                   np.zeros((1, 4, 3)) + [1, 0, 0], grid, element_yz(8, 8, 0.5),
                   element_yz(1, 1, 0.5), np.random.default_rng(seed))
    return estimate_links(Y, grid, arr, ArrayConfig(), CROWDED_SIG, 19.92255983780901, -2e-8)


def test_a_crowded_traced_link_no_longer_reports_an_early_ghost_first_path():
    # the recorded link (CROWDED_*): the joint delay fit used to slide two components onto
    # each other (a near-coincident antiphase pair fits a spread cluster as a delay
    # derivative) and stop with one merged component; a secondary beam's merged peak then
    # became the first path 48 cm before the LOS at every noise draw
    errs = []
    for seed in range(6):
        r = _estimate_crowded(seed)
        assert r["valid"][0]
        errs.append((r["tau"][0] - CROWDED_TAU[0]) * 299792458.0)
    errs = np.array(errs)
    assert np.median(np.abs(errs)) < 0.08            # m; was 0.48 at every draw
    assert (errs > -0.2).sum() >= 5


def test_reported_angle_stds_cover_a_crowded_traced_link_with_the_multipath_budget():
    # the recorded link (CROWDED_*): the chain's AoA errors reach 10-46 mrad, 14x the angle
    # CRLB at its SNR; the multipath error budget at the measured K-factor covers them (the
    # default leakage, fitted on scenes/default_signal.yaml: docs/radio_signal.md)
    from isac_sim.radio.crlb import angle_std_corr, upa_angle_cov
    from isac_sim.radio.link_budget import leakage_angle_cov

    truth = np.array([np.arccos(CROWDED_K[0, 2]), np.arctan2(CROWDED_K[0, 1], CROWDED_K[0, 0])])
    z_crlb, z_budget = [], []
    for seed in range(8):
        r = _estimate_crowded(seed)
        err = np.array([r["theta_bs"][0], r["phi_bs"][0]]) - truth
        c0 = upa_angle_cov(r["theta_bs"], r["phi_bs"], 8, 8, 0.5,
                           np.minimum(r["snr_elem_bs"], r["snr_post"] / 64))
        c1 = c0 + leakage_angle_cov(r["theta_bs"], r["phi_bs"], 8, 8, 0.5, r["k_factor_db"],
                                    CROWDED_SIG.multipath_leakage)
        for c, out in ((c0, z_crlb), (c1, z_budget)):
            s_t, s_p, _ = angle_std_corr(c)
            out.append(np.abs(err / np.array([s_t[0], s_p[0]])))
    assert np.max(z_crlb) > 5.0                      # the bound alone does not cover them
    assert np.max(z_budget) < 3.0
