"""The VO gate: each VO step tested against the last accepted one before it drives the filter.

A VO fails in ways its covariance does not say: a heading jump at a bad feature match, a
lost-track step that reports no motion, a re-initialised map. :func:`gate_vo_steps` tests
every valid step ``k`` against the last accepted step ``r`` before it: a car's velocity and
turn rate change little over ``dt = t_mid(k) - t_mid(r)``, so with rates held

    z_k = [t_k, dyaw_k] ~ (T_k / T_r) [t_r, dyaw_r]

up to the two steps' own noise and a manoeuvre allowance, translation ``a dt T_k`` per axis
and heading change ``alpha dt T_k`` (``a``, ``alpha``: the gate's
``vo_manoeuvre_accel_mps2`` / ``vo_manoeuvre_yaw_accel_radps2``; bounded accelerations). The
test is chi-square(4) at ``vo_probability``; a step that fails it is rejected only if it also
disagrees with the next valid step (a failure is isolated; a change of motion carries on).
It reads nothing of the filter, so a rejection cannot cascade: the next step is compared with
the same good reference. A reference older
than ``max_reference_age_s`` (a VO outage) says nothing, and the step is taken as the new
reference. Drift passes (it changes little from step to step): the radio and the scale state
are there for it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .gating import GateConfig, GateRecord, chi2_quantile
from .motion import VOIncrements

MAX_REFERENCE_AGE_S = 2.0
LONG_STEP_FACTOR = 1.5
UNINFORMATIVE_FRACTION = 0.5
UNINFORMATIVE_MIN_M = 0.05


def _step_vector(vo: VOIncrements, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``z (4,)`` = [t, dyaw] of step ``k`` and its covariance ``(4, 4)``."""
    C = vo.cov[k]
    J = vo.dyaw_jac[k]
    R = np.zeros((4, 4))
    R[:3, :3] = C[:3, :3]
    R[:3, 3] = R[3, :3] = C[:3, 3:] @ J
    R[3, 3] = J @ C[3:, 3:] @ J
    return np.concatenate([vo.T_rel[k][:3, 3], [vo.dyaw_rad[k]]]), R


def _pair_nis(vo: VOIncrements, k: int, r: int, gate: GateConfig) -> float:
    """NIS of step ``k`` against step ``r`` with rates held (module docstring)."""
    Tk, Tr = vo.t_s[k + 1] - vo.t_s[k], vo.t_s[r + 1] - vo.t_s[r]
    z, R = _step_vector(vo, k)
    zr, Rr = _step_vector(vo, r)
    f = Tk / Tr
    dt = abs(0.5 * (vo.t_s[k] + vo.t_s[k + 1]) - 0.5 * (vo.t_s[r] + vo.t_s[r + 1]))
    M = np.diag([(gate.vo_manoeuvre_accel_mps2 * dt * Tk) ** 2] * 3
                + [(gate.vo_manoeuvre_yaw_accel_radps2 * dt * Tk) ** 2])
    d = z - f * zr
    d[3] = (d[3] + np.pi) % (2 * np.pi) - np.pi
    return float(d @ np.linalg.solve(R + f * f * Rr + M, d))


def gate_vo_steps(vo: VOIncrements, gate: GateConfig,
                  max_reference_age_s: float = MAX_REFERENCE_AGE_S) -> list[GateRecord]:
    """Return the gate decision of every valid VO step (kind ``vo``, source ``"vo"``,
    ``measurement_id = ("vo", k)``, time = the step's start, NIS against the last accepted
    step), in step order.

    A step is rejected only when it disagrees both with the last accepted step and with the
    next valid one: a failure is an isolated step, whereas a change of motion (braking, the
    start of a turn) carries on into the next step. So the gate looks one frame ahead (a
    real-time system delays VO by one frame for it).
    """
    out: list[GateRecord] = []
    thr = chi2_quantile(gate.vo_probability, 4) if gate.vo_probability is not None else np.inf
    ref = None
    valid = np.flatnonzero(vo.valid)
    mid = 0.5 * (vo.t_s[:-1] + vo.t_s[1:])
    for i, k in enumerate(valid):
        nxt = valid[i + 1] if i + 1 < len(valid) else None
        if ref is None or mid[k] - mid[ref] > max_reference_age_s or not np.isfinite(thr):
            nis, ok = 0.0, True
        else:
            nis = _pair_nis(vo, k, ref, gate)
            ok = bool(np.isfinite(nis) and nis <= thr)
            if not ok and nxt is not None and mid[nxt] - mid[k] <= max_reference_age_s:
                ok = _pair_nis(vo, k, nxt, gate) <= thr
        if ok:
            ref = k
        out.append(GateRecord(float(vo.t_s[k]), "vo", "vo", nis, 4, thr, ok, 1.0, False,
                              ("vo", int(k))))
    return out


