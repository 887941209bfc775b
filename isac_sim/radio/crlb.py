"""Cramér-Rao bounds: measurement-level (delay, angles) and the position error bound (PEB).

The measurement-level bounds come from the signal model and set the noise of the geometric
measurement model; the position bound combines them through the geometry
(:mod:`isac_sim.radio.models`).

Delay (one path, ``N`` subcarriers at ``f_n``, ``y_n = alpha exp(-j 2 pi f_n tau) + w_n``,
``w_n ~ CN(0, sigma^2)``, unknown complex gain ``alpha``): after the Schur complement over
``(Re alpha, Im alpha)`` the Fisher information of ``tau`` is
``J = 8 pi^2 SNR_post beta^2``, with ``SNR_post = N |alpha|^2 / sigma^2`` and
``beta^2 = (1/N) sum_n (f_n - mean f)^2`` the squared RMS bandwidth, so

    std(tau) = 1 / (2 pi beta sqrt(2 SNR_post)).

For ``N`` subcarriers spaced ``B / N`` (an OFDM grid occupying ``B``, Sionna's
``subcarrier_spacing * fft_size = bandwidth``) ``beta = (B / N) sqrt((N^2 - 1) / 12)``, which
tends to the flat continuous spectrum's ``beta = B / sqrt(12)`` as ``N`` grows.

Angles (UPA in the local y-z plane, element ``m`` at ``p_m = (y_m, z_m)`` [wavelengths],
``a_m = exp(j 2 pi (u y_m + v z_m))`` with ``u = sin(theta) sin(phi)``, ``v = cos(theta)``,
``y = alpha a + w`` with unknown complex gain): the Fisher information of the spatial
frequencies is ``J_uv = 8 pi^2 SNR_elem sum_m (p_m - mean p)(p_m - mean p)^T``, which for the
centred rows x cols grid with spacing ``d`` is diagonal,
``J_uu = 8 pi^2 SNR_elem d^2 M (cols^2 - 1) / 12``,
``J_vv = 8 pi^2 SNR_elem d^2 M (rows^2 - 1) / 12`` (``M = rows * cols``), and the
(theta, phi) covariance is ``G^-1 J_uv^-1 G^-T`` with ``G = d(u, v) / d(theta, phi)``:

    var(theta)        = var_v / sin^2(theta)
    var(phi)          = (sin^2(theta) var_u + cos^2(theta) sin^2(phi) var_v)
                        / (sin^4(theta) cos^2(phi))
    cov(theta, phi)   = -cos(theta) sin(phi) var_v / (sin^3(theta) cos(phi))

with ``var_u = 1 / J_uu``, ``var_v = 1 / J_vv``. Both bounds are those of the joint
(delay, angle) problem too: with a centred band and a centred array the cross terms vanish.
"""

from __future__ import annotations

from typing import Literal, Sequence

import numpy as np

from . import models
from .measurements import SPEED_OF_LIGHT

_USES = ("toa", "tdoa", "aoa")


# --------------------------------------------------------------------------- delay
def rms_bandwidth_hz(bandwidth_hz: np.ndarray | float, *, num_subcarriers: int | None = None
                     ) -> np.ndarray:
    """Return the RMS bandwidth ``beta`` [Hz] of a flat spectrum over ``bandwidth_hz`` [Hz].

    ``num_subcarriers=None``: continuous flat spectrum, ``beta = B / sqrt(12)``.
    ``num_subcarriers=N``: ``N`` equal-power subcarriers spaced ``B / N``,
    ``beta = (B / N) sqrt((N^2 - 1) / 12)`` (0 for ``N = 1``: one tone carries no delay).
    """
    B = np.asarray(bandwidth_hz, dtype=float)
    if num_subcarriers is None:
        return B / np.sqrt(12.0)
    N = int(num_subcarriers)
    if N < 1:
        raise ValueError(f"num_subcarriers: {N} is not positive; give N >= 1 or None")
    return (B / N) * np.sqrt((N * N - 1) / 12.0)


