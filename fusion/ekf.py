"""The fusion filter: :func:`run_filter` walks the event timeline with a :class:`FusionEKF`.

:func:`run_filter` merges a VO stream and timestamped measurements on one timeline
(:mod:`fusion.timeline`), predicts into each step (:mod:`fusion.motion`), re-draws a white clock
offset where configured, applies the lost-track recovery (:mod:`fusion.recovery`), gates and
applies the step's measurements (:mod:`fusion.update`: chi-square gate, Huber weight, Joseph
update), and returns the whole history (:class:`FilterResult`), from which
:func:`fusion.smoother.rts_smooth` computes the smoothed estimate. How it does so is one
:class:`FilterConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from .errors import NoOverlapError
from .gating import GateConfig, GateRecord
from .models import TDoA
from .motion import ProcessNoise, VOIncrements, predict_cv, predict_vo
from .recovery import Recovery, TrackWatch, count_sources, snapshot_fix
from .state import CLOCK, POS, YAW, StateLayout
from .timeline import RADIO_KINDS, T_EPS, Measurement, Segment, build_timeline
from .update import FusionEKF, gate_measurement

__all__ = ["FilterConfig", "FilterResult", "FusionEKF", "Measurement", "RADIO_KINDS",
           "count_sources", "gate_measurement", "run_filter", "snapshot_fix"]


@dataclass(frozen=True)
class FilterConfig:
    """How :func:`run_filter` runs (everything but the data).

    - ``layout``, ``noise``, ``gate``: the state, the process noise and the gate / recovery rules;
    - ``vo_mode``: ``"predict"`` drives the prediction with the VO steps (constant velocity where
      none is valid); ``"measure"`` always predicts with constant velocity and takes each valid
      VO step as a :class:`~fusion.models.VOIncrement` update;
    - ``clock_model``: ``"random_walk"`` (the clock state follows ``noise``) or ``"white"``: the
      clock state is re-drawn at every step with a TDoA measurement, std
      ``clock_prior_std_m`` [m], centred on the median pseudorange residual (a clock offset
      independent from epoch to epoch);
    - ``order``: measurements at the same instant are gated one after the other, in their
      ``"given"`` order or, with ``"nis"``, in increasing order of their NIS per dof against
      the prediction (the most consistent first, so one outlier cannot pull the state before
      the others are gated).
    """

    layout: StateLayout = StateLayout()
    noise: ProcessNoise = ProcessNoise()
    gate: GateConfig = GateConfig()
    vo_mode: Literal["predict", "measure"] = "predict"
    clock_model: Literal["random_walk", "white"] = "random_walk"
    clock_prior_std_m: float = 1.0e3
    order: Literal["given", "nis"] = "given"

    def __post_init__(self):
        for name, allowed in (("vo_mode", ("predict", "measure")),
                              ("clock_model", ("random_walk", "white")),
                              ("order", ("given", "nis"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} {getattr(self, name)!r} unknown "
                                 f"(fix: use one of {', '.join(allowed)})")


@dataclass
class FilterResult:
    """The filter's history, one row per step of the merged timeline ``t_s (K,)`` [s].

    ``x_prior``/``P_prior`` before and ``x``/``P`` after the step's updates; ``F[k]`` maps the
    posterior of step ``k-1`` to the prior of step ``k`` (identity for ``k = 0``);
    ``gates`` every gate decision in time order; ``vo_step (K,)`` whether the prediction into the
    step used VO (False: constant-velocity fallback, or the initial step).
    """

    layout: StateLayout
    t_s: np.ndarray
    x: np.ndarray
    P: np.ndarray
    x_prior: np.ndarray
    P_prior: np.ndarray
    F: np.ndarray
    vo_step: np.ndarray
    gates: list[GateRecord] = field(default_factory=list)
    resets: list[float] = field(default_factory=list)
    """Times [s] at which the position was re-initialised from a snapshot fix (lost track)."""

    @property
    def pos_m(self) -> np.ndarray:
        return self.x[:, POS]

    @property
    def yaw_rad(self) -> np.ndarray:
        return self.x[:, YAW]

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Return the row indices of the steps at times ``t_s`` (each must be a step's time)."""
        t_s = np.asarray(t_s, dtype=float)
        i = np.clip(np.searchsorted(self.t_s, t_s - T_EPS), 0, len(self.t_s) - 1)
        if not np.all(np.abs(self.t_s[i] - t_s) <= 1e-6):
            raise NoOverlapError("requested times are not steps of the filter",
                                 "pass them as t_out to run_filter")
        return i

    def nis(self, kinds: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return NIS values and their dof of the accepted updates (of ``kinds``, default all)."""
        g = [r for r in self.gates if r.accepted and (kinds is None or r.kind in kinds)]
        return np.array([r.nis for r in g]), np.array([r.dof for r in g], dtype=int)


def _predict(kf: FusionEKF, segments: Sequence[Segment], vo: VOIncrements | None,
             noise: ProcessNoise) -> tuple[np.ndarray, bool]:
    """Predict ``kf`` over ``segments``; return the product of their ``F`` and whether VO drove
    any of them."""
    F_tot = np.eye(kf.layout.dim)
    used_vo = False
    for s in segments:
        if s.vo_step is not None:
            xn, F, Q = predict_vo(kf.x, vo, s.vo_step, s.frac, noise)
            used_vo = True
        else:
            xn, F, Q = predict_cv(kf.x, s.dt_s, noise)
        kf.propagate(xn, F, Q)
        F_tot = F @ F_tot
    return F_tot, used_vo


def _redraw_clock(kf: FusionEKF, tdoa: Sequence[Measurement], std_m: float) -> np.ndarray:
    """Re-draw the clock state (std ``std_m`` [m]) for a clock offset independent from epoch to
    epoch; return the ``F`` of this prediction."""
    # centred on the median of the pseudorange residuals (robust to a minority of NLOS links,
    # so the NIS order starts with a LOS link, which then pins the clock for the gate)
    n = kf.layout.dim
    F = np.eye(n)
    F[CLOCK, CLOCK] = 0.0
    Q = np.zeros((n, n))
    Q[CLOCK, CLOCK] = std_m ** 2
    xn = kf.x.copy()
    xn[CLOCK] = float(np.median([m.z[0] - m.model.h(kf.x)[0] + kf.x[CLOCK] for m in tdoa]))
    kf.propagate(xn, F, Q)
    return F


def _gating_order(kf: FusionEKF, here: list[Measurement], order: str) -> list[Measurement]:
    """Return the step's measurements in the order they are gated (see :class:`FilterConfig`)."""
    if order == "nis" and len(here) > 1:
        return [here[i] for i in np.argsort([kf.innovation(m.model, m.z)[2] / m.model.dim
                                             for m in here], kind="stable")]
    return here


def run_filter(x0, P0, t0_s: float, *, vo: VOIncrements | None = None,
               measurements: Sequence[Measurement] = (), t_out=None,
               t_end_s: float | None = None, config: FilterConfig = FilterConfig()
               ) -> FilterResult:
    """Return the filter's history from ``x0 (n,)``, ``P0 (n, n)`` at ``t0_s`` [s] over the
    merged event timeline.

    Steps are at the VO frame times, the measurement times and ``t_out`` (all that lie in
    ``[t0_s, t_end_s]``; ``t_end_s`` defaults to the last of them; see
    :func:`~fusion.timeline.build_timeline`). Between steps the state is predicted as
    ``config.vo_mode`` says; at each step the clock is re-drawn (``config.clock_model``), the
    lost-track recovery applied (:class:`~fusion.recovery.TrackWatch`) and the step's
    measurements gated and applied in ``config.order``. Each gate record carries its
    measurement's ``id``.
    """
    cfg = config
    kf = FusionEKF(x0, P0, layout=cfg.layout, noise=cfg.noise, gate=cfg.gate)
    steps = build_timeline(t0_s, measurements, vo=vo, t_out=t_out, t_end_s=t_end_s,
                           vo_mode=cfg.vo_mode)
    K, n = len(steps), cfg.layout.dim
    x, P, xp, Pp = np.empty((K, n)), np.empty((K, n, n)), np.empty((K, n)), np.empty((K, n, n))
    F_hist, vo_hist = np.empty((K, n, n)), np.zeros(K, bool)
    gates: list[GateRecord] = []
    resets: list[float] = []
    watch = TrackWatch.start(cfg.gate, t0_s)
    for k, step in enumerate(steps):
        t = step.t_s
        F_tot, vo_hist[k] = _predict(kf, step.segments, vo, cfg.noise)
        here = list(step.measurements)
        tdoa = [m for m in here if isinstance(m.model, TDoA)]
        if cfg.layout.clock and cfg.clock_model == "white" and tdoa:
            F_tot = _redraw_clock(kf, tdoa, cfg.clock_prior_std_m) @ F_tot
        action: Recovery = watch.check(kf, here, t)
        if action.F is not None:
            F_tot = action.F @ F_tot
        if action.reinitialised:
            resets.append(t)
        xp[k], Pp[k], F_hist[k] = kf.x, kf.P, F_tot
        for m in _gating_order(kf, here, cfg.order):
            g = kf.update(t, m.model, m.z, force=False, measurement_id=m.id)
            gates.append(watch.record(m, g, action, t))
        watch.end_step(t)
        x[k], P[k] = kf.x, kf.P
    return FilterResult(cfg.layout, np.asarray([s.t_s for s in steps]), x, P, xp, Pp, F_hist,
                        vo_hist, gates, resets)
