"""The geometric model's realistic receiver (isac_sim/radio/receiver.py) against independent
truth: explicit phasor sums, a brute-force periodogram peak, the CRLB, a planar array's mirror."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.radio.crlb import pilot_delay_std_s
from isac_sim.radio.receiver import codebook_loss, dirichlet, emulate_links, upa_factor
from isac_sim.radio.signal.beams import angles_to_k
from isac_sim.radio.signal.delay import centred_freqs, cfar_threshold
from isac_sim.radio.signal.grid import PilotGrid
from isac_sim.radio.signal.synth import element_yz, steering
from isac_sim.scenario import ArrayConfig, SignalConfig, load_scenario

GRID = PilotGrid(512, 400e6, 2)
SIG = SignalConfig(false_alarm_prob=1e-3)
ARR = ArrayConfig(rows=8, cols=8)
UE = ArrayConfig()
GAMMA = cfar_threshold(GRID.num_pilots * ARR.num_elements * SIG.delay_beams,
                       SIG.false_alarm_prob)


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-3, 3), n=st.integers(1, 40))
def test_dirichlet_is_the_mean_of_centred_phasors(x, n):
    m = np.arange(n) - (n - 1) / 2
    assert dirichlet(x, n) == pytest.approx(np.mean(np.exp(2j * np.pi * x * m)).real, abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(u=st.floats(-0.9, 0.9), v=st.floats(-0.4, 0.4), du=st.floats(-0.3, 0.3),
       dv=st.floats(-0.3, 0.3), rows=st.integers(1, 8), cols=st.integers(1, 8))
def test_upa_factor_is_the_normalised_steering_product(u, v, du, dv, rows, cols):
    yz = element_yz(rows, cols, 0.5)

    def k(uu, vv):
        return np.array([np.sqrt(max(1 - uu * uu - vv * vv, 0.0)), uu, vv])

    a, b = steering(yz, k(u, v)), steering(yz, k(u + du, v + dv))
    want = np.vdot(a, b) / (rows * cols)
    assert upa_factor(du, dv, rows, cols, 0.5) == pytest.approx(want.real, abs=1e-9)
    assert abs(want.imag) < 1e-9


def test_codebook_loss_is_one_on_a_beam_and_worst_half_way():
    step = 1.0 / (2 * 8 * 0.5)              # oversampling 2, 8 columns, half-wavelength
    assert codebook_loss(np.array(3 * step), np.array(0.0), 8, 8, 0.5, 2) == pytest.approx(1)
    worst = codebook_loss(np.array(0.5 * step), np.array(0.0), 8, 8, 0.5, 2)
    assert worst == pytest.approx(dirichlet(0.5 * 0.5 * step, 8) ** 2)
    assert 0.75 < worst < 0.85


def _links(L, rng, tau, amp_db, phase, du=0.0):
    """L links of len(tau) paths: delays ``tau`` [s] after a random start, per-path post-SNR
    ``amp_db`` [dB], phases ``phase`` [rad], the later paths ``du`` off in u."""
    t0 = rng.uniform(1e-7, 5e-7, (L, 1))
    t = t0 + np.asarray(tau)[None, :]
    az = rng.uniform(-0.5, 0.5, (L, 1)) + np.array([0.0] + [du] * (len(tau) - 1))[None, :]
    k = angles_to_k(np.full(t.shape, np.pi / 2), az)
    p0 = rng.uniform(-np.pi, np.pi, (L, 1))
    a = np.sqrt(10 ** (np.asarray(amp_db) / 10) / GRID.num_pilots)[None, :] \
        * np.exp(1j * (p0 + np.asarray(phase)[None, :]))
    return t, a, k


def test_an_unresolved_weak_echo_biases_the_delay_to_the_periodogram_peak():
    # LOS at 24 dB and an echo 14 dB weaker (below the threshold on its own) 0.4 resolution
    # cells later: the chain cannot resolve them, so the first path is the peak of the summed
    # response (brute force)
    rng = np.random.default_rng(3)
    cell = 1 / GRID.bandwidth_hz
    t, a, k = _links(20, rng, [0.0, 0.4 * cell], [24.0, 10.0], [0.0, 0.7])
    r = emulate_links(t, a, k, k, np.ones(t.shape, bool), grid=GRID, arr=ARR, ua=UE, sig=SIG,
                      threshold=GAMMA, tau_start_s=-1e-8, rng=rng)
    assert r.valid.all() and r.merged.all() and not r.crowded.any()
    f = centred_freqs(GRID.num_pilots, GRID.pilot_spacing_hz)
    fine = np.linspace(-0.2, 0.6, 8001) * cell
    for i in range(len(t)):
        z = np.sum(a[i, None, :] * np.exp(-2j * np.pi * f[:, None] * t[i, None, :]), axis=1)
        per = np.abs(np.exp(2j * np.pi * f[None, :] * (t[i, 0] + fine)[:, None]) @ z)
        peak = t[i, 0] + fine[np.argmax(per)]
        assert r.tau_s[i] == pytest.approx(peak, abs=0.002 * cell)
        assert r.tau_s[i] - t[i, 0] > 0.02 * cell          # a real bias, not noise
        assert r.noise_std_s[i] == pytest.approx(
            pilot_delay_std_s(r.snr_true[i] / GRID.num_pilots, GRID.freqs_hz))


def test_a_lone_path_is_unbiased_with_the_crlb_and_a_second_a_cell_away_is_resolved():
    rng = np.random.default_rng(4)
    cell = 1 / GRID.bandwidth_hz
    t, a, k = _links(400, rng, [0.0], [30.0], [0.0])
    r = emulate_links(t, a, k, k, np.ones(t.shape, bool), grid=GRID, arr=ARR, ua=UE, sig=SIG,
                      threshold=GAMMA, tau_start_s=-1e-8, rng=rng)
    assert r.valid.all() and not r.merged.any() and not r.crowded.any()
    ok = ~r.false_alarm                      # an early noise peak at P_fa per link
    assert ok.mean() >= 0.99
    np.testing.assert_allclose(r.tau_s[ok], t[ok, 0])      # noise is the caller's draw
    np.testing.assert_allclose(r.noise_std_s[ok], pilot_delay_std_s(10 ** 3 / GRID.num_pilots,
                                                                    GRID.freqs_hz))
    # the measured SNR scatters as |sqrt(S) + w|^2 / loss around the true 30 dB
    assert np.median(10 * np.log10(r.snr_meas)) == pytest.approx(30.0, abs=0.5)
    # a comparable second path 3 cells away in another direction leaves the first alone
    t2, a2, k2 = _links(50, rng, [0.0, 3 * cell], [30.0, 33.0], [0.0, 1.0], du=0.5)
    r2 = emulate_links(t2, a2, k2, k2, np.ones(t2.shape, bool), grid=GRID, arr=ARR, ua=UE,
                       sig=SIG, threshold=GAMMA, tau_start_s=-1e-8, rng=rng)
    assert r2.valid.all()
    ok = ~r2.false_alarm                     # (P_fa per link: an early noise peak is allowed)
    assert ok.sum() >= 45
    np.testing.assert_allclose(r2.tau_s[ok], t2[ok, 0])


def test_detection_follows_the_threshold_and_below_it_only_false_alarms_remain():
    rng = np.random.default_rng(5)
    rates = []
    for snr in (6.0, 12.0, 16.0, 22.0):
        t, a, k = _links(3000, rng, [0.0], [snr], [0.0])
        r = emulate_links(t, a, k, k, np.ones(t.shape, bool), grid=GRID, arr=ARR, ua=UE,
                          sig=SIG, threshold=GAMMA, tau_start_s=-1e-8, rng=rng)
        rates.append(r.valid.mean())
        if snr == 6.0:
            # far below the threshold: false alarms (P_fa per link) and the Rician tail
            assert r.valid.mean() <= 5 * SIG.false_alarm_prob
    assert rates == sorted(rates)
    assert rates[-1] > 0.99 and 0.05 < rates[1] < 0.7       # 12 dB sits on the threshold


def test_a_back_side_arrival_is_reported_as_its_front_mirror(tmp_path):
    from isac_sim.radio.geometric import GeometricModel
    from isac_sim.radio.trace import PathTable
    import pandas as pd

    scn = load_scenario("scenes/default.yaml", ["radio.measurement.geometric.receiver=realistic"])
    radio = scn.radio.model_copy(update=dict(base_stations=scn.radio.base_stations[:1]))
    R = np.eye(3)                       # array facing +x
    ue = np.array([[-40.0, 10.0, 1.5]])  # behind it
    d = ue[0] - np.array([0.0, 0.0, 25.0])
    r = np.linalg.norm(d)
    th, ph = np.arccos(d[2] / r), np.arctan2(d[1], d[0])
    paths = pd.DataFrame(dict(epoch=[0], bs=[0], tau_s=[r / 299792458.0], theta_t=[th],
                              phi_t=[ph], theta_r=[np.pi - th], phi_r=[ph + np.pi],
                              gain_re=[1e-5], gain_im=[0.0], power_db=[-100.0], depth=[0],
                              los=[True], kinds=[""]))
    table = PathTable(paths=paths, t_s=np.zeros(1), ue_pos_m=ue, ue_rot=np.eye(3)[None],
                      bs_names=("a",), bs_pos_m=np.array([[0.0, 0.0, 25.0]]), bs_rot=R[None],
                      frequency_hz=radio.frequency_hz, materials={})
    m = GeometricModel(radio)(table, np.random.default_rng(0))
    assert m.valid[0, 0]
    assert abs(ph) > np.pi / 2
    assert m.aoa_phi_rad[0, 0] == pytest.approx(np.angle(np.exp(1j * (np.pi - ph))), abs=0.02)


def test_an_unknown_receiver_is_a_one_line_error():
    from isac_sim.geometry.errors import InputError
    with pytest.raises((InputError, ValueError)) as e:
        load_scenario("scenes/default.yaml", ["radio.measurement.geometric.receiver=genie"])
    assert "receiver" in str(e.value)
