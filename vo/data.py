"""VO data: KITTI odometry sequence folders, relative-pose labels, sub-sequence batches.

A sequence folder in the KITTI odometry layout (what ``isac-sim render`` writes, and what the
real KITTI ``dataset/sequences/NN`` folders hold)::

    NN/image_2/000000.png ...   left colour camera frames (any size; resized by preprocessing)
    NN/times.txt                one time stamp [s] a line (optional: 10 Hz assumed)
    NN/calib.txt                "P2: 12 numbers" (optional; gives K)
    NN/poses.txt                12 numbers a line, T_world_cam row-major (rendered sequences)
    or ../../poses/NN.txt       the real KITTI layout (dataset/poses/NN.txt)

Labels are the relative poses ``T_rel[k] = inv(T[k]) @ T[k+1]`` as 6-vectors
``[t_x, t_y, t_z, r_x, r_y, r_z]`` with ``r`` the rotation *vector* of ``T_rel[k][:3, :3]``, so a
heading passing +-180 deg gives a small ``r`` (no Euler-angle wrap-around).

Real KITTI's poses are those of camera 0 while ``image_2`` is camera 2 (0.06 m to its left on the
same rig): relative motions of the two differ by that lever arm only, which is ignored here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from . import VOInputError
from .preprocess import Preprocessor

PathLike = str | os.PathLike
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm")


# ------------------------------------------------------------------------------- pose labels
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
    r = Rotation.from_matrix(R).as_rotvec().reshape(shp + (3,))
    return np.concatenate([T[..., :3, 3], r], axis=-1)


def vector_to_matrix(v: np.ndarray) -> np.ndarray:
    """Return SE(3) matrices ``(*, 4, 4)`` of 6-vectors ``(*, 6)`` ``[t, rotvec]`` [m, rad]."""
    v = np.asarray(v, dtype=np.float64)
    shp = v.shape[:-1]
    R = Rotation.from_rotvec(v.reshape(-1, 6)[:, 3:]).as_matrix().reshape(shp + (3, 3))
    T = np.zeros(shp + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = v[..., :3]
    T[..., 3, 3] = 1.0
    return T


def relative_pose_vectors(T_world_cam: np.ndarray) -> np.ndarray:
    """Return the relative-pose labels ``(N-1, 6)`` of camera poses ``(N, 4, 4)``."""
    return matrix_to_vector(relative_poses(T_world_cam))


def chain(T_rel: np.ndarray, T0: np.ndarray | None = None) -> np.ndarray:
    """Return absolute poses ``(N, 4, 4)`` from relative ones ``(N-1, 4, 4)`` (``T0`` default I)."""
    out = np.empty((len(T_rel) + 1, 4, 4))
    out[0] = np.eye(4) if T0 is None else T0
    for k, Tk in enumerate(T_rel):
        out[k + 1] = out[k] @ Tk
    return out


def hflip_labels(v: np.ndarray) -> np.ndarray:
    """Return the labels ``(*, 6)`` of the horizontally mirrored images.

    Mirroring the image mirrors the camera's x axis, ``S = diag(-1, 1, 1)``: translation
    ``S t``, rotation ``S R S`` whose rotation vector (an axial vector) is ``det(S) S r``, i.e.
    ``t_x, r_y, r_z`` change sign.
    """
    sign = np.array([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0], dtype=np.asarray(v).dtype)
    return np.asarray(v) * sign


# ---------------------------------------------------------------------------- KITTI folders
def _read_matrix_lines(path: Path, ncols: int, what: str) -> np.ndarray:
    rows = []
    for k, line in enumerate(path.read_text(encoding="utf-8-sig").split("\n"), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) != ncols:
            raise VOInputError(f"{path}:{k}", f"{len(tok)} numbers on the line, want {ncols}",
                               f"write {what} with {ncols} numbers a line")
        try:
            rows.append([float(t) for t in tok])
        except ValueError:
            raise VOInputError(f"{path}:{k}", "holds something that is not a number",
                               f"write {what} as plain numbers") from None
    return np.array(rows, dtype=np.float64).reshape(-1, ncols)


def read_kitti_poses(path: PathLike) -> np.ndarray:
    """Return the poses ``(N, 4, 4)`` of a KITTI pose file (12 numbers a line)."""
    p = Path(path)
    a = _read_matrix_lines(p, 12, "KITTI poses (r11 r12 r13 tx r21 ... tz)")
    T = np.zeros((len(a), 4, 4))
    T[:, :3, :] = a.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    return T


def read_kitti_calib(path: PathLike, camera: str = "image_2") -> np.ndarray | None:
    """Return the intrinsics ``K (3, 3)`` of ``camera`` (from ``P2:``/``P0:`` ...) or None."""
    p = Path(path)
    if not p.exists():
        return None
    key = "P" + camera.rsplit("_", 1)[-1] + ":"
    for line in p.read_text().split("\n"):
        if line.startswith(key):
            P = np.array([float(t) for t in line[len(key):].split()]).reshape(3, 4)
            return P[:, :3].copy()
    return None


@dataclass
class KittiSequence:
    """One KITTI odometry sequence folder. ``image_paths`` (N); ``T_world_cam (N, 4, 4)`` or None
    (no ground truth); ``t_s (N,)`` [s]; ``K (3, 3)`` or None; ``name`` the folder name."""

    folder: Path
    name: str
    image_paths: list[Path]
    t_s: np.ndarray
    T_world_cam: np.ndarray | None = None
    K: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.image_paths)

    def load_images(self, indices=None) -> np.ndarray:
        """Return frames ``(n, H, W, 3)`` uint8 RGB (all, or those at ``indices``)."""
        import cv2  # noqa: PLC0415

        idx = range(len(self)) if indices is None else indices
        frames = []
        shape = None
        for i in idx:
            p = self.image_paths[i]
            im = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if im is None:
                raise VOInputError(str(p), "cannot be read as an image",
                                   "re-export the sequence or remove the broken file")
            if shape is None:
                shape = im.shape
            elif im.shape != shape:
                raise VOInputError(str(p), f"size {im.shape[1]}x{im.shape[0]} differs from the "
                                   f"sequence's {shape[1]}x{shape[0]}",
                                   "all frames of a sequence must have one size")
            frames.append(cv2.cvtColor(im, cv2.COLOR_BGR2RGB))
        return np.stack(frames) if frames else np.zeros((0, 1, 1, 3), np.uint8)

    def labels(self) -> np.ndarray:
        """Return the relative-pose labels ``(N-1, 6)``."""
        if self.T_world_cam is None:
            raise VOInputError(str(self.folder), "has no ground-truth poses",
                               "put poses.txt in the folder (or ../../poses/NN.txt)")
        return relative_pose_vectors(self.T_world_cam)


def _pose_file(folder: Path) -> Path | None:
    for cand in (folder / "poses.txt", folder.parent.parent / "poses" / f"{folder.name}.txt"):
        if cand.exists():
            return cand
    return None


def read_kitti_sequence(folder: PathLike, *, camera: str = "image_2", require_poses: bool = True,
                        rate_hz: float = 10.0) -> KittiSequence:
    """Return the :class:`KittiSequence` in ``folder`` (see the module docstring for the layout).

    Raises :class:`~vo.VOInputError` if the folder or its images are missing, the pose file is
    missing (when ``require_poses``) or its pose count, or that of ``times.txt``, differs from
    the number of images. Without ``times.txt`` frames are ``1 / rate_hz`` apart.
    """
    f = Path(folder)
    if not f.is_dir():
        raise VOInputError(str(f), "is not a folder", "pass a KITTI odometry sequence folder")
    img_dir = f / camera
    if not img_dir.is_dir():
        raise VOInputError(str(f), f"has no {camera}/ folder of frames",
                           f"pass a KITTI sequence folder (with {camera}/000000.png ...)")
    paths = sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS)
    if len(paths) < 2:
        raise VOInputError(str(img_dir), f"holds {len(paths)} frame(s), need at least 2",
                           "export the sequence's frames into it")
    # frames are numbered 000000.png ...; a gap means a missing image
    stems = [p.stem for p in paths]
    if all(s.isdigit() for s in stems):
        nums = np.array([int(s) for s in stems])
        expect = np.arange(nums[0], nums[0] + len(nums))
        if nums[0] != 0 or not np.array_equal(nums, expect):
            missing = sorted(set(range(int(nums.max()) + 1)) - set(nums.tolist()))
            raise VOInputError(str(img_dir), f"frames are missing (e.g. {missing[0]:06d}, "
                               f"{len(missing)} in all)",
                               "re-export the sequence; frame numbers must run 0, 1, 2 ...")
    poses = None
    pf = _pose_file(f)
    if pf is not None:
        poses = read_kitti_poses(pf)
        if len(poses) != len(paths):
            raise VOInputError(str(pf), f"has {len(poses)} poses but {img_dir} has {len(paths)} "
                               "frames", "give one pose per frame (line k = frame k)")
    elif require_poses:
        raise VOInputError(str(f), "has no poses.txt (nor ../../poses/<name>.txt)",
                           "export the ground truth with the frames, or pass a folder that has it")
    tf = f / "times.txt"
    if tf.exists():
        t = _read_matrix_lines(tf, 1, "times").ravel()
        if len(t) != len(paths):
            raise VOInputError(str(tf), f"has {len(t)} time stamps but {img_dir} has "
                               f"{len(paths)} frames", "give one time stamp per frame")
    else:
        t = np.arange(len(paths)) / rate_hz
    K = read_kitti_calib(f / "calib.txt", camera)
    return KittiSequence(folder=f, name=f.name, image_paths=paths, t_s=t, T_world_cam=poses, K=K)


def find_sequences(root: PathLike) -> list[Path]:
    """Return the sequence folders under ``root``: ``root`` itself if it is one, else every
    sub-folder (and ``sequences/*``) that has an ``image_2/`` folder, sorted by name."""
    r = Path(root)
    if (r / "image_2").is_dir():
        return [r]
    if not r.is_dir():
        raise VOInputError(str(r), "is not a folder", "pass a dataset or sequence folder")
    cands = sorted(p for p in list(r.iterdir()) + list((r / "sequences").glob("*"))
                   if p.is_dir() and (p / "image_2").is_dir())
    if not cands:
        raise VOInputError(str(r), "holds no KITTI sequence folders (none with image_2/)",
                           "make one with `isac-sim vo dataset` or point at a KITTI dataset folder")
    return cands


# -------------------------------------------------------------------------- training dataset
def _prep_cache_path(seq: KittiSequence, preprocessor: Preprocessor) -> Path:
    """Return the cache file of ``seq``'s prepared frames under ``preprocessor``'s steps 1-3."""
    import hashlib  # noqa: PLC0415
    import json  # noqa: PLC0415

    cfg = preprocessor.config.to_dict()
    cfg.pop("subtract_mean")
    files = [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in seq.image_paths]
    blob = json.dumps({"prep": cfg, "files": files, "v": 1}, sort_keys=True).encode()
    return seq.folder / ".vo_prep" / f"{hashlib.sha256(blob).hexdigest()[:16]}.npy"


@dataclass
class SequenceSet:
    """Preprocessed frames and labels of several sequences, in memory, for training.

    ``frames[i]`` ``(N_i, 3, H, W)`` float16 (preprocessing steps 1-3; the mean is subtracted when
    a batch is drawn), ``labels[i]`` ``(N_i - 1, 6)`` float32, ``names[i]`` the folder names.
    """

    frames: list[np.ndarray]
    labels: list[np.ndarray]
    names: list[str]
    preprocessor: Preprocessor = field(default_factory=Preprocessor)
    _strided: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def from_folders(cls, folders: list[PathLike], preprocessor: Preprocessor, *,
                     progress: bool = False, cache: bool = True) -> "SequenceSet":
        """Return the set of the KITTI sequence folders ``folders`` (each must have poses).

        ``cache``: keep the prepared frames in ``<folder>/.vo_prep/<key>.npy`` (float16), keyed
        by the preprocessing steps and the image files' names, sizes and times, so a second
        training run on the same data (or a resumed one) skips the preprocessing.
        """
        from tqdm import tqdm  # noqa: PLC0415

        frames, labels, names = [], [], []
        for f in tqdm(list(folders), desc="loading sequences", disable=not progress, unit="seq"):
            seq = read_kitti_sequence(f)
            path = _prep_cache_path(seq, preprocessor) if cache else None
            prep = None
            if path is not None and path.exists():
                try:
                    prep = np.load(path)
                except (OSError, ValueError):
                    prep = None
                if prep is not None and prep.shape[0] != len(seq):
                    prep = None
            if prep is None:
                imgs = seq.load_images()
                prep = np.concatenate([preprocessor.prepare(imgs[i:i + 32])
                                       for i in range(0, len(imgs), 32)]).astype(np.float16)
                if path is not None:
                    try:
                        path.parent.mkdir(exist_ok=True)
                        tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")
                        np.save(tmp, prep)
                        os.replace(tmp, path)
                    except OSError:
                        pass  # a read-only dataset folder: no cache
            frames.append(prep)
            labels.append(seq.labels().astype(np.float32))
            names.append(seq.name)
        return cls(frames, labels, names, preprocessor)

    @property
    def num_pairs(self) -> int:
        return int(sum(len(lab) for lab in self.labels))

    def windows(self, length: int, stride: int = 1) -> list[tuple[int, int]]:
        """Return ``(sequence, start)`` of all sub-sequences of ``length`` pairs of frames
        ``stride`` apart (frames ``start, start + stride, ..., start + length * stride``)."""
        return [(i, s) for i, lab in enumerate(self.labels)
                for s in range(len(lab) - length * stride + 1)]

    def strided_labels(self, i: int, stride: int) -> np.ndarray:
        """Return the labels ``(N_i - stride, 6)`` of sequence ``i``'s frame pairs ``(k, k +
        stride)``: the exact composition ``T_rel[k] ... T_rel[k + stride - 1]``."""
        if stride == 1:
            return self.labels[i]
        if (i, stride) not in self._strided:
            T = chain(vector_to_matrix(self.labels[i]))
            rel = np.linalg.inv(T[:-stride]) @ T[stride:]
            self._strided[(i, stride)] = matrix_to_vector(rel).astype(np.float32)
        return self._strided[(i, stride)]

    def tiled_windows(self, length: int) -> list[tuple[int, int, int]]:
        """Return ``(sequence, start, length)`` tiling every sequence with windows of ``length``
        pairs (the last window of a sequence shorter), for deterministic validation."""
        out = []
        for i, lab in enumerate(self.labels):
            for s in range(0, len(lab), length):
                out.append((i, s, min(length, len(lab) - s)))
        return out

    def epoch_batches(self, rng: np.random.Generator, *, batch_size: int, min_len: int,
                      max_len: int, num_pairs: int | None = None,
                      strides: tuple[int, ...] = (1,)) -> list[tuple[list, int]]:
        """Return one epoch of random batches ``([(sequence, start[, stride]), ...], length)``.

        Each batch has its own sub-sequence length drawn uniformly from ``min_len..max_len`` pairs
        (the paper's sub-sequences of varying length; one length per batch so it stacks) and
        ``batch_size`` start positions drawn uniformly over all windows of that length. The epoch
        covers about ``num_pairs`` pairs (default: as many as the set has). ``strides``: frame
        strides to draw from, one per batch (uniformly; repeat a value to weight it): a stride
        of 2 pairs frames ``k, k+2`` with their exact composed label, i.e. the same world seen
        at twice the speed (items then carry the stride as a third entry). The default ``(1,)``
        draws nothing extra, so its batches are those of a run without the option.
        """
        total = self.num_pairs if num_pairs is None else num_pairs
        batches = []
        done = 0
        cache: dict[tuple[int, int], list] = {}
        while done < total:
            L = int(rng.integers(min_len, max_len + 1))
            # no draw for a single stride, so the default plan is the one from before the option
            st = int(strides[int(rng.integers(len(strides)))] if len(strides) > 1 else strides[0])
            win = cache.setdefault((L, st), self.windows(L, st))
            if not win:
                raise VOInputError("train.max_len", f"no sequence has {L} pairs"
                                   + (f" at frame stride {st}" if st > 1 else ""),
                                   "use shorter sub-sequences or longer sequences")
            pick = rng.integers(0, len(win), size=batch_size)
            batches.append(([win[j] if st == 1 else (*win[j], st) for j in pick], L))
            done += batch_size * L
        return batches

    def batch(self, items: list[tuple[int, int]], length: int, *, flip: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``frames (B, L+1, 3, H, W)`` float32 (mean subtracted) and ``labels (B, L, 6)``
        of sub-sequences ``items`` ``[(sequence, start), ...]`` of ``length`` pairs; items with
        ``flip[b]`` True are mirrored left-right (labels by :func:`hflip_labels`). An item
        ``(sequence, start, stride)`` takes every ``stride``-th frame (see
        :meth:`epoch_batches`)."""
        def parts(it):
            return (it[0], it[1], it[2] if len(it) > 2 else 1)

        x = np.stack([self.frames[i][s:s + length * st + 1:st]
                      for i, s, st in map(parts, items)]).astype(np.float32)
        y = np.stack([self.strided_labels(i, st)[s:s + length * st:st]
                      for i, s, st in map(parts, items)])
        if flip is not None and flip.any():
            x[flip] = x[flip][..., ::-1]
            y[flip] = hflip_labels(y[flip])
        b, t1, c, h, w = x.shape
        x = self.preprocessor.normalize(x.reshape(b * t1, c, h, w)).reshape(b, t1, c, h, w)
        return np.ascontiguousarray(x), y
