"""Geometric measurement models against finite differences and closed-form geometry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from isac_sim.geometry import sionna_rotation
from isac_sim.radio import models
from isac_sim.radio.measurements import SPEED_OF_LIGHT

coord = st.floats(-200.0, 200.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(coord, coord, coord).map(np.array)
rotation = st.tuples(angle, angle, angle).map(lambda a: sionna_rotation(*a))


def _central_fd(f, p, h):
    """d f / d p by central differences; ``f`` maps (3,) to (m,), returns (m, 3)."""
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        cols.append((np.atleast_1d(f(p + e)) - np.atleast_1d(f(p - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def _assert_jac(J, Jfd):
    # rtol 1e-6 on each entry; exact zeros (e.g. d phi / d z_local) get an atol tied to |J|.
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-9 * np.abs(J).max())


@settings(max_examples=200, deadline=None)
@given(p=vec3, s=vec3)
def test_range_jacobian_matches_finite_differences(p, s):
    r = np.linalg.norm(p - s)
    assume(r > 1.0)
    J = models.range_jacobian(p, s)
    Jfd = _central_fd(lambda x: models.range_m(x, s), p, 1e-5 * r)[0]
    _assert_jac(J, Jfd)


@settings(max_examples=300, deadline=None)
@given(p=vec3, s=vec3, R=rotation)
def test_aoa_jacobian_matches_finite_differences(p, s, R):
    r = np.linalg.norm(p - s)
    assume(r > 1.0)
    d_loc = R.T @ (p - s)
    assume(np.hypot(d_loc[0], d_loc[1]) > 0.2 * r)        # keep away from the poles
    J = models.aoa_jacobian(p, s, R)
    assert J.shape == (2, 3)

    def h(x):
        th, ph = models.aoa_local(x, s, R)
        return np.array([th, ph])

    # phi may cross the +-pi cut between p - e and p + e: unwrap the difference.
    h_ = 1e-5 * r
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = h_
        diff = h(p + e) - h(p - e)
        diff[1] = models.wrap_angle(diff[1])
        cols.append(diff / (2 * h_))
    _assert_jac(J, np.stack(cols, -1))


@given(p=vec3, s=vec3, b=st.floats(-1e-6, 1e-6))
def test_clock_bias_enters_range_as_c_times_b(p, s, b):
    rho = models.range_m(p, s, clock_bias_s=b)
    assert rho == pytest.approx(np.linalg.norm(p - s) + SPEED_OF_LIGHT * b, rel=1e-12, abs=1e-9)
    h = 1e-9
    dfd = (models.range_m(p, s, clock_bias_s=b + h)
           - models.range_m(p, s, clock_bias_s=b - h)) / (2 * h)
    assert dfd == pytest.approx(SPEED_OF_LIGHT, rel=1e-6)


@settings(max_examples=200, deadline=None)
@given(p=vec3, s=vec3, R=rotation)
def test_aoa_matches_arccos_form_and_round_trips(p, s, R):
    r = np.linalg.norm(p - s)
    assume(r > 1e-3)
    th, ph = models.aoa_local(p, s, R)
    d_loc = R.T @ (p - s) / r
    assert th == pytest.approx(np.arccos(np.clip(d_loc[2], -1, 1)), abs=1e-6)
    assert 0.0 <= th <= np.pi and -np.pi < ph <= np.pi
    # s + r * R k(theta, phi) is p again
    back = s + r * (R @ models.unit_vector(th, ph))
    np.testing.assert_allclose(back, p, atol=1e-9 * max(r, 1.0) + 1e-9)


def test_aoa_known_directions():
    s = np.zeros(3)
    I = np.eye(3)
    th, ph = models.aoa_local(np.array([5.0, 0, 0]), s, I)
    assert (th, ph) == pytest.approx((np.pi / 2, 0.0))
    th, ph = models.aoa_local(np.array([0, 5.0, 0]), s, I)
    assert (th, ph) == pytest.approx((np.pi / 2, np.pi / 2))
    th, ph = models.aoa_local(np.array([1.0, 0, -1.0]), s, I)
    assert (th, ph) == pytest.approx((3 * np.pi / 4, 0.0))
    # an array yawed by +90 deg looks along world +y
    th, ph = models.aoa_local(np.array([0, 5.0, 0]), s, sionna_rotation(np.pi / 2, 0, 0))
    assert (th, ph) == pytest.approx((np.pi / 2, 0.0), abs=1e-12)
    # down-tilt: Sionna's beta rotates the boresight about y, a positive beta points it down
    R = sionna_rotation(0, np.pi / 4, 0)
    th, ph = models.aoa_local(np.array([1.0, 0, -1.0]), s, R)
    assert (th, ph) == pytest.approx((np.pi / 2, 0.0), abs=1e-12)


def test_batch_broadcasting_epochs_by_base_stations():
    rng = np.random.default_rng(0)
    p = rng.uniform(-50, 50, (7, 3))
    s = rng.uniform(-50, 50, (4, 3))
    R = np.stack([sionna_rotation(*a) for a in rng.uniform(-1, 1, (4, 3))])
    th, ph = models.aoa_local(p[:, None], s, R)
    J = models.aoa_jacobian(p[:, None], s, R)
    rho = models.range_m(p[:, None], s, clock_bias_s=rng.normal(0, 1e-8, (7, 1)))
    assert th.shape == ph.shape == rho.shape == (7, 4)
    assert J.shape == (7, 4, 2, 3)
    assert models.range_jacobian(p[:, None], s).shape == (7, 4, 3)
    for e in (0, 6):
        for b in (0, 3):
            np.testing.assert_allclose(J[e, b], models.aoa_jacobian(p[e], s[b], R[b]), rtol=1e-13)
            assert th[e, b] == pytest.approx(models.aoa_local(p[e], s[b], R[b])[0], rel=1e-14)


@pytest.mark.filterwarnings("error")
def test_aoa_jacobian_at_pole_is_not_finite_without_warnings():
    J = models.aoa_jacobian(np.array([0.0, 0.0, 10.0]), np.zeros(3), np.eye(3))
    assert not np.all(np.isfinite(J))


def test_wrap_angle():
    a = np.array([0.0, np.pi, -np.pi, 3 * np.pi, -3 * np.pi + 0.1, 7.0, -7.0])
    w = models.wrap_angle(a)
    assert np.all((w > -np.pi) & (w <= np.pi))
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * a), atol=1e-12)
    assert w[1] == np.pi and w[2] == np.pi
