"""The filter state: where each quantity lives in the state vector.

``x = [p_x, p_y, p_z, yaw, v_x, v_y, v_z, yaw_rate, scale(, clock)]``

- ``p`` [m]: UE body origin in the world frame (ENU);
- ``yaw`` [rad]: heading of body +x about world +z (the body is taken as level: roll = pitch = 0,
  a car on a road; VO rotations are reduced to their heading change);
- ``v`` [m/s] and ``yaw_rate`` [rad/s]: world-frame velocity and turn rate, set by each VO step and
  carried by the constant-velocity fallback when VO drops out;
- ``scale`` [-]: monocular VO scale correction, metric translation = ``scale * VO translation``
  (so it converges to ``1 / lambda`` for a VO whose translations are ``lambda`` times too long);
- ``clock`` [m]: UE clock bias as a range ``c * b`` (only with TDoA), shared by all base stations;
- ``b_theta_j, b_phi_j`` [rad]: the AoA bias of base station ``j`` (zenith, azimuth; only where
  the measurements carry a persistent part, e.g. an array's calibration error, constant over a
  run): first-order Gauss-Markov states (:class:`fusion.motion.ProcessNoise`), after the clock;
- ``b_range_j`` [m]: the range bias of base station ``j`` (a synchronisation or timing-group
  offset constant over a run, ``c`` times it): random constants, after the AoA biases;
- ``cfo`` [Hz]: the UE's carrier frequency offset, common to the Doppler shifts of all base
  stations (only with Doppler measurements): a random walk, the last state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import NotPositiveDefiniteError

POS = slice(0, 3)
YAW = 3
VEL = slice(4, 7)
YAW_RATE = 7
SCALE = 8
CLOCK = 9
NAMES = ("p_x", "p_y", "p_z", "yaw", "v_x", "v_y", "v_z", "yaw_rate", "scale", "clock")


@dataclass(frozen=True)
class StateLayout:
    """Which optional states exist: the clock bias, AoA bias pairs for ``aoa_bias`` base
    stations, range biases for ``toa_bias`` base stations and the carrier frequency offset
    (in that order, after the nine kinematic states). ``dim`` is 9, plus 1 with the clock, plus 2
    per AoA-bias and 1 per range-bias base station, plus 1 with the CFO."""

    clock: bool = False
    aoa_bias: int = 0
    toa_bias: int = 0
    cfo: bool = False

    @property
    def dim(self) -> int:
        return 9 + int(self.clock) + 2 * int(self.aoa_bias) + int(self.toa_bias) + int(self.cfo)

    @property
    def names(self) -> tuple[str, ...]:
        aoa = tuple(f"b_{a}_{j}" for j in range(self.aoa_bias) for a in ("theta", "phi"))
        toa = tuple(f"b_range_{j}" for j in range(self.toa_bias))
        return NAMES[:9 + int(self.clock)] + aoa + toa + (("cfo",) if self.cfo else ())

    @property
    def cfo_index(self) -> int:
        """Return the index of the carrier-frequency-offset state [Hz] (the last one)."""
        if not self.cfo:
            raise IndexError("no carrier-frequency-offset state (StateLayout(cfo=True))")
        return self.dim - 1

    def aoa_bias_index(self, j: int) -> int:
        """Return the index of base station ``j``'s zenith bias (its azimuth bias follows)."""
        if not 0 <= j < self.aoa_bias:
            raise IndexError(f"no AoA-bias states for base station {j} ({self.aoa_bias} kept)")
        return 9 + int(self.clock) + 2 * j

    def toa_bias_index(self, j: int) -> int:
        """Return the index of base station ``j``'s range bias [m]."""
        if not 0 <= j < self.toa_bias:
            raise IndexError(f"no range-bias state for base station {j} ({self.toa_bias} kept)")
        return 9 + int(self.clock) + 2 * int(self.aoa_bias) + j


def wrap_angle(a):
    """Return angles ``a`` [rad] wrapped to ``[-pi, pi)``, same shape."""
    return np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi


def state_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return ``a - b`` for state vectors ``(..., n)`` with the yaw difference wrapped."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[..., YAW] = wrap_angle(d[..., YAW])
    return d


def rot_z(yaw: float) -> np.ndarray:
    """Return the 3x3 rotation about +z by ``yaw`` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def drot_z(yaw: float) -> np.ndarray:
    """Return ``d rot_z(yaw) / d yaw`` (3, 3)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def check_covariance(C, name: str, *, dim: int | None = None, allow_psd: bool = False
                     ) -> np.ndarray:
    """Return ``C`` as a float array after checking it is a symmetric positive definite matrix.

    Raises :class:`NotPositiveDefiniteError` naming ``name`` when it holds nan/inf, is not
    square (or not ``dim`` x ``dim``), is not symmetric to 1e-9 relative, or has a
    non-positive eigenvalue (a negative one with ``allow_psd``).
    """
    C = np.atleast_2d(np.asarray(C, dtype=float))
    if C.ndim != 2 or C.shape[0] != C.shape[1] or (dim is not None and C.shape[0] != dim):
        want = f"({dim}, {dim})" if dim is not None else "square"
        raise NotPositiveDefiniteError(f"{name}: covariance of shape {C.shape}, want {want}",
                                       "pass a square covariance matrix of the measurement's size")
    if not np.isfinite(C).all():
        raise NotPositiveDefiniteError(f"{name}: covariance holds nan or inf",
                                       "give finite variances (drop the measurement instead)")
    scale = max(float(np.abs(C).max()), 1e-300)
    if np.abs(C - C.T).max() > 1e-9 * scale:
        raise NotPositiveDefiniteError(f"{name}: covariance is not symmetric",
                                       "symmetrise it, e.g. (C + C.T) / 2")
    ev = np.linalg.eigvalsh(C)
    if ev.min() < 0 if allow_psd else ev.min() <= 0:
        raise NotPositiveDefiniteError(
            f"{name}: covariance is not positive {'semi-' if allow_psd else ''}definite "
            f"(smallest eigenvalue {ev.min():.3g})",
            "give positive variances and correlations inside (-1, 1)")
    return 0.5 * (C + C.T)
