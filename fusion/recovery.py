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

    @classmethod
    def start(cls, gate: GateConfig, t0_s: float) -> "TrackWatch":
        """Return the watch of a run starting (in track) at ``t0_s``."""
        return cls(gate, float(t0_s), float(t0_s))

    def check(self, kf: FusionEKF, here: Sequence[Measurement], t: float) -> Recovery:
        """Apply the lost-track recovery at step time ``t`` [s] to ``kf``, before the step's
        measurements ``here`` are gated; return what was done."""
        gate = self.gate
        n = len(kf.x)
        radio = [m for m in here if m.is_radio_track]
        if gate.recover_after_s is None or count_sources(radio) < gate.recover_min_sources:
            self.disagree_since_s = None
            return Recovery()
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
        since = self.disagree_since_s
        since = (t if since is None else since) if disagree else None
        if disagree and (t - since >= gate.recover_after_s or
                         t - self.last_ok_s > gate.recover_after_s):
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
            self.disagree_since_s = None
            return Recovery(True, F, True)
        self.disagree_since_s = since
        if snap is None and t - self.last_ok_s > gate.recover_after_s:
            # everything rejected for long and no trustworthy snapshot: widen P until the gate
            # reopens
            f = gate.recover_inflation ** min(t - self.t_prev_s, 1.0)
            kf.propagate(kf.x, np.eye(n), (f - 1.0) * kf.P)
            return Recovery(True, np.eye(n), False)
        return Recovery()

    def record(self, m: Measurement, rec: GateRecord, recovery: Recovery, t: float
               ) -> GateRecord:
        """Return the gate record of ``m`` at step ``t`` [s] (marked ``forced`` after a
        recovery action) and note whether it confirms the track: a radio measurement accepted
        inside the gate (a short range taken beyond it says the opposite)."""
        if recovery.forced and m.is_radio_track:
            rec = replace(rec, forced=True)
        if rec.accepted and rec.nis <= rec.threshold and m.is_radio_track:
            self.last_ok_s = t
        return rec

    def end_step(self, t: float) -> None:
        """Close step ``t`` [s]."""
        self.t_prev_s = t
