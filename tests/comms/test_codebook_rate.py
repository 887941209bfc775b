"""Codebook, channel, rate and overhead against closed forms and a second implementation."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.comms.beams import candidate_beams, select, sigma_points
from isac_sim.comms.channel import beam_gains, subcarrier_offsets_hz
from isac_sim.comms.codebook import (best_beam_towards, dft_codebook, element_coords,
                                     steering)
from isac_sim.comms.overhead import ofdm_symbol_s, training_overhead
from isac_sim.comms.rate import MCS_SE, nr_mcs, nr_se, shannon_se

# TS 38.214 Table 5.1.3.1-2, the "spectral efficiency" column as printed (4 decimals)
SPEC_SE = [0.2344, 0.3770, 0.6016, 0.8770, 1.1758, 1.4766, 1.6953, 1.9141, 2.1602, 2.4063,
           2.5703, 2.7305, 3.0293, 3.3223, 3.6094, 3.9023, 4.2129, 4.5234, 4.8164, 5.1152,
           5.3320, 5.5547, 5.8906, 6.2266, 6.5703, 6.9141, 7.1602, 7.4063]


def _k(u):
    u = np.atleast_2d(u)
    return np.concatenate([np.sqrt(1 - np.sum(u ** 2, -1, keepdims=True)), u], -1)


def test_dft_codebook_size_orthogonality_and_peak_gain():
    cb = dft_codebook(8, 8, 0.5)
    # beams at u = ±1/8, ±3/8, ±5/8, ±7/8 per axis, inside the unit disc: counted by hand
    axis = [(2 * i + 1) / 8 for i in range(-4, 4)]
    assert cb.size == sum(a * a + b * b <= 1 for a, b in itertools.product(axis, axis)) == 52
    # half-wavelength DFT beams are orthonormal
    np.testing.assert_allclose(cb.weights.conj() @ cb.weights.T, np.eye(cb.size), atol=1e-12)
    # each beam's gain towards its own direction is the array gain M
    coords = element_coords(8, 8, 0.5)
    g = np.abs(np.einsum("cm,cm->c", steering(coords, _k(cb.u)), cb.weights)) ** 2
    np.testing.assert_allclose(g, 64.0, rtol=1e-12)
    assert np.array_equal(best_beam_towards(cb, coords, _k(cb.u)), np.arange(cb.size))
    # oversampling 2 per axis: four times the grid, still inside the visible region
    assert dft_codebook(8, 8, 0.5, (2, 2)).size > 3 * cb.size
    assert dft_codebook(1, 1, 0.5).size == 1


@given(rows=st.integers(1, 8), cols=st.integers(1, 8), ov=st.integers(1, 3),
       d=st.sampled_from([0.5, 0.7]))
@settings(max_examples=40, deadline=None)
def test_codebook_beams_are_unit_norm_and_visible(rows, cols, ov, d):
    cb = dft_codebook(rows, cols, d, (ov, ov))
    assert cb.size >= 1
    np.testing.assert_allclose(np.linalg.norm(cb.weights, axis=1), 1.0, rtol=1e-12)
    assert np.all(np.sum(cb.u ** 2, 1) <= 1 + 1e-9)


def test_one_path_gain_is_flat_and_two_paths_match_a_direct_sum():
    coords = element_coords(4, 4, 0.5)
    cb = dft_codebook(4, 4, 0.5)
    rng = np.random.default_rng(3)
    f = subcarrier_offsets_hz(1024, 390625.0, 16)
    k1 = _k([0.2, -0.1])
    g1 = np.array([1e-5 * np.exp(0.4j)])
    one = beam_gains(g1, np.array([3e-7]), k1, _k([0, 0]), coords, np.zeros((1, 2)),
                     cb.weights, f)
    expect = np.abs(g1[0]) ** 2 * np.abs(steering(coords, k1)[0] @ cb.weights.T) ** 2
    np.testing.assert_allclose(one, np.broadcast_to(expect, one.shape), rtol=1e-12)
    # two paths, a 2x2 UE: by explicit loops over subcarriers, UE elements and BS elements
    g = rng.normal(size=2) + 1j * rng.normal(size=2)
    tau = np.array([2e-7, 2.4e-7])
    kt, kr = _k([[0.3, 0.1], [-0.5, 0.2]]), _k([[0.1, 0.0], [-0.2, 0.4]])
    ue = element_coords(2, 2, 0.5)
    got = beam_gains(g, tau, kt, kr, coords, ue, cb.weights, f)
    for ki, fk in enumerate(f[:4]):
        for c in range(0, cb.size, 5):
            tot = 0.0
            for n in range(4):
                y = 0j
                for m in range(16):
                    for p in range(2):
                        y += (g[p] * np.exp(2j * np.pi * (kt[p, 1:] @ coords[m]))
                              * np.exp(2j * np.pi * (kr[p, 1:] @ ue[n]))
                              * np.exp(-2j * np.pi * fk * tau[p]) * cb.weights[c, m])
                tot += abs(y) ** 2
            assert got[ki, c] == pytest.approx(tot, rel=1e-10)


def test_mcs_table_and_link_abstraction():
    np.testing.assert_allclose(MCS_SE, SPEC_SE, atol=6e-5)
    # the highest MCS with Q_m R <= alpha C, at the boundaries and just below
    alpha = 0.6
    for i, se in enumerate(MCS_SE):
        assert nr_mcs(se / alpha * (1 + 1e-12), alpha) == i
        assert nr_mcs(se / alpha * (1 - 1e-9), alpha) == i - 1
    assert nr_mcs(100.0, alpha) == 27 and nr_se(-1) == 0.0
    assert nr_se(27) == pytest.approx(7.4063, abs=1e-4)
    # Shannon on a flat channel at 0 dB: 1 bit/s/Hz
    assert shannon_se(np.ones(8)) == pytest.approx(1.0)


def test_ofdm_symbol_and_ssb_sweep_overhead():
    # NR 120 kHz: (2048 + 144) / 2048 / 120 kHz = 8.919 us; 64 SSBs of 4 symbols in 20 ms
    assert ofdm_symbol_s(120e3) == pytest.approx(8.9193e-6, rel=1e-4)
    assert training_overhead(64, 4, 120e3, 20e-3) == pytest.approx(64 * 4 * 8.9193e-6 / 20e-3,
                                                                   rel=1e-4)


def test_sigma_points_and_candidates():
    cov = np.diag([4.0, 1.0, 0.0])
    pts = sigma_points(np.zeros(3), cov, 0.95)
    s = np.sqrt(7.814727903251178)            # chi2(3) 95 % quantile
    assert pts.shape == (7, 3)
    np.testing.assert_allclose(np.sort(np.abs(pts[:, 0])), np.sort([0, 0, 0, 0, 0, 2 * s, 2 * s]),
                               atol=1e-12)
    coords = element_coords(8, 8, 0.5)
    cb = dft_codebook(8, 8, 0.5)
    bs, R = np.zeros(3), np.eye(3)
    ue = np.array([50.0, 10.0, -5.0])
    one = candidate_beams(ue, np.zeros((3, 3)), bs, R, coords, cb, 0.95, 7)
    k = ue / np.linalg.norm(ue)
    assert list(one) == [int(best_beam_towards(cb, coords, k[None])[0])]
    wide = candidate_beams(ue, np.diag([400.0, 400.0, 25.0]), bs, R, coords, cb, 0.95, 7)
    assert wide[0] == one[0] and 1 < len(wide) <= 7 and len(set(wide)) == len(wide)
    rsrp = np.array([[1.0, 5.0, 2.0], [4.0, 0.0, 9.0]])
    assert select(rsrp, [np.array([0, 2]), np.array([1])]) == (0, 2)
    assert select(rsrp, [np.array([0, 2]), np.array([0])]) == (1, 0)
    assert select(rsrp, [np.arange(3), np.arange(3)]) == (1, 2)
    assert select(rsrp, [np.array([1]), np.array([], int)]) == (0, 1)
