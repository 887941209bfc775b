"""Lost-track recovery: snapshot fixes, re-initialisation and covariance inflation.

A filter that lost track (VO drift through an NLOS-only stretch, a wrong start) rejects the
truth forever once its covariance is confident. :class:`TrackWatch` follows, step by step, when
the radio measurements were last accepted inside the gate and whether consistent snapshot fixes
(:func:`snapshot_fix`, one epoch alone) disagree with the prediction; with
:attr:`~fusion.gating.GateConfig.recover_after_s` set it re-initialises the position from the
snapshot, or, without a trustworthy snapshot, inflates the covariance until the gate reopens.
The rules are those documented on :class:`~fusion.gating.GateConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from .gating import GateConfig, GateRecord, chi2_quantile
from .state import POS, YAW, YAW_RATE
from .timeline import RADIO_KINDS, Measurement
from .update import FusionEKF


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


@dataclass(frozen=True)
class Anchor:
    """A position fix that vouches for itself: ``p_m (3,)`` [m] with covariance ``C_m2 (3, 3)``
    at ``t_s`` [s], e.g. a radio-only fix that passed a RAIM test and has a protection level.
    Anchors are not updates: :class:`TrackWatch` uses them only to notice that the state is
    wrong and to re-initialise it. Coordinates with zero variance (a known height) are left out
    of the test and of the reset."""

    t_s: float
    p_m: np.ndarray
    C_m2: np.ndarray
    hpl_m: float | None = None
    """Horizontal protection level [m]: the fix's horizontal error is below it but for the
    integrity risk. With it, the anchor's noise covariance alone is not trusted (an undetected
    small fault hides inside the protection level): see :func:`anchor_disagrees`."""

    @property
    def dims(self) -> np.ndarray:
        return np.flatnonzero(np.diag(self.C_m2) > 0)

    def reset_covariance(self) -> np.ndarray:
        """The position covariance a reset at this anchor gets: its own, widened horizontally
        to a third of its protection level (an error inside it is all the anchor vouches for)."""
        C = np.asarray(self.C_m2, float).copy()
        if self.hpl_m is not None and np.isfinite(self.hpl_m):
            C[:2, :2] += np.eye(2) * (self.hpl_m / 3.0) ** 2
        return C


def anchor_disagrees(x: np.ndarray, P: np.ndarray, a: Anchor, probability: float) -> bool:
    """Whether anchor ``a`` and the state ``(x, P)`` disagree.

    With a protection level: the state's horizontal position lies farther from the anchor than
    the protection level plus the state's own ``probability`` ellipse radius (so the truth
    cannot lie within both). Without: a chi-square test at ``probability`` on their position
    difference over the anchor's dims, with both covariances."""
    d = a.dims
    if d.size == 0:
        return False
    if a.hpl_m is not None and np.isfinite(a.hpl_m):
        h = d[d < 2]
        if h.size < 2:
            return False
        r = np.linalg.norm(a.p_m[:2] - x[POS][:2])
        own = np.sqrt(chi2_quantile(probability, 2) * np.linalg.eigvalsh(P[:2, :2]).max())
        return bool(r > a.hpl_m + own)
    r = a.p_m[d] - x[POS][d]
    S = P[np.ix_(d, d)] + a.C_m2[np.ix_(d, d)]
    return float(r @ np.linalg.solve(S, r)) > chi2_quantile(probability, int(d.size))


@dataclass(frozen=True)
class Recovery:
    """What :meth:`TrackWatch.check` did at a step.

    ``forced``: the step's radio records are gated after a recovery action (they carry
    ``forced=True``); ``F (n, n)``: the Jacobian of the action's prediction (None: no action);
    ``reinitialised``: the position was re-initialised from a snapshot fix (else, with ``F``,
    the covariance was inflated).
    """

    forced: bool = False
    F: np.ndarray | None = None
    reinitialised: bool = False


