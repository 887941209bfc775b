"""Motion models of the prediction step: VO-driven dead reckoning and a constant-velocity fallback.

Both return the predicted state, the state-transition Jacobian ``F`` (n, n) and the process noise
``Q`` (n, n), so the filter can propagate ``P = F P F^T + Q`` and the RTS smoother can reuse ``F``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InconsistentRatesError, NotPositiveDefiniteError
from .state import POS, SCALE, VEL, YAW, YAW_RATE, drot_z, rot_z


@dataclass(frozen=True)
class ProcessNoise:
    """Process noise densities of the models (white-noise intensities).

    - ``accel_std_mps2`` / ``vertical_accel_std_mps2`` [m/s^2]: acceleration noise of the
      constant-velocity fallback, horizontal and vertical;
    - ``yaw_accel_std_radps2`` [rad/s^2]: turn-rate change noise of the fallback;
    - ``pos_std_m_per_sqrt_s`` [m/sqrt(s)], ``yaw_std_rad_per_sqrt_s`` [rad/sqrt(s)]: extra random
      walk added to the VO prediction (what the level-body assumption and VO's own covariance miss);
    - ``scale_std_per_sqrt_s`` [1/sqrt(s)]: random walk of the VO scale state;
    - ``clock_std_m_per_sqrt_s`` [m/sqrt(s)]: random walk of the clock-bias state;
    - ``aoa_bias_std_rad`` [rad]: stationary stds of the AoA-bias states, in state order (one
      per state; empty: none), and ``aoa_bias_time_s`` [s] their correlation time: each is a
      first-order Gauss-Markov process, ``b' = exp(-dt/tau) b + w``,
      ``Var w = sigma^2 (1 - exp(-2 dt/tau))`` (an array calibration error seen from a moving
      UE: constant in the array, but a function of the look direction);
    - ``toa_bias_std_m`` [m]: the range-bias states' prior stds (one per state, after the AoA
      biases; empty: none): random constants (a synchronisation or timing-group offset), no noise;
    - ``cfo_std_hz_per_sqrt_s`` [Hz/sqrt(s)]: random walk of the carrier-frequency-offset state,
      the last one; None: the state does not exist;
    - ``decouple_vertical``: drop the correlation between the vertical and the horizontal part
      of each VO step's translation error. The state is a level body on a road, whose height
      is its own process (and often aided by the known road height); a monocular VO's steps
      correlate their vertical with their forward error (a pitch error tilts the direction of
      travel), and with those correlations a road-height update would turn the VO's vertical
      drift into a loss of forward distance.
    """

    accel_std_mps2: float = 1.0
    vertical_accel_std_mps2: float = 0.1
    yaw_accel_std_radps2: float = 0.2
    pos_std_m_per_sqrt_s: float = 0.02
    yaw_std_rad_per_sqrt_s: float = 0.002
    scale_std_per_sqrt_s: float = 3e-3
    clock_std_m_per_sqrt_s: float = 0.0
    decouple_vertical: bool = True
    aoa_bias_std_rad: tuple[float, ...] = ()
    aoa_bias_time_s: float = 10.0
    toa_bias_std_m: tuple[float, ...] = ()
    cfo_std_hz_per_sqrt_s: float | None = None


def heading_change(rotvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the heading change [rad] ``(N,)`` of rotations given as rotation vectors ``(N, 3)``,
    and its Jacobian with respect to the rotation vector ``(N, 3)`` (central differences)."""
    r = np.atleast_2d(np.asarray(rotvec, dtype=float))

    def yaw(rv):
        M = Rotation.from_rotvec(rv).as_matrix()
        return np.arctan2(M[:, 1, 0], M[:, 0, 0])

    dpsi = yaw(r)
    eps = 1e-6
    J = np.empty_like(r)
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        J[:, k] = np.angle(np.exp(1j * (yaw(r + e) - yaw(r - e)))) / (2 * eps)
    return dpsi, J


