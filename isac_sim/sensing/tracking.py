"""Multi-target tracking of radar detections with Stone Soup, and the OSPA distance.

The tracker is Stone Soup's usual assembly (``MultiTargetTracker``'s loop, written out so the
detections of a frame can come from a list): a nearly-constant-velocity model per ground axis
(``ConstantVelocity``, state ``[x, vx, y, vy]``), Kalman prediction and update, Mahalanobis
gating at ``gate_probability``, global nearest neighbour assignment (``GNNWith2DAssignment``),
tracks started by ``MultiMeasurementInitiator`` after ``confirm_hits`` detections and deleted
after ``delete_after_misses`` frames without one. Each detection carries its own measurement
model (its position covariance on the ground plane). OSPA (order 1, cut-off ``c``) and GOSPA
(order 1, ``α = 2``: localisation errors plus ``c/2`` per missed or false target, not averaged
over the cardinality) are Stone Soup's ``OSPAMetric`` and ``GOSPAMetric``.
"""

from __future__ import annotations

import datetime

import numpy as np
from scipy.stats import chi2

EPOCH = datetime.datetime(2000, 1, 1)
"""Stone Soup wants datetimes: run time ``t`` [s] is ``EPOCH + t``."""


def _time(t_s: float) -> datetime.datetime:
    return EPOCH + datetime.timedelta(seconds=float(t_s))


def track(frames: list[tuple[float, list[tuple[np.ndarray, np.ndarray]]]], cfg) -> list[dict]:
    """Return the confirmed tracks' states after each frame.

    ``frames``: ``(t_s, scans)`` in time order, ``scans`` one ``(pos (K, 2) [m], cov (K, 2, 2)
    [m²])`` per radar. A frame's scans update the tracks one after the other (sequential
    updating: each radar sees a car at most once, so one radar's detection of it is assigned
    to the track the other's started, instead of starting a duplicate). ``cfg`` a
    :class:`~isac_sim.scenario.TrackerConfig`. Returns one dict per frame: ``t_s``, ``ids``
    (track numbers), ``state (T, 4)`` ``[x, vx, y, vy]``, ``cov (T, 4, 4)``.
    """
    from stonesoup.dataassociator.neighbour import GNNWith2DAssignment  # deferred: stonesoup
    from stonesoup.deleter.time import UpdateTimeStepsDeleter  # deferred: stonesoup
    from stonesoup.hypothesiser.distance import DistanceHypothesiser  # deferred: stonesoup
    from stonesoup.initiator.simple import MultiMeasurementInitiator  # deferred: stonesoup
    from stonesoup.measures import Mahalanobis  # deferred: stonesoup
    from stonesoup.models.measurement.linear import LinearGaussian  # deferred: stonesoup
    from stonesoup.models.transition.linear import (  # deferred: stonesoup
        CombinedLinearGaussianTransitionModel, ConstantVelocity)
    from stonesoup.predictor.kalman import KalmanPredictor  # deferred: stonesoup
    from stonesoup.types.detection import Detection  # deferred: stonesoup
    from stonesoup.types.state import GaussianState  # deferred: stonesoup
    from stonesoup.updater.kalman import KalmanUpdater  # deferred: stonesoup

    q = cfg.process_noise_m2_s3
    transition = CombinedLinearGaussianTransitionModel([ConstantVelocity(q), ConstantVelocity(q)])
    predictor = KalmanPredictor(transition)
    default_meas = LinearGaussian(ndim_state=4, mapping=(0, 2), noise_covar=np.eye(2))
    updater = KalmanUpdater(measurement_model=default_meas)
    gate = float(np.sqrt(chi2.ppf(cfg.gate_probability, 2)))
    hyp = DistanceHypothesiser(predictor, updater, measure=Mahalanobis(), missed_distance=gate)
    associator = GNNWith2DAssignment(hyp)
    deleter = UpdateTimeStepsDeleter(time_steps_since_update=cfg.delete_after_misses)
    init_hyp = DistanceHypothesiser(predictor, updater, measure=Mahalanobis(),
                                    missed_distance=gate)
    # a new track's velocity: unknown within urban speeds (std 10 m/s per axis)
    prior = GaussianState(np.zeros((4, 1)), np.diag([0.0, 10.0 ** 2, 0.0, 10.0 ** 2]))
    initiator = MultiMeasurementInitiator(
        prior_state=prior, measurement_model=None, deleter=deleter,
        data_associator=GNNWith2DAssignment(init_hyp), updater=updater,
        min_points=cfg.confirm_hits)
    tracks: set = set()
    out = []
    for t_s, scans in frames:
        time = _time(t_s)
        for i, (pos, cov) in enumerate(scans):
            dets = {Detection(np.asarray(p, float).reshape(2, 1), timestamp=time,
                              measurement_model=LinearGaussian(ndim_state=4, mapping=(0, 2),
                                                               noise_covar=np.asarray(c, float)))
                    for p, c in zip(pos, cov)}
            assoc = associator.associate(tracks, dets, time)
            used = set()
            for trk, h in assoc.items():
                if h:
                    trk.append(updater.update(h))
                    used.add(h.measurement)
                elif i == 0:            # a missed frame counts once, not once per radar
                    trk.append(h.prediction)
            if i == len(scans) - 1:
                tracks -= deleter.delete_tracks(tracks)
            tracks |= initiator.initiate(dets - used, time)
        live = sorted(tracks, key=lambda tr: tr.id)
        out.append(dict(t_s=float(t_s), ids=[tr.id for tr in live],
                        state=np.array([np.asarray(tr.state_vector, float).ravel() for tr in live]
                                       ).reshape(-1, 4),
                        cov=np.array([np.asarray(tr.covar, float) for tr in live]
                                     ).reshape(-1, 4, 4)))
    return out


