"""KITTI odometry sequence folders: :class:`KittiSequence` and :func:`read_kitti_sequence`.

The layout (what ``isac-sim render`` / ``isac-sim vo dataset`` write, and what the real KITTI
``dataset/sequences/NN`` folders hold)::

    NN/image_2/000000.png ...   left colour camera frames (image_3/: the right one)
    NN/times.txt                one time stamp [s] a line (optional: 1 / rate_hz apart)
    NN/calib.txt                "P0: 12 numbers" ... "Tr: 12 numbers" (optional; gives K)
    NN/poses.txt                KITTI poses, T_cam0_camk: camera k in the frame of camera 0
    or ../../poses/NN.txt       the real KITTI layout (dataset/poses/NN.txt)
    NN/sequence.json            (isac-sim's) intrinsics, T_body_cam, T_world_cam0, render info

Files are read by :mod:`~isac_sim.geometry.trajfile` (poses) and :mod:`~isac_sim.geometry.calib`
with their validation rules; problems raise :class:`~isac_sim.geometry.errors.InputError` (or
the caller's ``error`` factory, e.g. ``vo.VOInputError``) naming the file and what to do.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .calib import intrinsics, read_calib
from .errors import InputError
from .lie import relative_pose_vectors
from .trajfile import ErrorFactory, data_lines, numbers, read_kitti_poses_file

PathLike = str | os.PathLike
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm")


@dataclass(frozen=True, eq=False)
class KittiSequence:
    """One KITTI odometry sequence folder, read.

    ``folder``; ``name`` its name; ``camera`` the image folder read (``"image_2"``);
    ``image_paths`` (N) the frames; ``t_s (N,)`` [s]; ``T_world_cam (N, 4, 4)`` the poses as the
    pose file holds them (KITTI: relative to the first camera, OpenCV axes) or None (no ground
    truth); ``K (3, 3)`` [px] of ``camera`` or None; ``calib`` every ``calib.txt`` matrix
    ``{name: (3, 4)}`` (empty without the file); ``info`` ``sequence.json`` (empty without).
    ``error`` builds the exceptions its methods raise.
    """

    folder: Path
    name: str
    image_paths: list[Path]
    t_s: np.ndarray
    T_world_cam: np.ndarray | None = None
    K: np.ndarray | None = None
    camera: str = "image_2"
    calib: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    error: ErrorFactory = field(default=InputError, repr=False)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def T_world_cam0(self) -> np.ndarray:
        """The first camera's pose ``(4, 4)`` in the world (``sequence.json``; else I)."""
        return np.asarray(self.info.get("T_world_cam0", np.eye(4)), float)

    def world_poses(self) -> np.ndarray:
        """Return the camera poses ``(N, 4, 4)`` in the world: ``T_world_cam0 @ T_world_cam``
        (KITTI's own frame of the first camera when there is no ``sequence.json``)."""
        if self.T_world_cam is None:
            raise self.error(str(self.folder), "has no ground-truth poses",
                             "put poses.txt in the folder (or ../../poses/NN.txt)")
        return self.T_world_cam0[None] @ self.T_world_cam

    def labels(self) -> np.ndarray:
        """Return the relative-pose labels ``(N-1, 6)`` ``[t, rotvec]`` [m, rad] of the poses."""
        if self.T_world_cam is None:
            raise self.error(str(self.folder), "has no ground-truth poses",
                             "put poses.txt in the folder (or ../../poses/NN.txt)")
        return relative_pose_vectors(self.T_world_cam)

    def load_images(self, indices=None) -> np.ndarray:
        """Return frames ``(n, H, W, 3)`` uint8 RGB (all, or those at ``indices``).

        Raises ``error`` for a file that is no image or a frame of another size.
        """
        import cv2  # noqa: PLC0415 -- deferred: cv2 (heavy, only needed to read frames)

        idx = range(len(self.image_paths)) if indices is None else indices
        frames = []
        shape = None
        for i in idx:
            p = self.image_paths[i]
            im = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if im is None:
                raise self.error(str(p), "cannot be read as an image",
                                 "re-export the sequence or remove the broken file")
            if shape is None:
                shape = im.shape
            elif im.shape != shape:
                raise self.error(str(p), f"size {im.shape[1]}x{im.shape[0]} differs from the "
                                 f"sequence's {shape[1]}x{shape[0]}",
                                 "all frames of a sequence must have one size")
            frames.append(cv2.cvtColor(im, cv2.COLOR_BGR2RGB))
        return np.stack(frames) if frames else np.zeros((0, 1, 1, 3), np.uint8)


def read_times(path: PathLike, *, error: ErrorFactory = InputError) -> np.ndarray:
    """Return the time stamps ``(N,)`` [s] of a KITTI ``times.txt`` (one number a line)."""
    p, lines = data_lines(path, what="time stamps", error=error)
    return numbers(p, lines, 1, "times.txt", "t", error=error).ravel()


def pose_file(folder: PathLike) -> Path | None:
    """Return the pose file of a sequence folder: ``poses.txt`` in it, else KITTI's
    ``../../poses/<name>.txt``, else None."""
    f = Path(folder)
    for cand in (f / "poses.txt", f.parent.parent / "poses" / f"{f.name}.txt"):
        if cand.exists():
            return cand
    return None


