"""OFDM radar processing against closed forms and Monte Carlo: CFAR false-alarm rate, estimator
RMSE against the Cramér–Rao bound, target geometry, OSPA and tracking."""

import numpy as np
import pytest
from scipy.stats import binomtest

from isac_sim.comms.codebook import dft_codebook, element_coords
from isac_sim.sensing.cfar import (bin_correlation, ca_cfar, exact_threshold_factor,
                                   local_peaks, threshold_factor, training_cells)
from isac_sim.sensing.estimate import estimate_path
from isac_sim.sensing.geometry import position_covariance, target_position
from isac_sim.sensing.radar import (SPEED_OF_LIGHT, RadarGrid, add_noise, echo_samples, hann,
                                    notch_bins, range_doppler, remove_static)
from isac_sim.sensing.tracking import gospa, ospa, track
from isac_sim.scenario import TrackerConfig

GRID = RadarGrid(256, 1.5625e6, 32, 1e-4, 28e9)


def _k(u):
    u = np.asarray(u, float)
    return np.concatenate([[np.sqrt(1 - u @ u)], u])[None]


def test_exact_threshold_reduces_to_the_independent_formula():
    g, t = (1, 1), (3, 2)
    white = exact_threshold_factor(1e-6, g, t, (0.0, 1.0, 0.0), (0.0, 1.0, 0.0))
    assert white == pytest.approx(threshold_factor(1e-6, training_cells(g, t)), rel=1e-6)
    # the Hann taper correlates neighbouring bins as -2/3 and 1/6
    rho = bin_correlation(hann(1000), 3)
    np.testing.assert_allclose(rho.real, [0, 1 / 6, -2 / 3, 1, -2 / 3, 1 / 6, 0], atol=3e-3)


@pytest.mark.parametrize("window, mti", [(False, False), (True, False), (True, True)])
def test_cfar_false_alarm_rate_within_its_binomial_interval(window, mti):
    rng = np.random.default_rng(11)
    pfa = 1e-4
    hits = tests = 0
    for _ in range(6):
        s = add_noise(np.zeros((8, GRID.num_subcarriers, GRID.num_symbols), np.complex64), rng)
        if mti:
            s = remove_static(s)
        rd = range_doppler(s, window="hann" if window else "none")
        P = rd.real ** 2 + rd.imag ** 2
        notch = notch_bins(GRID.num_symbols) if mti else None
        h, _ = ca_cfar(P, (2, 2), (6, 3), pfa,
                       window=(hann(GRID.num_subcarriers), hann(GRID.num_symbols)) if window
                       else None, excluded_doppler=notch)
        hits += int(h.sum())
        tests += int(P.shape[0] * P.shape[1] * (P.shape[2] - (0 if notch is None else notch.sum())))
    ci = binomtest(hits, tests, pfa).proportion_ci(0.95)
    assert ci.low <= pfa <= ci.high, (hits, tests)


def test_delay_doppler_rmse_within_1p5_of_the_bound_above_threshold():
    rows, cols = 4, 4
    coords, cb = element_coords(rows, cols, 0.5), dft_codebook(rows, cols, 0.5)
    rng = np.random.default_rng(5)
    u_true = np.array([0.21, -0.13])
    tau, nu = 2 * 41.3 / SPEED_OF_LIGHT, 905.0
    amp = np.sqrt(10 ** (-20 / 10))        # per-sample SNR -20 dB: post-integration 32 dB
    err, bound = [], []
    for _ in range(60):
        s = echo_samples(GRID, np.array([amp * np.exp(2j * np.pi * rng.random())]),
                         np.array([tau]), np.array([nu]), _k(u_true), coords)
        s = remove_static(add_noise(s, rng))
        y = np.tensordot(cb.weights, s, axes=(1, 0))
        P = np.abs(range_doppler(y)) ** 2
        h, _ = ca_cfar(P, (2, 2), (6, 3), 1e-6, window=(hann(256), hann(32)),
                       excluded_doppler=notch_bins(32))
        c = int(np.argmax(P.reshape(cb.size, -1).max(1)))
        pk = local_peaks(P[c], h[c])
        assert len(pk)                                     # above the detection threshold
        r, d = max(pk, key=lambda rd: P[c, rd[0], rd[1]])
        e = estimate_path(s, cb.weights[c], coords, GRID, (r, d), cb.u[c])
        err.append((e.tau_s - tau, e.doppler_hz - nu, *(e.u - u_true)))
        bound.append((e.std_tau_s, e.std_doppler_hz, *e.std_u))
    rmse = np.sqrt(np.mean(np.square(err), 0))
    crlb = np.sqrt(np.mean(np.square(bound), 0))
    assert np.all(rmse[:2] <= 1.5 * crlb[:2]), rmse / crlb
    assert np.all(rmse[:2] >= 0.7 * crlb[:2]), rmse / crlb    # a bound is not beaten
    assert np.all(rmse[2:] <= 1.5 * crlb[2:]), rmse / crlb


