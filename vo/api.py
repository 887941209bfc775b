"""One entry point over every VO method: :func:`estimate` (arrays) and :func:`estimate_kitti` (a folder).

Methods: ``"clstm"`` and ``"deepvo"`` (learned, :mod:`vo.learned`, monocular),
``"geometric_mono"`` (feature VO, scale from the camera height) and ``"geometric_stereo"``
(feature VO on a rectified stereo pair), see :mod:`vo.geometric`.

Conventions (shared with ``vo.learned`` and the fusion):

- camera frame OpenCV: x right, y down, z forward;
- ``T_rel[k] = inv(T_world_cam[k]) @ T_world_cam[k+1]`` (4x4): frame ``k+1``'s camera in frame
  ``k``'s, so a camera driving forward has ``T_rel[k][2, 3] > 0``;
- ``cov[k]`` (6x6) is over ``[t_x, t_y, t_z, r_x, r_y, r_z]`` of ``T_rel[k]`` [m, rad], ``r``
  the rotation vector (axis * angle) of ``T_rel[k][:3, :3]``;
- a step a method could not estimate has ``valid[k] = False``, ``T_rel[k] = I`` and a large
  diagonal covariance (:data:`vo.geometric.FAILED_VARIANCE` per component).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from isac_sim.geometry.lie import chain

from . import VOInputError, geometric, learned
from .data import read_kitti_sequence

Method = Literal["clstm", "deepvo", "geometric_mono", "geometric_stereo"]
METHODS = ("clstm", "deepvo", "geometric_mono", "geometric_stereo")
LEARNED = ("clstm", "deepvo")
#: Camera height above the road of the KITTI recording car [m] (Geiger et al. 2013, Fig. 3).
KITTI_CAMERA_HEIGHT_M = 1.65


@dataclass(frozen=True)
class VOResult:
    """Relative camera motion of a sequence of ``N`` frames.

    ``t_s (N,)`` frame times [s]; ``T_rel (N-1, 4, 4)``; ``cov (N-1, 6, 6)`` [m^2, rad^2];
    ``valid (N-1,)`` bool; ``method`` as passed to :func:`estimate` (conventions: module
    docstring). ``len()`` counts the steps (``N-1``, as ``fusion.VOIncrements`` does);
    :attr:`num_frames` the frames (``N``).
    """

    t_s: np.ndarray
    T_rel: np.ndarray
    cov: np.ndarray
    valid: np.ndarray
    method: str

    def __len__(self) -> int:
        """The number of steps ``N-1`` (relative poses), not of frames."""
        return len(self.T_rel)

    @property
    def num_frames(self) -> int:
        """The number of frames ``N``."""
        return len(self.t_s)

    def poses(self, T0: np.ndarray | None = None) -> np.ndarray:
        """Return the chained camera poses ``(N, 4, 4)``: ``T[0] = T0`` (default I), ``T[k+1] = T[k] @ T_rel[k]``.

        Invalid steps contribute their identity (the camera is held where it was).
        """
        return chain(self.T_rel, None if T0 is None else np.asarray(T0, dtype=float))

    def with_covariance(self, model: Literal["method", "fixed"] = "method", *,
                        scale: float = 1.0, fixed_std_m: float = 0.05,
                        fixed_std_rad: float = 0.002) -> "VOResult":
        """Return a copy with the covariance of the scenario's ``vo.cov_model``.

        ``"method"``: the method's own covariance times ``scale``; ``"fixed"``: ``diag(
        fixed_std_m^2 x 3, fixed_std_rad^2 x 3)`` for every valid step. Invalid steps keep
        their large covariance either way.
        """
        if model == "method":
            cov = self.cov * float(scale)
        elif model == "fixed":
            cov = np.tile(np.diag([fixed_std_m ** 2] * 3 + [fixed_std_rad ** 2] * 3),
                          (len(self.T_rel), 1, 1))
            cov[~self.valid] = self.cov[~self.valid]
        else:
            raise VOInputError("cov_model", f"unknown covariance model {model!r}",
                               "use method or fixed")
        return VOResult(self.t_s, self.T_rel, cov, self.valid, self.method)


class FrameFolder:
    """The frames of a folder, read one at a time: ``len``, ``[k]`` -> ``(H, W, 3)`` uint8 RGB.

    The geometric methods take it in place of an ``(N, H, W, 3)`` array, so a long sequence
    (KITTI 00: 4541 frames of 1241 x 376, 6.4 GB as one array) never sits in memory whole.
    ``shape``, ``dtype`` and ``ndim`` describe the array it stands for (from the first frame;
    a frame of another size raises :class:`~vo.VOInputError` when it is read).
    """

    def __init__(self, paths: list[Path]):
        import cv2  # noqa: PLC0415

        self.paths = list(paths)
        first = self._read(0, cv2)
        self.shape = (len(self.paths),) + first.shape
        self.dtype = np.dtype(np.uint8)
        self.ndim = 4

    def _read(self, k: int, cv2) -> np.ndarray:
        im = cv2.imread(str(self.paths[k]), cv2.IMREAD_COLOR)
        if im is None:
            raise VOInputError(str(self.paths[k]), "cannot be read as an image",
                               "re-export the sequence or remove the broken file")
        if hasattr(self, "shape") and im.shape != self.shape[1:]:
            raise VOInputError(str(self.paths[k]), f"size {im.shape[1]}x{im.shape[0]} differs "
                               f"from the sequence's {self.shape[2]}x{self.shape[1]}",
                               "all frames of a sequence must have one size")
        return cv2.cvtColor(im, cv2.COLOR_BGR2RGB)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, k: int) -> np.ndarray:
        import cv2  # noqa: PLC0415

        return self._read(int(k), cv2)

    def __array__(self, dtype=None, copy=None):
        a = np.stack([self[k] for k in range(len(self))])
        return a if dtype is None else a.astype(dtype)


def _check_images(name: str, a, n: int | None = None):
    if not isinstance(a, FrameFolder):
        a = np.asarray(a)
    if a.ndim not in (3, 4) or (a.ndim == 4 and a.shape[-1] != 3):
        raise VOInputError(name, f"shape {a.shape} is not (N, H, W, 3) RGB or (N, H, W) grey",
                           "pass the frames as one uint8 array")
    if a.dtype != np.uint8:
        raise VOInputError(name, f"dtype {a.dtype}, not uint8",
                           "pass 8-bit images (e.g. np.clip(x * 255, 0, 255).astype(np.uint8))")
    if len(a) < 2:
        raise VOInputError(name, f"{len(a)} frame(s); VO needs at least 2", "pass a sequence")
    if n is not None and len(a) != n:
        raise VOInputError(name, f"{len(a)} frames but the left camera has {n}",
                           "pass one right frame per left frame")
    H, W = a.shape[1:3]
    if H < 32 or W < 32:
        raise VOInputError(name, f"frames of {W}x{H} px are too small for VO",
                           "use frames of at least 32x32 px (geometric VO: >= 640x192)")
    return a


def _check_K(K) -> np.ndarray:
    if K is None:
        raise VOInputError("K", "missing", "pass the 3x3 camera intrinsics [px]")
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 \
            or abs(K[2, 2] - 1) > 1e-9 or abs(K[2, 0]) + abs(K[2, 1]) > 0:
        raise VOInputError("K", f"{K.tolist()} is not a pinhole intrinsic matrix",
                           "pass [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 [px]")
    return K


def estimate(left: np.ndarray, *, method: Method, K: np.ndarray | None = None,
             t_s: np.ndarray | None = None, right: np.ndarray | None = None,
             baseline_m: float | None = None, camera_height_m: float | None = None,
             checkpoint: str | os.PathLike | None = None, progress: bool = False,
             rng: np.random.Generator | None = None, config=None,
             rate_hz: float = 10.0) -> VOResult:
    """Return the :class:`VOResult` of frames ``left (N, H, W, 3)`` uint8 RGB with ``method``.

    - ``K (3, 3)`` [px]: intrinsics of the frames (required by the geometric methods; the
      learned ones resize internally and ignore it).
    - ``t_s (N,)`` [s]: frame times; default ``k / rate_hz``.
    - ``right``, ``baseline_m`` [m]: the right frames of a rectified stereo rig (right camera at
      ``+baseline_m`` along the left camera's x), for ``"geometric_stereo"``.
    - ``camera_height_m`` [m]: the camera's height above the road, which fixes the scale of
      ``"geometric_mono"`` (None: unit-length steps, a scale-free trajectory).
    - ``checkpoint``: a ``.pt`` path or shipped name (``"clstm"``, ``"deepvo"``) for the learned
      methods; None or ``"default"``: the method's own shipped model.
    - ``rng`` seeds the geometric methods' RANSAC (default seed 0); ``config``: a
      :class:`vo.geometric.GeometricConfig`.

    Raises :class:`~vo.VOInputError` for bad input (shapes, dtype, missing K / baseline, a
    checkpoint of another model type).
    """
    if method not in METHODS:
        raise VOInputError("method", f"unknown VO method {method!r}",
                           f"use one of {', '.join(METHODS)}")
    left = _check_images("left", left)
    n = len(left)
    if t_s is None:
        t = np.arange(n) / float(rate_hz)
    else:
        t = np.asarray(t_s, dtype=float).ravel()
        if len(t) != n:
            raise VOInputError("t_s", f"{len(t)} time stamps for {n} frames",
                               "pass one time stamp per frame")
        if not (np.diff(t) > 0).all():
            raise VOInputError("t_s", "time stamps do not increase", "sort the frames by time")
    if method in LEARNED:
        if left.ndim != 4:
            raise VOInputError("left", "the learned models need RGB frames (N, H, W, 3)",
                               "pass colour frames")
        left = np.asarray(left)

        # "default" means the method's own shipped model (vo.learned maps it to the C-LSTM)
        ck = method if checkpoint is None or str(checkpoint) == "default" else checkpoint
        model = learned.load_model(ck, kind=method)
        T_rel, cov = model.predict(left, progress=progress)
        valid = np.ones(n - 1, bool)
        return VOResult(t, T_rel, cov, valid, method)

    K = _check_K(K)
    if method == "geometric_mono":
        if camera_height_m is not None and not (np.isfinite(camera_height_m)
                                                and camera_height_m > 0):
            raise VOInputError("camera_height_m", f"{camera_height_m!r} is not a positive height",
                               "pass the camera's height above the road [m] (KITTI: 1.65)")
        T_rel, cov, valid = geometric.mono_vo(left, K, camera_height_m=camera_height_m,
                                              config=config, rng=rng, progress=progress)
    else:
        if right is None:
            raise VOInputError("right", "geometric_stereo needs the right camera's frames",
                               "pass right=..., or use method geometric_mono")
        right = _check_images("right", right, n)
        if right.shape != left.shape:
            raise VOInputError("right", f"frames {right.shape[1:]} differ from left's "
                               f"{left.shape[1:]}", "pass a rectified pair of one size")
        if baseline_m is None or not (np.isfinite(baseline_m) and baseline_m > 0):
            raise VOInputError("baseline_m", f"{baseline_m!r} is not a positive baseline",
                               "pass the stereo baseline [m] (KITTI: 0.54)")
        T_rel, cov, valid = geometric.stereo_vo(left, right, K, baseline_m=float(baseline_m),
                                                config=config, rng=rng, progress=progress)
    return VOResult(t, T_rel, cov, valid, method)


# --------------------------------------------------------------------------------------------
# KITTI folders


@dataclass(frozen=True)
class KittiInput:
    """What :func:`estimate_kitti` read: the frames, calibration and (if present) ground truth."""

    folder: Path
    left: "np.ndarray | FrameFolder"
    right: "np.ndarray | FrameFolder | None"
    K: np.ndarray
    baseline_m: float | None
    t_s: np.ndarray
    T_world_cam: np.ndarray | None
    camera_height_m: float | None


def read_kitti_input(folder: str | os.PathLike, *, stereo: bool, camera: str = "image_2",
                     require_poses: bool = False, max_frames: int | None = None,
                     lazy: bool = False) -> KittiInput:
    """Return the :class:`KittiInput` of a KITTI odometry sequence folder.

    Frames from ``image_2/`` (``image_3/`` too when ``stereo``), ``K`` and the baseline from
    ``calib.txt`` (``P2``, ``P3``: ``b = (P2[0, 3] - P3[0, 3]) / fx``), times from ``times.txt``,
    poses from ``poses.txt`` or ``../../poses/<name>.txt``. The camera height comes from a
    rendered sequence's ``sequence.json`` (``T_world_cam0``'s z above the flat road at z = 0);
    for other folders it is None (the caller decides, e.g. KITTI's 1.65 m). ``lazy``: the frames
    are :class:`FrameFolder` objects read on demand instead of arrays. Raises
    :class:`~vo.VOInputError` naming what is missing or inconsistent.
    """
    seq = read_kitti_sequence(folder, camera=camera, require_poses=require_poses)
    f = Path(folder)
    calib = f / "calib.txt"
    if not calib.exists():
        raise VOInputError(str(f), "has no calib.txt", "add KITTI's calib.txt (P0..P3 lines)")
    P = seq.calib
    key = "P" + camera.rsplit("_", 1)[-1]
    if key not in P:
        raise VOInputError(str(calib), f"has no {key}: line", f"add the {key} projection matrix")
    K = P[key][:, :3].copy()
    n = len(seq) if max_frames is None else min(len(seq), int(max_frames))
    left = FrameFolder(seq.image_paths[:n]) if lazy else seq.load_images(range(n))
    right = baseline = None
    if stereo:
        rcam = "image_3" if camera == "image_2" else "image_1"
        rkey = "P" + rcam[-1]
        rdir = f / rcam
        if not rdir.is_dir():
            raise VOInputError(str(f), f"has no {rcam}/ folder (the right camera)",
                               "use a stereo sequence or a monocular method")
        if rkey not in P:
            raise VOInputError(str(calib), f"has no {rkey}: line", "add the right camera's P")
        baseline = float((P[key][0, 3] - P[rkey][0, 3]) / P[rkey][0, 0])
        if not baseline > 0:
            raise VOInputError(str(calib), f"{key}/{rkey} give a baseline of {baseline:g} m",
                               "the right camera must sit at +x of the left one")
        rseq = read_kitti_sequence(folder, camera=rcam, require_poses=False)
        if len(rseq) != len(seq):
            raise VOInputError(str(rdir), f"has {len(rseq)} frames but {seq.image_paths[0].parent} "
                               f"has {len(seq)}", "export one right frame per left frame")
        right = FrameFolder(rseq.image_paths[:n]) if lazy else rseq.load_images(range(n))
        if right.shape != left.shape:
            raise VOInputError(str(rdir), f"frames are {right.shape[2]}x{right.shape[1]}, the left "
                               f"ones {left.shape[2]}x{left.shape[1]}", "export both at one size")
    h = None
    if "T_world_cam0" in seq.info:
        try:
            h = float(seq.T_world_cam0[2, 3])
        except (ValueError, IndexError, TypeError):
            h = None
    T = seq.T_world_cam[:n] if seq.T_world_cam is not None else None
    return KittiInput(f, left, right, K, baseline, seq.t_s[:n], T, h)


def estimate_kitti(folder: str | os.PathLike, *, method: Method,
                   camera_height_m: float | None = None,
                   checkpoint: str | os.PathLike | None = None, progress: bool = False,
                   rng: np.random.Generator | None = None, config=None,
                   max_frames: int | None = None) -> VOResult:
    """Return :func:`estimate` of a KITTI odometry sequence folder (layout: :mod:`vo.data`).

    ``camera_height_m`` for ``"geometric_mono"``: default the rendered sequence's (from
    ``sequence.json``), else :data:`KITTI_CAMERA_HEIGHT_M`. ``max_frames``: use the first ones only.
    """
    inp = read_kitti_input(folder, stereo=method == "geometric_stereo", max_frames=max_frames,
                           lazy=method not in LEARNED)
    h = camera_height_m
    if h is None and method == "geometric_mono":
        h = inp.camera_height_m if inp.camera_height_m is not None else KITTI_CAMERA_HEIGHT_M
    return estimate(inp.left, method=method, K=inp.K, t_s=inp.t_s, right=inp.right,
                    baseline_m=inp.baseline_m, camera_height_m=h, checkpoint=checkpoint,
                    progress=progress, rng=rng, config=config)


__all__ = ["VOResult", "estimate", "estimate_kitti", "read_kitti_input", "KittiInput", "FrameFolder",
           "METHODS", "KITTI_CAMERA_HEIGHT_M"]