def _point_states(est_xy: np.ndarray, truth_xy: np.ndarray, t_s: float):
    """Stone Soup states of two 2-D point sets at one time (for its OSPA / GOSPA metrics)."""
    from stonesoup.types.state import State  # deferred: stonesoup

    time = _time(t_s)
    return ([State(np.asarray(p, float).reshape(2, 1), timestamp=time) for p in est_xy],
            [State(np.asarray(p, float).reshape(2, 1), timestamp=time) for p in truth_xy])


def ospa(est_xy: np.ndarray, truth_xy: np.ndarray, cutoff_m: float, t_s: float = 0.0) -> float:
    """Return the OSPA distance (order 1, cut-off ``cutoff_m`` [m]) between point sets
    ``est_xy (m, 2)`` and ``truth_xy (n, 2)`` [m] (Stone Soup's ``OSPAMetric``; 0 for two
    empty sets)."""
    from stonesoup.measures import Euclidean  # deferred: stonesoup
    from stonesoup.metricgenerator.ospametric import OSPAMetric  # deferred: stonesoup

    if len(est_xy) == 0 and len(truth_xy) == 0:
        return 0.0
    metric = OSPAMetric(c=cutoff_m, p=1, measure=Euclidean())
    return float(metric.compute_OSPA_distance(*_point_states(est_xy, truth_xy, t_s)).value)


def gospa(est_xy: np.ndarray, truth_xy: np.ndarray, cutoff_m: float, t_s: float = 0.0) -> float:
    """Return the GOSPA distance (order 1, ``α = 2``, cut-off ``cutoff_m`` [m]) between point sets
    ``est_xy (m, 2)`` and ``truth_xy (n, 2)`` [m]: the assigned pairs' distances (each below the
    cut-off) plus ``cutoff_m / 2`` per missed and per false target (Stone Soup's
    ``GOSPAMetric``; 0 for two empty sets)."""
    from stonesoup.measures import Euclidean  # deferred: stonesoup
    from stonesoup.metricgenerator.ospametric import GOSPAMetric  # deferred: stonesoup

    if len(est_xy) == 0 and len(truth_xy) == 0:
        return 0.0
    metric = GOSPAMetric(c=cutoff_m, p=1, measure=Euclidean())
    return float(metric.compute_gospa_metric(*_point_states(est_xy, truth_xy, t_s))[0]
                 .value["distance"])
