"""KITTI ``calib.txt``: named 3x4 matrices, one a line, ``"NAME: 12 numbers"`` row-major.

The KITTI odometry benchmark's ``sequences/NN/calib.txt`` holds ``P0:`` .. ``P3:`` (projection
matrices ``K [I | t]`` of the rectified cameras, in the frame of camera 0, [px]) and ``Tr:``
(velodyne/body frame -> camera 0). Rules of :func:`read_calib`: blank lines and ``#`` comments
are skipped; every other line is ``NAME: v1 ... v12`` (12 decimal numbers, white space apart);
anything else raises :class:`~isac_sim.geometry.errors.InputError` (or the caller's ``error``
factory) naming ``file:line``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .trajfile import ErrorFactory

PathLike = str | os.PathLike


def _row(a: np.ndarray) -> str:
    return " ".join(f"{v + 0.0:.12e}" for v in np.asarray(a, float).ravel())  # no "-0"


def write_calib(path: PathLike, matrices: dict[str, np.ndarray]) -> None:
    """Write ``{name: (3, 4) matrix}`` as a KITTI ``calib.txt`` (in the dict's order), each
    number with 13 significant digits."""
    Path(path).write_text("".join(f"{n}: {_row(M)}\n" for n, M in matrices.items()))


def read_calib(path: PathLike, *, error: ErrorFactory = InputError) -> dict[str, np.ndarray]:
    """Return ``{name: (3, 4) matrix}`` of a KITTI ``calib.txt`` (rules: module docstring)."""
    p = Path(path)
    if not p.is_file():
        raise error(str(p), "no such file", "add the sequence's calib.txt (P0..P3 lines)")
    out = {}
    for k, line in enumerate(p.read_text(encoding="utf-8-sig").split("\n"), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        name, sep, rest = s.partition(":")
        vals = rest.split()
        if not sep or len(vals) != 12:
            raise error(f"{p}:{k}", f"{name.strip() if sep else 'the line'} has "
                        f"{len(vals) if sep else 0} numbers, want 12",
                        "write 'NAME: ' and 12 numbers (a 3x4 matrix, row-major)")
        try:
            out[name.strip()] = np.array([float(v) for v in vals]).reshape(3, 4)
        except ValueError:
            raise error(f"{p}:{k}", "holds something that is not a number",
                        "write 12 decimal numbers after each name") from None
    return out


def intrinsics(calib: dict[str, np.ndarray], camera: str = "image_2") -> np.ndarray | None:
    """Return ``K (3, 3)`` [px] of ``camera`` (``image_2`` -> ``P2``), or None if no such line."""
    P = calib.get("P" + camera.rsplit("_", 1)[-1])
    return None if P is None else P[:, :3].copy()


__all__ = ["read_calib", "write_calib", "intrinsics"]
