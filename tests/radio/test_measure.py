"""Geometric measurement model on hand-built path tables (closed-form truth, no ray tracer)."""

import numpy as np
import pandas as pd
import pytest

from isac_sim.geometry import rot_z
from isac_sim.radio.crlb import toa_std_s
from isac_sim.radio.measure import measure, noise_power_dbm
from isac_sim.radio.measurements import SPEED_OF_LIGHT
from isac_sim.radio.trace import PathTable, bs_rotation
from isac_sim.scenario import BaseStation, RadioConfig

BS = [BaseStation(name="a", position=(0.0, 0.0, 20.0), yaw_deg=30.0, tilt_deg=10.0),
      BaseStation(name="b", position=(100.0, 50.0, 15.0), yaw_deg=200.0)]


def _angles(v):
    return np.arctan2(np.hypot(v[..., 0], v[..., 1]), v[..., 2]), np.arctan2(v[..., 1], v[..., 0])


def _table(ue_pos, *, extra_nlos_m=None, power_db=-90.0, missing=()):
    """A PathTable whose first path per link is the LOS (or a later path when extra_nlos_m)."""
    rows = []
    E = len(ue_pos)
    for e in range(E):
        for b, bs in enumerate(BS):
            if (e, b) in missing:
                continue
            s = np.array(bs.position)
            d = ue_pos[e] - s
            dist = np.linalg.norm(d)
            th_t, ph_t = _angles(d / dist)
            th_r, ph_r = _angles(-d / dist)
            los_row = dict(epoch=e, bs=b, tau_s=dist / SPEED_OF_LIGHT, theta_t=th_t, phi_t=ph_t,
                           theta_r=th_r, phi_r=ph_r, gain_re=1.0, gain_im=0.0,
                           power_db=power_db, depth=0, los=True, kinds="")
            if extra_nlos_m is not None:
                # LOS blocked: only a reflection arriving extra_nlos_m later, from another angle
                los_row.update(tau_s=(dist + extra_nlos_m) / SPEED_OF_LIGHT, depth=1, los=False,
                               kinds="1", phi_t=ph_t + 0.2)
            rows.append(los_row)
            rows.append(dict(los_row, tau_s=los_row["tau_s"] + 30e-9, power_db=power_db - 6,
                             depth=2, los=False, kinds="1-1"))
    df = pd.DataFrame(rows).sort_values(["epoch", "bs", "tau_s"]).reset_index(drop=True)
    return PathTable(paths=df, t_s=np.arange(E) * 0.1, ue_pos_m=ue_pos,
                     ue_rot=rot_z(np.zeros(E)), bs_names=("a", "b"),
                     bs_pos_m=np.array([b.position for b in BS]),
                     bs_rot=np.stack([bs_rotation(b) for b in BS]), frequency_hz=28e9,
                     materials={})


def _radio(**kw):
    return RadioConfig(base_stations=BS, **kw)


def test_noise_power_is_ktbf():
    # -174 dBm/Hz at 290 K: 400 MHz -> -87.96 dBm, plus the noise figure
    assert noise_power_dbm(400e6, 7.0, 290.0) == pytest.approx(-173.98 + 86.02 + 7, abs=0.01)


