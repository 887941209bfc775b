"""External VO/SLAM trajectories: KITTI/TUM files on the simulation clock, and poses -> body-frame increments.

A user's VO (or SLAM) output comes as a trajectory file:

- **KITTI**: 12 numbers a line, the first three rows of ``T_world_x`` row-major, no time stamps
  (frame ``k`` is at ``t0_s + k / rate_hz``);
- **TUM**: ``t x y z qx qy qz qw`` a line (time [s], position, unit quaternion scalar last).

``x`` is the frame the file's poses are of: the body, or a camera (KITTI's own poses are of the
left camera, OpenCV axes), in which case the increments are carried into the body frame with
``T_body_cam``. Files are read by :mod:`isac_sim.geometry.trajfile`, with its validation rules
(the same as ``isac-sim eval-traj`` and the ``vo`` library apply); a bad file raises
:class:`~fusion.errors.TrajectoryFileError` with ``field = "file:line"``.
"""

from __future__ import annotations

import os
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from isac_sim.geometry import trajfile
from isac_sim.geometry.lie import adjoint, se3_inv

from .errors import InconsistentRatesError, NoOverlapError, TrajectoryFileError
from .motion import VOIncrements

_file_error = TrajectoryFileError.at


def detect_format(path: str | os.PathLike) -> Literal["kitti", "tum"]:
    """Return ``"kitti"`` or ``"tum"`` from the number of columns of the file's first pose."""
    return trajfile.detect_format(path, error=_file_error)


def read_kitti_poses(path: str | os.PathLike) -> np.ndarray:
    """Return the poses ``(N, 4, 4)`` of a KITTI file (rules: :mod:`isac_sim.geometry.trajfile`)."""
    return trajfile.read_kitti_poses_file(path, error=_file_error)


