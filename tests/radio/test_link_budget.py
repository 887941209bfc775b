"""The shared link budget against closed forms (kTBF, array gains, floors, first paths)."""

import numpy as np
import pandas as pd
import pytest

from isac_sim.radio.link_budget import BOLTZMANN, LinkBudget, first_detected_paths, \
    leakage_angle_cov, noise_power_dbm, toa_std_with_floors, with_angle_floor
from isac_sim.scenario import ArrayConfig, BaseStation, RadioConfig


def _radio(**kw):
    bs = [BaseStation(name="a", position=(0.0, 0.0, 10.0), array=ArrayConfig(rows=8, cols=8)),
          BaseStation(name="b", position=(50.0, 0.0, 10.0), array=ArrayConfig(rows=4, cols=2))]
    return RadioConfig(base_stations=bs, **kw)


def test_noise_power_is_minus_174_dbm_per_hz_at_290_k():
    # k T at 290 K is 4.0e-21 W/Hz = -173.98 dBm/Hz
    assert noise_power_dbm(1.0, 0.0, 290.0) == pytest.approx(-173.975, abs=1e-3)
    # scales with 10 log10(B) and adds the noise figure
    assert noise_power_dbm(400e6, 7.0, 290.0) == pytest.approx(-173.975 + 86.021 + 7.0,
                                                               abs=1e-3)
    # and with the temperature: k T B in watts, +30 dB for dBm
    assert noise_power_dbm(1e6, 3.0, 100.0) == pytest.approx(
        10 * np.log10(BOLTZMANN * 100.0 * 1e6) + 30 + 3, abs=1e-12)


def test_budget_of_a_configuration():
    radio = _radio(tx_power_dbm=23.0, bandwidth_hz=100e6, num_subcarriers=256,
                   noise_figure_db=9.0, ue_array=ArrayConfig(rows=1, cols=2))
    lb = LinkBudget.from_radio(radio)
    n0 = -173.975 + 80.0 + 9.0
    assert lb.noise_dbm == pytest.approx(n0, abs=1e-3)
    assert lb.ue_elements == 2 and list(lb.bs_elements) == [64, 8]
    # per-element SNR = P_tx |a|^2 / N0
    p = np.array([-100.0, -120.0])
    assert lb.element_snr_db(p) == pytest.approx(23.0 + p - n0, abs=1e-3)
    # post-processing gain N M_ue M_bs
    post = lb.post_snr_db(np.array([0.0, 0.0]), np.array([0, 1]))
    assert post == pytest.approx(10 * np.log10([256 * 2 * 64, 256 * 2 * 8]))
    # the amplitude scale's square is the per-sample SNR of a unit path gain, times the boost:
    # P_tx / (k T B F) in watts
    snr_unit = 1e-3 * 10 ** 2.3 / (BOLTZMANN * 290.0 * 100e6 * 10 ** 0.9)
    assert lb.amplitude_scale(2.0) ** 2 == pytest.approx(2.0 * snr_unit, rel=1e-12)
    # the linear form with K pilots and boost N / K equals the dB form
    g2 = 10 ** (p / 10)
    K = 128
    lin = lb.path_snr_post(g2, np.array([0, 1]), lb.amplitude_scale(256 / K), K)
    db = lb.post_snr_db(lb.element_snr_db(p), np.array([0, 1]))
    assert 10 * np.log10(lin) == pytest.approx(db, abs=1e-9)


def test_floors_add_in_quadrature():
    assert toa_std_with_floors(np.array([3.0, 0.0]), 4.0) == pytest.approx([5.0, 4.0])
    assert toa_std_with_floors(np.array(2.0), 3.0, 6.0) == pytest.approx(7.0)
    assert toa_std_with_floors(np.array([1.5])) == pytest.approx([1.5])
    cov = np.array([[[1.0, 0.5], [0.5, 2.0]], [[np.inf, np.inf], [np.inf, np.inf]]])
    out = with_angle_floor(cov, 0.1)
    assert out[0] == pytest.approx(np.array([[1.01, 0.5], [0.5, 2.01]]))
    assert np.isinf(out[1]).all()
    assert cov[0, 0, 0] == 1.0                           # the input is not modified


def test_first_detected_path_is_the_earliest_above_threshold():
    df = pd.DataFrame(dict(epoch=[0, 0, 0, 1, 1, 2], bs=[0, 0, 1, 0, 1, 1],
                           tau_s=[1.0, 2.0, 1.5, 1.0, 3.0, 0.5],
                           los=[True, False, False, True, True, False]))
    snr = np.array([-5.0, 10.0, 3.0, 1.0, -1.0, 20.0])
    first = first_detected_paths(df, snr >= 0.0, (4, 2), snr=snr)
    assert first.valid.tolist() == [[True, True], [True, False], [False, True],
                                    [False, False]]
    tau = first.grid(first.column("tau_s"))
    assert tau[0].tolist() == [2.0, 1.5]                 # the earlier path at (0, 0) is weak
    assert tau[1, 0] == 1.0 and tau[2, 1] == 0.5 and np.isnan(tau[3]).all()
    assert first.grid(first.column("snr"))[0, 0] == 10.0
    assert first.grid(first.column("los"), False, bool).tolist() == [
        [False, False], [True, False], [False, False], [False, False]]
    vec = first.grid(np.ones((len(first.epoch), 3)))
    assert vec.shape == (4, 2, 3) and np.isnan(vec[3]).all()


def test_leakage_angle_cov_closed_form_at_broadside():
    """At broadside (theta = 90 deg, phi = 0) u = sin(phi) and v = cos(theta) move one angle
    each with unit slope, so the stds are the spatial-frequency ones: leakage * rho / (N d)."""
    k_db = np.array([6.0, 0.0, -10.0])
    cov = leakage_angle_cov(np.full(3, np.pi / 2), np.zeros(3), 8, 4, 0.5, k_db, 0.01)
    rho = 10 ** (-k_db / 20)
    np.testing.assert_allclose(np.sqrt(cov[:, 1, 1]), 0.01 * rho / (4 * 0.5), rtol=1e-12)
    np.testing.assert_allclose(np.sqrt(cov[:, 0, 0]), 0.01 * rho / (8 * 0.5), rtol=1e-12)
    np.testing.assert_allclose(cov[:, 0, 1], 0.0, atol=1e-20)


def test_leakage_angle_cov_edge_cases():
    th, ph = np.full(4, 1.3), np.full(4, 0.2)
    k_db = np.array([np.inf, np.nan, -80.0, 0.0])      # no other path, no estimate, huge rest
    cov = leakage_angle_cov(th, ph, 8, 8, 0.5, k_db, 0.01)
    assert np.all(cov[:2] == 0.0)                       # nothing to leak / nothing measured
    # capped at one beam half-width in spatial frequency (the estimate stays in its beam)
    cap = leakage_angle_cov(th[:1], ph[:1], 8, 8, 0.5, np.array([20 * np.log10(0.01)]), 0.01)
    np.testing.assert_allclose(cov[2], cap[0], rtol=1e-12)
    assert np.all(leakage_angle_cov(th, ph, 8, 8, 0.5, k_db, 0.0) == 0.0)   # switched off
    nan_angles = leakage_angle_cov(np.array([np.nan]), np.array([0.1]), 8, 8, 0.5,
                                   np.array([0.0]), 0.01)
    assert np.all(nan_angles == 0.0)
