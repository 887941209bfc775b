"""The pinhole camera: intrinsics, the body mount ``T_body_cam``, projection and KITTI matrices.

Conventions (docs/architecture.md): body frame x forward, y left, z up; camera frame OpenCV,
x right, y down, z forward. Pixel coordinates follow OpenCV/KITTI: the centre of pixel (col i, row j) is
at ``(u, v) = (i, j)``, so ``u = fx X / Z + cx``. A stereo rig's right camera sits at
``+baseline_m`` along the left camera's x axis, with the same orientation and intrinsics
(a rectified pair, as in KITTI).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import se3

DEFAULT_FOV_DEG = 90.0

R_BODY_CAM0 = np.array([[0.0, 0.0, 1.0],
                        [-1.0, 0.0, 0.0],
                        [0.0, -1.0, 0.0]])
"""Columns: the camera's x (right), y (down), z (forward) axes in the body frame, for a level
camera looking along body +x."""


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics [px] of a ``width x height`` camera with square pixels; ``baseline_m`` of a
    stereo rig (None: mono)."""

    width: int
    height: int
    fx: float
    cx: float
    cy: float
    baseline_m: float | None = None

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def K(self) -> np.ndarray:
        """The ``(3, 3)`` intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fx, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_x_deg(self) -> float:
        """Horizontal field of view [deg] (of the film, edge to edge)."""
        return float(np.degrees(2 * np.arctan(0.5 * self.width / self.fx)))

    def projection(self, right: bool = False) -> np.ndarray:
        """Return the KITTI ``(3, 4)`` projection matrix of the left (or right) camera, which
        maps a point in the **left** camera frame to homogeneous pixels: ``P = K [I | t]`` with
        ``t = (-baseline, 0, 0)`` for the right camera."""
        t = np.zeros(3)
        if right:
            t[0] = -(self.baseline_m or 0.0)
        return self.K @ np.column_stack([np.eye(3), t])

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Return ``(N, 2)`` pixel coordinates ``(u, v)`` of points ``(N, 3)`` in the camera
        frame [m] (NaN behind the camera)."""
        p = np.asarray(p_cam, float).reshape(-1, 3)
        z = np.where(p[:, 2] > 0, p[:, 2], np.nan)
        return np.column_stack([self.fx * p[:, 0] / z + self.cx, self.fx * p[:, 1] / z + self.cy])

    def mitsuba_principal_offset(self) -> tuple[float, float]:
        """Return Mitsuba's ``principal_point_offset_x/y`` (fractions of the film) for
        ``cx``, ``cy``. Mitsuba's film spans ``[0, W]`` with the optical axis at ``W / 2`` for
        zero offset, and a positive offset moves the image content left/up (measured)."""
        return ((0.5 * self.width - 0.5 - self.cx) / self.width,
                (0.5 * self.height - 0.5 - self.cy) / self.height)


def camera_from_config(cfg) -> PinholeCamera:
    """Return the :class:`PinholeCamera` of a :class:`~isac_sim.scenario.CameraConfig`."""
    w, h = int(cfg.width), int(cfg.height)
    if cfg.fx is not None:
        fx = float(cfg.fx)
    else:
        fov = DEFAULT_FOV_DEG if cfg.fov_deg is None else float(cfg.fov_deg)
        fx = 0.5 * w / np.tan(np.radians(0.5 * fov))
    cx = 0.5 * (w - 1) if cfg.cx is None else float(cfg.cx)
    cy = 0.5 * (h - 1) if cfg.cy is None else float(cfg.cy)
    return PinholeCamera(w, h, fx, cx, cy, cfg.stereo_baseline_m)


def mount_transform(mount) -> np.ndarray:
    """Return ``T_body_cam (4, 4)`` of a :class:`~isac_sim.scenario.CameraMount`.

    The level forward-looking camera (:data:`R_BODY_CAM0`) is turned by yaw (left, about body
    z), then pitch (down, about the camera x axis), then roll (about the optical axis).
    """
    yaw = Rotation.from_euler("z", mount.yaw_deg, degrees=True).as_matrix()
    # in the camera frame: +pitch about camera x tilts z (forward) towards +y (down)
    pitch = Rotation.from_euler("x", -mount.pitch_deg, degrees=True).as_matrix()
    roll = Rotation.from_euler("z", mount.roll_deg, degrees=True).as_matrix()
    R = yaw @ R_BODY_CAM0 @ pitch @ roll
    return se3(R, np.asarray(mount.position_m, float))


def right_of(T_world_left: np.ndarray, baseline_m: float) -> np.ndarray:
    """Return poses ``(..., 4, 4)`` of the right camera of a rig whose left camera is at
    ``T_world_left``: shifted by ``baseline_m`` along the left camera's x axis."""
    T = np.array(T_world_left, float, copy=True)
    T[..., :3, 3] += baseline_m * T[..., :3, 0]
    return T