def toa_std_s(snr_post_lin: np.ndarray | float, bandwidth_hz: np.ndarray | float, *,
              num_subcarriers: int | None = None, spectrum: Literal["flat"] = "flat"
              ) -> np.ndarray:
    """Return the delay CRLB standard deviation [s], shape ``broadcast(snr, bandwidth)``.

    ``snr_post_lin`` is the post-processing SNR ``E_s / N0`` (linear, not dB) of the path: the
    per-sample (per subcarrier, per antenna) SNR times the number of subcarriers times the
    coherent beamforming gain. The caller computes it. ``std = 1 / (2 pi beta sqrt(2 SNR))``
    with ``beta`` from :func:`rms_bandwidth_hz`. SNR <= 0 or ``beta = 0`` gives ``inf``.
    """
    if spectrum != "flat":
        raise ValueError(f"spectrum: {spectrum!r} is not supported; use 'flat'")
    snr = np.asarray(snr_post_lin, dtype=float)
    beta = rms_bandwidth_hz(bandwidth_hz, num_subcarriers=num_subcarriers)
    with np.errstate(divide="ignore", invalid="ignore"):
        info = 8.0 * np.pi ** 2 * np.maximum(snr, 0.0) * beta ** 2
        return np.where(info > 0, 1.0 / np.sqrt(info), np.inf)