@dataclass(frozen=True)
class VOIncrements:
    """Relative poses of a VO stream in the **body** frame.

    ``t_s (N,)`` frame times [s]; ``T_rel (N-1, 4, 4)`` pose of frame ``k+1`` in frame ``k``
    (translation in VO units: metres times an unknown scale for monocular VO); ``cov (N-1, 6, 6)``
    covariance of ``[t_x, t_y, t_z, r_x, r_y, r_z]`` (translation [VO units], rotation vector
    [rad]); ``valid (N-1,)`` False where VO failed (those steps are skipped).
    """

    t_s: np.ndarray
    T_rel: np.ndarray
    cov: np.ndarray
    valid: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t_s, dtype=float)
        T = np.asarray(self.T_rel, dtype=float)
        C = np.asarray(self.cov, dtype=float)
        v = np.asarray(self.valid, dtype=bool)
        n = len(t) - 1
        if t.ndim != 1 or n < 1 or T.shape != (n, 4, 4) or C.shape != (n, 6, 6) or v.shape != (n,):
            raise InconsistentRatesError(
                f"VO increments: t_s {t.shape}, T_rel {T.shape}, cov {C.shape}, valid {v.shape}; "
                "want (N,), (N-1, 4, 4), (N-1, 6, 6), (N-1,) with N >= 2",
                "give one relative pose and covariance per pair of consecutive frames")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            k = int(np.flatnonzero(~(np.diff(t) > 0))[0]) if np.any(~(np.diff(t) > 0)) else 0
            raise InconsistentRatesError(
                f"VO frame times do not increase strictly (at frame {k + 1})",
                "give one time stamp per frame, strictly increasing")
        for k in np.flatnonzero(v):
            if not np.isfinite(T[k]).all():
                raise NotPositiveDefiniteError(f"VO step {k}: relative pose holds nan/inf",
                                               "mark the step invalid instead")
            ev = np.linalg.eigvalsh(0.5 * (C[k] + C[k].T))
            if not (np.isfinite(C[k]).all() and ev.min() > 0):
                raise NotPositiveDefiniteError(
                    f"VO step {k}: 6x6 covariance is not positive definite "
                    f"(smallest eigenvalue {ev.min():.3g})",
                    "give positive variances (or a configured VO covariance)")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "T_rel", T)
        object.__setattr__(self, "cov", 0.5 * (C + np.swapaxes(C, 1, 2)))
        object.__setattr__(self, "valid", v)
        dpsi, J = heading_change(Rotation.from_matrix(T[:, :3, :3]).as_rotvec()
                                 if n else np.zeros((0, 3)))
        object.__setattr__(self, "dyaw_rad", dpsi)
        object.__setattr__(self, "dyaw_jac", J)

    def __len__(self) -> int:
        return len(self.valid)

    @property
    def translation(self) -> np.ndarray:
        """Body-frame translations ``(N-1, 3)`` [VO units]."""
        return self.T_rel[:, :3, 3]


