"""The ``sensing`` block of ``metrics.json``, from the sensing stage's tables.

* ``detection_probability``: the share of moving targets' direct echoes (per frame and radar)
  outside the clutter filter's blind zone (|Doppler| above :data:`BLIND_BINS` bins: the
  zero-Doppler notch of ±1 bin widened by the Hann window's main lobe) that a detection was
  associated with; ``detection_probability_all``: of every direct echo (parked cars included, which a
  zero-Doppler clutter filter removes by design).
* ``false_alarm_rate``: detections associated with no echo of any target, per CFAR test
  (cells × beams × frames × radars), to compare with ``false_alarm_prob``.
* ``range_rmse_m`` / ``velocity_rmse_mps`` over the detections of direct echoes, with the RMS of
  their bounds (``*_crlb_m``) at each detection's estimated SNR.
* ``ospa_mean_m``: OSPA (order 1, cut-off ``ospa_cutoff_m``) of the confirmed tracks against the
  moving targets some radar had a direct echo of, mean over frames; ``ospa_all_mean_m`` against
  every moving target; ``gospa_mean_m``: GOSPA (order 1, α = 2) against the targets seen, mean
  over frames (not normalised by their number: a missed or false target costs ``c/2``).
* ``track_breaks``: changes of the track a moving target is assigned to (OSPA's assignment,
  within the cut-off) from one frame to the next where it is assigned in both.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

BLIND_BINS = 2.0
"""Doppler bins around zero in which a clutter-filtered, Hann-tapered map cannot detect."""


def _rms(x) -> float | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if len(x) else None


def track_breaks(tracks: pd.DataFrame, truth: pd.DataFrame, cutoff_m: float) -> int:
    """Return the number of times a moving target's assigned track changes between frames."""
    last: dict[str, str] = {}
    breaks = 0
    for t in sorted(truth.t_s.unique()):
        tru = truth[(truth.t_s == t) & (truth.kind == "moving")]
        trk = tracks[np.abs(tracks.t_s - t) < 1e-9]
        if not len(tru) or not len(trk):
            continue
        d = np.linalg.norm(tru[["x_m", "y_m"]].to_numpy()[:, None]
                           - trk[["x_m", "y_m"]].to_numpy()[None], axis=-1)
        rows, cols = linear_sum_assignment(d)
        for i, j in zip(rows, cols):
            if d[i, j] > cutoff_m:
                continue
            name, tid = tru.target.iloc[i], trk.track.iloc[j]
            if name in last and last[name] != tid:
                breaks += 1
            last[name] = tid
    return breaks


def sensing_scores(res) -> dict:
    """Return the ``sensing`` block of a :class:`~isac_sim.pipeline.sensing.SensingResult`."""
    info, det, ech = res.info, res.detections, res.echoes
    moving = ech[ech.moving] if len(ech) else ech
    if len(moving):
        notch = np.abs(moving.doppler_hz.to_numpy()) > BLIND_BINS * info["doppler_bin_hz"]
        pd_moving = float(moving.detected.to_numpy()[notch].mean()) if notch.any() else None
    else:
        pd_moving = None
    tgt = det[det.label == "target"]
    out = dict(
        info,
        num_detections=int(len(det)),
        target_detections=int(len(tgt)),
        multipath_detections=int((det.label == "multipath").sum()),
        false_detections=int((det.label == "false").sum()),
        detection_probability=pd_moving,
        detection_probability_all=float(ech.detected.mean()) if len(ech) else None,
        false_alarm_rate=float((det.label == "false").sum() / max(info["cfar_tests"], 1)),
        range_rmse_m=_rms(tgt.range_err_m),
        range_crlb_m=_rms(tgt.crlb_range_m),
        velocity_rmse_mps=_rms(tgt.velocity_err_mps),
        velocity_crlb_mps=_rms(tgt.crlb_velocity_mps),
        ospa_mean_m=float(res.ospa.ospa_m.mean()) if len(res.ospa) else None,
        ospa_all_mean_m=float(res.ospa.ospa_all_m.mean()) if len(res.ospa) else None,
        gospa_mean_m=float(res.ospa.gospa_m.mean()) if len(res.ospa) else None,
        mean_confirmed_tracks=float(res.ospa.num_tracks.mean()) if len(res.ospa) else None,
        track_breaks=track_breaks(res.tracks, res.targets, info["ospa_cutoff_m"]),
    )
    return out