# --------------------------------------------------------------------------- angles
def _mul0(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a * b`` with ``0 * inf = 0``: the limit when an unobservable variance meets a zero
    sensitivity (e.g. a 1 x N array at phi = 0, where theta does not matter to the phase)."""
    with np.errstate(invalid="ignore"):
        return np.where(a == 0, 0.0, a * b)


def upa_angle_cov(theta: np.ndarray, phi: np.ndarray, rows: int, cols: int,
                  spacing_wavelengths: float, snr_elem_post_lin: np.ndarray | float
                  ) -> np.ndarray:
    """Return the CRLB covariance ``(*, 2, 2)`` [rad^2] of (theta, phi) for a UPA.

    ``theta, phi (*)`` [rad] local arrival angles; the array has ``rows x cols`` elements in
    the local y-z plane (Sionna's ``PlanarArray``: ``y = d (j - (cols-1)/2)``,
    ``z = -d (i - (rows-1)/2)``, ``d = spacing_wavelengths``); ``snr_elem_post_lin`` is the
    per-element post-processing SNR (linear): per-sample SNR times the number of subcarriers,
    without the array gain (the sum over elements supplies it).

    Unobservable directions give infinite variances instead of an error: a single row cannot
    resolve ``v = cos(theta)``, a single column cannot resolve ``u``, and at the poles
    (``sin(theta) = 0``) or endfire in y (``cos(phi) = 0``) ``G`` is singular. Where a variance
    is infinite the covariance is 0 (so the finite variance is the marginal one, and inverting
    gives zero information on the other angle). A 1 x N or N x 1 array measures one cone
    angle only, which a (theta, phi) covariance cannot express; it gives inf on both angles
    except where one angle decouples exactly (e.g. ``phi = 0`` for a horizontal ULA).
    """
    theta = np.asarray(theta, dtype=float)
    phi = np.asarray(phi, dtype=float)
    snr = np.maximum(np.asarray(snr_elem_post_lin, dtype=float), 0.0)
    rows, cols, d = int(rows), int(cols), float(spacing_wavelengths)
    M = rows * cols
    s_yy = d * d * M * (cols * cols - 1) / 12.0     # sum over elements of (y_m - mean y)^2
    s_zz = d * d * M * (rows * rows - 1) / 12.0     # sum over elements of (z_m - mean z)^2
    with np.errstate(divide="ignore", invalid="ignore"):
        j_uu = 8.0 * np.pi ** 2 * snr * s_yy
        j_vv = 8.0 * np.pi ** 2 * snr * s_zz
        var_u = np.where(j_uu > 0, 1.0 / j_uu, np.inf)
        var_v = np.where(j_vv > 0, 1.0 / j_vv, np.inf)
    return uv_to_angle_cov(theta, phi, var_u, var_v)


def uv_to_angle_cov(theta: np.ndarray, phi: np.ndarray, var_u: np.ndarray, var_v: np.ndarray
                    ) -> np.ndarray:
    """Return the (theta, phi) covariance ``(*, 2, 2)`` [rad²] of independent spatial-frequency
    errors with variances ``var_u``, ``var_v`` ``(*)`` (``u = sin(theta) sin(phi)``,
    ``v = cos(theta)``) at local angles ``theta, phi (*)`` [rad], to first order:
    ``G^-1 diag(var_u, var_v) G^-T``, ``G = d(u, v) / d(theta, phi)``. An infinite variance
    (or a singular ``G``: the poles, endfire) gives infinite variances and a zero off-diagonal
    term, the convention of :func:`angle_std_corr`."""
    theta = np.asarray(theta, dtype=float)
    phi = np.asarray(phi, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        st, ct = np.sin(theta), np.cos(theta)
        sp, cp = np.sin(phi), np.cos(phi)
        # delta theta = -delta v / sin(theta);
        # delta phi = (sin(theta) delta u + cos(theta) sin(phi) delta v) / (sin^2(theta) cos(phi))
        var_t = var_v / st ** 2
        var_p = (_mul0(st ** 2, var_u) + _mul0((ct * sp) ** 2, var_v)) / (st ** 4 * cp ** 2)
        cov_tp = -_mul0(ct * sp, var_v) / (st ** 3 * cp)
        var_t = np.where(np.isnan(var_t), np.inf, var_t)
        var_p = np.where(np.isnan(var_p), np.inf, var_p)
    cov_tp = np.where(np.isfinite(var_t) & np.isfinite(var_p), cov_tp, 0.0)
    var_t, var_p, cov_tp = np.broadcast_arrays(var_t, var_p, cov_tp)
    return np.stack([np.stack([var_t, cov_tp], -1), np.stack([cov_tp, var_p], -1)], -2)


def angle_std_corr(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(std_theta, std_phi, corr)`` ``(*)`` of angle covariances ``(*, 2, 2)``.

    ``corr`` is 0 where a standard deviation is infinite (the convention of
    :func:`upa_angle_cov`), so :func:`angle_information` inverts the pair consistently.
    """
    cov = np.asarray(cov, dtype=float)
    s_t = np.sqrt(cov[..., 0, 0])
    s_p = np.sqrt(cov[..., 1, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov[..., 0, 1] / (s_t * s_p)
    corr = np.where(np.isfinite(s_t) & np.isfinite(s_p) & np.isfinite(corr), corr, 0.0)
    return s_t, s_p, corr


def angle_cov(std_theta: np.ndarray, std_phi: np.ndarray, corr: np.ndarray) -> np.ndarray:
    """Return covariances ``(*, 2, 2)`` [rad^2] from standard deviations and correlation ``(*)``.

    The off-diagonal is 0 where a standard deviation is infinite (no ``0 * inf``).
    """
    s_t, s_p, rho = np.broadcast_arrays(np.asarray(std_theta, float), np.asarray(std_phi, float),
                                        np.asarray(corr, float))
    fin = np.isfinite(s_t) & np.isfinite(s_p)
    with np.errstate(invalid="ignore"):
        c = np.where(fin, rho * s_t * s_p, 0.0)
    return np.stack([np.stack([s_t ** 2, c], -1), np.stack([c, s_p ** 2], -1)], -2)


def angle_information(cov: np.ndarray) -> np.ndarray:
    """Return the information (inverse covariance) ``(*, 2, 2)`` [rad^-2] of angle covariances.

    Inf-safe: an infinite variance gives zero information on that angle and the inverse
    variance of the other (its marginal, the off-diagonal being 0 by convention); NaN or
    non-positive-definite covariances give zeros (no usable measurement).
    """
    cov = np.asarray(cov, dtype=float)
    a, b, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    fa, fd = np.isfinite(a) & (a > 0), np.isfinite(d) & (d > 0)
    a_inf, d_inf = np.isposinf(a), np.isposinf(d)
    with np.errstate(divide="ignore", invalid="ignore"):
        det = a * d - b * b
        both = fa & fd & np.isfinite(b) & (det > 0)
        i00 = np.where(both, d / det, np.where(fa & d_inf, 1.0 / a, 0.0))
        i11 = np.where(both, a / det, np.where(fd & a_inf, 1.0 / d, 0.0))
        i01 = np.where(both, -b / det, 0.0)
    return np.stack([np.stack([i00, i01], -1), np.stack([i01, i11], -1)], -2)


# --------------------------------------------------------------------------- position
def psd_inverse(J: np.ndarray, *, rtol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(J^-1, ok)`` for symmetric PSD matrices ``(*, k, k)``; NaN and ``ok=False``
    where ``J`` is singular (smallest eigenvalue <= ``rtol`` times the largest) or not finite."""
    J = np.asarray(J, dtype=float)
    fin = np.all(np.isfinite(J), axis=(-1, -2))
    Js = np.where(fin[..., None, None], J, 0.0)
    w = np.linalg.eigvalsh(Js)
    ok = fin & (w[..., -1] > 0) & (w[..., 0] > rtol * w[..., -1])
    eye = np.broadcast_to(np.eye(J.shape[-1]), J.shape)
    inv = np.linalg.inv(np.where(ok[..., None, None], Js, eye))
    return np.where(ok[..., None, None], inv, np.nan), ok


def _check_use(use: Sequence[str]) -> tuple[bool, bool, bool]:
    bad = [u for u in use if u not in _USES]
    if bad:
        raise ValueError(f"use: {bad} not understood; choose from {_USES}")
    return ("toa" in use or "tdoa" in use), ("aoa" in use), ("tdoa" in use)


def fisher_position(p_true: np.ndarray, bs_pos: np.ndarray, bs_rot: np.ndarray,
                    std_toa_s: np.ndarray | None, aoa_cov: np.ndarray | None,
                    valid: np.ndarray, *, use: Sequence[str] = ("toa", "aoa"),
                    solve_height: bool = False, clock_bias: bool = False) -> np.ndarray:
    """Return the Fisher information ``J (E, k, k)`` of the unknowns ``(x, y[, z][, c b])``.

    ``p_true (E, 3)`` [m]; ``bs_pos (B, 3)`` [m]; ``bs_rot (B, 3, 3)``; ``std_toa_s (E, B)`` [s];
    ``aoa_cov (E, B, 2, 2)`` [rad^2] of (theta, phi) (either may be None when not in ``use``);
    ``valid (E, B)``. Each valid link adds a
    ToA row ``||p - s|| + c b`` with variance ``(c std_toa)^2`` and/or an AoA pair with
    ``aoa_cov``. The clock bias is unknown when ``clock_bias`` or ``"tdoa" in use``; it is
    then the last unknown, expressed as a range ``c b`` [m] to keep ``J`` well scaled. With
    ``solve_height=False`` z is known and the position unknowns are (x, y).
    """
    has_toa, has_aoa, tdoa = _check_use(use)
    clock_bias = bool(clock_bias or tdoa)
    p = np.asarray(p_true, dtype=float)
    s = np.asarray(bs_pos, dtype=float)
    R = np.asarray(bs_rot, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    E, B = valid.shape
    dims = [0, 1, 2] if solve_height else [0, 1]
    kp = len(dims)
    k = kp + int(clock_bias)
    J = np.zeros((E, k, k))
    pe = p[:, None, :]                                             # (E, 1, 3) against (B, 3)
    if has_toa:
        sig = SPEED_OF_LIGHT * np.asarray(std_toa_s, dtype=float)
        ok = valid & np.isfinite(sig) & (sig > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(ok, 1.0 / sig ** 2, 0.0)
        h = np.zeros((E, B, k))
        h[..., :kp] = models.range_jacobian(pe, s)[..., dims]
        if clock_bias:
            h[..., kp] = 1.0
        h = np.where(ok[..., None], h, 0.0)
        J += np.einsum("eb,ebi,ebj->eij", w, h, h)
    if has_aoa:
        W = angle_information(np.asarray(aoa_cov, dtype=float))
        W = np.where(valid[..., None, None], W, 0.0)
        H = np.zeros((E, B, 2, k))
        H[..., :kp] = models.aoa_jacobian(pe, s[None], R[None])[..., dims]
        usable = np.all(np.isfinite(H), axis=(-1, -2)) & valid
        H = np.where(usable[..., None, None], H, 0.0)
        W = np.where(usable[..., None, None], W, 0.0)
        J += np.einsum("ebmi,ebmn,ebnj->eij", H, W, H)
    return J


def position_crlb_cov(p_true: np.ndarray, bs_pos: np.ndarray, bs_rot: np.ndarray,
                      std_toa_s: np.ndarray | None, aoa_cov: np.ndarray | None,
                      valid: np.ndarray, *, use: Sequence[str] = ("toa", "aoa"),
                      solve_height: bool = False, clock_bias: bool = False) -> np.ndarray:
    """Return the position block ``(E, kp, kp)`` [m^2] of ``J^-1`` (kp = 2, or 3 with height).

    Taking the block of the full inverse is the Schur complement over the clock-bias nuisance
    (``(J_pp - J_pb J_bb^-1 J_bp)^-1``), i.e. the TDoA bound when the bias is unknown. NaN
    where ``J`` is singular (too few or degenerate measurements). Arguments as
    :func:`fisher_position`.
    """
    J = fisher_position(p_true, bs_pos, bs_rot, std_toa_s, aoa_cov, valid, use=use,
                        solve_height=solve_height, clock_bias=clock_bias)
    kp = 3 if solve_height else 2
    inv, _ = psd_inverse(J)
    return inv[:, :kp, :kp]


def peb_m(p_true: np.ndarray, bs_pos: np.ndarray, bs_rot: np.ndarray,
          std_toa_s: np.ndarray | None, aoa_cov: np.ndarray | None, valid: np.ndarray, *,
          use: Sequence[str] = ("toa", "aoa"), solve_height: bool = False,
          clock_bias: bool = False) -> np.ndarray:
    """Return the position error bound ``(E,)`` [m]: ``sqrt(trace(position block of J^-1))``.

    NaN where ``J`` is singular, including epochs without any valid link. Arguments as
    :func:`fisher_position`.
    """
    cov = position_crlb_cov(p_true, bs_pos, bs_rot, std_toa_s, aoa_cov, valid, use=use,
                            solve_height=solve_height, clock_bias=clock_bias)
    return np.sqrt(np.trace(cov, axis1=-2, axis2=-1))


# --------------------------------------------------------------------------- signal model
def pilot_delay_std_s(snr_per_pilot_lin: np.ndarray | float, freqs_hz: np.ndarray
                      ) -> np.ndarray:
    """Return the delay CRLB std [s] for pilots at ``freqs_hz (K,)`` [Hz] with per-pilot SNR
    ``snr_per_pilot_lin`` (linear, after beamforming), unknown complex gain:
    ``1 / sqrt(8 pi^2 SNR sum_k (f_k - mean f)^2)``. Equals :func:`toa_std_s` with
    ``SNR_post = K SNR`` for an evenly spaced grid; holds for any pilot pattern."""
    f = np.asarray(freqs_hz, dtype=float)
    s2 = np.sum((f - f.mean()) ** 2)
    snr = np.maximum(np.asarray(snr_per_pilot_lin, dtype=float), 0.0)
    with np.errstate(divide="ignore"):
        info = 8.0 * np.pi ** 2 * snr * s2
        return np.where(info > 0, 1.0 / np.sqrt(np.where(info > 0, info, 1.0)), np.inf)


def _angle_phase_derivs(theta, phi, yz):
    """``d phase_m / d (theta, phi)`` ``(*, M, 2)`` [rad/rad] of a UPA (phase 2 pi (u y + v z))."""
    st, ct, sp, cp = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
    du = np.stack([ct * sp, st * cp], -1)               # d u / d (theta, phi)
    dv = np.stack([-st, np.zeros_like(st)], -1)         # d v / d (theta, phi)
    y, z = yz[:, 0], yz[:, 1]
    return 2 * np.pi * (y[:, None] * du[..., None, :] + z[:, None] * dv[..., None, :])


def signal_fim(snr_sample_lin: np.ndarray | float, freqs_hz: np.ndarray, bs_yz: np.ndarray,
               theta_bs: np.ndarray, phi_bs: np.ndarray, ue_yz: np.ndarray | None = None,
               theta_ue: np.ndarray | None = None, phi_ue: np.ndarray | None = None
               ) -> np.ndarray:
    """Return the Fisher information ``(*, q, q)`` of ``(tau, theta_bs, phi_bs[, theta_ue,
    phi_ue])`` for one path observed at every pilot and element pair, complex gain unknown.

    Model ``mu[k, m, n] = alpha exp(-j 2 pi f_k tau) exp(j 2 pi (u y_m + v z_m))
    exp(j 2 pi (u' y'_n + v' z'_n))`` in unit noise, ``snr_sample_lin = |alpha|^2`` (per pilot
    and element pair). ``bs_yz (M, 2)``/``ue_yz (Mu, 2)`` element positions [wavelengths];
    ``q = 5`` when ``ue_yz`` has more than one element, else 3. Units: s^-2, rad^-2 and
    s^-1 rad^-1. Eliminating the gain (Schur complement over Re/Im alpha) leaves
    ``J = 2 |alpha|^2 sum (psi - mean psi)(psi - mean psi)^T`` over the grid, ``psi`` the phase
    derivatives; delay and the angles of either array enter separate index sums, so the
    cross terms vanish for *any* pilot pattern and array (the mean is subtracted per sum).
    """
    f = np.asarray(freqs_hz, dtype=float)
    snr = np.asarray(snr_sample_lin, dtype=float)
    K, M = f.size, bs_yz.shape[0]
    Mu = 1 if ue_yz is None else ue_yz.shape[0]
    with_ue = Mu > 1
    q = 5 if with_ue else 3
    shape = np.broadcast_shapes(snr.shape, np.shape(theta_bs), np.shape(phi_bs))
    J = np.zeros(shape + (q, q))
    fc = f - f.mean()
    J[..., 0, 0] = 2 * snr * M * Mu * np.sum((2 * np.pi * fc) ** 2)
    d = _angle_phase_derivs(np.asarray(theta_bs, float), np.asarray(phi_bs, float), bs_yz)
    d = d - d.mean(axis=-2, keepdims=True)
    J[..., 1:3, 1:3] = (2 * snr * K * Mu)[..., None, None] * np.einsum("...mi,...mj->...ij", d, d)
    if with_ue:
        e = _angle_phase_derivs(np.asarray(theta_ue, float), np.asarray(phi_ue, float), ue_yz)
        e = e - e.mean(axis=-2, keepdims=True)
        J[..., 3:5, 3:5] = (2 * snr * K * M)[..., None, None] * np.einsum("...mi,...mj->...ij",
                                                                          e, e)
    return J
