"""State estimation as a standalone library (numpy, scipy, filterpy; never imports isac_sim or vo).

An EKF on filterpy's ``ExtendedKalmanFilter`` whose prediction is driven by visual-odometry
increments (body frame, with their 6x6 covariances; a constant-velocity fallback where VO drops
out) and whose updates take any measurement model passed per call: ToA, TDoA (with a clock-bias
state), AoA at a base station, AoD at the UE, position fixes (loose coupling) and VO increments.
Per-measurement chi-square gating and Huber weighting with a logged decision for each, an RTS
smoother over the stored history, NEES/NIS consistency figures, and readers that turn a KITTI or
TUM trajectory file into body-frame VO increments.

Modules: :mod:`~fusion.state` (state layout), :mod:`~fusion.models` (measurement models),
:mod:`~fusion.motion` (prediction), :mod:`~fusion.timeline` (measurements, VO frames and output
times merged into steps), :mod:`~fusion.update` (the filter state and its gated Joseph update),
:mod:`~fusion.recovery` (lost-track recovery), :mod:`~fusion.ekf` (``run_filter``, the
composition, and its :class:`FilterConfig`), :mod:`~fusion.gating`, :mod:`~fusion.smoother`,
:mod:`~fusion.consistency`, :mod:`~fusion.vofile`.
"""

from .consistency import chi2_bounds, consistency_summary, nees
from .ekf import FilterConfig, FilterResult, run_filter
from .recovery import Anchor
from .errors import (FusionInputError, InconsistentRatesError, NoOverlapError,
                     NotPositiveDefiniteError, TrajectoryFileError, UnknownMeasurementError)
from .gating import GateConfig, GateRecord, nlos_rejection_scores
from .models import (AoA, AoD, Doppler, MeasurementModel, PositionFix, TDoA, ToA, VOIncrement,
                     make_model)
from .motion import ProcessNoise, VOIncrements, predict_cv, predict_vo
from .smoother import rts_arrays, rts_smooth
from .state import StateLayout, state_residual, wrap_angle
from .timeline import Measurement
from .update import FusionEKF
from .vofile import (camera_to_body, configured_covariance, overlap, poses_to_increments,
                     read_kitti_poses, read_tum_poses, read_vo_file)

__all__ = [
    "Anchor", "AoA", "AoD", "Doppler", "FilterConfig", "FilterResult", "FusionEKF", "FusionInputError", "GateConfig",
    "GateRecord", "InconsistentRatesError", "Measurement", "MeasurementModel", "NoOverlapError",
    "NotPositiveDefiniteError", "PositionFix", "ProcessNoise", "StateLayout", "TDoA", "ToA",
    "TrajectoryFileError", "UnknownMeasurementError", "VOIncrement", "VOIncrements",
    "camera_to_body", "chi2_bounds", "configured_covariance", "consistency_summary",
    "make_model", "nees", "nlos_rejection_scores", "overlap", "poses_to_increments",
    "predict_cv", "predict_vo", "read_kitti_poses", "read_tum_poses", "read_vo_file",
    "rts_arrays", "rts_smooth", "run_filter", "state_residual", "wrap_angle",
]
