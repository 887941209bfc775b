"""The fusion filter: filterpy's ExtendedKalmanFilter, driven by VO, updated by any model.

:class:`FusionEKF` holds the state; :func:`run_filter` merges a VO stream and timestamped
measurements on one timeline and returns the whole history (:class:`FilterResult`), from which
:func:`fusion.smoother.rts_smooth` computes the smoothed estimate.

The prediction is nonlinear (:mod:`fusion.motion`), so it is done here on the filter's ``x`` and
``P``; the update is filterpy's ``ExtendedKalmanFilter.update`` with the measurement model passed
per call (its ``h``, ``H``, ``R`` and angle-wrapping residual) and its Joseph-form covariance
update ``P = (I - K H) P (I - K H)^T + K R K^T``, which stays symmetric positive definite even
when ``K`` is not the optimal gain for the true noise: that is the case whenever a Huber
weight inflates ``R``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .errors import InconsistentRatesError, NoOverlapError
from .gating import GateConfig, GateRecord, chi2_quantile
from .models import MeasurementModel, TDoA, VOIncrement
from .motion import ProcessNoise, VOIncrements, predict_cv, predict_vo
from .state import CLOCK, POS, YAW, YAW_RATE, StateLayout, check_covariance, wrap_angle

_T_EPS = 1e-9  # [s] time stamps closer than this are the same instant

RADIO_KINDS = ("toa", "tdoa", "aoa", "aod", "position")


@dataclass(frozen=True)
class Measurement:
    """A timestamped observation ``z (dim,)`` of ``model`` at ``t_s`` [s]."""

    t_s: float
    model: MeasurementModel
    z: np.ndarray
    track: bool = True
    """Whether accepting it counts as the filter being in track (False for aiding such as a
    known road height, which never disagrees with a lost filter)."""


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
        i = np.clip(np.searchsorted(self.t_s, t_s - _T_EPS), 0, len(self.t_s) - 1)
        if not np.all(np.abs(self.t_s[i] - t_s) <= 1e-6):
            raise NoOverlapError("requested times are not steps of the filter",
                                 "pass them as t_out to run_filter")
        return i

    def nis(self, kinds: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return NIS values and their dof of the accepted updates (of ``kinds``, default all)."""
        g = [r for r in self.gates if r.accepted and (kinds is None or r.kind in kinds)]
        return np.array([r.nis for r in g]), np.array([r.dof for r in g], dtype=int)


