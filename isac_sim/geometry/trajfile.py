"""Trajectory files: KITTI odometry poses and TUM RGB-D trajectories - the one reader and writer.

One free function per format and direction, after evo's ``tools/file_interface`` (which this
module does not import: evo is GPL-3.0 and isac-sim is Apache-2.0):

- **KITTI** (``.kitti``, ``poses.txt``): one pose a line, the first three rows of ``T_world_x``
  row-major, 12 numbers separated by white space. No time stamps: line ``k`` is frame ``k``.
- **TUM** (``.tum``): ``t x y z qx qy qz qw`` a line, time [s], position [m], unit quaternion
  with the scalar last (scipy's and evo's file order).

**Validation rules** (the same for every caller: ``isac-sim eval-traj``, ``vo.method: file`` via
:func:`fusion.read_vo_file`, the ``vo`` library's KITTI sequence folders and rendered frames):

1. blank lines and lines starting with ``#`` are skipped (as evo does); numbers are separated by
   white space (not commas); a UTF-8 byte-order mark is ignored;
2. every other line has exactly 12 (KITTI) or 8 (TUM) decimal numbers, all finite;
3. KITTI rotations: ``max |R^T R - I| <=`` :data:`ORTHONORMAL_TOL` (1e-3) and ``det R > 0``, or
   the line is rejected. An accepted rotation that is orthonormal to :data:`EXACT_TOL` (1e-12;
   any file written by this module) is returned exactly as written; any other (e.g. the KITTI
   devkit's six-digit ground truth) is replaced by its nearest rotation (SVD polar factor);
4. TUM quaternions: ``| |q| - 1 | <=`` :data:`QUAT_NORM_TOL` (1e-3) and renormalised, or the
   line is rejected; time stamps strictly increase.

A violation raises :class:`~isac_sim.geometry.errors.InputError` (or the ``error`` factory a
library passes, so its users catch its own subclass) with ``field = "file:line"``, the problem
and the fix. Writers print every number with Python's shortest round-trip ``repr``, so a
written file reads back bit for bit.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np

from .errors import InputError
from .lie import nearest_rotation, se3
from .trajectory import Trajectory

PathLike = str | os.PathLike
#: Builds the exception a reader raises from ``(field, problem, fix)``.
ErrorFactory = Callable[[str, str, "str | None"], Exception]

#: |R^T R - I| (largest entry) above which a KITTI rotation is rejected. Files printed with six
#: significant digits (the devkit's own ground truth) are orthonormal to ~1e-6.
ORTHONORMAL_TOL = 1e-3
#: |R^T R - I| up to which a KITTI rotation is returned as written (not re-orthonormalised).
EXACT_TOL = 1e-12
#: | |q| - 1 | up to which a TUM quaternion is renormalised; beyond it the line is rejected.
QUAT_NORM_TOL = 1e-3

KITTI_COLS = 12
TUM_COLS = 8
KITTI_LAYOUT = "r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz"
TUM_LAYOUT = "t x y z qx qy qz qw"

Lines = list[tuple[int, list[str]]]


# --------------------------------------------------------------------------------------------
# reading


def data_lines(path: PathLike, *, what: str = "poses", error: ErrorFactory = InputError
               ) -> tuple[Path, Lines]:
    """Return the file's path and its ``(line number, tokens)`` pairs, comments and blanks skipped.

    Raises ``error(field, problem, fix)`` for a missing, unreadable or empty file.
    ``what`` names the content in the empty-file message.
    """
    p = Path(path)
    if not p.exists():
        raise error(str(p), "no such file", "check the path")
    if p.is_dir():
        raise error(str(p), "is a folder, not a text file of " + what,
                    "pass the file inside it (e.g. a .kitti or .tum file)")
    try:
        # utf-8-sig: a byte-order mark some Windows editors prepend must not become a bad number
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise error(str(p), "is not a UTF-8 text file",
                    f"pass a text file of {what}") from None
    except OSError as e:
        raise error(str(p), f"cannot be read ({e.strerror or e})",
                    "check the file's permissions") from None
    lines = []
    # split on "\n" only (read_text already turned \r\n and \r into it), so line numbers match
    # what an editor shows; str.splitlines would also split on \x0b, \x1c, \u2028 ...
    for k, line in enumerate(text.split("\n"), start=1):
        s = line.strip()
        if s and not s.startswith("#"):
            lines.append((k, s.split()))
    if not lines:
        raise error(str(p), f"holds no {what} (empty, or only comments)",
                    "write one entry a line, or pass the right file")
    return p, lines


def numbers(p: Path, lines: Lines, ncols: int, fmt: str, layout: str, *,
            error: ErrorFactory = InputError) -> np.ndarray:
    """Return the lines as a float array ``(M, ncols)``, or raise naming the first bad line.

    Every line must hold ``ncols`` finite decimal numbers (``fmt``/``layout`` name the format
    in the message).
    """
    rows = []
    for k, tokens in lines:
        if len(tokens) != ncols:
            raise error(f"{p}:{k}", f"{_count(tokens)} on the line; a {fmt} line has {ncols}",
                        f"write '{layout}' separated by spaces")
        try:
            row = [float(tok) for tok in tokens]
        except ValueError:
            bad = next(tok for tok in tokens if not _is_float(tok))
            raise error(f"{p}:{k}", f"{bad[:24]!r} is not a number",
                        f"write '{layout}' as decimal numbers") from None
        rows.append(row)
    a = np.array(rows, dtype=float).reshape(-1, ncols)
    finite = np.all(np.isfinite(a), axis=1)
    if not finite.all():
        k = lines[int(np.argmin(finite))][0]
        raise error(f"{p}:{k}", "holds a nan or inf",
                    "leave a missing epoch out of the file (TUM) or hold the last pose (KITTI)")
    return a


def _count(tokens: list[str]) -> str:
    return f"{len(tokens)} number" + ("" if len(tokens) == 1 else "s")


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _parse_kitti(p: Path, lines: Lines, error: ErrorFactory) -> np.ndarray:
    a = numbers(p, lines, KITTI_COLS, "KITTI", KITTI_LAYOUT, error=error)
    T = np.zeros((len(a), 4, 4))
    T[:, :3, :] = a.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    R = T[:, :3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge junk numbers: caught just below
        dev = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
    bad = ~(dev <= ORTHONORMAL_TOL)  # ~(<=) also catches the nan of an overflow
    if bad.any():
        i = int(np.argmax(bad))
        raise error(f"{p}:{lines[i][0]}",
                    f"rotation is not orthonormal (|R^T R - I| = {dev[i]:.2g} > "
                    f"{ORTHONORMAL_TOL:g})",
                    "write the rotation with more digits, or re-orthonormalise it")
    if (det < 0).any():
        i = int(np.argmax(det < 0))
        raise error(f"{p}:{lines[i][0]}", "rotation is a reflection (det R = -1)",
                    "use a right-handed frame")
    inexact = dev > EXACT_TOL
    if inexact.any():
        T[inexact, :3, :3] = nearest_rotation(R[inexact])
    return T


def _parse_tum(p: Path, lines: Lines, error: ErrorFactory) -> Trajectory:
    a = numbers(p, lines, TUM_COLS, "TUM", TUM_LAYOUT, error=error)
    t, xyz, q = a[:, 0], a[:, 1:4], a[:, 4:8]
    with np.errstate(over="ignore", invalid="ignore"):
        step_ok = np.diff(t) > 0
    if not step_ok.all():
        i = int(np.argmin(step_ok)) + 1
        raise error(f"{p}:{lines[i][0]}",
                    f"time stamp {float(t[i])!r} s does not increase "
                    f"(previous {float(t[i - 1])!r} s)",
                    "sort the lines by time and drop duplicate epochs")
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.linalg.norm(q, axis=1)
    off = ~(np.abs(norm - 1.0) <= QUAT_NORM_TOL)
    if off.any():
        i = int(np.argmax(off))
        raise error(f"{p}:{lines[i][0]}",
                    f"quaternion norm {norm[i]:.6g} is not 1 (tolerance {QUAT_NORM_TOL:g})",
                    "write a unit quaternion in the order qx qy qz qw (scalar last)")
    from scipy.spatial.transform import Rotation  # deferred: scipy (CLI start-up)

    R = Rotation.from_quat(q / norm[:, None]).as_matrix()
    return Trajectory(t, se3(R, xyz))


def read_kitti_poses_file(path: PathLike, *, error: ErrorFactory = InputError) -> np.ndarray:
    """Return the poses ``(N, 4, 4)`` of a KITTI pose file, line ``k`` being frame ``k``.

    Validation and re-orthonormalisation: the module docstring's rules. Raises ``error`` (file
    and line named; default :class:`InputError`) for a missing or empty file, a line without 12
    numbers, a non-number, nan/inf, or a rotation that is not orthonormal to
    :data:`ORTHONORMAL_TOL` or is a reflection.
    """
    p, lines = data_lines(path, error=error)
    return _parse_kitti(p, lines, error)


def read_tum_trajectory_file(path: PathLike, *, error: ErrorFactory = InputError) -> Trajectory:
    """Return the :class:`Trajectory` of a TUM file ``t x y z qx qy qz qw`` (t [s], xyz [m]).

    Quaternions within :data:`QUAT_NORM_TOL` of unit norm are renormalised. Raises ``error``
    (file and line named; default :class:`InputError`) for a missing or empty file, a line
    without 8 numbers, a non-number, nan/inf, a quaternion far from unit norm, or time stamps
    that do not strictly increase.
    """
    p, lines = data_lines(path, error=error)
    return _parse_tum(p, lines, error)


def detect_format(path: PathLike, *, error: ErrorFactory = InputError) -> Literal["kitti", "tum"]:
    """Return the format of a trajectory file from the column count of its first pose line."""
    p, lines = data_lines(path, error=error)
    return _detect(p, lines, error)


def _detect(p: Path, lines: Lines, error: ErrorFactory) -> Literal["kitti", "tum"]:
    k, tokens = lines[0]
    if len(tokens) == KITTI_COLS:
        return "kitti"
    if len(tokens) == TUM_COLS:
        return "tum"
    raise error(f"{p}:{k}", f"{_count(tokens)} on the line; want 12 (KITTI) or 8 (TUM)",
                f"write KITTI '{KITTI_LAYOUT}' or TUM '{TUM_LAYOUT}' lines")


def read_poses(path: PathLike, *, format: Literal["auto", "kitti", "tum"] = "auto",
               error: ErrorFactory = InputError) -> tuple[Literal["kitti", "tum"], np.ndarray | None,
                                                          np.ndarray]:
    """Return ``(format, t_s, T)`` of a KITTI or TUM file: ``t_s (N,)`` [s] (None for KITTI,
    which has no time) and poses ``T (N, 4, 4)``. The file is read once; ``"auto"`` picks the
    format by the first pose line's column count (12: KITTI, 8: TUM)."""
    if format not in ("auto", "kitti", "tum"):
        raise error("format", f"unknown trajectory format {format!r}",
                    "use one of auto, kitti, tum")
    p, lines = data_lines(path, error=error)
    fmt = _detect(p, lines, error) if format == "auto" else format
    if fmt == "tum":
        tr = _parse_tum(p, lines, error)
        return fmt, tr.t_s, tr.T_world_body
    return fmt, None, _parse_kitti(p, lines, error)


