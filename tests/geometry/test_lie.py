"""isac_sim.geometry.lie: SE(3) helpers against closed forms (inverse, adjoint via the matrix
exponential, cross products, Euler composition) and round trips."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from isac_sim.geometry.lie import (adjoint, chain, matrix_to_vector, nearest_rotation,
                                   pose_from_xyz_yaw, relative_pose_vectors, relative_poses, rot_z,
                                   se3, se3_inv, sionna_rotation, skew, vector_to_matrix, yaw_of)

HYP = settings(max_examples=50, deadline=None)
seeds = st.integers(0, 2**32 - 1)


def random_poses(seed: int, n: int, scale: float = 10.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return se3(Rotation.random(n, random_state=rng).as_matrix(), rng.uniform(-scale, scale, (n, 3)))


def hat(xi: np.ndarray) -> np.ndarray:
    """The 4x4 twist matrix of ``xi = [v, w]`` (translation part first, as lie.adjoint orders)."""
    X = np.zeros((4, 4))
    X[:3, :3] = skew(xi[3:])
    X[:3, 3] = xi[:3]
    return X


@HYP
@given(seed=seeds, n=st.integers(1, 8))
def test_se3_inv_is_the_matrix_inverse(seed, n):
    T = random_poses(seed, n)
    Ti = se3_inv(T)
    np.testing.assert_allclose(Ti, np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(Ti @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_array_equal(Ti[:, 3], np.broadcast_to([0, 0, 0, 1.0], (n, 4)))


@HYP
@given(seed=seeds)
def test_skew_is_the_cross_product(seed):
    v, w = np.random.default_rng(seed).normal(size=(2, 3))
    np.testing.assert_allclose(skew(v) @ w, np.cross(v, w), atol=1e-14)
    np.testing.assert_array_equal(skew(v), -skew(v).T)


@HYP
@given(seed=seeds)
def test_adjoint_conjugates_twists(seed):
    # closed form: T exp(hat(xi)) T^-1 = exp(hat(Ad(T) xi)) for every twist xi
    T = random_poses(seed, 1)[0]
    xi = np.random.default_rng(seed + 1).normal(0, 0.3, 6)
    left = T @ expm(hat(xi)) @ se3_inv(T)
    right = expm(hat(adjoint(T) @ xi))
    np.testing.assert_allclose(left, right, atol=1e-10)


@HYP
@given(seed=seeds)
def test_adjoint_matches_finite_differences(seed):
    # d/de [T exp(e xi) T^-1] at e = 0 is hat(Ad(T) xi)
    T = random_poses(seed, 1)[0]
    A = adjoint(T)
    h = 1e-6
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        D = (T @ expm(hat(e)) @ se3_inv(T) - T @ expm(hat(-e)) @ se3_inv(T)) / (2 * h)
        np.testing.assert_allclose(D, hat(A[:, i]), atol=1e-6)


@HYP
@given(seed=seeds, n=st.integers(2, 12))
def test_relative_poses_chain_back(seed, n):
    T = random_poses(seed, n)
    rel = relative_poses(T)
    np.testing.assert_allclose(rel, np.linalg.inv(T[:-1]) @ T[1:], atol=1e-10)
    np.testing.assert_allclose(chain(rel, T[0]), T, atol=1e-9)
    np.testing.assert_allclose(chain(rel)[0], np.eye(4))
    v = relative_pose_vectors(T)
    assert v.shape == (n - 1, 6)
    np.testing.assert_allclose(vector_to_matrix(v), rel, atol=1e-10)


@HYP
@given(seed=seeds)
def test_vector_matrix_round_trip(seed):
    rng = np.random.default_rng(seed)
    v = np.c_[rng.normal(0, 5, (4, 3)), rng.normal(0, 1, (4, 3))]
    v[:, 3:] *= np.minimum(1.0, 3.0 / np.linalg.norm(v[:, 3:], axis=1))[:, None]  # |r| < pi
    np.testing.assert_allclose(matrix_to_vector(vector_to_matrix(v)), v, atol=1e-10)
    np.testing.assert_allclose(matrix_to_vector(vector_to_matrix(v.reshape(2, 2, 6))),
                               v.reshape(2, 2, 6), atol=1e-10)


@HYP
@given(yaw=st.floats(-10, 10))
def test_rot_z_and_yaw_of(yaw):
    R = rot_z(yaw)
    np.testing.assert_allclose(R, Rotation.from_euler("z", yaw).as_matrix(), atol=1e-14)
    T = pose_from_xyz_yaw(np.array([[1.0, 2.0, 3.0]]), np.array([yaw]))
    assert abs(np.angle(np.exp(1j * (yaw_of(T)[0] - yaw)))) < 1e-12
    np.testing.assert_array_equal(T[0, :3, 3], [1, 2, 3])


def test_sionna_rotation_is_zyx():
    a, b, g = 0.3, -0.2, 0.7
    Ry = Rotation.from_euler("y", b).as_matrix()
    Rx = Rotation.from_euler("x", g).as_matrix()
    np.testing.assert_allclose(sionna_rotation(a, b, g), rot_z(a) @ Ry @ Rx, atol=1e-14)


@HYP
@given(seed=seeds, eps=st.floats(1e-8, 1e-2))
def test_nearest_rotation_projects_onto_so3(seed, eps):
    rng = np.random.default_rng(seed)
    R = Rotation.random(3, random_state=rng).as_matrix()
    M = R + eps * rng.normal(size=R.shape)
    P = nearest_rotation(M)
    np.testing.assert_allclose(np.swapaxes(P, 1, 2) @ P, np.broadcast_to(np.eye(3), P.shape),
                               atol=1e-12)
    assert (np.linalg.det(P) > 0).all()
    # nearer (Frobenius) to M than the rotation it was made from
    assert (np.linalg.norm(P - M, axis=(1, 2)) <= np.linalg.norm(R - M, axis=(1, 2)) + 1e-15).all()
