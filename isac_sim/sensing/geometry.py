"""Where a radar detection puts its target: monostatic or bistatic, with the covariance.

A detection gives the total path length ``L = c·τ`` (transmitter → target → receiver) and the
arrival direction ``k`` at the receiver (world frame). With the baseline ``d = tx − rx``
(``D = |d|``), the target lies at ``p = rx + r·k`` where ``|p − tx| = L − r``, so

    r = (L² − D²) / (2·(L − k·d)),

which is ``L/2`` for a monostatic radar (``d = 0``). The covariance follows by linearisation
(central differences) of ``p(L, u_y, u_z)`` with the stds of ``L`` and the directional cosines.
"""

from __future__ import annotations

import numpy as np


def _k_world(u: np.ndarray, R: np.ndarray) -> np.ndarray:
    u = np.asarray(u, float)
    kx = np.sqrt(max(1.0 - float(u @ u), 0.0))
    return R @ np.array([kx, u[0], u[1]])


def target_position(length_m: float, u: np.ndarray, rx_pos: np.ndarray, rx_rot: np.ndarray,
                    tx_pos: np.ndarray) -> np.ndarray:
    """Return the target position ``(3,)`` [m] of path length ``length_m`` [m] arriving along
    local directional cosines ``u (2,)`` at the receiver (``rx_rot`` = R_world_array)."""
    k = _k_world(u, rx_rot)
    d = tx_pos - rx_pos
    r = (length_m ** 2 - d @ d) / (2.0 * (length_m - k @ d))
    return rx_pos + r * k


def position_covariance(length_m: float, u: np.ndarray, std_length_m: float, std_u: np.ndarray,
                        rx_pos: np.ndarray, rx_rot: np.ndarray, tx_pos: np.ndarray
                        ) -> np.ndarray:
    """Return the ``(3, 3)`` covariance [m²] of :func:`target_position` for independent errors
    of ``length_m`` (std ``std_length_m``) and ``u`` (stds ``std_u (2,)``)."""
    x0 = np.array([length_m, *u], float)
    J = np.zeros((3, 3))
    steps = np.array([1e-3, 1e-6, 1e-6])
    for j in range(3):
        hi, lo = x0.copy(), x0.copy()
        hi[j] += steps[j]
        lo[j] -= steps[j]
        J[:, j] = (target_position(hi[0], hi[1:], rx_pos, rx_rot, tx_pos)
                   - target_position(lo[0], lo[1:], rx_pos, rx_rot, tx_pos)) / (2 * steps[j])
    S = np.diag([std_length_m ** 2, std_u[0] ** 2, std_u[1] ** 2])
    return J @ S @ J.T
