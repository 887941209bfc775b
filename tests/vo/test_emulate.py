"""The VO error emulator (vo/emulate.py) against its stated error law."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import binom, chi2

from isac_sim.geometry import pose_from_xyz_yaw, se3_inv
from vo.emulate import EmulatedVOErrors, emulate_steps


def _drive(n: int = 2001) -> np.ndarray:
    """A level drive at 10 m/s, 10 Hz, turning at 0.1 rad/s: body poses ``(n, 4, 4)``."""
    t = np.arange(n) * 0.1
    yaw = 0.1 * t
    xy = np.stack([100 * np.sin(yaw), 100 * (1 - np.cos(yaw)), np.full(n, 1.5)], 1)
    return pose_from_xyz_yaw(xy, yaw)


def test_noise_free_steps_are_the_true_ones_times_the_scale_error():
    T = _drive(51)
    true = se3_inv(T[:-1]) @ T[1:]
    err = EmulatedVOErrors(trans_std_frac=0.0, trans_std_min_m=1e-12, rot_std_rad=0.0,
                           rot_std_per_rad=0.0, scale_error=0.05)
    T_rel, cov, valid = emulate_steps(T, err, np.random.default_rng(0))
    assert valid.all()
    np.testing.assert_allclose(T_rel[:, :3, 3], 1.05 * true[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(T_rel[:, :3, :3], true[:, :3, :3], atol=1e-9)


def test_errors_follow_their_declared_covariance():
    """The step errors' NEES against the declared covariance is chi-square(6): its mean is
    inside the 99.9 % interval of the mean of 2000 draws."""
    T = _drive()
    true = se3_inv(T[:-1]) @ T[1:]
    T_rel, cov, valid = emulate_steps(T, EmulatedVOErrors(), np.random.default_rng(1))
    e_t = T_rel[:, :3, 3] - true[:, :3, 3]
    e_r = Rotation.from_matrix(T_rel[:, :3, :3] @ np.swapaxes(true[:, :3, :3], 1, 2)).as_rotvec()
    e = np.concatenate([e_t, e_r], 1)
    nees = np.einsum("ki,ki->k", e, np.linalg.solve(cov, e[..., None])[..., 0])
    n = len(nees)
    lo, hi = chi2.ppf([0.0005, 0.9995], 6 * n) / n
    assert lo <= nees.mean() <= hi
    # the declared translation std is 2 % of the ~1 m step
    np.testing.assert_allclose(np.sqrt(cov[:, 0, 0]), 0.02 * np.linalg.norm(true[:, :3, 3], axis=1),
                               rtol=1e-9)


def test_dropouts_happen_at_their_rate_and_are_reported_invalid():
    T = _drive()
    T_rel, cov, valid = emulate_steps(T, EmulatedVOErrors(dropout_probability=0.1),
                                      np.random.default_rng(2))
    n = len(valid)
    lo, hi = binom.ppf([0.0005, 0.9995], n, 0.1)
    assert lo <= (~valid).sum() <= hi
    np.testing.assert_array_equal(T_rel[~valid], np.tile(np.eye(4), ((~valid).sum(), 1, 1)))
