"""Pose <-> 6-vector ``[t_x, t_y, t_z, r_x, r_y, r_z]`` (m, rad; ``r`` the rotation vector):
``cv2.Rodrigues`` one way, scipy the other (OpenCV's matrix-to-vector zeroes rotations below
~1e-5 rad); :mod:`isac_sim.geometry.lie` has the all-scipy one the learned models' labels use.
"""

from __future__ import annotations

import numpy as np


def _rotvec_to_matrix(r: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(r, dtype=np.float64).reshape(3, 1))[0]


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    # scipy, not cv2.Rodrigues: OpenCV returns a zero vector below ~1e-5 rad (a hypothesis
    # case: rotvec [0, 0, 1e-5] came back as 0)
    from scipy.spatial.transform import Rotation  # deferred: scipy (import cost)

    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def pose_to_vec(T: np.ndarray) -> np.ndarray:
    """Return ``[t_x, t_y, t_z, r_x, r_y, r_z]`` (m, rad) of a 4x4 pose (``r``: rotation vector)."""
    return np.concatenate([T[:3, 3], _matrix_to_rotvec(T[:3, :3])])


def vec_to_pose(x: np.ndarray) -> np.ndarray:
    """Return the 4x4 pose of a 6-vector ``[t, r]`` (inverse of :func:`pose_to_vec`)."""
    T = np.eye(4)
    T[:3, :3] = _rotvec_to_matrix(x[3:])
    T[:3, 3] = x[:3]
    return T


__all__ = ["pose_to_vec", "vec_to_pose"]