class FusionEKF:
    """An EKF over :class:`~fusion.state.StateLayout` states on filterpy's
    ``ExtendedKalmanFilter``. ``x0 (n,)``, ``P0 (n, n)``."""

    def __init__(self, x0, P0, *, layout: StateLayout = StateLayout(),
                 noise: ProcessNoise = ProcessNoise(), gate: GateConfig = GateConfig()):
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (layout.dim,):
            raise ValueError(f"x0 has {x0.size} entries, the layout {layout.dim} "
                             f"({', '.join(layout.names)}) (fix: give one value per state)")
        self.layout, self.noise, self.gate = layout, noise, gate
        self.kf = ExtendedKalmanFilter(dim_x=layout.dim, dim_z=1)
        self.kf.x = x0.reshape(-1, 1).copy()
        self.kf.P = check_covariance(P0, "initial state", dim=layout.dim)

    @property
    def x(self) -> np.ndarray:
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    def propagate(self, xn: np.ndarray, F: np.ndarray, Q: np.ndarray) -> None:
        """Set the state to a prediction ``xn`` with ``P = F P F^T + Q``."""
        xn = xn.copy()
        xn[YAW] = wrap_angle(xn[YAW])
        P = F @ self.kf.P @ F.T + Q
        self.kf.x = xn.reshape(-1, 1)
        self.kf.P = 0.5 * (P + P.T)
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def innovation(self, model: MeasurementModel, z: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        """Return the innovation ``y``, its covariance ``S`` and the NIS ``y^T S^-1 y``."""
        x = self.x
        H = model.H(x)
        y = model.residual(z, model.h(x))
        S = H @ self.kf.P @ H.T + model.R
        return y, S, float(y @ np.linalg.solve(S, y))

    def update(self, t_s: float, model: MeasurementModel, z, *, force: bool = False
               ) -> GateRecord:
        """Gate, weight and (if accepted) apply measurement ``z`` of ``model``; return the record.

        ``force`` skips the gate and the Huber weight.
        """
        z = np.asarray(z, dtype=float).reshape(-1)
        y, S, nis = self.innovation(model, z)
        dof = model.dim
        thr = self.gate.threshold(dof)
        short = self.gate.one_sided_ranges and model.kind == "toa" and y[0] < 0 and nis > thr
        ok = bool(force or nis <= thr or short) and np.isfinite(nis)
        w = self.gate.weight(nis, dof) if ok and not force else 1.0
        if short:  # taken with its noise inflated to the gate: a partial step towards it, so
            w = min(w, thr / nis)  # one large innovation cannot drag the correlated states
        if ok:
            self.kf.update(z.reshape(-1, 1), lambda x: model.H(x[:, 0]),
                           lambda x: model.h(x[:, 0]).reshape(-1, 1), R=model.R / w,
                           residual=lambda a, b: model.residual(a, b).reshape(-1, 1))
            self.kf.x[YAW, 0] = wrap_angle(self.kf.x[YAW, 0])
            self.kf.P = 0.5 * (self.kf.P + self.kf.P.T)
        return GateRecord(float(t_s), model.source, model.kind, nis, dof, thr, ok, w, force)


def count_sources(meas: Sequence[Measurement]) -> int:
    """Return the number of independent sources among ``meas`` (those with ``track``): distinct
    ``source`` names, a position fix counting as the base stations it was made from."""
    names = {m.model.source for m in meas if m.track and m.model.kind != "position"}
    fixes = sum(getattr(m.model, "num_sources", 1) for m in meas
                if m.track and m.model.kind == "position")
    return len(names) + fixes


def snapshot_fix(x: np.ndarray, meas: Sequence[Measurement], *, probability: float = 0.99,
                 iterations: int = 10) -> tuple[np.ndarray, np.ndarray, float, int] | None:
    """Return a position-only fix ``(p (3,), C (3, 3), chi2, dof)`` from one instant's
    measurements, the other states held at ``x``, or None when it is not trustworthy.

    Gauss-Newton on the whitened residuals of all ``meas`` (at least 4 scalars), started at
    ``x``; if the residual chi-square exceeds its ``probability`` quantile, each source is left
    out in turn and the best consistent subset is kept. A fix always rests on two sources (base
    stations) or more (:func:`count_sources`): one NLOS link alone is self-consistent and would
    pass any test. Position fixes alone may leave no redundancy; they are trusted as they are.
    """
    white = {id(mm): np.linalg.cholesky(np.linalg.inv(mm.model.R)).T for mm in meas}  # W^T W = R^-1

    def solve(ms):
        m = sum(mm.model.dim for mm in ms)
        fix_only = all(mm.model.kind == "position" for mm in ms)
        if m < (3 if fix_only else 4) or count_sources(ms) < 2:
            return None
        xx = x.copy()
        for _ in range(iterations):
            rows, res = [], []
            for mm in ms:
                W = white[id(mm)]
                rows.append(W @ mm.model.H(xx)[:, POS])
                res.append(W @ mm.model.residual(mm.z, mm.model.h(xx)))
            A, r = np.vstack(rows), np.concatenate(res)
            if not (np.isfinite(A).all() and np.isfinite(r).all()):
                return None
            N = A.T @ A
            if np.linalg.cond(N) > 1e12:
                return None
            dp = np.linalg.solve(N, A.T @ r)
            xx[POS] = xx[POS] + dp
            if np.linalg.norm(dp) < 1e-4:
                break
        r = np.concatenate([white[id(mm)] @ mm.model.residual(mm.z, mm.model.h(xx)) for mm in ms])
        return xx[POS].copy(), np.linalg.inv(N), float(r @ r), m - 3

    best = solve(meas)
    # no redundancy left (a 2-D fix plus a known height): the fix's own test has to do
    ok = best is not None and (best[3] == 0 or best[2] <= chi2_quantile(probability, best[3]))
    if ok:
        return best
    sources = {m.model.source for m in meas if m.track}
    cands = []
    for src in sources:
        sub = [m for m in meas if m.model.source != src]
        r = solve(sub)
        if r is not None and r[3] >= 1 and r[2] <= chi2_quantile(probability, r[3]):
            cands.append(r)
    return min(cands, key=lambda r: r[2] / r[3]) if cands else None


def _recover(kf: FusionEKF, here: Sequence[Measurement], gate: GateConfig, t: float,
             t_prev: float, last_ok: float, since: float | None
             ) -> tuple[bool, float | None, np.ndarray | None]:
    """Apply the lost-track recovery of :class:`~fusion.gating.GateConfig` at step time ``t``.

    Returns whether the step's radio records are "forced" (gated after a recovery action), the
    new start of the disagreement between snapshot fixes and the prediction, and the ``F`` of
    the action taken (None: none; zero position rows: a re-initialisation).
    """
    n = len(kf.x)
    radio = [m for m in here if m.model.kind in RADIO_KINDS and m.track]
    if gate.recover_after_s is None or count_sources(radio) < gate.recover_min_sources:
        return False, None, None
    prob = gate.probability or 0.99
    snap, disagree = None, False
    if any(kf.innovation(m.model, m.z)[2] > gate.threshold(m.model.dim) for m in radio):
        # some would be rejected: does a consistent snapshot fix of this epoch disagree with
        # the prediction too? Then the state, not the measurements, is wrong.
        snap = snapshot_fix(kf.x, [m for m in here if m.model.kind in RADIO_KINDS],
                            probability=prob)
        if snap is not None:
            d = snap[0] - kf.x[POS]
            disagree = float(d @ np.linalg.solve(kf.P[POS, POS] + snap[1], d)) > \
                chi2_quantile(prob, 3)
    since = (t if since is None else since) if disagree else None
    if disagree and (t - since >= gate.recover_after_s or t - last_ok > gate.recover_after_s):
        # re-initialise the kinematic states (a new track): a prediction whose F is zero on
        # position, heading, velocity and turn rate, so neither the filter nor the smoother
        # carries anything across the reset but the VO scale (and clock). Position from the
        # snapshot; the others keep their means and variances, the heading's widened.
        kin = np.r_[0:YAW_RATE + 1]
        F = np.eye(n)
        F[kin, :] = 0.0
        Q = np.zeros((n, n))
        Q[POS, POS] = snap[1]
        rest = np.r_[YAW:YAW_RATE + 1]
        Q[np.ix_(rest, rest)] = kf.P[np.ix_(rest, rest)]
        Q[YAW, :] = Q[:, YAW] = 0.0
        Q[YAW, YAW] = max(gate.recover_yaw_std_rad ** 2, kf.P[YAW, YAW])
        xn = kf.x.copy()
        xn[POS] = snap[0]
        kf.propagate(xn, F, Q)
        return True, None, F
    if snap is None and t - last_ok > gate.recover_after_s:
        # everything rejected for long and no trustworthy snapshot: widen P until the gate
        # reopens
        f = gate.recover_inflation ** min(t - t_prev, 1.0)
        kf.propagate(kf.x, np.eye(n), (f - 1.0) * kf.P)
        return True, since, np.eye(n)
    return False, since, None


def _vo_measurement(vo: VOIncrements, k: int) -> Measurement:
    """VO step ``k`` as a :class:`~fusion.models.VOIncrement` measurement at its end time."""
    C, J = vo.cov[k], vo.dyaw_jac[k]
    G = np.zeros((4, 6))
    G[:3, :3] = np.eye(3)
    G[3, 3:] = J
    model = VOIncrement(vo.t_s[k + 1] - vo.t_s[k], G @ C @ G.T, source="vo")
    return Measurement(float(vo.t_s[k + 1]), model,
                       np.concatenate([vo.translation[k], [vo.dyaw_rad[k]]]))


def run_filter(x0, P0, t0_s: float, *, vo: VOIncrements | None = None,
               measurements: Sequence[Measurement] = (), t_out=None,
               layout: StateLayout = StateLayout(), noise: ProcessNoise = ProcessNoise(),
               gate: GateConfig = GateConfig(), vo_mode: Literal["predict", "measure"] = "predict",
               clock_model: Literal["random_walk", "white"] = "random_walk",
               clock_prior_std_m: float = 1.0e3, t_end_s: float | None = None,
               order: Literal["given", "nis"] = "given") -> FilterResult:
    """Return the filter's history from ``x0, P0`` at ``t0_s`` over the merged event timeline.

    Steps are at the VO frame times, the measurement times and ``t_out`` (all that lie in
    ``[t0_s, t_end_s]``; ``t_end_s`` defaults to the last of them). Between steps the state is
    predicted with the VO step(s) covering the interval (split at a step boundary or a
    measurement time, see :func:`~fusion.motion.predict_vo`), or with the constant-velocity
    fallback where no valid VO step covers it. With ``vo_mode="measure"`` the fallback always
    predicts and each VO step is a :class:`~fusion.models.VOIncrement` update instead.

    Measurements at the same instant are applied one after the other, each through the gate:
    in their given order, or with ``order="nis"`` in increasing order of their NIS against the
    prediction (the most consistent first, so one outlier cannot pull the state before the
    others are gated).
    With ``clock_model="white"`` the clock state is re-drawn at every step with a TDoA
    measurement (std ``clock_prior_std_m``, centred on the median pseudorange residual): a clock
    offset independent from epoch to epoch.
    """
    kf = FusionEKF(x0, P0, layout=layout, noise=noise, gate=gate)
    n = layout.dim
    meas = sorted((m for m in measurements), key=lambda m: m.t_s)  # stable: keeps epoch order
    if vo is not None and vo_mode == "measure":
        meas = sorted(meas + [_vo_measurement(vo, k) for k in np.flatnonzero(vo.valid)],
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
    times = np.unique(times[(times >= t0_s - _T_EPS) & (times <= t_end + _T_EPS)])
    steps = [times[0]]
    for t in times[1:]:  # merge instants closer than _T_EPS
        if t - steps[-1] > _T_EPS:
            steps.append(t)
    steps = np.asarray(steps)
    K = len(steps)
    keep = [m for m in meas if t0_s - _T_EPS <= m.t_s <= t_end + _T_EPS]
    step_of = np.clip(np.searchsorted(steps, [m.t_s - _T_EPS for m in keep]), 0, K - 1)

    hist = dict(x=np.empty((K, n)), P=np.empty((K, n, n)), xp=np.empty((K, n)),
                Pp=np.empty((K, n, n)), F=np.empty((K, n, n)), vo=np.zeros(K, bool))
    gates: list[GateRecord] = []
    resets: list[float] = []
    vo_t = vo.t_s if vo is not None else np.zeros(0)
    use_vo = vo is not None and vo_mode == "predict"
    last_radio_ok = t_prev_step = float(t0_s)
    disagree_since = None
    j = 0
    t_cur = float(steps[0])
    for k in range(K):
        t_next = float(steps[k])
        F_tot = np.eye(n)
        used_vo = False
        while t_next - t_cur > _T_EPS:
            i = int(np.searchsorted(vo_t, t_cur + _T_EPS, side="right")) - 1
            if use_vo and 0 <= i < len(vo) and vo.valid[i]:
                seg_end = min(t_next, float(vo_t[i + 1]))
                frac = (seg_end - t_cur) / (vo_t[i + 1] - vo_t[i])
                xn, F, Q = predict_vo(kf.x, vo, i, min(frac, 1.0), noise)
                used_vo = True
            else:
                nb = vo_t[vo_t > t_cur + _T_EPS]
                seg_end = min(t_next, float(nb[0])) if len(nb) else t_next
                xn, F, Q = predict_cv(kf.x, seg_end - t_cur, noise)
            kf.propagate(xn, F, Q)
            F_tot = F @ F_tot
            t_cur = seg_end if t_next - seg_end > _T_EPS else t_next
        here = []
        while j < len(keep) and step_of[j] == k:
            here.append(keep[j])
            j += 1
        tdoa = [m for m in here if isinstance(m.model, TDoA)]
        if layout.clock and clock_model == "white" and tdoa:
            # a clock offset independent from epoch to epoch: re-draw the state, centred on the
            # median of the pseudorange residuals (robust to a minority of NLOS links, so the
            # NIS order below starts with a LOS link, which then pins the clock for the gate)
            F = np.eye(n)
            F[CLOCK, CLOCK] = 0.0
            Q = np.zeros((n, n))
            Q[CLOCK, CLOCK] = clock_prior_std_m ** 2
            xn = kf.x.copy()
            xn[CLOCK] = float(np.median([m.z[0] - m.model.h(kf.x)[0] + kf.x[CLOCK]
                                         for m in tdoa]))
            kf.propagate(xn, F, Q)
            F_tot = F @ F_tot
        lost, disagree_since, F = _recover(kf, here, gate, t_next, t_prev_step, last_radio_ok,
                                           disagree_since)
        if F is not None:
            F_tot = F @ F_tot
            if not F[0, 0]:   # the position was re-initialised
                resets.append(t_next)
        hist["xp"][k], hist["Pp"][k], hist["F"][k] = kf.x, kf.P, F_tot
        hist["vo"][k] = used_vo
        if order == "nis" and len(here) > 1:
            here = [here[i] for i in np.argsort([kf.innovation(m.model, m.z)[2] / m.model.dim
                                                 for m in here], kind="stable")]
        for m in here:
            rec = kf.update(t_next, m.model, m.z, force=False)
            if lost and m.model.kind in RADIO_KINDS and m.track:
                rec = GateRecord(**{**rec.as_dict(), "forced": True})
            gates.append(rec)
            # in track: accepted inside the gate (a short range taken beyond it says the opposite)
            if rec.accepted and rec.nis <= rec.threshold and m.model.kind in RADIO_KINDS \
                    and m.track:
                last_radio_ok = t_next
        t_prev_step = t_next
        hist["x"][k], hist["P"][k] = kf.x, kf.P
    return FilterResult(layout, steps, hist["x"], hist["P"], hist["xp"], hist["Pp"], hist["F"],
                        hist["vo"], gates, resets)
