"""KITTI odometry layout of a rendered sequence: calib.txt, times.txt, poses.txt, image folders.

As the KITTI odometry benchmark lays out ``sequences/NN/`` (and ``poses/NN.txt``):

- ``image_2/NNNNNN.png`` left colour camera, ``image_3/`` right colour camera (stereo only);
- ``calib.txt``: ``P0:`` .. ``P3:`` (3x4 row-major projection matrices of the rectified cameras,
  in the frame of camera 0) and ``Tr:`` (3x4, body/"velodyne" frame -> camera 0). Here camera 0
  and camera 2 are the same (left) camera, and cameras 1 and 3 the right one, so
  ``P2 = P0 = K [I | 0]`` and ``P3 = P1 = K [I | (-fx B, 0, 0)]`` (for mono, ``B = 0``). The body
  frame (x forward, y left, z up) is oriented like KITTI's velodyne frame, so ``Tr`` is
  ``inv(T_body_cam)`` exactly as in KITTI;
- ``times.txt``: one time stamp a line [s] (the trajectory's clock; KITTI's starts at 0 too);
- ``poses.txt``: per frame the 3x4 row-major ``T_cam0_camk = inv(T_world_cam[0]) @
  T_world_cam[k]``: the left camera's pose in the frame of the first left camera (OpenCV
  axes), so line 0 is the identity - the KITTI ground-truth convention;
- ``sequence.json`` (ours): intrinsics, ``T_body_cam``, ``T_world_cam0`` (to put the poses back
  into the world), lighting, the cache key and how long the render took.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.calib import read_calib, write_calib as _write_matrices
from ..geometry.errors import InputError
from ..geometry.kitti import KittiSequence, read_kitti_sequence
from ..geometry.trajfile import write_kitti_poses_file
from .model import PinholeCamera


def write_calib(path: Path, cam: PinholeCamera, T_body_cam: np.ndarray) -> None:
    """Write KITTI ``calib.txt`` (P0..P3 and Tr) for ``cam`` mounted at ``T_body_cam``."""
    P0, P1 = cam.projection(False), cam.projection(True)
    Tr = np.linalg.inv(T_body_cam)[:3]
    _write_matrices(path, {"P0": P0, "P1": P1, "P2": P0, "P3": P1, "Tr": Tr})


def write_sequence_files(folder: Path, cam: PinholeCamera, t_s: np.ndarray,
                         T_world_cam: np.ndarray, T_body_cam: np.ndarray, *, info: dict) -> None:
    """Write calib.txt, times.txt, poses.txt and sequence.json of a sequence into ``folder``."""
    folder = Path(folder)
    write_calib(folder / "calib.txt", cam, T_body_cam)
    (folder / "times.txt").write_text("".join(f"{float(t)!r}\n" for t in t_s))
    T0inv = np.linalg.inv(T_world_cam[0])
    write_kitti_poses_file(folder / "poses.txt", T0inv[None] @ T_world_cam)
    meta = dict(info, width=cam.width, height=cam.height, fx=cam.fx, fy=cam.fx, cx=cam.cx,
                cy=cam.cy, baseline_m=cam.baseline_m, T_body_cam=np.asarray(T_body_cam).tolist(),
                T_world_cam0=np.asarray(T_world_cam[0]).tolist(),
                convention="poses.txt: T_cam0_camk (left camera k in the frame of left camera "
                           "0, OpenCV axes x right y down z forward); world ENU")
    (folder / "sequence.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


@dataclass(frozen=True, eq=False)
class RenderedSequence:
    """A KITTI odometry folder written by isac-sim, read back: the
    :class:`~isac_sim.geometry.kitti.KittiSequence` (``kitti``) plus what the camera model needs.
    See :class:`~isac_sim.camera.render.FrameSequence`.

    ``camera`` the pinhole model (from ``calib.txt`` and ``sequence.json``); ``T_body_cam
    (4, 4)`` the mount (from ``Tr``); ``stereo`` / ``has_depth``: ``image_3/`` / ``depth_2/``
    are there; ``T_world_cam (N, 4, 4)`` the left camera's poses in the world (poses.txt
    composed with ``sequence.json``'s ``T_world_cam0``; without it, KITTI's frame of the first
    camera).
    """

    kitti: KittiSequence
    camera: PinholeCamera
    T_body_cam: np.ndarray
    stereo: bool
    has_depth: bool
    T_world_cam: np.ndarray

    @property
    def folder(self) -> Path:
        return self.kitti.folder

    @property
    def t_s(self) -> np.ndarray:
        """Frame times ``(N,)`` [s]."""
        return self.kitti.t_s

    @property
    def info(self) -> dict:
        """``sequence.json`` (empty for a folder from elsewhere)."""
        return self.kitti.info


def read_sequence(folder: str | os.PathLike) -> RenderedSequence:
    """Return the sequence in a KITTI odometry folder written by isac-sim.

    Poses come back in the world frame when ``sequence.json`` is there, else relative to the
    first camera (KITTI's own convention). Raises :class:`InputError` for a folder without
    ``calib.txt``, ``times.txt`` or ``poses.txt``, or with files the readers of
    :mod:`isac_sim.geometry` reject.
    """
    folder = Path(folder)
    if not (folder / "poses.txt").is_file():
        raise InputError(str(folder), "no poses.txt: not a KITTI odometry sequence",
                         "pass a folder written by `isac-sim render`")
    seq = read_kitti_sequence(folder, frames=False, require_times=True, require_calib=True)
    calib, info = seq.calib, seq.info
    for name in ("P0", "P1"):
        if name not in calib:
            raise InputError(str(folder / "calib.txt"), f"has no {name}: line",
                             "re-render the sequence")
    P0, P1 = calib["P0"], calib["P1"]
    fx = float(P0[0, 0])
    baseline = -float(P1[0, 3]) / fx
    w, h = info.get("width"), info.get("height")
    if w is None or h is None:  # a KITTI folder from elsewhere: the first image's size
        import cv2  # noqa: PLC0415 -- deferred: cv2

        first = next(iter(sorted((folder / "image_2").glob("*.png"))), None)
        img = cv2.imread(str(first), cv2.IMREAD_UNCHANGED) if first is not None else None
        h, w = (img.shape[:2] if img is not None else (0, 0))
    cam = PinholeCamera(int(w), int(h), fx,
                        float(P0[0, 2]), float(P0[1, 2]), baseline if baseline > 0 else None)
    T_body_cam = np.linalg.inv(np.vstack([calib["Tr"], [0, 0, 0, 1]])) if "Tr" in calib \
        else np.eye(4)
    return RenderedSequence(seq, cam, T_body_cam, (folder / "image_3").is_dir(),
                            (folder / "depth_2").is_dir(), seq.world_poses())


def export_sequence(src: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Copy a rendered sequence folder (from the frame cache) to ``out``; hard links where the
    file system allows (the cache's files are never modified). Returns ``out``."""
    src, out = Path(src), Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def link(s, d):
        try:
            if os.path.exists(d):
                os.remove(d)
            os.link(s, d)
        except OSError:
            shutil.copy2(s, d)

    shutil.copytree(src, out, copy_function=link, dirs_exist_ok=True)
    return out


__all__ = ["RenderedSequence", "export_sequence", "read_calib", "read_sequence", "write_calib",
           "write_sequence_files"]
