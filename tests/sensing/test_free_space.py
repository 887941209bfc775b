"""A point target in free space through Sionna's RCS solver (no mocks): the echo's delay,
Doppler and direction at their closed forms, its power at the radar equation, and the radar
chain's estimates at the target."""

import numpy as np
import pytest

from isac_sim.comms.codebook import dft_codebook, element_coords
from isac_sim.llvm import use_variant
from isac_sim.pipeline.sensing import _echo_paths
from isac_sim.radio.trace import _orientation, _planar_array, bs_rotation, element_positions_m
from isac_sim.scenario import ArrayConfig, BaseStation
from isac_sim.sensing.cfar import ca_cfar, local_peaks
from isac_sim.sensing.estimate import estimate_path
from isac_sim.sensing.geometry import target_position
from isac_sim.sensing.radar import (SPEED_OF_LIGHT, RadarGrid, add_noise, echo_samples, hann,
                                    notch_bins, range_doppler, remove_static)

F = 28e9
LAM = SPEED_OF_LIGHT / F
SIGMA = 10.0                                       # m^2
TARGET = np.array([40.0, 25.0, 1.0])
VELOCITIES = {False: np.array([-8.0, 3.0, 0.0]), True: np.array([0.0, -8.0, 0.0])}
"""Each well outside the clutter filter's blind zone (about 3 Doppler bins)."""


def _solve(tx_pos, rx_pos, bs, velocity):
    use_variant("radio")
    from sionna.rt import Receiver, Transmitter, load_scene
    from sionna.rt.rcs import ConstantRCSSensingTarget, RCSSolver

    scene = load_scene()                           # empty: free space
    scene.frequency = F
    R = bs_rotation(bs)
    scene.tx_array = _planar_array(bs.array)
    scene.rx_array = _planar_array(bs.array)
    scene.add(Transmitter("tx", position=[float(v) for v in tx_pos],
                             orientation=list(_orientation(R))))
    scene.add(Receiver("rx", position=[float(v) for v in rx_pos],
                          orientation=list(_orientation(R))))
    tgt = ConstantRCSSensingTarget("t", sigma=SIGMA, position=[float(v) for v in TARGET])
    scene.add(tgt)
    tgt.velocity = [float(v) for v in velocity]
    paths = RCSSolver()(scene, max_depth=1, samples_per_sp=20_000, buffer_size_per_sp=2000,
                        seed=1)
    el0 = element_positions_m(bs.array, LAM, R)[0]
    return _echo_paths(paths, LAM, el0, el0, TARGET[None, :2]), R


@pytest.mark.parametrize("bistatic", [False, True])
def test_point_target_echo_at_closed_forms_and_estimated_back(bistatic):
    bs = BaseStation(name="r", position=(0.0, 0.0, 10.0), yaw_deg=30.0, tilt_deg=5.0,
                     array=ArrayConfig(rows=4, cols=4, pattern="iso"))
    rx = np.array(bs.position)
    tx = np.array([70.0, -10.0, 12.0]) if bistatic else rx + np.array([0.0, 0.0, 0.25])
    ech, R = _solve(tx, rx, bs, VELOCITIES[bistatic])
    assert ech is not None and len(ech["tau"]) == 1 and ech["direct"][0]
    d_t, d_r = np.linalg.norm(TARGET - tx), np.linalg.norm(TARGET - rx)
    np.testing.assert_allclose(ech["tau"][0] * SPEED_OF_LIGHT, d_t + d_r, rtol=1e-6)
    # Doppler of a bistatic path: -(v . (u_t + u_r)) / lambda, u_* from tx / rx to the target
    u_t, u_r = (TARGET - tx) / d_t, (TARGET - rx) / d_r
    assert ech["doppler"][0] == pytest.approx(-(VELOCITIES[bistatic] @ (u_t + u_r)) / LAM,
                                              rel=1e-4)
    np.testing.assert_allclose(ech["k_r"][0], u_r, atol=1e-5)
    # radar equation, isotropic antennas: |a|^2 = lambda^2 sigma / ((4 pi)^3 d_t^2 d_r^2)
    expect = LAM ** 2 * SIGMA / ((4 * np.pi) ** 3 * d_t ** 2 * d_r ** 2)
    assert abs(ech["gain"][0]) ** 2 == pytest.approx(expect, rel=1e-3)
    # the chain on the traced echo: detection, ML estimates, position
    grid = RadarGrid(512, 781250.0, 32, 1e-4, F)
    coords, cb = element_coords(4, 4, 0.5), dft_codebook(4, 4, 0.5)
    snr_amp = np.sqrt(10 ** ((30 - (-174 + 10 * np.log10(400e6) + 7)) / 10))
    rng = np.random.default_rng(3)
    s = echo_samples(grid, ech["gain"] * snr_amp, ech["tau"], ech["doppler"], ech["k_r"] @ R,
                     coords)
    s = remove_static(add_noise(s, rng))
    P = np.abs(range_doppler(np.tensordot(cb.weights, s, axes=(1, 0)))) ** 2
    h, _ = ca_cfar(P, (2, 2), (6, 3), 1e-6, window=(hann(512), hann(32)),
                   excluded_doppler=notch_bins(32))
    c = int(np.argmax(P.reshape(cb.size, -1).max(1)))
    r, dd = max(local_peaks(P[c], h[c]), key=lambda x: P[c, x[0], x[1]])
    e = estimate_path(s, cb.weights[c], coords, grid, (r, dd), cb.u[c])
    assert abs(e.tau_s - ech["tau"][0]) < 4 * e.std_tau_s
    assert abs(e.doppler_hz - ech["doppler"][0]) < 4 * e.std_doppler_hz
    p = target_position(SPEED_OF_LIGHT * e.tau_s, e.u, rx, R, tx)
    assert np.linalg.norm(p - TARGET) < 0.5
