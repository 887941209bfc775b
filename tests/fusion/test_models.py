"""Measurement and motion models of :mod:`fusion` against finite differences and closed forms."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion import (AoA, AoD, Doppler, NotPositiveDefiniteError, PositionFix, ProcessNoise, StateLayout,
                    TDoA, ToA, UnknownMeasurementError, VOIncrement, VOIncrements, make_model,
                    predict_cv, predict_vo)
from fusion.motion import heading_change
from fusion.state import rot_z, wrap_angle
from scipy.spatial.transform import Rotation


def num_jac(f, x, eps=1e-6, wrap_rows=()):
    """Central-difference Jacobian of f at x; rows in wrap_rows differenced on the circle."""
    f0 = np.atleast_1d(f(x))
    J = np.zeros((len(f0), len(x)))
    for i in range(len(x)):
        e = np.zeros(len(x))
        e[i] = eps
        d = np.atleast_1d(f(x + e)) - np.atleast_1d(f(x - e))
        for r in wrap_rows:
            d[r] = wrap_angle(d[r])
        J[:, i] = d / (2 * eps)
    return J


def random_state(rng, clock=True):
    x = np.zeros(10 if clock else 9)
    x[0:3] = rng.uniform(-50, 50, 3)
    x[2] = rng.uniform(0.5, 3)
    x[3] = rng.uniform(-np.pi, np.pi)
    x[4:7] = rng.normal(0, 5, 3)
    x[7] = rng.normal(0, 0.3)
    x[8] = rng.uniform(0.5, 2)
    if clock:
        x[9] = rng.normal(0, 10)
    return x


def models(rng):
    s = np.array([rng.uniform(-80, 80), rng.uniform(-80, 80), rng.uniform(10, 40)])
    R = Rotation.from_euler("ZYX", rng.uniform(-1, 1, 3)).as_matrix()
    C2 = np.array([[1e-4, 2e-5], [2e-5, 3e-4]])
    return [ToA(s, 0.1), TDoA(s, 0.1), AoA(s, R, C2), AoD(s, C2), Doppler(s, 0.0107, 5.0),
            Doppler(s, 0.0107, 5.0, cfo_index=9, lag_s=0.05),
            PositionFix(np.eye(3) * 0.5), PositionFix(np.eye(2), dims=(0, 1)),
            VOIncrement(0.1, np.diag([1e-4, 1e-4, 1e-4, 1e-6]))]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 32 - 1))
def test_measurement_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x = random_state(rng)
    for m in models(rng):
        J = m.H(x)
        Jn = num_jac(m.h, x, wrap_rows=m.angle_rows)
        assert J.shape == (m.dim, len(x))
        np.testing.assert_allclose(J, Jn, rtol=1e-5, atol=1e-7, err_msg=m.kind)


def test_angle_models_closed_form():
    # a BS at the origin, array facing +x: a UE straight ahead on boresight, level -> (pi/2, 0)
    x = np.zeros(9)
    x[0:3] = (10.0, 0.0, 0.0)
    aoa = AoA(np.zeros(3), np.eye(3), np.eye(2) * 1e-4)
    np.testing.assert_allclose(aoa.h(x), [np.pi / 2, 0.0], atol=1e-15)
    # heading +y, the BS (world -x of the UE) lies on the body +y axis: azimuth +pi/2
    x[3] = np.pi / 2
    aod = AoD(np.zeros(3), np.eye(2) * 1e-4)
    theta, phi = aod.h(x)
    assert theta == pytest.approx(np.pi / 2)
    assert wrap_angle(phi - np.pi / 2) == pytest.approx(0.0, abs=1e-12)  # BS is on the body's +y
    # the residual wraps azimuth across +-pi
    y = aod.residual([np.pi / 2, np.pi - 0.01], [np.pi / 2, -np.pi + 0.01])
    np.testing.assert_allclose(y, [0.0, -0.02], atol=1e-12)
    # ToA is a distance; TDoA adds the clock range
    x = np.zeros(10)
    x[0:3] = (3.0, 4.0, 0.0)
    x[9] = 2.5
    assert ToA(np.zeros(3), 1.0).h(x)[0] == pytest.approx(5.0)
    assert TDoA(np.zeros(3), 1.0).h(x)[0] == pytest.approx(7.5)


def test_bad_covariances_and_unknown_type_raise_clear_errors():
    with pytest.raises(NotPositiveDefiniteError, match="positive definite.*fix"):
        AoA(np.zeros(3), np.eye(3), np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(NotPositiveDefiniteError, match="nan"):
        ToA(np.zeros(3), float("nan"))
    with pytest.raises(NotPositiveDefiniteError, match="symmetric"):
        PositionFix(np.array([[1.0, 0.5, 0], [0.0, 1, 0], [0, 0, 1]]))
    with pytest.raises(NotPositiveDefiniteError, match="shape"):
        PositionFix(np.eye(2))
    with pytest.raises(UnknownMeasurementError, match="unknown measurement type 'rssi'.*fix"):
        make_model("rssi", std_m=1.0)
    assert isinstance(make_model("toa", bs_pos_m=np.zeros(3), std_m=1.0), ToA)
    with pytest.raises(ValueError):  # every fusion error is a ValueError
        make_model("lidar")


def _vo_step(rng, T=0.1):
    r = rng.normal(0, 0.05, 3)
    Tr = np.eye(4)
    Tr[:3, :3] = Rotation.from_rotvec(r).as_matrix()
    Tr[:3, 3] = rng.normal(0, 1, 3)
    A = rng.normal(0, 0.01, (6, 6))
    C = A @ A.T + np.eye(6) * 1e-5
    return VOIncrements(np.array([0.0, T]), Tr[None], C[None], np.ones(1, bool))


@pytest.mark.parametrize("frac", [1.0, 0.37])
def test_vo_prediction_jacobian_and_noise(frac):
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = random_state(rng, clock=False)
        inc = _vo_step(rng)
        q = ProcessNoise(pos_std_m_per_sqrt_s=0, yaw_std_rad_per_sqrt_s=0, scale_std_per_sqrt_s=0,
                         decouple_vertical=False)
        xn, F, Q = predict_vo(x, inc, 0, frac, q)
        Fn = num_jac(lambda xx: predict_vo(xx, inc, 0, frac, q)[0], x, wrap_rows=(3,))
        np.testing.assert_allclose(F, Fn, rtol=1e-6, atol=1e-8)
        # closed form of the mean
        t = inc.translation[0]
        np.testing.assert_allclose(xn[0:3], x[0:3] + frac * x[8] * rot_z(x[3]) @ t)
        # Q equals G C G^T with G the Jacobian of the position/yaw update w.r.t. the VO
        # vector, built here by finite differences of the full pose composition
        def pos_yaw(u):
            Tr = np.eye(4)
            Tr[:3, :3] = Rotation.from_rotvec(u[3:]).as_matrix()
            Tr[:3, 3] = u[:3]
            i2 = VOIncrements(np.array([0.0, 0.1]), Tr[None], np.eye(6)[None], np.ones(1, bool))
            y = predict_vo(x, i2, 0, 1.0, q)[0]
            return np.concatenate([y[0:3], [y[3]]])
        u0 = np.concatenate([t, Rotation.from_matrix(inc.T_rel[0, :3, :3]).as_rotvec()])
        G = num_jac(pos_yaw, u0, wrap_rows=(3,))
        idx = [0, 1, 2, 3]
        np.testing.assert_allclose(Q[np.ix_(idx, idx)], frac * G @ inc.cov[0] @ G.T,
                                   rtol=1e-5, atol=1e-12)


def test_cv_prediction_closed_form():
    x = random_state(np.random.default_rng(1), clock=False)
    q = ProcessNoise(accel_std_mps2=2.0)
    xn, F, Q = predict_cv(x, 0.5, q)
    np.testing.assert_allclose(xn[0:3], x[0:3] + 0.5 * x[4:7])
    assert xn[3] == pytest.approx(x[3] + 0.5 * x[7])
    np.testing.assert_allclose(F, num_jac(lambda xx: predict_cv(xx, 0.5, q)[0], x), atol=1e-9)
    assert Q[0, 0] == pytest.approx(4.0 * 0.5 ** 3 / 3) and Q[0, 4] == pytest.approx(4.0 * 0.125)
    assert np.linalg.eigvalsh(Q[:8, :8]).min() > 0


def test_heading_change_of_yaw_rotation_and_its_jacobian():
    rv = np.array([[0.0, 0.0, 0.3], [0.01, -0.02, -0.7]])
    d, J = heading_change(rv)
    assert d[0] == pytest.approx(0.3)
    M = Rotation.from_rotvec(rv[1]).as_matrix()
    assert d[1] == pytest.approx(np.arctan2(M[1, 0], M[0, 0]))
    np.testing.assert_allclose(J[0], [0, 0, 1], atol=1e-8)


def test_layout_dimension():
    assert StateLayout().dim == 9 and StateLayout(clock=True).dim == 10
    lay = StateLayout(clock=True, aoa_bias=2, toa_bias=2, cfo=True)
    assert lay.dim == 9 + 1 + 4 + 2 + 1 and lay.cfo_index == lay.dim - 1
    assert lay.names[-1] == "cfo" and lay.toa_bias_index(1) == lay.dim - 2


def test_doppler_closed_form_and_cfo_random_walk():
    lam = 299_792_458.0 / 28e9
    x = np.zeros(10)
    x[0:3] = [10.0, 0.0, 1.5]
    x[4:7] = [-10.0, 0.0, 0.0]                 # towards the base station at the origin height
    x[9] = 250.0                               # the carrier offset [Hz]
    s = np.array([0.0, 0.0, 1.5])
    assert Doppler(s, lam, 1.0).h(x)[0] == pytest.approx(10.0 / lam)
    assert Doppler(s, lam, 1.0, cfo_index=9).h(x)[0] == pytest.approx(10.0 / lam + 250.0)
    x[4:7] = [0.0, 7.0, 0.0]                   # crossing: no radial velocity
    assert Doppler(s, lam, 1.0).h(x)[0] == pytest.approx(0.0, abs=1e-9)
    # the CFO state (the last) is a random walk of the given density; range biases constants
    q = ProcessNoise(toa_bias_std_m=(1.0,), cfo_std_hz_per_sqrt_s=3.0)
    xs = np.zeros(11)
    xs[8] = 1.0
    _, F, Q = predict_cv(xs, 0.5, q)
    assert Q[10, 10] == pytest.approx(9.0 * 0.5) and Q[9, 9] == 0.0 and F[10, 10] == 1.0


def test_vertical_decoupling_drops_only_the_vertical_horizontal_correlation():
    rng = np.random.default_rng(5)
    x = random_state(rng, clock=False)
    inc = _vo_step(rng)
    base = dict(pos_std_m_per_sqrt_s=0, yaw_std_rad_per_sqrt_s=0, scale_std_per_sqrt_s=0)
    _, _, Qc = predict_vo(x, inc, 0, 1.0, ProcessNoise(**base, decouple_vertical=False))
    _, _, Qd = predict_vo(x, inc, 0, 1.0, ProcessNoise(**base, decouple_vertical=True))
    assert abs(Qc[2, 0]) > 0 and Qd[2, 0] == 0 and Qd[2, 1] == 0 and Qd[2, 3] == 0
    keep = np.ones_like(Qc, bool)
    for z in (2, 6):                      # p_z, v_z against p_x, p_y, yaw, v_x, v_y, yaw_rate
        keep[z, [0, 1, 3, 4, 5, 7]] = keep[[0, 1, 3, 4, 5, 7], z] = False
    assert abs(Qc[2, 4]) > 0 and Qd[2, 4] == Qd[6, 0] == Qd[6, 3] == Qd[2, 7] == 0
    assert Qd[2, 6] == Qc[2, 6] != 0      # the vertical position-velocity pair stays correlated
    np.testing.assert_allclose(Qd[keep], Qc[keep])
    assert np.linalg.eigvalsh(Qd[:8, :8]).min() > -1e-15
