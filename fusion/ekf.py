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
from scipy.special import log_ndtr

from .errors import NoOverlapError
from .gating import GateConfig, GateRecord, chi2_quantile
from .models import TDoA
from .motion import ProcessNoise, VOIncrements, predict_cv, predict_vo
from .recovery import Anchor, Recovery, TrackWatch, count_sources, snapshot_fix
from .state import CLOCK, POS, YAW, YAW_RATE, StateLayout
from .timeline import RADIO_KINDS, T_EPS, Measurement, Segment, build_timeline
from .update import FusionEKF, gate_measurement
from .vogate import gate_vo_steps, without_rejected

__all__ = ["Anchor", "FilterConfig", "FilterResult", "FusionEKF", "Measurement", "RADIO_KINDS",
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
      the others are gated). Measurements of one link (the ToA, AoA and AoD of one base
      station at one instant) are gated together;
    - ``link_gating``: when one observable of a link fails the gate (other than a range
      shorter than predicted), the whole link is rejected: its angles come from the same,
      then NLOS, path.
    """

    layout: StateLayout = StateLayout()
    noise: ProcessNoise = ProcessNoise()
    gate: GateConfig = GateConfig()
    vo_mode: Literal["predict", "measure"] = "predict"
    clock_model: Literal["random_walk", "white"] = "random_walk"
    clock_prior_std_m: float = 1.0e3
    order: Literal["given", "nis"] = "given"
    link_gating: bool = True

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
    ``gates`` every measurement's gate decision in time order; ``vo_step (K,)`` whether the
    prediction into the step used VO (False: constant-velocity fallback, a VO step the VO gate
    rejected, or the initial step).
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
    widened: np.ndarray | None = None
    """``(K,)`` bool: steps whose prediction was widened because the filter found itself
    inconsistent (innovation monitoring or lost-track inflation; the smoother does not smooth
    across them)."""
    vo_gates: list[GateRecord] = field(default_factory=list)
    """The VO gate's decision on each VO step that drove a prediction, in step order (kind
    ``vo``, ``measurement_id = ("vo", k)``; see :attr:`~fusion.gating.GateConfig.vo_probability`)."""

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


class NISMonitor:
    """The innovation monitoring of :attr:`~fusion.gating.GateConfig.nis_window_s`: the NIS and
    dof of the accepted radio measurements over a sliding window, and the covariance
    inflation when their sum is too large for a consistent filter."""

    def __init__(self, gate: GateConfig):
        self.gate = gate
        self.samples: list[tuple[float, float, int]] = []

    def add(self, t: float, nis: float, dof: int) -> None:
        if self.gate.nis_window_s is not None and np.isfinite(nis):
            self.samples.append((t, nis, dof))

    def clear(self) -> None:
        self.samples.clear()

    def inflate(self, kf: FusionEKF, t: float) -> np.ndarray | None:
        """Inflate ``kf``'s kinematic covariance if the window says it is overconfident; return
        the ``F`` of that prediction (identity) or None."""
        w = self.gate.nis_window_s
        if w is None:
            return None
        self.samples = [s for s in self.samples if s[0] > t - w - T_EPS]
        if len(self.samples) < 3:
            return None
        tot = sum(s[1] for s in self.samples)
        dof = sum(s[2] for s in self.samples)
        if tot <= chi2_quantile(self.gate.nis_window_probability, dof):
            return None
        f = min(tot / dof, self.gate.nis_inflation_max)
        n = kf.layout.dim
        kin = np.r_[0:YAW_RATE + 1]
        Q = np.zeros((n, n))
        Q[np.ix_(kin, kin)] = (f - 1.0) * kf.P[np.ix_(kin, kin)]
        kf.propagate(kf.x, np.eye(n), Q)
        self.clear()
        return np.eye(n)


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


#: Observables of one radio link (one first path): gated together (:func:`_link_fails`).
LINK_KINDS = ("toa", "tdoa", "aoa", "aod", "doppler")


def _links(here: list[Measurement]) -> list[list[Measurement]]:
    """Group a step's measurements by link: the ToA/TDoA/AoA/AoD of one source at one instant
    come from one first path; every other measurement is a group of its own."""
    groups: dict = {}
    out: list[list[Measurement]] = []
    for m in here:
        if m.model.kind in LINK_KINDS:
            # a second observation of the same kind from the same source is another path
            n = 0
            while any(o.model.kind == m.model.kind for o in groups.get((m.model.source, n), ())):
                n += 1
            key = (m.model.source, n)
            if key not in groups:
                groups[key] = []
                out.append(groups[key])
            groups[key].append(m)
        else:
            out.append([m])
    return out


def _gating_order(kf: FusionEKF, here: list[Measurement], order: str) -> list[list[Measurement]]:
    """Return the step's links (:func:`_links`) in the order they are gated (see
    :class:`FilterConfig`; with ``"nis"`` by their members' smallest NIS per dof)."""
    groups = _links(here)
    if order == "nis":
        nis = {id(m): kf.innovation(m.model, m.z)[2] / m.model.dim for m in here}
        groups = [sorted(g, key=lambda m: nis[id(m)]) for g in groups]
        key = [nis[id(g[0])] for g in groups]
        return [groups[i] for i in np.argsort(key, kind="stable")]
    return groups


