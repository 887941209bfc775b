"""SE(3) / SO(3) helpers on 4x4 matrices, batch-first (``(*, 4, 4)``).

Conventions: a pose ``T_a_b`` maps coordinates in frame ``b`` to frame ``a``; world frame ENU
(x east, y north, z up); body frame x forward, y left, z up; camera frame OpenCV (x right,
y down, z forward). Twists and 6-vectors are ordered ``[t_x, t_y, t_z, r_x, r_y, r_z]``
(translation [m] first, then the rotation vector ``r`` = axis * angle [rad]).

Two relative-pose functions exist on purpose: :func:`relative_poses` (the vo library's labels)
and ``se3_inv(T[:-1]) @ T[1:]`` (fusion's increments) agree to round-off but not bit for bit;
each caller keeps the one it always used so results stay bit-identical.
"""

from __future__ import annotations

import numpy as np


def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Return 4x4 matrices ``(*, 4, 4)`` from rotations ``(*, 3, 3)`` and translations ``(*, 3)``."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_inv(T: np.ndarray) -> np.ndarray:
    """Return the inverses ``(*, 4, 4)`` of rigid transforms ``T (*, 4, 4)``: ``[R^T, -R^T t]``."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3] = -np.einsum("...ji,...j->...i", R, t)
    out[..., 3, 3] = 1.0
    return out


def skew(v: np.ndarray) -> np.ndarray:
    """Return the cross-product matrix ``[v]x (3, 3)`` of ``v (3,)``: ``[v]x w = v x w``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def adjoint(T: np.ndarray) -> np.ndarray:
    """Return the SE(3) adjoint ``(6, 6)`` of ``T (4, 4)`` for twists ordered (translation,
    rotation): ``[[R, [t]x R], [0, R]]``, so ``T exp(xi) T^-1 = exp(Ad(T) xi)``."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = skew(t) @ R
    A[3:, 3:] = R
    return A


def rot_z(yaw_rad: np.ndarray | float) -> np.ndarray:
    """Return rotations ``(*, 3, 3)`` about +z by ``yaw_rad`` [rad]."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def sionna_rotation(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """Return Sionna's rotation matrix ``(3, 3)`` for orientation ``(alpha, beta, gamma)`` [rad].

    Rotations about z, y, x in that order (3GPP TR 38.901 eq. 7.1-4), i.e.
    ``R = Rz(alpha) @ Ry(beta) @ Rx(gamma)``; the columns are the device's local axes in world.
    """
    from scipy.spatial.transform import Rotation  # deferred: scipy (CLI start-up)

    return Rotation.from_euler("ZYX", [alpha, beta, gamma]).as_matrix()


def pose_from_xyz_yaw(xyz: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Return ``(N, 4, 4)`` poses of a body at ``xyz (N, 3)`` [m] heading ``yaw_rad (N,)``, level."""
    return se3(rot_z(np.asarray(yaw_rad, float)), xyz)


def yaw_of(T: np.ndarray) -> np.ndarray:
    """Return the heading [rad] ``(*,)`` of the body x axis of poses ``(*, 4, 4)``."""
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """Return the rotations ``(*, 3, 3)`` nearest (Frobenius) to ``M (*, 3, 3)``: ``U V^T`` of
    the SVD ``M = U S V^T`` (the polar factor; a reflection stays a reflection)."""
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt


def relative_poses(T_world_cam: np.ndarray) -> np.ndarray:
    """Return ``T_rel (N-1, 4, 4)`` with ``T_rel[k] = inv(T[k]) @ T[k+1]`` of poses ``(N, 4, 4)``."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    R0t = np.swapaxes(T[:-1, :3, :3], -1, -2)
    out = np.zeros((len(T) - 1, 4, 4))
    out[:, :3, :3] = R0t @ T[1:, :3, :3]
    out[:, :3, 3] = np.einsum("nij,nj->ni", R0t, T[1:, :3, 3] - T[:-1, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def matrix_to_vector(T: np.ndarray) -> np.ndarray:
    """Return 6-vectors ``(*, 6)`` ``[t, rotvec]`` [m, rad] of SE(3) matrices ``(*, 4, 4)``."""
    T = np.asarray(T, dtype=np.float64)
    shp = T.shape[:-2]
    R = T[..., :3, :3].reshape(-1, 3, 3)
    from scipy.spatial.transform import Rotation  # deferred: scipy (CLI start-up)

    r = Rotation.from_matrix(R).as_rotvec().reshape(shp + (3,))
    return np.concatenate([T[..., :3, 3], r], axis=-1)


def vector_to_matrix(v: np.ndarray) -> np.ndarray:
    """Return SE(3) matrices ``(*, 4, 4)`` of 6-vectors ``(*, 6)`` ``[t, rotvec]`` [m, rad]."""
    v = np.asarray(v, dtype=np.float64)
    shp = v.shape[:-1]
    from scipy.spatial.transform import Rotation  # deferred: scipy (CLI start-up)

    R = Rotation.from_rotvec(v.reshape(-1, 6)[:, 3:]).as_matrix().reshape(shp + (3, 3))
    T = np.zeros(shp + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = v[..., :3]
    T[..., 3, 3] = 1.0
    return T


def relative_pose_vectors(T_world_cam: np.ndarray) -> np.ndarray:
    """Return the relative-pose 6-vectors ``(N-1, 6)`` of poses ``(N, 4, 4)``."""
    return matrix_to_vector(relative_poses(T_world_cam))


def chain(T_rel: np.ndarray, T0: np.ndarray | None = None) -> np.ndarray:
    """Return absolute poses ``(N, 4, 4)`` from relative ones ``(N-1, 4, 4)``: ``T[0] = T0``
    (default I), ``T[k+1] = T[k] @ T_rel[k]``."""
    out = np.empty((len(T_rel) + 1, 4, 4))
    out[0] = np.eye(4) if T0 is None else T0
    for k, Tk in enumerate(T_rel):
        out[k + 1] = out[k] @ Tk
    return out


__all__ = ["se3", "se3_inv", "skew", "adjoint", "rot_z", "sionna_rotation", "pose_from_xyz_yaw",
           "yaw_of", "nearest_rotation", "relative_poses", "matrix_to_vector", "vector_to_matrix",
           "relative_pose_vectors", "chain"]