def test_errors_are_unbiased_with_the_stated_std():
    rng = np.random.default_rng(1)
    n = 4000
    ue = np.column_stack([rng.uniform(20, 80, n), rng.uniform(-40, 40, n), np.full(n, 1.5)])
    tab = _table(ue, power_db=-110.0)
    radio = _radio(num_subcarriers=64, bandwidth_hz=100e6)
    m = measure(tab, radio, np.random.default_rng(2))
    assert m.valid.all() and m.los.all()
    true_tau = np.linalg.norm(ue[:, None] - tab.bs_pos_m[None], axis=-1) / SPEED_OF_LIGHT
    z = (m.toa_s - true_tau) / m.std_toa_s
    assert abs(z.mean()) < 0.05 and z.std() == pytest.approx(1.0, abs=0.04)
    # std follows the CRLB at the link-budget SNR
    snr_post = radio.tx_power_dbm - 110 - noise_power_dbm(100e6, 7, 290) + 10 * np.log10(64 * 64)
    assert m.snr_db[0, 0] == pytest.approx(snr_post)
    assert m.std_toa_s[0, 0] == pytest.approx(toa_std_s(10 ** (snr_post / 10), 100e6,
                                                        num_subcarriers=64))
    # AoA at the BS array, local frame: normalised errors ~ N(0, 1) in theta and phi
    for b in range(2):
        d_loc = (ue - tab.bs_pos_m[b]) @ tab.bs_rot[b]
        th, ph = _angles(d_loc)
        zt = (m.aoa_theta_rad[:, b] - th) / m.std_aoa_theta_rad[:, b]
        zp = np.angle(np.exp(1j * (m.aoa_phi_rad[:, b] - ph))) / m.std_aoa_phi_rad[:, b]
        assert abs(zt.mean()) < 0.05 and zt.std() == pytest.approx(1.0, abs=0.04)
        assert abs(zp.mean()) < 0.05 and zp.std() == pytest.approx(1.0, abs=0.04)
        assert np.corrcoef(zt, zp)[0, 1] == pytest.approx(m.corr_aoa[:, b].mean(), abs=0.05)
    # a single-antenna UE measures no AoD
    assert np.isnan(m.aod_theta_rad).all()


def test_nlos_first_path_keeps_its_bias():
    ue = np.array([[50.0, 0.0, 1.5]] * 200)
    m = measure(_table(ue, extra_nlos_m=12.0), _radio(), np.random.default_rng(0))
    assert not m.los.any()
    assert m.bias_m == pytest.approx(np.full((200, 2), 12.0), abs=1e-6)
    err = SPEED_OF_LIGHT * m.toa_s - np.linalg.norm(ue[:, None] - m.bs_pos_m[None], axis=-1)
    assert err.mean() == pytest.approx(12.0, abs=0.05)


def test_missing_links_are_nan_not_zero_and_weak_paths_go_undetected():
    ue = np.array([[50.0, 0.0, 1.5]] * 3)
    m = measure(_table(ue, missing={(1, 0)}), _radio(), np.random.default_rng(0))
    assert not m.valid[1, 0] and m.valid.sum() == 5
    assert np.isnan(m.toa_s[1, 0]) and np.isnan(m.aoa_phi_rad[1, 0])
    weak = measure(_table(ue, power_db=-200.0), _radio(), np.random.default_rng(0))
    assert not weak.valid.any()


def test_clock_offset_is_common_to_all_base_stations_and_floors_apply():
    ue = np.array([[50.0, 0.0, 1.5]] * 500)
    from isac_sim.scenario import MeasurementConfig
    radio = _radio(measurement=MeasurementConfig(clock_offset_std_s=5e-9, min_std_toa_s=1e-9,
                                                 min_std_angle_rad=0.01))
    m = measure(_table(ue), radio, np.random.default_rng(3))
    assert m.clock_offset_s.std() == pytest.approx(5e-9, rel=0.1)
    true_tau = np.linalg.norm(ue[:, None] - m.bs_pos_m[None], axis=-1) / SPEED_OF_LIGHT
    err = m.toa_s - true_tau - m.clock_offset_s[:, None]
    assert err.std() == pytest.approx(1e-9, rel=0.1)
    assert (m.std_toa_s >= 1e-9).all() and (m.std_aoa_phi_rad >= 0.01).all()


def test_same_seed_same_numbers():
    ue = np.array([[50.0, 0.0, 1.5]] * 10)
    a = measure(_table(ue), _radio(), np.random.default_rng(5))
    b = measure(_table(ue), _radio(), np.random.default_rng(5))
    np.testing.assert_array_equal(a.toa_s, b.toa_s)
    np.testing.assert_array_equal(a.aoa_phi_rad, b.aoa_phi_rad)