def link_nlos_posterior(kf: FusionEKF, link: list[Measurement], gate: GateConfig) -> float | None:
    """Return the posterior probability that ``link`` is NLOS given its joint innovation, or
    None when its measurements carry no prior (:attr:`~fusion.timeline.Measurement.nlos_prior`).

    Two hypotheses on the stacked innovation ``y`` of the link's observables (covariance ``S``
    from the current state): LOS, ``y ~ N(0, S)``; NLOS, ``y ~ N(0, S + B)`` with ``B`` the NLOS
    excess (range rows ``nlos_range_std_m^2``, angle rows ``nlos_angle_std_rad^2``). With the
    prior ``p``: ``P(NLOS | y) = p N(y; 0, S + B) / (p N(y; 0, S + B) + (1 - p) N(y; 0, S))``.
    A likelihood-ratio test (Neyman-Pearson / Bayes) instead of a chi-square gate alone: a
    link that looks LOS to the receiver is believed against a state that drifted, one that
    looks NLOS needs a small innovation to be taken.
    """
    priors = [m.nlos_prior for m in link if m.nlos_prior is not None]
    if not priors:
        return None
    p = float(np.clip(max(priors), 1e-9, 1 - 1e-9))
    ys, Hs, Rs, bias = [], [], [], []
    x = kf.x
    e = None                                  # the range row (at most one per link)
    for m in link:
        ys.append(m.model.residual(m.z, m.model.h(x)))
        Hs.append(m.model.H(x))
        Rs.append(m.model.R)
        if m.model.kind in ("toa", "tdoa") and e is None:
            e = sum(len(v) for v in ys) - 1
            bias += [0.0]
        else:
            bias += [_nlos_excess_var(m, gate)] * m.model.dim
    y = np.concatenate(ys)
    H = np.vstack(Hs)
    R = np.zeros((len(y), len(y)))
    i = 0
    for Rm in Rs:
        R[i:i + len(Rm), i:i + len(Rm)] = Rm
        i += len(Rm)
    S = H @ kf.P @ H.T + R

    def loglik(C):
        sign, logdet = np.linalg.slogdet(C)
        if sign <= 0:
            return -np.inf
        return -0.5 * (float(y @ np.linalg.solve(C, y)) + logdet)

    lL = loglik(S)
    SN = S + np.diag(bias)
    if e is None:
        lN = loglik(SN)
    else:
        # the excess range is one-sided, b ~ half-normal(sigma_b) (no path is shorter than the
        # line of sight): y = n + b u with u the range row, a multivariate skew normal
        # (Azzalini & Dalla Valle 1996): 2 N(y; 0, O) Phi(a^T y), O = SN + sb^2 u u^T,
        # a = sb O^-1 u / sqrt(1 - sb^2 u^T O^-1 u)
        sb = gate.nlos_range_std_m
        u = np.zeros(len(y))
        u[e] = 1.0
        O = SN + sb * sb * np.outer(u, u)
        Oi_u = np.linalg.solve(O, u)
        a = sb * Oi_u / np.sqrt(max(1.0 - sb * sb * float(u @ Oi_u), 1e-12))
        lN = loglik(O) + np.log(2.0) + float(log_ndtr(float(a @ y)))
    if not np.isfinite(lN):
        return None
    a = np.log(p) + lN
    b = np.log1p(-p) + lL
    return float(1.0 / (1.0 + np.exp(b - a))) if np.isfinite(b) else 1.0


