"""Measurement models: each a pure pair ``h(x)``, ``H(x)`` with its noise ``R`` and residual.

A model is built per measurement (it carries the base station's geometry and the measurement's
covariance), and passed to the filter's update, filterpy style. Conventions:

- angles follow Sionna: zenith ``theta = atan2(hypot(d_x, d_y), d_z)`` from local +z, azimuth
  ``phi = atan2(d_y, d_x)`` from local +x, of a direction ``d`` in the measuring array's frame;
- a base station's ``R_world_array`` (3, 3) has the array's local axes as columns, so a world
  direction ``d`` is ``R_world_array.T @ d`` there;
- AoA is measured at the base station (direction BS -> UE), AoD at the UE in its body frame
  (direction UE -> BS, as Sionna's receive angles of the reciprocal downlink);
- ranges are in metres (``c * toa``); the clock bias state is a range too.

Every residual wraps azimuth differences to ``[-pi, pi)``. Jacobians are with respect to the whole
state (:mod:`fusion.state`), zero where a state does not enter.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import UnknownMeasurementError
from .state import CLOCK, POS, SCALE, VEL, YAW, YAW_RATE, check_covariance, drot_z, rot_z, wrap_angle


def angles_of(d: np.ndarray) -> np.ndarray:
    """Return ``(theta, phi)`` [rad] (2,) of a direction ``d`` (3,) in its own frame."""
    return np.array([np.arctan2(np.hypot(d[0], d[1]), d[2]), np.arctan2(d[1], d[0])])


def angles_jacobian(d: np.ndarray) -> np.ndarray:
    """Return ``d (theta, phi) / d d`` (2, 3) [rad/m]; singular on the local z axis."""
    x, y, z = d
    q2 = x * x + y * y
    q = np.sqrt(q2)
    r2 = q2 + z * z
    return np.array([[x * z / (q * r2), y * z / (q * r2), -q / r2],
                     [-y / q2, x / q2, 0.0]])


class MeasurementModel:
    """Base: ``kind``, ``dim``, noise ``R (dim, dim)``, ``h(x) (dim,)``, ``H(x) (dim, n)``.

    ``source`` names where the measurement came from (a base-station index or name) for the gate
    log. ``angle_rows`` lists the rows whose residual is wrapped.
    """

    kind = "base"
    angle_rows: tuple[int, ...] = ()

    def __init__(self, R, *, source: Any = None):
        self.R = check_covariance(R, f"{self.kind} measurement (source {source})", dim=self.dim)
        self.source = source

    dim = 0

    def h(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def H(self, x: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def residual(self, z: np.ndarray, hx: np.ndarray) -> np.ndarray:
        """Return ``z - h(x)`` with the rows in ``angle_rows`` wrapped to ``[-pi, pi)``."""
        y = np.asarray(z, dtype=float).reshape(-1) - np.asarray(hx, dtype=float).reshape(-1)
        for i in self.angle_rows:
            y[i] = wrap_angle(y[i])
        return y


class ToA(MeasurementModel):
    """Range to a base station, ``||p - s||`` [m] (synchronised clocks). ``std_m`` [m];
    ``bias_index``: where the base station's range bias sits in the state
    (:meth:`fusion.state.StateLayout.toa_bias_index`), added to the range (None: none)."""

    kind = "toa"
    dim = 1

    def __init__(self, bs_pos_m, std_m: float, *, source=None, bias_index: int | None = None):
        self.s = np.asarray(bs_pos_m, dtype=float)
        self.bias_index = bias_index
        super().__init__(np.array([[float(std_m) ** 2]]), source=source)

    def h(self, x):
        r = np.linalg.norm(x[POS] - self.s)
        return np.array([r + (x[self.bias_index] if self.bias_index is not None else 0.0)])

    def H(self, x):
        J = np.zeros((1, len(x)))
        d = x[POS] - self.s
        J[0, POS] = d / np.linalg.norm(d)
        if self.bias_index is not None:
            J[0, self.bias_index] = 1.0
        return J


class TDoA(ToA):
    """Pseudorange ``||p - s|| + clock`` [m] with the shared clock-bias state (TDoA by
    estimating the bias jointly, which equals differencing against a reference)."""

    kind = "tdoa"

    def h(self, x):
        if len(x) <= CLOCK:
            raise UnknownMeasurementError("tdoa: the state has no clock-bias entry",
                                          "build the filter with StateLayout(clock=True)")
        return super().h(x) + x[CLOCK]

    def H(self, x):
        J = super().H(x)
        J[0, CLOCK] = 1.0
        return J


class AoA(MeasurementModel):
    """Zenith and azimuth [rad] of the UE seen from a base-station array ``(s, R_world_array)``.
    ``cov_rad2`` (2, 2) over ``(theta, phi)``; ``bias_index``: where the array's AoA bias pair
    sits in the state (:meth:`fusion.state.StateLayout.aoa_bias_index`), added to the angles
    (None: no bias state). ``front_side``: the array is planar and reports a back-side arrival
    as its front-side mirror (local ``d_x -> |d_x|``, ``phi -> pi - phi``), so ``h`` predicts
    the mirror too."""

    kind = "aoa"
    dim = 2
    angle_rows = (1,)

    def __init__(self, bs_pos_m, R_world_array, cov_rad2, *, source=None,
                 bias_index: int | None = None, front_side: bool = False):
        self.s = np.asarray(bs_pos_m, dtype=float)
        self.Rwa = np.asarray(R_world_array, dtype=float)
        self.bias_index = bias_index
        self.front_side = bool(front_side)
        super().__init__(cov_rad2, source=source)

    def _local(self, x):
        """The UE's direction in the array frame, mirrored to the front where reported so,
        and the mirror ``F`` (3, 3) applied."""
        d = self.Rwa.T @ (x[POS] - self.s)
        F = np.diag([-1.0, 1.0, 1.0]) if self.front_side and d[0] < 0 else np.eye(3)
        return F @ d, F

    def h(self, x):
        a = angles_of(self._local(x)[0])
        if self.bias_index is not None:
            a = a + x[self.bias_index:self.bias_index + 2]
        return a

    def H(self, x):
        J = np.zeros((2, len(x)))
        d, F = self._local(x)
        J[:, POS] = angles_jacobian(d) @ F @ self.Rwa.T
        if self.bias_index is not None:
            J[:, self.bias_index:self.bias_index + 2] = np.eye(2)
        return J


class AoD(MeasurementModel):
    """Zenith and azimuth [rad] of the base station ``s`` seen from the UE, in the body frame
    (level body at the state's yaw). ``cov_rad2`` (2, 2) over ``(theta, phi)``.
    ``front_side``: the UE's planar array reports a back-side arrival as its front mirror."""

    kind = "aod"
    dim = 2
    angle_rows = (1,)

    def __init__(self, bs_pos_m, cov_rad2, *, source=None, front_side: bool = False):
        self.s = np.asarray(bs_pos_m, dtype=float)
        self.front_side = bool(front_side)
        super().__init__(cov_rad2, source=source)

    def _mirror(self, d):
        return np.diag([-1.0, 1.0, 1.0]) if self.front_side and d[0] < 0 else np.eye(3)

    def h(self, x):
        d = rot_z(x[YAW]).T @ (self.s - x[POS])
        return angles_of(self._mirror(d) @ d)

    def H(self, x):
        Rt = rot_z(x[YAW]).T
        w = self.s - x[POS]
        F = self._mirror(Rt @ w)
        Ja = angles_jacobian(F @ Rt @ w) @ F
        J = np.zeros((2, len(x)))
        J[:, POS] = -Ja @ Rt
        J[:, YAW] = Ja @ (drot_z(x[YAW]).T @ w)
        return J


class PositionFix(MeasurementModel):
    """A position fix (loose coupling): ``p[dims]`` [m] with covariance ``cov_m2`` over ``dims``
    (``(0, 1)`` when the fix's height was taken as known); ``num_sources`` base stations made it."""

    kind = "position"

    def __init__(self, cov_m2, *, dims=(0, 1, 2), source=None, num_sources: int = 1):
        self.dims = tuple(int(d) for d in dims)
        self.dim = len(self.dims)
        self.num_sources = int(num_sources)
        """How many independent sources (base stations) the fix rests on."""
        super().__init__(cov_m2, source=source)

    def h(self, x):
        return x[POS][list(self.dims)].copy()

    def H(self, x):
        J = np.zeros((self.dim, len(x)))
        for r, d in enumerate(self.dims):
            J[r, d] = 1.0
        return J


class VOIncrement(MeasurementModel):
    """A VO step used as a measurement (instead of as the prediction's input): the body-frame
    translation in VO units and the heading change over ``dt_s``, predicted from the state's
    velocity and turn rate, ``[rot_z(yaw).T v dt / scale, yaw_rate dt]``. ``cov`` (4, 4)."""

    kind = "vo"
    dim = 4
    angle_rows = (3,)

    def __init__(self, dt_s: float, cov, *, source=None):
        self.dt = float(dt_s)
        super().__init__(cov, source=source)

    def h(self, x):
        t = rot_z(x[YAW]).T @ x[VEL] * self.dt / x[SCALE]
        return np.concatenate([t, [x[YAW_RATE] * self.dt]])

    def H(self, x):
        Rt = rot_z(x[YAW]).T
        s, dt, v = x[SCALE], self.dt, x[VEL]
        J = np.zeros((4, len(x)))
        J[:3, VEL] = Rt * dt / s
        J[:3, YAW] = drot_z(x[YAW]).T @ v * dt / s
        J[:3, SCALE] = -Rt @ v * dt / s ** 2
        J[3, YAW_RATE] = dt
        return J


class Doppler(MeasurementModel):
    """Doppler shift [Hz] of a static base station's carrier at the moving UE:
    ``ν = u·k / λ + cfo``, ``k = (s − p)/‖s − p‖`` the direction from the UE to the base station
    (moving towards it: positive), ``λ`` the carrier wavelength [m]; ``cfo_index``: where the
    UE's carrier-frequency-offset state [Hz] sits (None: a locked oscillator). ``std_hz`` [Hz].

    ``u`` is the UE's instantaneous velocity. The state's ``v`` is that of the last VO step, the
    chord of the step's arc (:func:`fusion.motion.predict_vo`); at the step's end the motion has
    turned by ``yaw_rate · lag_s`` from it, ``lag_s`` half the step (0 without VO), so
    ``u = R_z(yaw_rate · lag_s) v``: else a turn is a Doppler error of ``|v|·yaw_rate·lag_s/λ``
    (60 Hz at 10 m/s in an 8 m bend at 10 Hz VO, 28 GHz), far beyond the measurement's std.
    """

    kind = "doppler"
    dim = 1

    def __init__(self, bs_pos_m, wavelength_m: float, std_hz: float, *, source=None,
                 cfo_index: int | None = None, lag_s: float = 0.0):
        self.s = np.asarray(bs_pos_m, dtype=float)
        self.lam = float(wavelength_m)
        self.cfo_index = cfo_index
        self.lag = float(lag_s)
        super().__init__(np.array([[float(std_hz) ** 2]]), source=source)

    def h(self, x):
        d = self.s - x[POS]
        k = d / np.linalg.norm(d)
        u = rot_z(x[YAW_RATE] * self.lag) @ x[VEL]
        return np.array([u @ k / self.lam
                         + (x[self.cfo_index] if self.cfo_index is not None else 0.0)])

    def H(self, x):
        J = np.zeros((1, len(x)))
        d = self.s - x[POS]
        r = np.linalg.norm(d)
        k = d / r
        Rz = rot_z(x[YAW_RATE] * self.lag)
        u = Rz @ x[VEL]
        J[0, VEL] = Rz.T @ k / self.lam
        J[0, YAW_RATE] = k @ (drot_z(x[YAW_RATE] * self.lag) @ x[VEL]) * self.lag / self.lam
        # dk/dp = -(I - k k^T) / r
        J[0, POS] = -(u - k * (k @ u)) / (r * self.lam)
        if self.cfo_index is not None:
            J[0, self.cfo_index] = 1.0
        return J


MODELS = {m.kind: m for m in (ToA, TDoA, AoA, AoD, PositionFix, VOIncrement, Doppler)}


def make_model(kind: str, /, **kwargs) -> MeasurementModel:
    """Return the model of measurement type ``kind`` (one of :data:`MODELS`) built from ``kwargs``."""
    try:
        cls = MODELS[kind]
    except KeyError:
        raise UnknownMeasurementError(f"unknown measurement type {kind!r}",
                                      f"use one of {sorted(MODELS)}") from None
    return cls(**kwargs)
