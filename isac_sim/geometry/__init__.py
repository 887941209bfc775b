"""The geometry seam shared by :mod:`isac_sim`, :mod:`vo` and :mod:`fusion` (a leaf: it imports
numpy, scipy and the standard library, nothing else of the project).

- :mod:`.errors` -- :class:`IsacError`, :class:`InputError` (field / problem / fix; also a
  ``ValueError``), :class:`EnvironmentProblem`;
- :mod:`.lie` -- SE(3) helpers on 4x4 matrices (``se3``, ``se3_inv``, ``adjoint``, ``rot_z``,
  relative poses, ``[t, rotvec]`` 6-vectors ...);
- :mod:`.trajectory` -- :class:`Trajectory` (timestamped poses);
- :mod:`.trajfile` -- the one KITTI / TUM trajectory reader and writer (one set of rules);
- :mod:`.calib` -- KITTI ``calib.txt`` read / write;
- :mod:`.kitti` -- :class:`KittiSequence`, a KITTI odometry sequence folder, and its reader.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "intrinsics": "calib", "read_calib": "calib", "write_calib": "calib",
    "EnvironmentProblem": "errors", "InputError": "errors", "IsacError": "errors",
    "KittiSequence": "kitti", "find_sequences": "kitti", "pose_file": "kitti",
    "read_kitti_sequence": "kitti", "read_times": "kitti",
    "adjoint": "lie", "chain": "lie", "matrix_to_vector": "lie", "nearest_rotation": "lie",
    "pose_from_xyz_yaw": "lie", "relative_pose_vectors": "lie", "relative_poses": "lie",
    "rot_z": "lie", "se3": "lie", "se3_inv": "lie", "sionna_rotation": "lie", "skew": "lie",
    "vector_to_matrix": "lie", "yaw_of": "lie",
    "Trajectory": "trajectory",
    "EXACT_TOL": "trajfile", "ORTHONORMAL_TOL": "trajfile", "QUAT_NORM_TOL": "trajfile",
    "detect_format": "trajfile", "read_kitti_poses_file": "trajfile", "read_poses": "trajfile",
    "read_trajectory": "trajfile", "read_tum_trajectory_file": "trajfile",
    "write_kitti_poses_file": "trajfile", "write_trajectory": "trajfile",
    "write_tum_trajectory_file": "trajfile",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    # names resolve on first use, so ``import isac_sim.geometry.errors`` (what ``import vo``
    # does) stays free of scipy
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