def test_bistatic_position_and_its_covariance():
    rx, tx = np.array([0.0, 0.0, 10.0]), np.array([60.0, -20.0, 12.0])
    target = np.array([25.0, 30.0, 1.0])
    R = np.eye(3)
    k = (target - rx) / np.linalg.norm(target - rx)
    L = np.linalg.norm(target - rx) + np.linalg.norm(target - tx)
    np.testing.assert_allclose(target_position(L, k[1:], rx, R, tx), target, atol=1e-9)
    np.testing.assert_allclose(target_position(2 * np.linalg.norm(target - rx), k[1:], rx, R, rx),
                               target, atol=1e-9)                    # monostatic: r = L/2
    C = position_covariance(L, k[1:], 0.1, np.array([1e-3, 1e-3]), rx, R, tx)
    rng = np.random.default_rng(2)
    draws = np.array([target_position(L + 0.1 * rng.standard_normal(),
                                      k[1:] + 1e-3 * rng.standard_normal(2), rx, R, tx)
                      for _ in range(4000)])
    np.testing.assert_allclose(np.cov(draws.T), C, rtol=0.1, atol=1e-4)


def test_ospa_closed_form_and_tracker_follows_two_targets():
    assert ospa(np.zeros((0, 2)), np.zeros((0, 2)), 10.0) == 0.0
    assert ospa(np.array([[0.0, 0.0]]), np.array([[3.0, 4.0]]), 10.0) == pytest.approx(5.0)
    # one missed target of two: (5 + c) / 2 with p = 1
    assert ospa(np.array([[0.0, 0.0]]), np.array([[3.0, 4.0], [50, 50]]), 10.0) == \
        pytest.approx(7.5)
    # GOSPA (p = 1, alpha = 2): 5 m for the pair, c/2 for the missed one; one false one too
    assert gospa(np.array([[0.0, 0.0]]), np.array([[3.0, 4.0], [50, 50]]), 10.0) == \
        pytest.approx(5.0 + 5.0)
    assert gospa(np.array([[0.0, 0.0], [-40, 0]]), np.array([[3.0, 4.0], [50, 50]]), 10.0) == \
        pytest.approx(5.0 + 5.0 + 5.0)
    rng = np.random.default_rng(0)
    frames, truth = [], []
    for i in range(20):
        t = 0.5 * i
        xy = np.array([[5.0 * t, 0.0], [100.0, 3.0 * t]])
        truth.append(xy)
        # two radars see both cars: each radar's detections are one scan of the frame
        frames.append((t, [(xy + 0.2 * rng.standard_normal(xy.shape),
                            np.tile(0.04 * np.eye(2), (2, 1, 1))) for _ in range(2)]))
    out = track(frames, TrackerConfig())
    assert all(len(f["ids"]) == 2 for f in out[2:])   # 3 hits (2 radars): confirmed, no twins
    assert len({i for f in out for i in f["ids"]}) == 2
    d = [ospa(f["state"][:, [0, 2]], xy, 10.0) for f, xy in zip(out[2:], truth[2:])]
    assert np.mean(d) < 0.5
