"""A VO error emulator: body-frame VO steps drawn from a stated error model around true motion.

For studies where the camera is not the point (radio stress scenarios, long routes, bundled
scenes whose rendering would dominate the run), :func:`emulate_steps` turns the true relative
poses of a trajectory into what a visual odometry would report, with the error law stated
here and seeded. It is a sensor model, like the radio measurement models: it reads the true
motion to simulate a measurement of it, and nothing downstream sees the truth.

Error model of step ``k`` (true body-frame relative pose ``t_k`` [m], ``R_k``):

- translation ``t~ = (1 + s_k) t_k + n_t``, ``n_t ~ N(0, sigma_t^2 I)``,
  ``sigma_t = max(trans_std_frac |t_k|, trans_std_min_m)``;
- rotation ``R~ = Exp(n_r) R_k``, ``n_r ~ N(0, sigma_r^2 I)``,
  ``sigma_r = rot_std_rad + rot_std_per_rad * angle(R_k)``;
- scale error ``s_k = scale_error + w_k``, ``w`` a random walk with std
  ``scale_drift_per_sqrt_m`` per square-root metre travelled (a monocular VO's scale drift);
- a step fails (``valid = False``, as a VO that lost track reports) with probability
  ``dropout_probability``.

The declared covariance of each step is the white part, ``diag(sigma_t^2 I, sigma_r^2 I)``:
the scale error is not in it (no VO knows its own scale error; the filter's scale state is
there for it). The defaults (2 % of the step, 2 mrad per step) are those the fusion assumes
for a VO file (``fusion.vo_file_covariance``); over the 400 m default route they give a
t_rel of about 1-3 %, the range of published stereo and learned VO on KITTI.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scipy.spatial.transform import Rotation

from isac_sim.geometry.lie import se3_inv


@dataclass(frozen=True)
class EmulatedVOErrors:
    """The error model of :func:`emulate_steps` (see the module docstring for the formulas)."""

    trans_std_frac: float = 0.02
    trans_std_min_m: float = 0.005
    rot_std_rad: float = 0.002
    rot_std_per_rad: float = 0.02
    scale_error: float = 0.0
    scale_drift_per_sqrt_m: float = 0.0
    dropout_probability: float = 0.0


def emulate_steps(T_world_body: np.ndarray, errors: EmulatedVOErrors, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return emulated VO steps ``(T_rel (N-1, 4, 4), cov (N-1, 6, 6), valid (N-1,))`` in the
    body frame, from the true body poses ``T_world_body (N, 4, 4)`` at the VO frames.

    ``cov`` is over ``[t, rotvec]`` [m^2, rad^2] (the ``vo.VOResult`` convention); failed steps
    have ``T_rel = I`` and a large diagonal covariance.
    """
    T = np.asarray(T_world_body, dtype=float)
    T_true = se3_inv(T[:-1]) @ T[1:]
    n = len(T_true)
    t = T_true[:, :3, 3]
    step_m = np.linalg.norm(t, axis=1)
    angle = np.linalg.norm(Rotation.from_matrix(T_true[:, :3, :3]).as_rotvec(), axis=1)
    sig_t = np.maximum(errors.trans_std_frac * step_m, errors.trans_std_min_m)
    sig_r = errors.rot_std_rad + errors.rot_std_per_rad * angle
    walk = np.cumsum(rng.standard_normal(n) * errors.scale_drift_per_sqrt_m * np.sqrt(step_m))
    scale = 1.0 + errors.scale_error + walk
    n_t = rng.standard_normal((n, 3)) * sig_t[:, None]
    n_r = rng.standard_normal((n, 3)) * sig_r[:, None]
    T_rel = T_true.copy()
    T_rel[:, :3, 3] = scale[:, None] * t + n_t
    T_rel[:, :3, :3] = Rotation.from_rotvec(n_r).as_matrix() @ T_true[:, :3, :3]
    cov = np.zeros((n, 6, 6))
    cov[:, [0, 1, 2], [0, 1, 2]] = (sig_t ** 2)[:, None]
    cov[:, [3, 4, 5], [3, 4, 5]] = (sig_r ** 2)[:, None]
    valid = rng.random(n) >= errors.dropout_probability
    T_rel[~valid] = np.eye(4)
    cov[~valid] = np.eye(6) * 1e6
    return T_rel, cov, valid