def test_array_orientation_error_is_a_bias_constant_over_the_run():
    # strong links (the CRLB is tiny next to 1 deg): within a run each array's AoA error is the
    # same at every epoch (a bias, no averaging removes it); over runs it has the stated std;
    # the reported std carries it, marked persistent; the draws before it are unchanged
    rng = np.random.default_rng(3)
    n = 40
    ue = np.column_stack([rng.uniform(40, 60, n), rng.uniform(-5, 5, n), np.full(n, 1.5)])
    tab = _table(ue, power_db=-60.0)
    sig = np.deg2rad(1.0)
    phi_bias = []
    for seed in range(40):
        m = measure(tab, _radio(impairments={"bs_orientation_std_deg": 1.0}),
                    np.random.default_rng(seed))
        for b in range(2):
            th, ph = _angles((ue - tab.bs_pos_m[b]) @ tab.bs_rot[b])
            e = np.angle(np.exp(1j * (m.aoa_phi_rad[:, b] - ph)))
            assert e.std() < 0.15 * sig                  # constant over the run
            phi_bias.append(e.mean())
        assert np.allclose(m.bias_std_aoa_phi_rad, sig)
        assert np.all(m.std_aoa_phi_rad >= sig)
    assert np.std(phi_bias) == pytest.approx(sig, rel=0.3)
    ideal = measure(tab, _radio(impairments="none"), np.random.default_rng(0))
    imp = measure(tab, _radio(impairments={"bs_orientation_std_deg": 1.0}),
                  np.random.default_rng(0))
    np.testing.assert_array_equal(ideal.toa_s, imp.toa_s)
    assert ideal.bias_std_aoa_phi_rad is None


def test_base_station_timing_offset_is_a_range_bias_constant_over_the_run():
    rng = np.random.default_rng(4)
    n = 30
    ue = np.column_stack([rng.uniform(40, 60, n), rng.uniform(-5, 5, n), np.full(n, 1.5)])
    tab = _table(ue, power_db=-60.0)
    true_tau = np.linalg.norm(ue[:, None] - tab.bs_pos_m[None], axis=-1) / SPEED_OF_LIGHT
    sig = 1e-9
    offsets = []
    for seed in range(40):
        m = measure(tab, _radio(impairments={"bs_timing_std_s": sig}), np.random.default_rng(seed))
        e = m.toa_s - true_tau
        assert np.all(e.std(axis=0) < 0.1 * sig)               # the same at every epoch
        offsets += list(e.mean(axis=0))
        assert np.allclose(m.bias_std_toa_s, sig) and np.all(m.std_toa_s >= sig)
    assert np.std(offsets) == pytest.approx(sig, rel=0.3)


def _with_echo(table, echo_s, echo_db, phase=1.0):
    """``table`` with each link's second path moved to ``echo_s`` after the first, ``echo_db``
    below it, at ``phase`` [rad] relative to it."""
    df = table.paths.copy()
    first = df.groupby(["epoch", "bs"])["tau_s"].transform("min")
    p0 = df.groupby(["epoch", "bs"])["power_db"].transform("max")
    second = df["depth"].to_numpy() == 2
    amp = 10 ** ((p0 + echo_db) / 20)
    df.loc[second, "tau_s"] = (first + echo_s)[second]
    df.loc[second, "power_db"] = (p0 + echo_db)[second]
    df.loc[second, "gain_re"] = (amp * np.cos(phase))[second] / 10 ** (p0[second] / 20)
    df.loc[second, "gain_im"] = (amp * np.sin(phase))[second] / 10 ** (p0[second] / 20)
    df = df.sort_values(["epoch", "bs", "tau_s"]).reset_index(drop=True)
    return PathTable(**{**table.__dict__, "paths": df})