def predict_vo(x: np.ndarray, inc: VOIncrements, k: int, frac: float, q: ProcessNoise
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(x', F, Q)`` after the fraction ``frac`` in (0, 1] of VO step ``k``.

    ``p' = p + frac * scale * R_z(yaw) t``, ``yaw' = yaw + frac * dyaw``; the velocity and turn
    rate are reset to the step's (``scale R_z(yaw) t / T``, ``dyaw / T`` over its duration ``T``).
    A fraction of a step carries ``frac`` of its covariance (the step's error taken as growing
    like a random walk over it), so splitting a step at a radio epoch keeps its total.

    ``Q`` is ``G Sigma_VO G^T`` with the full ``G`` of the step's error ``u = [t, rotvec]``:
    position and velocity share the translation error (``Q_pv = frac A Sigma_tt A^T / T``,
    ``A = scale R_z(yaw)``), heading and turn rate the rotation error
    (``Q_yaw,rate = frac J Sigma_rr J^T / T``, ``J = d dyaw / d rotvec``), and the
    translation-rotation correlation links all four; plus the configured random walks on
    ``p`` and ``yaw``. ``decouple_vertical`` zeroes every entry between the vertical
    (``p_z``, ``v_z``) and the horizontal states (``p_x, p_y, yaw, v_x, v_y, yaw_rate``); the
    ``p_z``-``v_z`` pair keeps its own (same-error) correlation.
    """
    n = len(x)
    T = inc.t_s[k + 1] - inc.t_s[k]
    dt = frac * T
    t = inc.translation[k]
    J = inc.dyaw_jac[k]
    C = inc.cov[k]
    yaw, s = x[YAW], x[SCALE]
    Rz, dRz = rot_z(yaw), drot_z(yaw)

    xn = x.copy()
    xn[POS] = x[POS] + frac * s * (Rz @ t)
    xn[YAW] = x[YAW] + frac * inc.dyaw_rad[k]
    xn[VEL] = s * (Rz @ t) / T
    xn[YAW_RATE] = inc.dyaw_rad[k] / T

    F = np.eye(n)
    F[POS, YAW] = frac * s * (dRz @ t)
    F[POS, SCALE] = frac * (Rz @ t)
    F[VEL, VEL] = 0.0
    F[VEL, YAW] = s * (dRz @ t) / T
    F[VEL, SCALE] = (Rz @ t) / T
    F[YAW_RATE, YAW_RATE] = 0.0
    if q.decouple_vertical:
        # level body: a step's vertical translation is VO noise, not motion the scale explains,
        # so the scale state is not tied to the height (else height aiding, correcting that
        # noise, would drag the scale wherever it goes)
        F[2, SCALE] = F[6, SCALE] = 0.0

    # One error u = [t, rotvec] of the step drives all four blocks: the position and heading
    # through (A, J) and the velocity and turn rate through the same (A, J) / T, so
    # Q = G Sigma_VO G^T with the full G, W below being its shared world-frame 4x4 core.
    A = s * Rz
    G = np.zeros((4, 6))
    G[:3, :3] = A
    G[3, 3:] = J
    W = G @ C @ G.T                          # over world [t_x, t_y, t_z, dyaw]
    if q.decouple_vertical:
        W[2, [0, 1, 3]] = W[[0, 1, 3], 2] = 0.0
    # A fraction f of the step carries f of its error (random-walk split): its own error u_f
    # has covariance f Sigma and Cov(u_f, u) = f Sigma with the whole step's u, which sets the
    # velocity and turn rate: Q = [[f, f/T], [f/T, 1/T^2]] (x) W over ([p, yaw], [v, yaw_rate]).
    Q = np.zeros((n, n))
    iy = np.array([0, 1, 2, YAW])             # p, yaw
    ir = np.array([4, 5, 6, YAW_RATE])        # v, yaw_rate
    Q[np.ix_(iy, iy)] = frac * W
    Q[np.ix_(iy, ir)] = frac * W / T
    Q[np.ix_(ir, iy)] = frac * W / T
    Q[np.ix_(ir, ir)] = W / T ** 2
    Q[POS, POS] += np.eye(3) * q.pos_std_m_per_sqrt_s ** 2 * dt
    Q[YAW, YAW] += q.yaw_std_rad_per_sqrt_s ** 2 * dt
    _add_bias_noise(Q, F, dt, q)
    na, nt = len(q.aoa_bias_std_rad), len(q.toa_bias_std_m)
    end = n - nt - _cfo_states(q)
    if na:
        j = np.arange(end - na, end)
        xn[j] = np.diag(F)[j] * x[j]
    return xn, F, Q


def _cfo_states(q: ProcessNoise) -> int:
    """1 when the state ends with a carrier-frequency-offset entry, else 0."""
    return int(q.cfo_std_hz_per_sqrt_s is not None)


def predict_cv(x: np.ndarray, dt: float, q: ProcessNoise) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(x', F, Q)`` of the constant-velocity, constant-turn-rate fallback over ``dt`` [s].

    Each position axis and the heading form a (position, rate) pair driven by white acceleration
    noise: ``Q = sigma^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]``.
    """
    n = len(x)
    F = np.eye(n)
    F[POS, VEL] = np.eye(3) * dt
    F[YAW, YAW_RATE] = dt
    Q = np.zeros((n, n))
    _add_bias_noise(Q, F, dt, q)
    xn = F @ x
    for (ip, iv), sig in zip(((0, 4), (1, 5), (2, 6), (YAW, YAW_RATE)),
                             (q.accel_std_mps2, q.accel_std_mps2, q.vertical_accel_std_mps2,
                              q.yaw_accel_std_radps2)):
        s2 = sig ** 2
        Q[ip, ip] = s2 * dt ** 3 / 3
        Q[ip, iv] = Q[iv, ip] = s2 * dt ** 2 / 2
        Q[iv, iv] = s2 * dt
    return xn, F, Q


def _add_bias_noise(Q: np.ndarray, F: np.ndarray, dt: float, q: ProcessNoise) -> None:
    """Add the scale, clock and CFO random walks and the AoA-bias Gauss-Markov processes (their
    decay goes into ``F``) over ``dt`` [s]; the range biases are constants."""
    n, na, nt, nc = Q.shape[0], len(q.aoa_bias_std_rad), len(q.toa_bias_std_m), _cfo_states(q)
    Q[SCALE, SCALE] += q.scale_std_per_sqrt_s ** 2 * dt
    if n - na - nt - nc > SCALE + 1:
        Q[SCALE + 1, SCALE + 1] += q.clock_std_m_per_sqrt_s ** 2 * dt
    if na:
        a = np.exp(-dt / q.aoa_bias_time_s)
        j = np.arange(n - nc - nt - na, n - nc - nt)
        F[j, j] = a
        Q[j, j] += np.asarray(q.aoa_bias_std_rad, float) ** 2 * (1.0 - a * a)
    if nc:
        Q[n - 1, n - 1] += q.cfo_std_hz_per_sqrt_s ** 2 * dt