def _frames(f: Path, img_dir: Path, camera: str, error: ErrorFactory) -> list[Path]:
    if not img_dir.is_dir():
        raise error(str(f), f"has no {camera}/ folder of frames",
                    f"pass a KITTI sequence folder (with {camera}/000000.png ...)")
    paths = sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS)
    if len(paths) < 2:
        raise error(str(img_dir), f"holds {len(paths)} frame(s), need at least 2",
                    "export the sequence's frames into it")
    # frames are numbered 000000.png ...; a gap means a missing image
    stems = [p.stem for p in paths]
    if all(s.isdigit() for s in stems):
        nums = np.array([int(s) for s in stems])
        expect = np.arange(nums[0], nums[0] + len(nums))
        if nums[0] != 0 or not np.array_equal(nums, expect):
            missing = sorted(set(range(int(nums.max()) + 1)) - set(nums.tolist()))
            raise error(str(img_dir), f"frames are missing (e.g. {missing[0]:06d}, "
                        f"{len(missing)} in all)",
                        "re-export the sequence; frame numbers must run 0, 1, 2 ...")
    return paths


def read_kitti_sequence(folder: PathLike, *, camera: str = "image_2", require_poses: bool = True,
                        rate_hz: float = 10.0, frames: bool = True, require_times: bool = False,
                        require_calib: bool = False, error: ErrorFactory = InputError
                        ) -> KittiSequence:
    """Return the :class:`KittiSequence` in ``folder`` (layout: the module docstring).

    ``frames``: list and check ``camera``'s images (at least 2, numbered 0, 1, 2 ... without
    gaps, one per pose and time stamp); False skips the images (``image_paths`` empty) and
    checks the pose and time counts against each other. ``require_poses`` / ``require_times``
    / ``require_calib``: the pose file, ``times.txt``, ``calib.txt`` must be there (without
    ``times.txt`` frames are ``1 / rate_hz`` apart). Raises ``error`` for what is missing or
    inconsistent.
    """
    f = Path(folder)
    if not f.is_dir():
        raise error(str(f), "is not a folder", "pass a KITTI odometry sequence folder")
    for name, need in (("times.txt", require_times), ("calib.txt", require_calib)):
        if need and not (f / name).is_file():
            raise error(str(f), f"no {name}: not a KITTI odometry sequence",
                        "pass a folder written by `isac-sim render`")
    img_dir = f / camera
    paths = _frames(f, img_dir, camera, error) if frames else []
    poses = None
    pf = pose_file(f)
    if pf is not None:
        poses = read_kitti_poses_file(pf, error=error)
        if frames and len(poses) != len(paths):
            raise error(str(pf), f"has {len(poses)} poses but {img_dir} has {len(paths)} "
                        "frames", "give one pose per frame (line k = frame k)")
    elif require_poses:
        raise error(str(f), "has no poses.txt (nor ../../poses/<name>.txt)",
                    "export the ground truth with the frames, or pass a folder that has it")
    tf = f / "times.txt"
    n = len(paths) if frames else (len(poses) if poses is not None else None)
    if tf.exists():
        t = read_times(tf, error=error)
        if n is not None and len(t) != n:
            raise error(str(tf), f"has {len(t)} time stamps but "
                        + (f"{img_dir} has {n} frames" if frames else f"{pf.name} has {n} poses"),
                        "give one time stamp per frame")
    elif n is None:
        raise error(str(f), "has neither frames nor poses nor times.txt",
                    "pass a KITTI odometry sequence folder")
    else:
        t = np.arange(n) / rate_hz
    cf = f / "calib.txt"
    calib = read_calib(cf, error=error) if cf.exists() else {}
    info = {}
    mf = f / "sequence.json"
    if mf.is_file():
        try:
            info = json.loads(mf.read_text())
        except json.JSONDecodeError as e:
            raise error(str(mf), f"is not valid JSON ({e.msg} at line {e.lineno})",
                        "re-export the sequence") from None
    return KittiSequence(folder=f, name=f.name, image_paths=paths, t_s=t, T_world_cam=poses,
                         K=intrinsics(calib, camera), camera=camera, calib=calib, info=info,
                         error=error)


def find_sequences(root: PathLike, *, error: ErrorFactory = InputError) -> list[Path]:
    """Return the sequence folders under ``root``: ``root`` itself if it is one, else every
    sub-folder (and ``sequences/*``) that has an ``image_2/`` folder, sorted by name."""
    r = Path(root)
    if (r / "image_2").is_dir():
        return [r]
    if not r.is_dir():
        raise error(str(r), "is not a folder", "pass a dataset or sequence folder")
    cands = sorted(p for p in list(r.iterdir()) + list((r / "sequences").glob("*"))
                   if p.is_dir() and (p / "image_2").is_dir())
    if not cands:
        raise error(str(r), "holds no KITTI sequence folders (none with image_2/)",
                    "make one with `isac-sim vo dataset` or point at a KITTI dataset folder")
    return cands


__all__ = ["KittiSequence", "read_kitti_sequence", "read_times", "pose_file", "find_sequences",
           "IMAGE_EXTS"]
