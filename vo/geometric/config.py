"""Settings of the geometric VO methods, the per-step record they share, and the failed-step variance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


#: Variance given to each component of a failed step (its T_rel is the identity).
FAILED_VARIANCE = 1.0e4


@dataclass(frozen=True)
class GeometricConfig:
    """Settings of both geometric methods (defaults tuned on 640x192 rendered streets)."""

    max_features: int = 2000
    """Features kept per image after bucketing."""
    grid: tuple[int, int] = (4, 12)
    """Bucketing grid (rows, columns); each cell keeps its strongest corners."""
    fast_threshold: int = 10
    """FAST intensity threshold; halved once when an image gives too few corners."""
    lk_window_px: int = 21
    lk_levels: int = 3
    """Pyramid levels above the image; deeper pyramids of a 192-row image break LK."""
    fb_max_px: float = 1.0
    """Largest forward-backward tracking error [px] of a kept track."""
    min_tracks: int = 30
    """Fewer surviving tracks: the step fails."""
    min_flow_px: float = 0.25
    """Median track length [px] below which the camera is taken as standing still (mono)."""
    ransac_px: float = 1.0
    """RANSAC inlier threshold [px] (essential matrix: Sampson distance; PnP: reprojection)."""
    ransac_confidence: float = 0.999
    ransac_iterations: int = 300
    """PnP RANSAC iterations."""
    min_inliers: int = 20
    """Fewer RANSAC inliers: the step fails."""
    forward_prior_deg: float | None = 30.0
    """Mono: a pose whose translation is further than this off the optical axis is re-fitted
    from a forward start (see :func:`_forward_prior`); None: off. Set it from the mount yaw if
    the camera does not look along the direction of travel."""
    forward_prior_keep: float = 0.9
    """... and the forward solution is taken if it keeps this share of the inliers."""
    # ground plane (mono scale)
    ground_min_row_frac: float = 0.08
    """Ground points lie below ``cy + ground_min_row_frac * (H - cy)`` in the image."""
    ground_lateral_slope: float = 2.5
    """... and within ``|u - cx| < slope * (v - cy)``: a road trapezoid reaching ``slope`` camera
    heights to either side, so the walls and parked cars at the image's lower corners stay out."""
    ground_max_tilt_deg: float = 25.0
    """The road plane's normal lies within this angle of the camera's down axis (+y)."""
    ground_inlier_rel: float = 0.015
    """Plane inlier threshold and height-mode bandwidth, relative to the plane's distance."""
    ground_pitch_deg: float = 0.0
    """The camera's known down-tilt relative to the road [deg] (the mount's ``pitch_deg``;
    VISO2-M's ``pitch`` parameter): the road normal's prior direction."""
    ground_search_pitch_deg: float = 2.0
    ground_search_roll_deg: float = 0.0
    """The road's height mode is searched along normals pitched / rolled up to this far off the
    prior (1 and 2 degree grids). Wider searches pick spurious tilts when the road points cover
    a short depth range (measured: +-6 deg doubles the step-length scatter)."""
    ground_max_features: int = 400
    """Corners detected in the road region for the plane fit."""
    ground_min_points: int = 20
    """Fewer plane inliers: no scale from this step (constant-velocity fallback)."""
    ground_min_parallax_deg: float = 0.5
    """Triangulated points with a smaller ray angle are too uncertain for the plane fit."""
    fallback_scale_rel_std: float = 0.3
    """Relative std of the translation length of a step that kept the previous speed."""
    stationary_std_m: float = 0.01
    stationary_std_rad: float = 0.001
    """Standard deviations given to a standing-still step."""
    # stereo
    stereo_max_dy_px: float = 1.0
    """A left-right track may leave its image row by this much (rectified pair)."""
    min_disparity_px: float = 0.5
    max_depth_baselines: float = 200.0
    """Points farther than this many baselines are too uncertain to use in PnP."""
    # covariance calibration (multiplies the Gauss-Newton covariance; see module docstring)
    cov_scale_mono: float = 230.0
    cov_scale_stereo: float = 37.0
    """Measured with :func:`calibrate_cov_scale` (mean NEES = 6) on a rendered calibration
    sequence of a world no evaluation or training set uses (``docs/vo_results.md``)."""


@dataclass
class _StepResult:
    T_rel: np.ndarray
    info: np.ndarray | None     # information of the 5 DoF seen (mono) or all 6 (stereo)
    scale: float | None         # mono: metric length of t (None: not from the ground)
    scale_std: float | None
    status: str                 # "ok" | "stationary" | "failed"
    inliers: int = 0


def _progress(it, desc):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency, but progress is optional
        return it
    return tqdm(it, desc=desc, unit="frame")


__all__ = ["FAILED_VARIANCE", "GeometricConfig"]