def _link_decision(kf: FusionEKF, link: list[Measurement], gate: GateConfig
                   ) -> tuple[bool, bool, float]:
    """Return ``(veto, accept, q)`` for a link: with an NLOS prior its posterior ``q`` decides,
    and an accepted link is taken whole, past the chi-square gate (:func:`link_nlos_posterior`);
    without one, :func:`_link_fails` vetoes it and each observable passes its own gate
    (``q = 0``)."""
    if link[0].model.kind in LINK_KINDS:
        post = link_nlos_posterior(kf, link, gate)
        if post is not None:
            veto = post >= gate.nlos_posterior_max
            return veto, not veto, post
    return _link_fails(kf, link, gate), False, 0.0


def nlos_noise(m: Measurement, q: float, gate: GateConfig) -> np.ndarray | None:
    """The NLOS part of the noise a link's measurement ``m`` is applied with when its link's
    posterior NLOS probability is ``q``: the second moment of the NLOS excess times ``q``
    (``q sigma_b^2`` on a range, ``q sigma_a^2`` per angle), the moment-matched covariance of
    the LOS/NLOS mixture. Negligible for a link that is clearly LOS; it keeps a small
    undetectable NLOS bias from being taken at LOS precision."""
    if q <= 0 or m.model.kind not in LINK_KINDS:
        return None
    s2 = gate.nlos_range_std_m ** 2 if m.model.kind in ("toa", "tdoa") else \
        _nlos_excess_var(m, gate)
    return np.eye(m.model.dim) * q * s2


def _nlos_excess_var(m: Measurement, gate: GateConfig) -> float:
    """The NLOS excess variance of a link's angle or Doppler row: ``nlos_angle_std_rad²``
    [rad²], or ``(nlos_velocity_std_mps / λ)²`` [Hz²] for a Doppler shift."""
    if m.model.kind == "doppler":
        return (gate.nlos_velocity_std_mps / m.model.lam) ** 2
    return gate.nlos_angle_std_rad ** 2


def _link_fails(kf: FusionEKF, link: list[Measurement], gate: GateConfig) -> bool:
    """Whether one observable of a link fails the gate against the current state, unless its
    range is shorter than predicted beyond the gate (which says the state is wrong, not the
    path: then each observable is gated on its own). A path whose
    delay says NLOS arrives from the reflector, so its angles go with it: the link is
    rejected as a whole, and an NLOS angle cannot slip in under a wide prediction."""
    if link[0].model.kind not in LINK_KINDS or len(link) < 2:
        return False
    fails = False
    for m in link:
        y, _, nis = kf.innovation(m.model, m.z)
        accepted, _, thr = gate_measurement(gate, m.model.kind, y, nis, m.model.dim)
        if accepted and nis > thr:
            return False        # a short range beyond the gate: the state is wrong, not the path
        fails |= not accepted
    return fails