def read_trajectory(path: PathLike, *, format: Literal["auto", "kitti", "tum"] = "auto",
                    rate_hz: float = 10.0, t0_s: float = 0.0,
                    error: ErrorFactory = InputError) -> Trajectory:
    """Return the :class:`Trajectory` in a KITTI or TUM file.

    ``format="auto"`` picks by the column count of the first pose line (12: KITTI, 8: TUM).
    KITTI files carry no time, so frame ``k`` gets ``t0_s + k / rate_hz`` [s].
    """
    if format not in ("auto", "kitti", "tum"):
        raise error("format", f"unknown trajectory format {format!r}",
                    "use one of auto, kitti, tum")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise error("rate_hz", f"rate {rate_hz!r} Hz is not a positive number",
                    "give the KITTI file's frame rate, e.g. 10")
    fmt, t, T = read_poses(path, format=format, error=error)
    if fmt == "tum":
        return Trajectory(t, T)
    return Trajectory(t0_s + np.arange(len(T)) / rate_hz, T)


# --------------------------------------------------------------------------------------------
# writing


def _hold_missing(T: np.ndarray) -> np.ndarray:
    """Return ``T (N, 4, 4)`` with each invalid row replaced by the last valid one before it.

    Rows before the first valid one take the first valid pose.
    """
    valid = np.all(np.isfinite(T[:, :3, :]), axis=(1, 2))
    if not valid.any():
        raise ValueError("no valid pose to write: every row holds a nan or inf")
    idx = np.where(valid, np.arange(len(T)), -1)
    idx = np.maximum.accumulate(idx)          # index of the last valid row at or before k
    idx[idx < 0] = int(np.argmax(valid))      # leading gap: the first valid pose
    return T[idx]


