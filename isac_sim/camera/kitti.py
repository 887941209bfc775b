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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..trajio import read_kitti_poses_file, write_kitti_poses_file
from .model import PinholeCamera


def _row(a: np.ndarray) -> str:
    return " ".join(f"{v + 0.0:.12e}" for v in np.asarray(a, float).ravel())  # no "-0"


def write_calib(path: Path, cam: PinholeCamera, T_body_cam: np.ndarray) -> None:
    """Write KITTI ``calib.txt`` (P0..P3 and Tr) for ``cam`` mounted at ``T_body_cam``."""
    P0, P1 = cam.projection(False), cam.projection(True)
    Tr = np.linalg.inv(T_body_cam)[:3]
    Path(path).write_text("".join(f"{n}: {_row(P)}\n" for n, P in
                                  (("P0", P0), ("P1", P1), ("P2", P0), ("P3", P1), ("Tr", Tr))))


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """Return ``{name: (3, 4) matrix}`` of a KITTI ``calib.txt``."""
    out = {}
    for k, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        name, _, rest = line.partition(":")
        vals = rest.split()
        if len(vals) != 12:
            raise InputError(f"{path}:{k}", f"{name} has {len(vals)} numbers, want 12",
                             "write 12 numbers (a 3x4 matrix, row-major) after the name")
        out[name.strip()] = np.array([float(v) for v in vals]).reshape(3, 4)
    return out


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
class KittiSequence:
    """A KITTI odometry folder read back: see :class:`~isac_sim.camera.render.FrameSequence`."""

    folder: Path
    t_s: np.ndarray
    T_world_cam: np.ndarray
    camera: PinholeCamera
    T_body_cam: np.ndarray
    stereo: bool
    has_depth: bool
    info: dict = field(default_factory=dict)


def read_sequence(folder: str | os.PathLike) -> KittiSequence:
    """Return the sequence in a KITTI odometry folder written by isac-sim.

    Poses come back in the world frame when ``sequence.json`` is there, else relative to the
    first camera (KITTI's own convention).
    """
    folder = Path(folder)
    for f in ("calib.txt", "times.txt", "poses.txt"):
        if not (folder / f).is_file():
            raise InputError(str(folder), f"no {f}: not a KITTI odometry sequence",
                             "pass a folder written by `isac-sim render`")
    calib = read_calib(folder / "calib.txt")
    t_s = np.array([float(x) for x in (folder / "times.txt").read_text().split()])
    rel = read_kitti_poses_file(folder / "poses.txt")
    info = {}
    if (folder / "sequence.json").is_file():
        info = json.loads((folder / "sequence.json").read_text())
    T0 = np.asarray(info.get("T_world_cam0", np.eye(4)), float)
    P0, P1 = calib["P0"], calib["P1"]
    fx = float(P0[0, 0])
    baseline = -float(P1[0, 3]) / fx
    w, h = info.get("width"), info.get("height")
    if w is None or h is None:  # a KITTI folder from elsewhere: the first image's size
        import cv2  # noqa: PLC0415

        first = next(iter(sorted((folder / "image_2").glob("*.png"))), None)
        img = cv2.imread(str(first), cv2.IMREAD_UNCHANGED) if first is not None else None
        h, w = (img.shape[:2] if img is not None else (0, 0))
    cam = PinholeCamera(int(w), int(h), fx,
                        float(P0[0, 2]), float(P0[1, 2]), baseline if baseline > 0 else None)
    T_body_cam = np.linalg.inv(np.vstack([calib["Tr"], [0, 0, 0, 1]])) if "Tr" in calib \
        else np.eye(4)
    if len(t_s) != len(rel):
        raise InputError(str(folder), f"times.txt has {len(t_s)} lines, poses.txt {len(rel)}",
                         "re-render the sequence")
    return KittiSequence(folder, t_s, T0[None] @ rel, cam, T_body_cam,
                         (folder / "image_3").is_dir(), (folder / "depth_2").is_dir(), info)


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