def _z_std(m, ue):
    err = SPEED_OF_LIGHT * m.toa_s - np.linalg.norm(ue[:, None] - m.bs_pos_m[None], axis=-1)
    return np.nanstd(err / (SPEED_OF_LIGHT * m.std_toa_s))


def test_realistic_receiver_reduces_to_the_crlb_when_the_echo_is_resolved():
    from isac_sim.scenario import GeometricConfig, MeasurementConfig
    ue = np.array([[50.0, 0.0, 1.5]] * 400)
    table = _with_echo(_table(ue, power_db=-128.0), 30e-9, -6.0)          # 12 cells later
    radio = _radio(measurement=MeasurementConfig(geometric=GeometricConfig(receiver="realistic")))
    m = measure(table, radio, np.random.default_rng(1))
    assert m.valid.all() and m.los.all()
    assert _z_std(m, ue) == pytest.approx(1.0, abs=0.1)
    again = measure(table, radio, np.random.default_rng(1))
    np.testing.assert_array_equal(m.toa_s, again.toa_s)


def test_realistic_receiver_errors_exceed_the_crlb_in_an_unresolved_echo():
    # an echo 6 dB down 0.14 resolution cells after the LOS at 31 dB (closer than the chain
    # ever separates two components): the ideal receiver measures the LOS at its bound; the
    # chain (and its emulation) reports the merged, biased component
    from isac_sim.scenario import GeometricConfig, MeasurementConfig
    ue = np.array([[50.0, 0.0, 1.5]] * 400)
    table = _with_echo(_table(ue, power_db=-128.0), 0.35e-9, -6.0)
    ideal = measure(table, _radio(), np.random.default_rng(1))
    real = measure(table, _radio(measurement=MeasurementConfig(
        geometric=GeometricConfig(receiver="realistic"))), np.random.default_rng(1))
    assert _z_std(ideal, ue) == pytest.approx(1.0, abs=0.1)
    assert _z_std(real, ue) > 1.4


def test_doppler_has_its_bound_the_ue_carrier_offset_and_leaves_other_draws_alone():
    """The first path's Doppler: the true shift plus the UE's carrier offset (its clock's
    frequency error times the carrier), with the tone-frequency CRLB over the PRS occasions
    and the floor as its std; a table without Doppler gives none, and the other measurements'
    numbers do not change when Doppler is there (its draw comes last)."""
    rng = np.random.default_rng(4)
    n = 3000
    ue = np.column_stack([rng.uniform(20, 80, n), rng.uniform(-40, 40, n), np.full(n, 1.5)])
    plain = _table(ue, power_db=-105.0)
    df = plain.paths.assign(doppler_hz=np.where(plain.paths.los, 321.0, -50.0))
    table = PathTable(**{**plain.__dict__, "paths": df})
    radio = _radio(measurement={"use": ["toa", "aoa"], "clock_drift_ppm": 0.02,
                                "doppler": {"repetitions": 4, "interval_s": 1e-3,
                                            "min_std_hz": 2.0}})
    m = measure(table, radio, np.random.default_rng(9))
    cfo = 0.02e-6 * 28e9
    assert m.cfo_hz == pytest.approx(np.full(n, cfo))
    rho = 10 ** (m.snr_db / 10)
    std = np.sqrt(6 / ((2 * np.pi * 1e-3) ** 2 * 4 * rho * 15) + 2.0 ** 2)
    np.testing.assert_allclose(m.std_doppler_hz, std, rtol=1e-12)
    z = (m.doppler_hz - 321.0 - cfo) / m.std_doppler_hz
    assert abs(np.nanmean(z)) < 0.06 and np.nanstd(z) == pytest.approx(1.0, abs=0.04)
    without = measure(plain, radio, np.random.default_rng(9))
    assert without.doppler_hz is None
    np.testing.assert_array_equal(without.toa_s, m.toa_s)
    np.testing.assert_array_equal(without.aoa_phi_rad, m.aoa_phi_rad)
