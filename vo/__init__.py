"""Visual odometry as a standalone library (numpy, torch, OpenCV; of isac_sim it imports only the
geometry leaf :mod:`isac_sim.geometry`: poses, KITTI files, the input error).

- :mod:`vo.preprocess` -- mean-RGB subtraction, resize to multiples of 64, bias-field correction
  (N4 or homomorphic), 5x5 Gaussian smoothing; batched.
- :mod:`vo.models` -- the C-LSTM (conv encoder + G-CA global channel attention + stacked LSTM +
  pose/log-variance head) and the DeepVO baseline (FlowNetS encoder + 2-layer LSTM).
- :mod:`vo.data` -- KITTI odometry folders (rendered or real), relative-pose labels, sub-sequences.
- :mod:`vo.train` -- training (Adagrad/Adam, kappa-weighted loss + Gaussian NLL, early stopping,
  resumable checkpoints).
- :mod:`vo.learned` -- ``load_model`` / ``LearnedVO.predict`` for inference.
- :mod:`vo.api` -- ``estimate``, the one entry point over all methods (learned and geometric).
- :mod:`vo.geometric` -- classical baselines (OpenCV): monocular feature VO with the scale from
  the camera height (VISO2-M-like) and stereo VO by PnP RANSAC (VISO2-S-like), with covariances;
  a package: ``features``, ``calibration`` (covariances), ``ground`` (road plane), ``mono``,
  ``stereo``.
- :mod:`vo.kitti_metrics` -- the KITTI devkit's t_rel / r_rel and Umeyama alignment.
- :mod:`vo.evaluate` -- per-sequence and combined scores, ATE, error curves, the Table-2 table.

Conventions: camera frame OpenCV (x right, y down, z forward); the relative pose of step k is
``T_rel[k] = inv(T_world_cam[k]) @ T_world_cam[k+1]`` and its 6-vector is
``[t_x, t_y, t_z, r_x, r_y, r_z]`` with ``r`` the rotation vector (axis * angle) [m, rad].

This module stays import-light (no torch, no cv2), so ``import vo`` is cheap.
"""

from __future__ import annotations

from isac_sim.geometry.errors import InputError


class VOInputError(InputError):
    """Bad user input to the vo library (a folder, a checkpoint, a size).

    An :class:`isac_sim.geometry.errors.InputError` (hence also a ``ValueError``): ``field``
    names the offending item, ``problem`` says what is wrong, ``fix`` what to do. The isac-sim
    CLI prints it as one line on stderr with exit code 2, as any ``InputError``.
    """


__all__ = ["VOInputError"]
