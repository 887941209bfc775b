"""The filter's state and its measurement update: chi-square gate, Huber weight, Joseph form.

:class:`FusionEKF` wraps filterpy's ``ExtendedKalmanFilter``. The prediction is nonlinear
(:mod:`fusion.motion`), so it is set here on the filter's ``x`` and ``P``
(:meth:`FusionEKF.propagate`); the update is filterpy's ``ExtendedKalmanFilter.update`` with
the measurement model passed per call (its ``h``, ``H``, ``R`` and angle-wrapping residual) and
its Joseph-form covariance update ``P = (I - K H) P (I - K H)^T + K R K^T``, which stays
symmetric positive definite even when ``K`` is not the optimal gain for the true noise: that is
the case whenever a Huber weight inflates ``R``.

Before the update each measurement goes through :func:`gate_measurement`: its NIS against the
:class:`~fusion.gating.GateConfig` threshold, a Huber weight for the accepted ones, and the
one-sided rule for ranges shorter than predicted.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .gating import GateConfig, GateRecord
from .models import MeasurementModel
from .motion import ProcessNoise
from .state import YAW, StateLayout, check_covariance, wrap_angle


def gate_measurement(gate: GateConfig, kind: str, y: np.ndarray, nis: float, dof: int, *,
                     force: bool = False) -> tuple[bool, float, float]:
    """Return ``(accepted, weight, threshold)`` for a measurement of ``kind`` with innovation
    ``y (dof,)`` and NIS ``nis``.

    Accepted inside the gate (NIS at most the threshold), or when ``force``, or for a range
    (``toa``) shorter than predicted under ``gate.one_sided_ranges``, never with a non-finite
    NIS. The weight in ``(0, 1]`` divides ``R``: the Huber weight (1 when ``force``), and for a
    short range beyond the gate at most ``threshold / nis`` (a partial step that puts its NIS
    on the gate, so one large innovation cannot drag the correlated states).
    """
    thr = gate.threshold(dof)
    short = gate.one_sided_ranges and kind == "toa" and y[0] < 0 and nis > thr
    ok = bool(force or nis <= thr or short) and np.isfinite(nis)
    w = gate.weight(nis, dof) if ok and not force else 1.0
    if short:
        w = min(w, thr / nis)
    return ok, w, thr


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
        """The state mean ``(n,)``."""
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        """The state covariance ``(n, n)``."""
        return self.kf.P

    def propagate(self, xn: np.ndarray, F: np.ndarray, Q: np.ndarray) -> None:
        """Set the state to a prediction ``xn (n,)`` with ``P = F P F^T + Q`` (``(n, n)``)."""
        xn = xn.copy()
        xn[YAW] = wrap_angle(xn[YAW])
        P = F @ self.kf.P @ F.T + Q
        self.kf.x = xn.reshape(-1, 1)
        self.kf.P = 0.5 * (P + P.T)
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def innovation(self, model: MeasurementModel, z: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        """Return the innovation ``y (m,)``, its covariance ``S (m, m)`` and the NIS
        ``y^T S^-1 y`` of ``z (m,)``."""
        x = self.x
        H = model.H(x)
        y = model.residual(z, model.h(x))
        S = H @ self.kf.P @ H.T + model.R
        return y, S, float(y @ np.linalg.solve(S, y))

    def update(self, t_s: float, model: MeasurementModel, z, *, force: bool = False,
               veto: bool = False, accept: bool = False, measurement_id: Any = None,
               extra_R: np.ndarray | None = None) -> GateRecord:
        """Gate, weight and (if accepted) apply measurement ``z`` of ``model``; return the record.

        ``force`` skips the gate and the Huber weight; ``veto`` rejects the measurement whatever
        its NIS (its link failed the gate on another observable); ``accept`` takes it whatever
        its NIS (its link passed the NLOS test), with its Huber weight; ``extra_R`` is added to
        the noise it is applied with (the NLOS part of a link's noise, see
        :func:`fusion.ekf.link_nlos_posterior`); ``measurement_id`` is copied into the record.
        """
        z = np.asarray(z, dtype=float).reshape(-1)
        y, S, nis = self.innovation(model, z)
        dof = model.dim
        ok, w, thr = gate_measurement(self.gate, model.kind, y, nis, dof, force=force)
        if accept and not veto and np.isfinite(nis):
            ok, w = True, self.gate.weight(nis, dof)
        ok = ok and not veto
        if ok:
            self.kf.update(z.reshape(-1, 1), lambda x: model.H(x[:, 0]),
                           lambda x: model.h(x[:, 0]).reshape(-1, 1),
                           R=model.R / w + (0.0 if extra_R is None else extra_R),
                           residual=lambda a, b: model.residual(a, b).reshape(-1, 1))
            self.kf.x[YAW, 0] = wrap_angle(self.kf.x[YAW, 0])
            self.kf.P = 0.5 * (self.kf.P + self.kf.P.T)
        return GateRecord(float(t_s), model.source, model.kind, nis, dof, thr, ok, w, force,
                          measurement_id)
