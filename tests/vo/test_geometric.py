"""Geometric VO (vo.geometric) on ray-cast street sequences with exactly known poses."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.vo_synth import StreetWorld, default_K, drive_poses, render_sequence
from vo.geometric import (GeometricConfig, calibrate_cov_scale, fit_ground_plane, mono_vo, nees,
                          pose_to_vec, stereo_vo, vec_to_pose)

H_CAM = 1.65
BASELINE = 0.54


def rel(T):
    return np.linalg.inv(T[:-1]) @ T[1:]


@pytest.fixture(scope="module")
def straight():
    """A 30 m straight drive, 1 m a frame, stereo pair."""
    K = default_K()
    T = drive_poses(31, step_m=1.0)
    left, right = render_sequence(StreetWorld(np.random.default_rng(11)), T, K,
                                  baseline_m=BASELINE)
    return K, T, left, right


@pytest.fixture(scope="module")
def turning():
    """A gentle left curve: 0.8 m and 0.6 deg a frame."""
    K = default_K()
    T = drive_poses(21, step_m=0.8, yaw_rate_rad=np.radians(0.6))
    left, right = render_sequence(StreetWorld(np.random.default_rng(12)), T, K,
                                  baseline_m=BASELINE)
    return K, T, left, right


def path_length(T_rel):
    return float(np.linalg.norm(T_rel[:, :3, 3], axis=1).sum())


def test_mono_recovers_straight_drive_length_within_5_percent(straight):
    K, T, left, _ = straight
    T_rel, cov, valid = mono_vo(left, K, camera_height_m=H_CAM)
    assert valid.all()
    L_true = path_length(rel(T))
    assert path_length(T_rel) == pytest.approx(L_true, rel=0.05)
    # direction: forward along +z, the sideways and vertical parts small
    t = T_rel[:, :3, 3]
    assert (t[:, 2] > 0.8).all()
    assert np.abs(t[:, :2]).max() < 0.05
    # chained end point within 5 % of the distance driven
    end = np.linalg.multi_dot(list(T_rel))[:3, 3]
    assert np.linalg.norm(end - T[-1, :3, 3]) < 0.05 * L_true


def test_stereo_recovers_straight_drive_length_within_2_percent(straight):
    K, T, left, right = straight
    T_rel, cov, valid = stereo_vo(left, right, K, baseline_m=BASELINE)
    assert valid.all()
    assert path_length(T_rel) == pytest.approx(path_length(rel(T)), rel=0.02)
    e = np.array([pose_to_vec(a) - pose_to_vec(b) for a, b in zip(T_rel, rel(T))])
    assert np.abs(e[:, :3]).max() < 0.05          # m per step
    assert np.abs(e[:, 3:]).max() < np.radians(0.2)


@pytest.mark.parametrize("method", ["mono", "stereo"])
def test_turn_rate_and_sign(turning, method):
    K, T, left, right = turning
    if method == "mono":
        T_rel, cov, valid = mono_vo(left, K, camera_height_m=H_CAM)
    else:
        T_rel, cov, valid = stereo_vo(left, right, K, baseline_m=BASELINE)
    assert valid.all()
    r = np.array([pose_to_vec(x)[3:] for x in T_rel])
    # a left turn is a rotation about the camera's up axis, -y: r_y < 0
    assert np.median(r[:, 1]) == pytest.approx(-np.radians(0.6), rel=0.1)
    assert path_length(T_rel) == pytest.approx(path_length(rel(T)), rel=0.05)


@pytest.mark.parametrize("method", ["mono", "stereo"])
def test_covariance_is_positive_definite_and_calibratable(straight, method):
    K, T, left, right = straight
    n = 11
    if method == "mono":
        T_rel, cov, valid = mono_vo(left[:n], K, camera_height_m=H_CAM)
    else:
        T_rel, cov, valid = stereo_vo(left[:n], right[:n], K, baseline_m=BASELINE)
    assert cov.shape == (n - 1, 6, 6)
    np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), atol=1e-15)
    assert (np.linalg.eigvalsh(cov) > 0).all()
    gt = rel(T[:n])
    c = calibrate_cov_scale(T_rel, cov, gt, valid)
    assert np.mean(nees(T_rel, cov * c, gt)) == pytest.approx(6.0, rel=1e-9)
    # the predicted translation std is the right order of magnitude (within 30x of the truth)
    err = np.array([pose_to_vec(a) - pose_to_vec(b) for a, b in zip(T_rel, gt)])
    rms = np.sqrt(np.mean(np.sum(err[:, :3] ** 2, axis=1)))
    pred = np.sqrt(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
    assert pred / 30 < rms < pred * 30


def test_standing_still_is_identity(straight):
    K, _, left, _ = straight
    frames = np.stack([left[0]] * 4)
    T_rel, cov, valid = mono_vo(frames, K, camera_height_m=H_CAM)
    assert valid.all()
    np.testing.assert_allclose(T_rel, np.tile(np.eye(4), (3, 1, 1)))


def test_textureless_frames_fail_cleanly():
    K = default_K()
    frames = np.full((3, 192, 640, 3), 128, np.uint8)
    T_rel, cov, valid = mono_vo(frames, K, camera_height_m=H_CAM)
    assert not valid.any()
    np.testing.assert_allclose(T_rel, np.tile(np.eye(4), (2, 1, 1)))
    assert (np.diagonal(cov, axis1=1, axis2=2) >= 1e3).all()
    T_rel, cov, valid = stereo_vo(frames, frames, K, baseline_m=BASELINE)
    assert not valid.any()


def test_mono_without_height_gives_unit_steps(straight):
    K, _, left, _ = straight
    T_rel, _, valid = mono_vo(left[:4], K, camera_height_m=None)
    assert valid.all()
    np.testing.assert_allclose(np.linalg.norm(T_rel[:, :3, 3], axis=1), 1.0, atol=1e-9)


# --------------------------------------------------------------------------------------------
# ground plane


@settings(max_examples=25, deadline=None)
@given(h=st.floats(0.5, 20.0), pitch_deg=st.floats(-10, 10), unknown_deg=st.floats(-1.5, 1.5),
       seed=st.integers(0, 2**16))
def test_ground_plane_mode_finds_road_among_walls(h, pitch_deg, unknown_deg, seed):
    """Known camera pitch plus up to 1.5 deg the fit does not know (the car pitching)."""
    rng = np.random.default_rng(seed)
    a = np.radians(pitch_deg + unknown_deg)
    nrm = np.array([0.0, np.cos(a), np.sin(a)])         # road normal, pitched by tilt
    # road points: a patch ahead, heights exactly h along nrm, plus small noise
    x = rng.uniform(-2, 2, 150) * h
    z = rng.uniform(2, 8, 150) * h
    P = np.c_[x, np.zeros(150), z]
    P[:, 1] = (h - P @ nrm) / nrm[1]
    P += rng.normal(0, 0.002 * h, P.shape)
    # clutter: a wall at x = 2.5 h spanning all heights, and scattered points
    W = np.c_[np.full(100, 2.5 * h), rng.uniform(-2, 1, 100) * h, rng.uniform(2, 8, 100) * h]
    C = rng.uniform([-3, -2, 2], [3, 1.2, 8], (60, 3)) * h
    X = np.concatenate([P, W, C])
    res = fit_ground_plane(rng.permutation(X), GeometricConfig(ground_pitch_deg=pitch_deg))
    assert res is not None
    d, d_std, m, n_est = res
    assert d == pytest.approx(h, rel=0.01)
    assert abs(n_est @ nrm) > np.cos(np.radians(1.0))
    assert m >= 120
    assert 0 < d_std < 0.01 * h


def test_ground_plane_none_without_road():
    rng = np.random.default_rng(0)
    wall = np.c_[np.full(80, 3.0), rng.uniform(-2, 1.5, 80), rng.uniform(2, 20, 80)]
    assert fit_ground_plane(wall, GeometricConfig()) is None
    assert fit_ground_plane(np.zeros((0, 3)), GeometricConfig()) is None


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=6, max_size=6))
def test_pose_vector_round_trip(x):
    v = np.array(x)
    if np.linalg.norm(v[3:]) > 3.0:      # stay inside the rotation vector's unique range
        v[3:] *= 3.0 / np.linalg.norm(v[3:])
    np.testing.assert_allclose(pose_to_vec(vec_to_pose(v)), v, atol=1e-9)


def test_sharp_turn_rotation(tmp_path):
    """3.5 deg a frame at 0.5 m a frame (an intersection turn): yaw and length recovered."""
    K = default_K()
    T = drive_poses(8, step_m=0.5, yaw_rate_rad=np.radians(3.5))
    left, _ = render_sequence(StreetWorld(np.random.default_rng(13)), T, K)
    T_rel, _, valid = mono_vo(left, K, camera_height_m=H_CAM)
    assert valid.all()
    r = np.array([pose_to_vec(x)[3:] for x in T_rel])
    np.testing.assert_allclose(r[:, 1], -np.radians(3.5), rtol=0.05)
    assert path_length(T_rel) == pytest.approx(path_length(rel(T)), rel=0.05)


def test_forward_prior_replaces_a_sideways_solution():
    """Given the sideways pose RANSAC can return in a turn, the prior finds the forward one."""
    from vo.geometric import _forward_prior

    rng = np.random.default_rng(0)
    K = default_K()
    a = np.radians(3.5)
    T_true = vec_to_pose(np.array([0.0, 0.0, 0.5, 0.0, -a, 0.0]))     # turn left, 0.5 m ahead
    X = np.c_[rng.uniform(-15, 15, 300), rng.uniform(-3, 1.6, 300), rng.uniform(8, 60, 300)]
    X1 = (X - T_true[:3, 3]) @ T_true[:3, :3]                        # inv(T_rel) X
    proj = lambda P: P[:, :2] / P[:, 2:] * K[0, 0] + K[:2, 2]         # noqa: E731
    p0 = proj(X) + rng.normal(0, 0.1, (300, 2))
    p1 = proj(X1) + rng.normal(0, 0.1, (300, 2))
    R_bad, t_bad = np.eye(3), np.array([-1.0, 0.0, 0.0])             # pure sideways, no turn
    R, t, inl = _forward_prior(p0, p1, K, R_bad, t_bad, np.ones(300, bool), GeometricConfig())
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R.T, -R.T @ t
    assert pose_to_vec(T)[4] == pytest.approx(-a, rel=0.03)
    assert T[2, 3] > 0.99 and inl.mean() > 0.9
    # a forward solution is left alone
    R2, t2, _ = _forward_prior(p0, p1, K, T_true[:3, :3].T, -T_true[:3, :3].T @ [0, 0, 1.0],
                               np.ones(300, bool), GeometricConfig())
    np.testing.assert_array_equal(R2, T_true[:3, :3].T)
