"""AoA-bias states (an array's calibration error, constant over a run): the layout, the
measurement model's Jacobian against finite differences, the Gauss-Markov prediction's
stationary variance, and a filter that stays consistent where a white-noise one does not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fusion import AoA, FilterConfig, GateConfig, Measurement, ProcessNoise, StateLayout, nees, \
    run_filter
from fusion.motion import predict_cv
from fusion.simulate import default_base_stations, simulate_drive, simulate_radio, simulate_vo

QUIET = ProcessNoise(pos_std_m_per_sqrt_s=0.0, yaw_std_rad_per_sqrt_s=0.0,
                     scale_std_per_sqrt_s=0.0)
P0 = np.diag([0.5, 0.5, 0.5, 0.02, 1.0, 1.0, 1.0, 0.1, 0.2]) ** 2


def test_layout_places_the_bias_pairs_after_the_clock():
    lay = StateLayout(clock=True, aoa_bias=2)
    assert lay.dim == 14
    assert lay.names[9:] == ("clock", "b_theta_0", "b_phi_0", "b_theta_1", "b_phi_1")
    assert lay.aoa_bias_index(1) == 12
    assert StateLayout(aoa_bias=1).aoa_bias_index(0) == 9
    with pytest.raises(IndexError):
        lay.aoa_bias_index(2)


def _fd_jacobian(m, x, h=1e-6):
    """Central finite differences of ``m.h`` at ``x``."""
    J = np.zeros((m.dim, len(x)))
    for k in range(len(x)):
        e = np.zeros(len(x))
        e[k] = h
        J[:, k] = (m.h(x + e) - m.h(x - e)) / (2 * h)
    return J


def test_aoa_with_a_bias_state_adds_it_and_its_jacobian_matches_finite_differences():
    bs = default_base_stations()[1]
    m = AoA(bs.pos_m, bs.R_world_array, np.eye(2) * 1e-4, bias_index=9)
    x = np.zeros(11)
    x[:3] = [12.0, 3.0, 1.5]
    x[9:] = [0.01, -0.02]
    plain = AoA(bs.pos_m, bs.R_world_array, np.eye(2) * 1e-4)
    np.testing.assert_allclose(m.h(x), plain.h(x) + [0.01, -0.02], atol=1e-15)
    np.testing.assert_allclose(m.H(x), _fd_jacobian(m, x), atol=1e-7)


def test_gauss_markov_bias_keeps_its_stationary_variance_and_decays():
    q = replace(QUIET, aoa_bias_std_rad=(0.02, 0.03), aoa_bias_time_s=5.0)
    x = np.zeros(11)
    x[9:] = [0.04, -0.06]
    P = np.diag([1.0] * 9 + [0.02 ** 2, 0.03 ** 2])
    for _ in range(50):                     # 5 s in 0.1 s steps
        x, F, Q = predict_cv(x, 0.1, q)
        P = F @ P @ F.T + Q
    np.testing.assert_allclose(np.diag(P)[9:], [0.02 ** 2, 0.03 ** 2], rtol=1e-9)
    np.testing.assert_allclose(x[9:], np.array([0.04, -0.06]) * np.exp(-1.0), rtol=1e-9)


def _drive(seed, kinds, **radio_kw):
    """15 s drive: VO at 10 Hz, radio of three base stations at 4 Hz (``kinds``)."""
    rng = np.random.default_rng(seed)
    truth = simulate_drive(15.0)
    vo = simulate_vo(rng, truth, np.round(np.arange(0.0, 15.0 + 1e-9, 0.1), 3))
    raw, _, _ = simulate_radio(rng, truth, np.round(np.arange(0.033, 15.0, 0.25), 3),
                               default_base_stations(), kinds=kinds, **radio_kw)
    return rng, truth, vo, raw


def _horizontal_nees(truth, vo, meas, layout, q, bias_var):
    """Run the filter from the truth with bias states of prior variances ``bias_var``; return
    the horizontal NEES over the second half."""
    P = np.zeros((layout.dim, layout.dim))
    P[:9, :9] = P0
    P[9:, 9:] = np.diag(bias_var) if len(bias_var) else P[9:, 9:]
    x0 = np.zeros(layout.dim)
    x0[:9] = truth.state([0.0], scale=1.0)[0]
    res = run_filter(x0, P, 0.0, vo=vo, measurements=meas, config=FilterConfig(
        layout=layout, noise=q, gate=GateConfig(probability=None, recover_after_s=None)))
    xt = np.zeros_like(res.x)
    xt[:, :9] = truth.state(res.t_s)
    return nees(xt, res.x, res.P, idx=[0, 1])[len(res.t_s) // 2:]


def _biased_run(seed, with_states: bool, sigma_b=0.02, white=0.005):
    """ToA + AoA whose AoAs carry a bias drawn once per run (``sigma_b`` [rad] per angle) on
    top of white noise ``white``; without states the filter is told the total variance."""
    rng, truth, vo, raw = _drive(seed, ("toa", "aoa"), angle_std_rad=white)
    bias = rng.normal(0.0, sigma_b, (3, 2))
    meas = []
    for m in raw:
        if m.model.kind == "aoa":
            b = int(m.model.source)
            model = AoA(m.model.s, m.model.Rwa, m.model.R, source=b, bias_index=9 + 2 * b) \
                if with_states else AoA(m.model.s, m.model.Rwa,
                                        m.model.R + np.eye(2) * sigma_b ** 2, source=b)
            m = Measurement(m.t_s, model, m.z + bias[b])
        meas.append(m)
    n_b = 3 if with_states else 0
    q = replace(QUIET, aoa_bias_std_rad=(sigma_b,) * (2 * n_b), aoa_bias_time_s=1e6)
    return _horizontal_nees(truth, vo, meas, StateLayout(aoa_bias=n_b), q,
                            [sigma_b ** 2] * (2 * n_b))


@pytest.mark.parametrize("run", ["aoa", "range"])
def test_bias_states_keep_the_filter_consistent_where_white_noise_does_not(run):
    f = {"aoa": _biased_run, "range": _range_biased_run}[run]
    with_states = np.mean([f(s, True).mean() for s in range(12)])
    white = np.mean([f(s, False).mean() for s in range(12)])
    # horizontal NEES, 2 dof: the bias states' filter at its expected value, the white one
    # (told the total variance) more than twice over it
    assert 0.7 * 2 <= with_states <= 1.3 * 2, with_states
    assert white > 2.0 * 2, white


def test_range_bias_state_layout_and_jacobian():
    from fusion import ToA, TDoA
    lay = StateLayout(clock=True, aoa_bias=1, toa_bias=2)
    assert lay.dim == 14 and lay.toa_bias_index(1) == 13
    assert lay.names[-2:] == ("b_range_0", "b_range_1")
    bs = default_base_stations()[0]
    x = np.zeros(14)
    x[:3] = [12.0, 3.0, 1.5]
    x[9], x[13] = 2.0, 0.4
    for m, extra in ((ToA(bs.pos_m, 0.1, bias_index=13), 0.4),
                     (TDoA(bs.pos_m, 0.1, bias_index=13), 2.4)):
        assert m.h(x)[0] == pytest.approx(np.linalg.norm(x[:3] - bs.pos_m) + extra)
        J = np.array([(m.h(x + e)[0] - m.h(x - e)[0]) / 2e-6 for e in np.eye(14) * 1e-6])
        np.testing.assert_allclose(m.H(x)[0], J, atol=1e-7)


def _range_biased_run(seed, with_states: bool, sigma_b=0.5, white=0.05):
    """As ``_biased_run``, the bias on the ranges (a per-BS timing offset [m]), ToA only."""
    from fusion import ToA
    rng, truth, vo, raw = _drive(seed, ("toa",), toa_std_m=white)
    bias = rng.normal(0.0, sigma_b, 3)
    meas = []
    for m in raw:
        b = int(m.model.source)
        model = ToA(m.model.s, white, source=b, bias_index=9 + b) if with_states \
            else ToA(m.model.s, np.hypot(white, sigma_b), source=b)
        meas.append(Measurement(m.t_s, model, m.z + bias[b]))
    n_b = 3 if with_states else 0
    q = replace(QUIET, toa_bias_std_m=(sigma_b,) * n_b)
    return _horizontal_nees(truth, vo, meas, StateLayout(toa_bias=n_b), q, [sigma_b ** 2] * n_b)


def test_front_side_aoa_and_aod_predict_a_planar_arrays_mirror_with_consistent_jacobians():
    # a UE behind the array (local d_x < 0): the panel reports phi -> pi - phi, and so must h
    from fusion import AoD

    R = np.eye(3)                                   # array facing world +x
    s = np.array([0.0, 0.0, 20.0])
    x = np.zeros(9)
    x[:3] = [-30.0, 12.0, 1.5]
    x[3] = 0.3                                       # yaw
    plain = AoA(s, R, np.eye(2) * 1e-4)
    front = AoA(s, R, np.eye(2) * 1e-4, front_side=True)
    th, ph = plain.h(x)
    assert abs(ph) > np.pi / 2
    np.testing.assert_allclose(front.h(x), [th, np.pi - ph], atol=1e-12)
    x_front = x.copy()
    x_front[0] = 30.0                                # in front: no mirror
    np.testing.assert_allclose(front.h(x_front), plain.h(x_front), atol=1e-15)
    for m in (front, AoD(s, np.eye(2) * 1e-4, front_side=True)):
        for xx in (x, x_front):
            np.testing.assert_allclose(m.H(xx), _fd_jacobian(m, xx), atol=1e-7)
