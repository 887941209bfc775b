"""Classical feature-based visual odometry (OpenCV): monocular (VISO2-M-like) and stereo (VISO2-S-like).

Both return what the learned models return: relative poses ``T_rel (N-1, 4, 4)`` in the camera
frame of the earlier image (OpenCV: x right, y down, z forward; ``T_rel[k] = inv(T_world_cam[k])
@ T_world_cam[k+1]``), a covariance ``(N-1, 6, 6)`` over ``[t_x, t_y, t_z, r_x, r_y, r_z]`` (m,
rad; ``r`` the rotation vector of ``T_rel[k][:3, :3]``) and a validity flag per step.

Pipeline of one step ``k -> k+1``:

- **features**: FAST corners in image ``k``, bucketed on a grid so they cover the image, tracked
  into image ``k+1`` with pyramidal Lucas-Kanade and kept only if the backward track returns within
  ``fb_max_px`` (forward-backward check).
- **mono** (:func:`mono_vo`): essential matrix by RANSAC with local optimisation
  (``cv2.findEssentialMat`` with ``USAC_ACCURATE``; plain RANSAC's minimal-sample solution has
  2-7 degree heading errors on forward motion, USAC's locally optimised one 0.1-0.6), the pose by
  ``cv2.recoverPose`` (rotation and translation *direction*). The metric scale comes from the
  known camera height, as VISO2-M does: features in a road trapezoid below the horizon are
  triangulated (unit baseline) and the road plane is found as the mode of their heights along the
  camera's down axis, refined by total least squares (:func:`fit_ground_plane`);
  ``scale = camera_height_m / estimated height``. Because LK tracks of the near road come out
  ~1 px short (the road expands 10-25 % between frames, LK assumes pure translation), the road
  features are then re-tracked through the plane's homography and the plane refitted twice,
  which brings them to ~0.1 px (:func:`_refine_road`). Where the road is not seen (too few
  plane inliers) the step keeps the previous step's speed (constant-velocity fallback) with a
  ``fallback_scale_rel_std`` (30 %) length uncertainty, still marked valid; a step that cannot
  fix the motion at all is invalid. Median image motion below ``min_flow_px`` is standing still.
  In turns the essential matrix often prefers a sideways translation with too small a rotation;
  a car does not move sideways, so such a solution is re-fitted from a forward start
  (:func:`_forward_prior`, ``forward_prior_deg``).
- **stereo** (:func:`stereo_vo`): image ``k``'s features are tracked into the right image
  (rectified pair: the track must stay on its row within ``stereo_max_dy_px``), triangulated
  from the disparity (``Z = f b / d``), and the pose is solved from these 3-D points and their
  tracks in left image ``k+1`` by PnP RANSAC (``cv2.solvePnPRansac``) and refined by
  Levenberg-Marquardt on the inliers (``cv2.solvePnPRefineLM``).

Covariance (both methods): the Gauss-Newton covariance of the final estimate,
``(J^T W J)^-1``, from numerical Jacobians of the residuals with respect to the 6-vector
above, at the estimate:

- mono: Sampson distances of the essential-matrix inliers [px], whose noise variance is their
  mean square; they do not see the translation's length, so a pseudo-measurement
  ``|t| = scale`` with the ground-plane fit's standard error (standard error of the plane's
  distance from its inliers) supplies the sixth direction;
- stereo: reprojection residuals in image ``k+1`` [px], each weighted by its own 2x2 covariance
  ``s^2 (I + J_X D J_X^T)`` that carries the triangulated point's uncertainty (image noise on
  ``u, v`` and ``sqrt(2)`` times it on the disparity, propagated through ``J_X``); ``s^2`` is
  estimated from the residuals themselves (mean whitened square).

These are lower bounds that ignore correlated errors (texture aliasing, rolling-shutter-free
rendering, outliers that survive RANSAC), so each method's covariance is multiplied by a
calibration factor ``cov_scale`` chosen so that the mean normalised estimation error squared
(NEES) against ground truth on rendered sequences is 6, its expectation for a consistent 6-D
estimate (see ``docs/vo_results.md`` for the measured factors and how to re-measure them with
:func:`calibrate_cov_scale`).

Modules: :mod:`.config` (:class:`GeometricConfig`), :mod:`.features` (corners, tracks),
:mod:`.ground` (road plane), :mod:`.mono`, :mod:`.stereo`, :mod:`.covariance` (Gauss-Newton
tools), :mod:`.calibration` (NEES, ``cov_scale``), :mod:`.poses` (pose <-> 6-vector).
"""

from __future__ import annotations

from .calibration import calibrate_cov_scale, nees, step_errors
from .config import FAILED_VARIANCE, GeometricConfig
from .features import detect_features, track_features
from .ground import fit_ground_plane
from .mono import _forward_prior, mono_vo
from .poses import pose_to_vec, vec_to_pose
from .stereo import stereo_vo

__all__ = ["GeometricConfig", "mono_vo", "stereo_vo", "detect_features", "track_features",
           "fit_ground_plane", "pose_to_vec", "vec_to_pose", "step_errors", "nees",
           "calibrate_cov_scale", "FAILED_VARIANCE", "_forward_prior"]