def without_rejected(vo: VOIncrements, records: list[GateRecord], gate: GateConfig,
                     long_step_factor: float = LONG_STEP_FACTOR) -> VOIncrements:
    """Return ``vo`` as the filter takes it.

    * A step the gate rejected is **replaced** by its reference (the last accepted step before
      it) with rates held, ``T_k / T_r`` times its translation and rotation vector, and a
      covariance that covers both hypotheses the gate could not tell apart from VO alone: the
      reference's own covariance scaled, the manoeuvre allowance over the time between them,
      and the outer product of the difference between the rejected step and its replacement
      (a sharp real turn looks like a rotation glitch to a test on increments; the radio
      decides later which it was, and the covariance must leave it room to). Without a
      reference (the first steps) a rejected step is marked invalid (the filter's
      constant-velocity model runs over it).
    * A step whose own translation std exceeds ``UNINFORMATIVE_FRACTION`` of its motion (and
      ``UNINFORMATIVE_MIN_M``) is marked invalid: it measures no motion, the constant-velocity
      model says more (and a smoother would pile later corrections on it).
    * The covariance of every step longer than ``long_step_factor`` times the median step
      (frames dropped between its ends) is widened by what bounded accelerations could do
      unseen over it: translation std ``a T^2 / 2`` per axis, rotation ``alpha T^2 / 2`` (``a``,
      ``alpha`` the gate's manoeuvre allowances). A VO that lost track over a gap reports the
      motion it saw, often none.
    """
    valid = vo.valid.copy()
    T_rel = vo.T_rel.copy()
    cov = vo.cov.copy()
    T = np.diff(vo.t_s)
    ref = None
    for r in records:
        k = r.measurement_id[1]
        if r.accepted:
            ref = k
            continue
        if ref is None:
            valid[k] = False
            continue
        f = T[k] / T[ref]
        rv_ref = Rotation.from_matrix(vo.T_rel[ref, :3, :3]).as_rotvec()
        rv_k = Rotation.from_matrix(vo.T_rel[k, :3, :3]).as_rotvec()
        T_new = np.eye(4)
        T_new[:3, :3] = Rotation.from_rotvec(f * rv_ref).as_matrix()
        T_new[:3, 3] = f * vo.T_rel[ref, :3, 3]
        d = np.concatenate([vo.T_rel[k, :3, 3] - T_new[:3, 3], rv_k - f * rv_ref])
        dt = 0.5 * (vo.t_s[k] + vo.t_s[k + 1]) - 0.5 * (vo.t_s[ref] + vo.t_s[ref + 1])
        M = np.diag([(gate.vo_manoeuvre_accel_mps2 * dt * T[k]) ** 2] * 3
                    + [(gate.vo_manoeuvre_yaw_accel_radps2 * dt * T[k]) ** 2] * 3)
        T_rel[k] = T_new
        cov[k] = f * f * vo.cov[ref] + M + np.outer(d, d)
    std = np.sqrt(np.linalg.eigvalsh(vo.cov[:, :3, :3])[:, -1])
    step = np.linalg.norm(vo.T_rel[:, :3, 3], axis=1)
    valid &= ~((std > UNINFORMATIVE_FRACTION * step) & (std > UNINFORMATIVE_MIN_M))
    for k in np.flatnonzero(T > long_step_factor * np.median(T)):
        cov[k, :3, :3] += np.eye(3) * (gate.vo_manoeuvre_accel_mps2 * T[k] ** 2 / 2) ** 2
        cov[k, 3:, 3:] += np.eye(3) * (gate.vo_manoeuvre_yaw_accel_radps2 * T[k] ** 2 / 2) ** 2
    return VOIncrements(vo.t_s, T_rel, cov, valid)
