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

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from isac_sim.geometry import kitti as _kitti
from isac_sim.geometry import trajfile
from isac_sim.geometry.kitti import KittiSequence
from isac_sim.geometry.lie import chain, matrix_to_vector, vector_to_matrix

from . import VOInputError
from .preprocess import Preprocessor

PathLike = str | os.PathLike

# the pose-label helpers (relative_poses, relative_pose_vectors, matrix_to_vector,
# vector_to_matrix, chain) live in isac_sim.geometry.lie


# ------------------------------------------------------------------------------- pose labels
def hflip_labels(v: np.ndarray) -> np.ndarray:
    """Return the labels ``(*, 6)`` of the horizontally mirrored images.

    Mirroring the image mirrors the camera's x axis, ``S = diag(-1, 1, 1)``: translation
    ``S t``, rotation ``S R S`` whose rotation vector (an axial vector) is ``det(S) S r``, i.e.
    ``t_x, r_y, r_z`` change sign.
    """
    sign = np.array([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0], dtype=np.asarray(v).dtype)
    return np.asarray(v) * sign


# ---------------------------------------------------------------------------- KITTI folders
# One reader for all (isac_sim.geometry.kitti / trajfile / calib, with their validation rules);
# here it raises VOInputError.


def read_kitti_poses(path: PathLike) -> np.ndarray:
    """Return the poses ``(N, 4, 4)`` of a KITTI pose file (12 numbers a line; rules:
    :mod:`isac_sim.geometry.trajfile`)."""
    return trajfile.read_kitti_poses_file(path, error=VOInputError)


def read_kitti_sequence(folder: PathLike, *, camera: str = "image_2", require_poses: bool = True,
                        rate_hz: float = 10.0) -> KittiSequence:
    """Return the :class:`~isac_sim.geometry.kitti.KittiSequence` in ``folder`` (layout: the
    module docstring).

    Raises :class:`~vo.VOInputError` if the folder or its images are missing, the pose file is
    missing (when ``require_poses``) or its pose count, or that of ``times.txt``, differs from
    the number of images. Without ``times.txt`` frames are ``1 / rate_hz`` apart.
    """
    return _kitti.read_kitti_sequence(folder, camera=camera, require_poses=require_poses,
                                      rate_hz=rate_hz, error=VOInputError)


def find_sequences(root: PathLike) -> list[Path]:
    """Return the sequence folders under ``root``: ``root`` itself if it is one, else every
    sub-folder (and ``sequences/*``) that has an ``image_2/`` folder, sorted by name."""
    return _kitti.find_sequences(root, error=VOInputError)


# -------------------------------------------------------------------------- training dataset
def _prep_cache_path(seq: KittiSequence, preprocessor: Preprocessor) -> Path:
    """Return the cache file of ``seq``'s prepared frames under ``preprocessor``'s steps 1-3."""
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


__all__ = ["SequenceSet", "find_sequences", "hflip_labels", "read_kitti_poses",
           "read_kitti_sequence"]
