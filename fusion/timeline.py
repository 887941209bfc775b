"""The filter's event timeline: VO frames, measurements and output times merged into steps.

:func:`build_timeline` sorts the measurements (stable: an epoch keeps its given order), adds the
VO steps as :class:`~fusion.models.VOIncrement` measurements when VO is an update
(``vo_mode="measure"``), and merges the start time, the measurement times, the VO frame times
and the requested output times into one ordered list of instants (closer than :data:`T_EPS`
counts as one). Each :class:`Step` carries the measurements taken at its instant and the
prediction :class:`Segment` s that lead to it from the previous step: a fraction of the VO step
covering the interval (split at a VO frame or a measurement time, see
:func:`~fusion.motion.predict_vo`), or the constant-velocity fallback where no valid VO step
covers it (always, with ``vo_mode="measure"``).

The timeline depends on time stamps only, never on the state: the filter walks it and does the
arithmetic of each segment and measurement on its current state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np

from .errors import InconsistentRatesError, NoOverlapError
from .models import MeasurementModel, VOIncrement
from .motion import VOIncrements

T_EPS = 1e-9
"""[s] Time stamps closer than this are the same instant."""

RADIO_KINDS = ("toa", "tdoa", "aoa", "aod", "position")
"""Measurement kinds that count as radio: they can confirm or lose the track (not VO)."""


@dataclass(frozen=True)
class Measurement:
    """A timestamped observation ``z (dim,)`` of ``model`` at ``t_s`` [s]."""

    t_s: float
    model: MeasurementModel
    z: np.ndarray
    track: bool = True
    """Whether accepting it counts as the filter being in track (False for aiding such as a
    known road height, which never disagrees with a lost filter, and is never gated out)."""
    id: Any = None
    """Opaque identifier of the caller's, copied into the measurement's gate record
    (:attr:`~fusion.gating.GateRecord.measurement_id`); the filter never reads it."""
    nlos_prior: float | None = None
    """Prior probability [0, 1] that the link this measurement comes from is NLOS, from what
    the receiver observes (e.g. the first path's power against the line-of-sight path loss);
    None: unknown (the link is gated by the chi-square test alone). See
    :func:`fusion.ekf.link_nlos_posterior`."""

    @property
    def is_radio_track(self) -> bool:
        """Whether this is a radio measurement that counts for the track (see ``track``)."""
        return self.model.kind in RADIO_KINDS and self.track


@dataclass(frozen=True)
class Segment:
    """One piece of the prediction from ``t0_s`` to ``t1_s`` [s].

    ``vo_step`` is the index of the VO step that drives it and ``frac`` the share of that step
    it covers (in ``(0, 1]``); ``vo_step`` None: the constant-velocity fallback over
    :attr:`dt_s`.
    """

    t0_s: float
    t1_s: float
    vo_step: int | None = None
    frac: float | None = None

    @property
    def dt_s(self) -> float:
        """Duration [s] of the segment."""
        return self.t1_s - self.t0_s


@dataclass(frozen=True)
class Step:
    """One instant ``t_s`` [s] of the timeline: the prediction segments into it (none for the
    first step) and the measurements taken at it, in time order (given order within an
    instant)."""

    t_s: float
    segments: tuple[Segment, ...]
    measurements: tuple[Measurement, ...]


def vo_measurement(vo: VOIncrements, k: int) -> Measurement:
    """Return VO step ``k`` as a :class:`~fusion.models.VOIncrement` measurement at its end time:
    ``z = [t_x, t_y, t_z, dyaw] (4,)`` with the step's covariance mapped onto it."""
    C, J = vo.cov[k], vo.dyaw_jac[k]
    G = np.zeros((4, 6))
    G[:3, :3] = np.eye(3)
    G[3, 3:] = J
    model = VOIncrement(vo.t_s[k + 1] - vo.t_s[k], G @ C @ G.T, source="vo")
    return Measurement(float(vo.t_s[k + 1]), model,
                       np.concatenate([vo.translation[k], [vo.dyaw_rad[k]]]))


def _segments(t_from: float, t_to: float, vo: VOIncrements | None, use_vo: bool
              ) -> tuple[tuple[Segment, ...], float]:
    """Return the prediction segments from ``t_from`` to ``t_to`` and the time reached."""
    vo_t = vo.t_s if vo is not None else np.zeros(0)
    out = []
    t_cur = t_from
    while t_to - t_cur > T_EPS:
        i = int(np.searchsorted(vo_t, t_cur + T_EPS, side="right")) - 1
        if use_vo and 0 <= i < len(vo) and vo.valid[i]:
            seg_end = min(t_to, float(vo_t[i + 1]))
            frac = (seg_end - t_cur) / (vo_t[i + 1] - vo_t[i])
            out.append(Segment(t_cur, seg_end, i, min(frac, 1.0)))
        else:
            nb = vo_t[vo_t > t_cur + T_EPS]
            seg_end = min(t_to, float(nb[0])) if len(nb) else t_to
            out.append(Segment(t_cur, seg_end))
        t_cur = seg_end if t_to - seg_end > T_EPS else t_to
    return tuple(out), t_cur


def build_timeline(t0_s: float, measurements: Sequence[Measurement] = (), *,
                   vo: VOIncrements | None = None, t_out=None, t_end_s: float | None = None,
                   vo_mode: Literal["predict", "measure"] = "predict") -> list[Step]:
    """Return the steps from ``t0_s`` to ``t_end_s`` [s] (default: the last time stamp given).

    Steps are at ``t0_s``, the measurement times, the VO frame times and ``t_out`` ``(M,)``
    (those in ``[t0_s, t_end_s]``); measurements outside that span are dropped. With
    ``vo_mode="measure"`` each valid VO step is a measurement at its end time and every
    segment is a constant-velocity one. Raises :class:`~fusion.errors.InconsistentRatesError`
    for non-finite time stamps and :class:`~fusion.errors.NoOverlapError` for an end before
    the start.
    """
    meas = sorted((m for m in measurements), key=lambda m: m.t_s)  # stable: keeps epoch order
    if vo is not None and vo_mode == "measure":
        meas = sorted(meas + [vo_measurement(vo, k) for k in np.flatnonzero(vo.valid)],
                      key=lambda m: m.t_s)
    times = [float(t0_s)]
    times += [m.t_s for m in meas]
    if vo is not None:
        times += list(vo.t_s)
    if t_out is not None:
        times += list(np.asarray(t_out, dtype=float))
    times = np.asarray(times, dtype=float)
    if not np.all(np.isfinite(times)):
        raise InconsistentRatesError("a time stamp is nan or inf", "give finite time stamps")
    t_end = float(times.max()) if t_end_s is None else float(t_end_s)
    if t_end < t0_s:
        raise NoOverlapError(f"end time {t_end} s before the start {t0_s} s",
                             "start the filter before the last measurement")
    times = np.unique(times[(times >= t0_s - T_EPS) & (times <= t_end + T_EPS)])
    instants = [times[0]]
    for t in times[1:]:  # merge instants closer than T_EPS
        if t - instants[-1] > T_EPS:
            instants.append(t)
    instants = np.asarray(instants)
    K = len(instants)
    keep = [m for m in meas if t0_s - T_EPS <= m.t_s <= t_end + T_EPS]
    step_of = np.clip(np.searchsorted(instants, [m.t_s - T_EPS for m in keep]), 0, K - 1)
    at: list[list[Measurement]] = [[] for _ in range(K)]
    for m, k in zip(keep, step_of):
        at[k].append(m)

    use_vo = vo is not None and vo_mode == "predict"
    steps = []
    t_cur = float(instants[0])
    for k in range(K):
        t_next = float(instants[k])
        segs, t_cur = _segments(t_cur, t_next, vo, use_vo)
        steps.append(Step(t_next, segs, tuple(at[k])))
    return steps
