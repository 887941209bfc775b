"""Poses and trajectories: SE(3) as 4x4 matrices ``T_world_body``, batch-first.

World frame ENU (x east, y north, z up); body frame x forward, y left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Return 4x4 matrices ``(*, 4, 4)`` from rotations ``(*, 3, 3)`` and translations ``(*, 3)``."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def rot_z(yaw_rad: np.ndarray | float) -> np.ndarray:
    """Return rotations ``(*, 3, 3)`` about +z by ``yaw_rad`` [rad]."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def sionna_rotation(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """Return Sionna's rotation matrix for orientation ``(alpha, beta, gamma)`` [rad].

    Rotations about z, y, x in that order (3GPP TR 38.901 eq. 7.1-4), i.e.
    ``R = Rz(alpha) @ Ry(beta) @ Rx(gamma)``; the columns are the device's local axes in world.
    """
    return Rotation.from_euler("ZYX", [alpha, beta, gamma]).as_matrix()


def pose_from_xyz_yaw(xyz: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Return ``(N, 4, 4)`` poses of a body at ``xyz (N, 3)`` heading ``yaw_rad (N,)``, level."""
    return se3(rot_z(np.asarray(yaw_rad, float)), xyz)


def yaw_of(T: np.ndarray) -> np.ndarray:
    """Return the heading [rad] of the body x axis of poses ``(*, 4, 4)``."""
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


@dataclass(frozen=True)
class Trajectory:
    """Timestamped poses. ``t_s (N,)`` [s], ``T_world_body (N, 4, 4)``.

    An estimate may miss epochs: rows whose translation is NaN carry no estimate.
    """

    t_s: np.ndarray
    T_world_body: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t_s, dtype=float)
        T = np.asarray(self.T_world_body, dtype=float)
        if t.ndim != 1 or T.shape != (t.shape[0], 4, 4):
            raise ValueError(f"Trajectory: t_s {t.shape} and T_world_body {T.shape} disagree; "
                             "want (N,) and (N, 4, 4)")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "T_world_body", T)

    def __len__(self) -> int:
        return self.t_s.shape[0]

    @property
    def pos_m(self) -> np.ndarray:
        """Positions ``(N, 3)`` [m]."""
        return self.T_world_body[:, :3, 3]

    @property
    def valid(self) -> np.ndarray:
        """``(N,)`` True where the epoch carries a pose."""
        return np.all(np.isfinite(self.T_world_body[:, :3, :]), axis=(1, 2))

    @property
    def yaw_rad(self) -> np.ndarray:
        return yaw_of(self.T_world_body)

    def path_length_m(self) -> float:
        p = self.pos_m[self.valid]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0

    def interpolate(self, t_s: np.ndarray) -> "Trajectory":
        """Return poses at times ``t_s``: linear in position, slerp in rotation.

        Times outside ``[t_s[0], t_s[-1]]`` are clamped to the end poses.
        """
        t_s = np.asarray(t_s, dtype=float)
        v = self.valid
        tt, TT = self.t_s[v], self.T_world_body[v]
        if len(tt) == 1:
            return Trajectory(t_s, np.repeat(TT, len(t_s), axis=0))
        tq = np.clip(t_s, tt[0], tt[-1])
        pos = np.stack([np.interp(tq, tt, TT[:, :3, 3][:, k]) for k in range(3)], -1)
        rot = Slerp(tt, Rotation.from_matrix(TT[:, :3, :3]))(tq).as_matrix()
        return Trajectory(t_s, se3(rot, pos))

    def resample(self, rate_hz: float) -> "Trajectory":
        """Return the trajectory sampled at ``rate_hz`` from its first time stamp."""
        n = int(np.floor((self.t_s[-1] - self.t_s[0]) * rate_hz + 1e-9)) + 1
        return self.interpolate(self.t_s[0] + np.arange(n) / rate_hz)
