"""Geometric measurement models: pure pairs ``h(x)``, ``H(x)`` for ToA ranges and angles of arrival.

Conventions (those of :mod:`isac_sim.radio.measurements` and Sionna):

- a base station ``b`` has its array centre at ``s_b`` (3,) and a rotation ``R_b`` (3, 3) whose
  columns are the array's local x (boresight), y, z axes in world coordinates, so a world
  direction ``d`` is ``d_loc = R_b.T @ d`` in the array frame;
- zenith ``theta = atan2(hypot(d_x, d_y), d_z)`` from local +z, azimuth
  ``phi = atan2(d_y, d_x)`` from local +x, both of the local direction from the array to the UE;
- a UE clock bias ``b`` [s] enters every ToA range as ``rho = ||p - s|| + c * b``.

Every function broadcasts over leading batch dimensions, e.g. ``p (E, 1, 3)`` against
``s (B, 3)`` and ``R (B, 3, 3)`` gives ``(E, B)`` measurements and ``(E, B, 2, 3)`` Jacobians.
Jacobians are taken with respect to the UE position ``p`` in world coordinates [m].
"""

from __future__ import annotations

import numpy as np

from .measurements import SPEED_OF_LIGHT


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Return angles ``a`` [rad] wrapped to ``(-pi, pi]``, same shape."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi      # in [-pi, pi)
    return np.where(w == -np.pi, np.pi, w)


def unit_vector(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Return unit directions ``(*, 3)`` for zenith ``theta`` and azimuth ``phi`` [rad] ``(*)``."""
    theta = np.asarray(theta, dtype=float)
    phi = np.asarray(phi, dtype=float)
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)


def to_local(d: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Return world vectors ``d (*, 3)`` in the array frame ``R (*, 3, 3)``: ``R.T @ d`` (*, 3)."""
    d = np.asarray(d, dtype=float)
    R = np.asarray(R, dtype=float)
    return (np.swapaxes(R, -1, -2) @ d[..., None])[..., 0]


def range_m(p: np.ndarray, s: np.ndarray, *, clock_bias_s: np.ndarray | float = 0.0
            ) -> np.ndarray:
    """Return ToA ranges ``||p - s|| + c * clock_bias_s`` [m], shape ``broadcast(p, s)[:-1]``.

    ``p (*, 3)`` UE positions [m], ``s (*, 3)`` array centres [m], ``clock_bias_s (*)`` [s].
    """
    d = np.asarray(p, dtype=float) - np.asarray(s, dtype=float)
    return np.linalg.norm(d, axis=-1) + SPEED_OF_LIGHT * np.asarray(clock_bias_s, dtype=float)


def range_jacobian(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Return ``d range / d p`` ``(*, 3)`` [m/m]: the unit vector from ``s`` to ``p``.

    The derivative with respect to the clock bias is the constant ``c`` [m/s] (or 1 when the
    bias is expressed as a range ``c * b`` [m], as the positioning does).
    """
    d = np.asarray(p, dtype=float) - np.asarray(s, dtype=float)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _front(d: np.ndarray, front_side) -> tuple[np.ndarray, np.ndarray]:
    """Local directions ``d (*, 3)`` with ``d_x`` mirrored to ``>= 0`` where ``front_side``
    (bool, broadcast over ``*``), and the sign ``(*,)`` applied to ``d_x``."""
    if front_side is None:
        return d, np.ones(d.shape[:-1])
    sign = np.where(np.asarray(front_side, dtype=bool) & (d[..., 0] < 0), -1.0, 1.0)
    out = d.copy()
    out[..., 0] = sign * d[..., 0]
    return out, sign


def aoa_local(p: np.ndarray, s: np.ndarray, R: np.ndarray, front_side=None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(theta, phi)`` [rad], each ``(*)``: the direction of ``p`` seen from ``(s, R)``.

    ``p (*, 3)``, ``s (*, 3)`` [m], ``R (*, 3, 3)`` R_world_array. ``theta`` in ``[0, pi]``,
    ``phi`` in ``(-pi, pi]``. ``front_side`` (bool, broadcast over ``*``): the array is a planar
    one that reports a back-side direction as its front-side mirror (``d_x -> |d_x|``,
    ``phi -> pi - phi``), as the signal chain and the geometric model's ``realistic`` receiver
    do (:attr:`~isac_sim.radio.measurements.RadioMeasurements.aoa_front_side`).
    """
    d = to_local(np.asarray(p, dtype=float) - np.asarray(s, dtype=float), R)
    d, _ = _front(d, front_side)
    theta = np.arctan2(np.hypot(d[..., 0], d[..., 1]), d[..., 2])
    phi = wrap_angle(np.arctan2(d[..., 1], d[..., 0]))   # atan2(-0., x < 0) is -pi
    return theta, phi


def aoa_jacobian(p: np.ndarray, s: np.ndarray, R: np.ndarray, front_side=None) -> np.ndarray:
    """Return ``d (theta, phi) / d p`` ``(*, 2, 3)`` [rad/m], row 0 theta, row 1 phi
    (``front_side`` as in :func:`aoa_local`: the mirrored direction's, its ``d_x`` column
    negated).

    In the array frame, with ``r = |d|`` and ``q = hypot(d_x, d_y)``:
    ``d theta / d d_loc = (d_x d_z, d_y d_z, -q^2) / (q r^2)`` and
    ``d phi / d d_loc = (-d_y, d_x, 0) / q^2``; since ``d_loc = R.T (p - s)`` the world
    Jacobian is ``J_loc @ R.T``. Singular on the local z axis (``q = 0``, the poles), where the
    azimuth is undefined; there the result is inf/NaN.
    """
    R = np.asarray(R, dtype=float)
    d = to_local(np.asarray(p, dtype=float) - np.asarray(s, dtype=float), R)
    d, sign = _front(d, front_side)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    q2 = x * x + y * y
    q = np.sqrt(q2)
    r2 = q2 + z * z
    with np.errstate(divide="ignore", invalid="ignore"):
        dtheta = np.stack([x * z / (q * r2), y * z / (q * r2), -q / r2], axis=-1)
        dphi = np.stack([-y / q2, x / q2, np.zeros_like(x)], axis=-1)
    J_loc = np.stack([dtheta, dphi], axis=-2)                       # (*, 2, 3)
    J_loc[..., 0] = J_loc[..., 0] * sign[..., None]
    return J_loc @ np.swapaxes(R, -1, -2)