def run_filter(x0, P0, t0_s: float, *, vo: VOIncrements | None = None,
               measurements: Sequence[Measurement] = (), t_out=None,
               t_end_s: float | None = None, config: FilterConfig = FilterConfig(),
               anchors: Sequence[Anchor] | None = None) -> FilterResult:
    """Return the filter's history from ``x0 (n,)``, ``P0 (n, n)`` at ``t0_s`` [s] over the
    merged event timeline.

    Steps are at the VO frame times, the measurement times and ``t_out`` (all that lie in
    ``[t0_s, t_end_s]``; ``t_end_s`` defaults to the last of them; see
    :func:`~fusion.timeline.build_timeline`). Between steps the state is predicted as
    ``config.vo_mode`` says; at each step the clock is re-drawn (``config.clock_model``), the
    lost-track recovery applied (:class:`~fusion.recovery.TrackWatch`; with ``anchors``,
    self-vouching position fixes such as RAIM-checked radio fixes, it re-initialises only at
    anchors that disagree with the state, and their times become steps) and the step's
    measurements gated and applied in ``config.order``. Each gate record carries its
    measurement's ``id``.
    """
    cfg = config
    kf = FusionEKF(x0, P0, layout=cfg.layout, noise=cfg.noise, gate=cfg.gate)
    anchor_at = {round(float(a.t_s), 6): a for a in (anchors or ())}
    if anchors:
        extra = np.array(sorted(anchor_at), dtype=float)
        t_out = extra if t_out is None else np.union1d(np.asarray(t_out, float), extra)
    vo_records = gate_vo_steps(vo, cfg.gate) if vo is not None else []
    if vo is not None:
        vo = without_rejected(vo, vo_records, cfg.gate)
    steps = build_timeline(t0_s, measurements, vo=vo, t_out=t_out, t_end_s=t_end_s,
                           vo_mode=cfg.vo_mode)
    K, n = len(steps), cfg.layout.dim
    x, P, xp, Pp = np.empty((K, n)), np.empty((K, n, n)), np.empty((K, n)), np.empty((K, n, n))
    F_hist, vo_hist = np.empty((K, n, n)), np.zeros(K, bool)
    gates: list[GateRecord] = []
    resets: list[float] = []
    watch = TrackWatch.start(cfg.gate, t0_s)
    monitor = NISMonitor(cfg.gate)
    widened = np.zeros(K, bool)
    for k, step in enumerate(steps):
        t = step.t_s
        F_tot, vo_hist[k] = _predict(kf, step.segments, vo, cfg.noise)
        here = list(step.measurements)
        tdoa = [m for m in here if isinstance(m.model, TDoA)]
        if cfg.layout.clock and cfg.clock_model == "white" and tdoa:
            F_tot = _redraw_clock(kf, tdoa, cfg.clock_prior_std_m) @ F_tot
        action: Recovery = watch.check(kf, here, t, anchor=anchor_at.get(round(float(t), 6)),
                                       use_anchors=anchors is not None)
        if action.F is not None:
            F_tot = action.F @ F_tot
        if action.reinitialised:
            resets.append(t)
            monitor.clear()
        F_inf = monitor.inflate(kf, t)
        if F_inf is not None:
            F_tot = F_inf @ F_tot
        widened[k] = F_inf is not None or (action.F is not None and not action.reinitialised)
        xp[k], Pp[k], F_hist[k] = kf.x, kf.P, F_tot
        for link in _gating_order(kf, here, cfg.order):
            veto, take, q = (_link_decision(kf, link, cfg.gate) if cfg.link_gating
                             else (False, False, 0.0))
            for m in link:
                # aiding (``track=False``, e.g. the known road height) is a constraint, not a
                # measurement that can be an outlier: it is never gated out
                g = kf.update(t, m.model, m.z, veto=veto, accept=take or not m.track,
                              measurement_id=m.id, extra_R=nlos_noise(m, q, cfg.gate))
                gates.append(watch.record(m, g, action, t))
                if g.accepted and m.is_radio_track:
                    monitor.add(t, g.nis, g.dof)
        watch.end_step(t)
        x[k], P[k] = kf.x, kf.P
    return FilterResult(cfg.layout, np.asarray([s.t_s for s in steps]), x, P, xp, Pp, F_hist,
                        vo_hist, gates, resets, widened, vo_records)
