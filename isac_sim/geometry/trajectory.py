"""Timestamped poses: :class:`Trajectory` (``t_s (N,)`` [s], ``T_world_body (N, 4, 4)``).

World frame ENU (x east, y north, z up); body frame x forward, y left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lie import se3, yaw_of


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
        """Headings ``(N,)`` [rad] of the body x axis."""
        return yaw_of(self.T_world_body)

    def path_length_m(self) -> float:
        """Return the length [m] of the polyline through the valid positions."""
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
        from scipy.spatial.transform import Rotation, Slerp  # deferred: scipy (CLI start-up)

        rot = Slerp(tt, Rotation.from_matrix(TT[:, :3, :3]))(tq).as_matrix()
        return Trajectory(t_s, se3(rot, pos))

    def resample(self, rate_hz: float) -> "Trajectory":
        """Return the trajectory sampled at ``rate_hz`` from its first time stamp."""
        n = int(np.floor((self.t_s[-1] - self.t_s[0]) * rate_hz + 1e-9)) + 1
        return self.interpolate(self.t_s[0] + np.arange(n) / rate_hz)


__all__ = ["Trajectory"]