def _lines(a: np.ndarray) -> str:
    # repr of a Python float is the shortest string that reads back to the same double; single
    # spaces because evo's reader splits on exactly one space
    return "".join(" ".join(map(repr, row)) + "\n" for row in a.tolist())


def write_kitti_poses_file(path: PathLike, T: np.ndarray) -> None:
    """Write poses ``T (N, 4, 4)`` as a KITTI pose file, one line per epoch.

    KITTI lines are matched to ground truth by line number, so a missing epoch (a row holding a
    nan) cannot be left out: it is written as the previous valid pose held (and, before the first
    valid pose, as the first valid pose). Read back, held epochs look like real estimates; the
    TUM file written alongside (:func:`write_trajectory`) keeps only the real ones. Raises
    ``ValueError`` if no row is valid.
    """
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"write_kitti_poses_file: poses have shape {T.shape}; want (N, 4, 4)")
    T = _hold_missing(T)
    Path(path).write_text(_lines(T[:, :3, :].reshape(-1, 12)), encoding="utf-8")


def write_tum_trajectory_file(path: PathLike, traj: Trajectory) -> None:
    """Write the valid epochs of ``traj`` as a TUM file ``t x y z qx qy qz qw``.

    TUM lines carry their time, so missing epochs are simply left out. Raises ``ValueError`` if
    no epoch is valid.
    """
    v = traj.valid
    if not v.any():
        raise ValueError("no valid pose to write: every epoch of the trajectory is missing")
    T = traj.T_world_body[v]
    from scipy.spatial.transform import Rotation  # deferred: scipy (CLI start-up)

    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # scipy order is x y z w, as TUM's
    a = np.column_stack([traj.t_s[v], T[:, :3, 3], q])
    Path(path).write_text(_lines(a), encoding="utf-8")


def write_trajectory(folder: PathLike, stem: str, traj: Trajectory) -> tuple[Path, Path]:
    """Write ``traj`` as ``<folder>/<stem>.kitti`` and ``<folder>/<stem>.tum``; return both paths.

    The KITTI file has one line per epoch (missing epochs hold the previous pose, see
    :func:`write_kitti_poses_file`); the TUM file has the valid epochs only. The folder is
    created if needed.
    """
    if not traj.valid.any():
        raise ValueError(f"{stem}: no valid pose to write: every epoch is missing")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    kitti, tum = folder / f"{stem}.kitti", folder / f"{stem}.tum"
    write_kitti_poses_file(kitti, traj.T_world_body)
    write_tum_trajectory_file(tum, traj)
    return kitti, tum


__all__ = ["ORTHONORMAL_TOL", "EXACT_TOL", "QUAT_NORM_TOL", "read_kitti_poses_file",
           "read_tum_trajectory_file", "detect_format", "read_poses", "read_trajectory",
           "write_kitti_poses_file", "write_tum_trajectory_file", "write_trajectory",
           "data_lines", "numbers"]