@dataclass
class TrackWatch:
    """Lost-track bookkeeping of one filter run, started at ``t0_s`` [s].

    ``last_ok_s`` [s]: the last step with a radio measurement accepted inside the gate;
    ``t_prev_s`` [s]: the previous step; ``disagree_since_s`` [s]: the start of the current
    disagreement between snapshot fixes and the prediction (None: none).
    """

    gate: GateConfig
    last_ok_s: float
    t_prev_s: float
    disagree_since_s: float | None = None
    last_short_s: float = -np.inf

    @classmethod
    def start(cls, gate: GateConfig, t0_s: float) -> "TrackWatch":
        """Return the watch of a run starting (in track) at ``t0_s``."""
        return cls(gate, float(t0_s), float(t0_s))

    def check(self, kf: FusionEKF, here: Sequence[Measurement], t: float,
              anchor: Anchor | None = None, use_anchors: bool = False) -> Recovery:
        """Apply the lost-track recovery at step time ``t`` [s] to ``kf``, before the step's
        measurements ``here`` are gated; return what was done.

        With ``use_anchors`` (the run has an anchor stream) the evidence that the state is
        wrong is an :class:`Anchor` of this step (``anchor``, None at steps without one) that
        disagrees with the prediction, and the reset goes to the anchor; otherwise it is a
        consistent snapshot fix of the step's radio measurements (:func:`snapshot_fix`)."""
        gate = self.gate
        n = len(kf.x)
        radio = [m for m in here if m.is_radio_track]
        if gate.recover_after_s is None:
            self.disagree_since_s = None
            return Recovery()
        prob = gate.probability or 0.99
        if use_anchors:
            return self._check_anchor(kf, anchor, t, prob)
        if count_sources(radio) < gate.recover_min_sources:
            self.disagree_since_s = None
            return Recovery()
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
        since = self.disagree_since_s
        since = (t if since is None else since) if disagree else None
        if disagree and (t - since >= gate.recover_after_s or
                         t - self.last_ok_s > gate.recover_after_s):
            return self._reinitialise(kf, snap[0], snap[1])
        self.disagree_since_s = since
        if (snap is None and t - self.last_ok_s > gate.recover_after_s
                and t - self.last_short_s <= gate.recover_after_s):
            # everything rejected for long, no trustworthy snapshot, and ranges shorter than
            # predicted beyond the gate (which no NLOS path makes: the state is wrong): widen P
            # until the gate reopens. Ranges that are only too long say nothing against the
            # state (an NLOS-only stretch): then the prediction is kept as it is.
            f = gate.recover_inflation ** min(t - self.t_prev_s, 1.0)
            kf.propagate(kf.x, np.eye(n), (f - 1.0) * kf.P)
            return Recovery(True, np.eye(n), False)
        return Recovery()

    def _check_anchor(self, kf: FusionEKF, anchor: Anchor | None, t: float, prob: float
                      ) -> Recovery:
        """The anchor rule of :meth:`check`: re-initialise at the anchor once anchors have
        disagreed with the prediction for ``recover_after_s`` (a step without an anchor
        neither starts nor ends a disagreement)."""
        if anchor is None:
            return Recovery()
        if not anchor_disagrees(kf.x, kf.P, anchor, prob):
            self.disagree_since_s = None
            return Recovery()
        if self.disagree_since_s is None:
            self.disagree_since_s = t
        if t - self.disagree_since_s >= self.gate.recover_after_s:
            p = kf.x[POS].copy()
            C = kf.P[POS, POS].copy()
            d = anchor.dims
            p[d] = anchor.p_m[d]
            C[np.ix_(d, d)] = anchor.reset_covariance()[np.ix_(d, d)]
            keep = np.setdiff1d(np.arange(3), d)
            C[np.ix_(d, keep)] = C[np.ix_(keep, d)] = 0.0
            return self._reinitialise(kf, p, C)
        return Recovery()

    def _reinitialise(self, kf: FusionEKF, p: np.ndarray, C: np.ndarray) -> Recovery:
        """Re-initialise the kinematic states (a new track) at position ``p (3,)`` with
        covariance ``C (3, 3)``: a prediction whose F is zero on position, heading, velocity
        and turn rate, so neither the filter nor the smoother carries anything across the
        reset but the VO scale (and clock). Heading, velocity and turn rate keep their means
        and variances (decorrelated), the heading's widened to ``recover_yaw_std_rad``."""
        n = len(kf.x)
        kin = np.r_[0:YAW_RATE + 1]
        F = np.eye(n)
        F[kin, :] = 0.0
        Q = np.zeros((n, n))
        Q[POS, POS] = C
        rest = np.r_[YAW:YAW_RATE + 1]
        Q[np.ix_(rest, rest)] = kf.P[np.ix_(rest, rest)]
        Q[YAW, :] = Q[:, YAW] = 0.0
        Q[YAW, YAW] = max(self.gate.recover_yaw_std_rad ** 2, kf.P[YAW, YAW])
        xn = kf.x.copy()
        xn[POS] = p
        kf.propagate(xn, F, Q)
        self.disagree_since_s = None
        return Recovery(True, F, True)

    def record(self, m: Measurement, rec: GateRecord, recovery: Recovery, t: float
               ) -> GateRecord:
        """Return the gate record of ``m`` at step ``t`` [s] (marked ``forced`` after a
        recovery action) and note whether it confirms the track: a radio measurement accepted
        inside the gate (a short range taken beyond it says the opposite)."""
        if recovery.forced and m.is_radio_track:
            rec = replace(rec, forced=True)
        if rec.accepted and rec.nis <= rec.threshold and m.is_radio_track:
            self.last_ok_s = t
        if rec.accepted and rec.nis > rec.threshold and rec.kind == "toa" and m.is_radio_track:
            self.last_short_s = t        # a short range taken beyond the gate (one-sided rule)
        return rec

    def end_step(self, t: float) -> None:
        """Close step ``t`` [s]."""
        self.t_prev_s = t
