"""Synthetic data with known noise for tests, examples and benchmarks of the filter.

A level vehicle drives with piecewise-constant speed and turn rate; VO increments and radio
measurements are drawn from exactly the noise models the filter is told about, so consistency
(NEES/NIS) can be checked against chi-square bounds. Everything stochastic takes a Generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .timeline import Measurement
from .models import AoA, AoD, TDoA, ToA
from .motion import VOIncrements
from .state import StateLayout, rot_z, wrap_angle

FINE_HZ = 1000.0
"""Rate [Hz] of the truth grid; sensor times are put on it."""


@dataclass(frozen=True)
class Truth:
    """Ground truth on a fine grid: ``t_s (M,)``, ``pos_m (M, 3)``, ``yaw_rad (M,)``,
    ``vel_mps (M, 3)``, ``yaw_rate_radps (M,)``."""

    t_s: np.ndarray
    pos_m: np.ndarray
    yaw_rad: np.ndarray
    vel_mps: np.ndarray
    yaw_rate_radps: np.ndarray

    def index(self, t_s) -> np.ndarray:
        """Return grid indices of times ``t_s`` (which must lie on the grid)."""
        return np.rint((np.asarray(t_s, float) - self.t_s[0]) * FINE_HZ).astype(int)

    def poses(self, t_s) -> np.ndarray:
        """Return ``T_world_body (N, 4, 4)`` at grid times ``t_s``."""
        i = self.index(t_s)
        T = np.zeros((len(i), 4, 4))
        T[:, :3, :3] = np.stack([rot_z(a) for a in self.yaw_rad[i]])
        T[:, :3, 3] = self.pos_m[i]
        T[:, 3, 3] = 1.0
        return T

    def state(self, t_s, *, scale: float = 1.0, layout: StateLayout = StateLayout(),
              clock_m: float = 0.0) -> np.ndarray:
        """Return the true filter states ``(N, n)`` at grid times ``t_s``."""
        i = self.index(t_s)
        x = np.zeros((len(i), layout.dim))
        x[:, 0:3] = self.pos_m[i]
        x[:, 3] = self.yaw_rad[i]
        x[:, 4:7] = self.vel_mps[i]
        x[:, 7] = self.yaw_rate_radps[i]
        x[:, 8] = scale
        if layout.clock:
            x[:, 9] = clock_m
        return x


def simulate_drive(duration_s: float = 30.0, *, speed_mps: float = 8.0,
                   segments: tuple[tuple[float, float], ...] = ((6.0, 0.0), (3.0, 0.4),
                                                                (6.0, 0.0), (3.0, -0.5)),
                   start_m=(0.0, 0.0, 1.5), yaw0_rad: float = 0.0) -> Truth:
    """Return a level drive at ``speed_mps``; ``segments`` ``(duration [s], turn rate [rad/s])``
    repeat until ``duration_s``. Integrated exactly on the :data:`FINE_HZ` grid (arcs)."""
    M = int(round(duration_s * FINE_HZ)) + 1
    t = np.arange(M) / FINE_HZ
    w = np.empty(M)
    period = sum(d for d, _ in segments)
    edges = np.cumsum([0.0] + [d for d, _ in segments])
    ph = np.mod(t, period)
    for (d, rate), a in zip(segments, edges[:-1]):
        w[(ph >= a) & (ph < a + d)] = rate
    dt = 1.0 / FINE_HZ
    yaw = yaw0_rad + np.concatenate([[0.0], np.cumsum(w[:-1] * dt)])
    # exact arc step for constant speed and turn rate over dt
    sinc = np.where(np.abs(w) > 1e-12, np.sin(w * dt / 2) / np.where(w == 0, 1, w * dt / 2), 1.0)
    step = speed_mps * dt * sinc
    mid = yaw + w * dt / 2
    d = np.stack([step * np.cos(mid), step * np.sin(mid), np.zeros(M)], -1)
    pos = np.asarray(start_m, float) + np.concatenate([np.zeros((1, 3)), np.cumsum(d[:-1], 0)])
    vel = speed_mps * np.stack([np.cos(yaw), np.sin(yaw), np.zeros(M)], -1)
    return Truth(t, pos, wrap_angle(yaw), vel, w)


def simulate_vo(rng: np.random.Generator, truth: Truth, t_s: np.ndarray, *,
                scale_error: float = 1.0, trans_std: float = 0.02, rot_std_rad: float = 0.002,
                dropout: tuple[float, float] | None = None) -> VOIncrements:
    """Return noisy body-frame VO increments between frames at ``t_s``.

    Translations are ``scale_error`` times the truth plus N(0, ``trans_std``^2) per axis [VO
    units], rotation vectors the truth plus N(0, ``rot_std_rad``^2) per axis; the declared
    covariance is exactly that. Steps overlapping ``dropout = (t_a, t_b)`` are invalid.
    """
    T = truth.poses(t_s)
    Ti = np.linalg.inv(T[:-1])
    T_rel = Ti @ T[1:]
    n = len(T_rel)
    t = scale_error * T_rel[:, :3, 3] + rng.normal(0.0, trans_std, (n, 3))
    r = Rotation.from_matrix(T_rel[:, :3, :3]).as_rotvec() + rng.normal(0.0, rot_std_rad, (n, 3))
    out = np.zeros_like(T_rel)
    out[:, :3, :3] = Rotation.from_rotvec(r).as_matrix()
    out[:, :3, 3] = t
    out[:, 3, 3] = 1.0
    cov = np.zeros((n, 6, 6))
    cov[:, [0, 1, 2], [0, 1, 2]] = trans_std ** 2
    cov[:, [3, 4, 5], [3, 4, 5]] = rot_std_rad ** 2
    valid = np.ones(n, bool)
    if dropout is not None:
        valid = ~((t_s[1:] > dropout[0]) & (t_s[:-1] < dropout[1]))
        out[~valid] = np.eye(4)
        cov[~valid] = np.eye(6)
    return VOIncrements(np.asarray(t_s, float), out, cov, valid)


@dataclass(frozen=True)
class SimBaseStation:
    pos_m: np.ndarray
    R_world_array: np.ndarray


def default_base_stations() -> list[SimBaseStation]:
    """Three base stations around the default drive, arrays facing it."""
    out = []
    for p in ((-20.0, -30.0, 20.0), (60.0, -25.0, 25.0), (20.0, 50.0, 18.0)):
        p = np.array(p)
        yaw = np.arctan2(10.0 - p[1], 20.0 - p[0])   # boresight towards (20, 10)
        out.append(SimBaseStation(p, rot_z(yaw)))
    return out


def simulate_radio(rng: np.random.Generator, truth: Truth, t_s: np.ndarray,
                   base_stations: list[SimBaseStation], *, kinds=("toa", "aoa"),
                   toa_std_m: float = 0.3, angle_std_rad: float = 0.01,
                   nlos_probability: float = 0.0, nlos_range_bias_m=(5.0, 30.0),
                   nlos_angle_bias_rad=(0.1, 0.5), clock_std_m: float = 0.0
                   ) -> tuple[list[Measurement], np.ndarray, np.ndarray]:
    """Return radio measurements at epochs ``t_s``, each link's NLOS label, and the clock offsets.

    Per epoch and base station, one measurement of each of ``kinds`` (toa, tdoa, aoa, aod) with
    Gaussian noise of the given stds; with ``nlos_probability`` a link is NLOS and its range gets a
    positive bias drawn uniformly from ``nlos_range_bias_m`` [m] and its angles a bias of random
    sign from ``nlos_angle_bias_rad``. The labels ``(len(measurements),)`` are True for NLOS; the
    clock offset ``(E,)`` [m] (``clock_std_m`` per epoch, white) enters TDoA only.
    """
    i = truth.index(t_s)
    meas, labels = [], []
    clock = rng.normal(0.0, clock_std_m, len(i)) if clock_std_m > 0 else np.zeros(len(i))
    Ra = np.eye(2) * angle_std_rad ** 2
    for e, (t, k) in enumerate(zip(t_s, i)):
        p, yaw = truth.pos_m[k], truth.yaw_rad[k]
        for b, bs in enumerate(base_stations):
            nlos = rng.random() < nlos_probability
            rb = rng.uniform(*nlos_range_bias_m) if nlos else 0.0
            ab = (rng.uniform(*nlos_angle_bias_rad, 2) * rng.choice([-1.0, 1.0], 2)) if nlos \
                else np.zeros(2)
            x = np.zeros(10)
            x[0:3], x[3], x[9] = p, yaw, clock[e]
            for kind in kinds:
                if kind == "toa":
                    m = ToA(bs.pos_m, toa_std_m, source=b)
                    z = m.h(x) + rb + rng.normal(0.0, toa_std_m, 1)
                elif kind == "tdoa":
                    m = TDoA(bs.pos_m, toa_std_m, source=b)
                    z = m.h(x) + rb + rng.normal(0.0, toa_std_m, 1)
                elif kind == "aoa":
                    m = AoA(bs.pos_m, bs.R_world_array, Ra, source=b)
                    z = m.h(x) + ab + rng.normal(0.0, angle_std_rad, 2)
                    z[1] = wrap_angle(z[1])
                elif kind == "aod":
                    m = AoD(bs.pos_m, Ra, source=b)
                    z = m.h(x) + ab + rng.normal(0.0, angle_std_rad, 2)
                    z[1] = wrap_angle(z[1])
                else:
                    raise ValueError(f"kind {kind!r} (fix: use toa, tdoa, aoa or aod)")
                meas.append(Measurement(float(t), m, z))
                labels.append(nlos)
    return meas, np.array(labels, bool), clock