def read_tum_poses(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Return times ``(N,)`` [s] and poses ``(N, 4, 4)`` of a TUM file."""
    tr = trajfile.read_tum_trajectory_file(path, error=_file_error)
    return tr.t_s, tr.T_world_body


def read_vo_file(path: str | os.PathLike, *, format: Literal["auto", "kitti", "tum"] = "auto",
                 rate_hz: float | None = None, t0_s: float = 0.0, time_offset_s: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Return times ``(N,)`` [s] and poses ``(N, 4, 4)`` of a VO file on the simulation clock.

    KITTI frames are put at ``t0_s + k / rate_hz`` (``rate_hz`` required); TUM stamps are shifted
    by ``time_offset_s`` (file time + offset = simulation time), and, when ``rate_hz`` is given,
    must agree with it (median step within 5 %). Raises :class:`TrajectoryFileError` for a file
    the reader rejects, :class:`InconsistentRatesError` for the rate.
    """
    fmt, t, T = trajfile.read_poses(path, format=format, error=_file_error)
    if fmt == "kitti":
        if rate_hz is None or not rate_hz > 0:
            raise InconsistentRatesError("a KITTI file has no time stamps",
                                         "give the VO frame rate (rate_hz)", field=str(path))
        t = t0_s + time_offset_s + np.arange(len(T)) / rate_hz
    else:
        t = t + time_offset_s
        if len(t) > 1 and np.any(np.diff(t) <= 0):   # a huge offset can merge close stamps
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise InconsistentRatesError(f"time stamps do not increase at pose {k + 1}",
                                         "sort the poses by time and drop duplicates",
                                         field=str(path))
        if rate_hz is not None and len(t) > 2:
            step = float(np.median(np.diff(t)))
            if abs(step * rate_hz - 1.0) > 0.05:
                raise InconsistentRatesError(
                    f"time stamps step {step:.4g} s, but the rate is {rate_hz:g} Hz",
                    "set the VO rate to that of the file, or leave it unset for TUM files",
                    field=str(path))
    return t, T


def overlap(t_s: np.ndarray, T: np.ndarray, t_start_s: float, t_end_s: float,
            *, tol_s: float = 1e-6, name: str = "VO") -> tuple[np.ndarray, np.ndarray]:
    """Return the frames of ``(t_s, T)`` inside ``[t_start_s, t_end_s]``; raise
    :class:`NoOverlapError` when fewer than two are (no increment to use)."""
    keep = (t_s >= t_start_s - tol_s) & (t_s <= t_end_s + tol_s)
    if keep.sum() < 2:
        raise NoOverlapError(
            f"{name} time stamps [{t_s[0]:.6g}, {t_s[-1]:.6g}] s overlap the trajectory "
            f"[{t_start_s:.6g}, {t_end_s:.6g}] s in {int(keep.sum())} frame(s)",
            "shift them with the VO time offset (file time + offset = simulation time)")
    return t_s[keep], T[keep]


def camera_to_body(T_rel_cam: np.ndarray, cov_cam: np.ndarray, T_body_cam: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Return relative poses ``(N, 4, 4)`` and covariances ``(N, 6, 6)`` in the body frame.

    ``T_rel_body = T_body_cam T_rel_cam T_body_cam^-1`` (conjugation); a small error ``xi`` of a
    camera increment becomes ``Ad(T_body_cam) xi`` of the body one, so the covariance of
    ``[t, rotvec]`` is ``Ad C Ad^T`` (exact for the rotation block, first order in the
    increment's rotation for the translation block).
    """
    Tbc = np.asarray(T_body_cam, dtype=float)
    T = Tbc @ np.asarray(T_rel_cam, dtype=float) @ se3_inv(Tbc)
    A = adjoint(Tbc)
    C = A @ np.asarray(cov_cam, dtype=float) @ A.T
    return T, 0.5 * (C + np.swapaxes(C, -1, -2))


def configured_covariance(T_rel: np.ndarray, *, trans_std_frac: float = 0.02,
                          trans_std_min: float = 0.005, rot_std_rad: float = 0.002,
                          rot_std_per_rad: float = 0.02) -> np.ndarray:
    """Return per-step VO covariances ``(N, 6, 6)`` from a simple error model.

    Translation std per axis ``hypot(trans_std_min, trans_std_frac * |t|)`` [VO units]; rotation
    std per axis ``hypot(rot_std_rad, rot_std_per_rad * |r|)`` [rad], ``r`` the rotation vector.
    """
    t = np.linalg.norm(T_rel[:, :3, 3], axis=1)
    r = np.linalg.norm(Rotation.from_matrix(T_rel[:, :3, :3]).as_rotvec(), axis=1)
    st = np.hypot(trans_std_min, trans_std_frac * t)
    sr = np.hypot(rot_std_rad, rot_std_per_rad * r)
    C = np.zeros((len(T_rel), 6, 6))
    C[:, [0, 1, 2], [0, 1, 2]] = (st ** 2)[:, None]
    C[:, [3, 4, 5], [3, 4, 5]] = (sr ** 2)[:, None]
    return C


def poses_to_increments(t_s: np.ndarray, T_world_x: np.ndarray, *,
                        T_body_x: np.ndarray | None = None, cov: np.ndarray | None = None,
                        **cov_kw) -> VOIncrements:
    """Return the body-frame increments of a pose sequence ``(N, 4, 4)`` at times ``t_s (N,)``.

    ``T_rel[k] = T_k^-1 T_{k+1}`` in the frame ``x`` of the poses, conjugated into the body frame
    when ``T_body_x`` is given. ``cov (N-1, 6, 6)`` in the frame ``x``, or the
    :func:`configured_covariance` model (its keywords in ``cov_kw``).
    """
    t_s = np.asarray(t_s, dtype=float)
    T = np.asarray(T_world_x, dtype=float)
    T_rel = se3_inv(T[:-1]) @ T[1:]
    C = configured_covariance(T_rel, **cov_kw) if cov is None else np.asarray(cov, float)
    if T_body_x is not None:
        T_rel, C = camera_to_body(T_rel, C, T_body_x)
    return VOIncrements(t_s, T_rel, C, np.ones(len(T_rel), bool))


__all__ = ["camera_to_body", "configured_covariance", "detect_format", "overlap",
           "poses_to_increments", "read_kitti_poses", "read_tum_poses", "read_vo_file"]
