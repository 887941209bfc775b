"""DFT beam codebook sweep and 2-D ML angle refinement on a uniform planar array.

Spatial frequencies: a local direction ``k = (k_x, k_y, k_z)`` gives ``u = k_y`` and
``v = k_z`` (``u = sin(theta) sin(phi)``, ``v = cos(theta)``), and element ``(y_m, z_m)``
[wavelengths] the phase ``2 pi (u y_m + v z_m)``. The DFT codebook with oversampling ``O`` is
the zero-padded 2-D FFT over the element grid: ``O*rows x O*cols`` beams, of which those with
``u^2 + v^2 <= 1`` are visible. A UPA cannot tell the front (``k_x > 0``, boresight side) from
the back; estimates are put in front, where the panel's element pattern points.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft


def _fft_freq_to_uv(q: np.ndarray, n_fft: int, d: float, sign: float) -> np.ndarray:
    """FFT bin ``q`` of an axis with spacing ``d`` [wavelengths] -> spatial frequency."""
    f = np.mod(q / n_fft + 0.5, 1.0) - 0.5
    return sign * f / d


def beam_grid(rows: int, cols: int, d: float, oversampling: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(u (Q,), v (Q,), visible (Q,))`` of the DFT codebook, raveled like
    ``fft2(x, s=(Pr, Pc))`` with ``Pr = O*rows`` (1 for one row) and ``Pc = O*cols``."""
    pr = oversampling * rows if rows > 1 else 1
    pc = oversampling * cols if cols > 1 else 1
    # beam_power transforms conj(x): conj(X[p, q]) = sum x_ij exp(+j 2 pi (p i/Pr + q j/Pc)),
    # which is a^H x for exp(-j 2 pi u d j) exp(+j 2 pi v d i), i.e. u = -f_q/d, v = +f_p/d
    # (y = d (j - .), z = -d (i - .)).
    pp, qq = np.meshgrid(np.arange(pr), np.arange(pc), indexing="ij")
    v = _fft_freq_to_uv(pp.ravel(), pr, d, 1.0) if rows > 1 else np.zeros(pr * pc)
    u = _fft_freq_to_uv(qq.ravel(), pc, d, -1.0) if cols > 1 else np.zeros(pr * pc)
    return u, v, u * u + v * v <= 1.0


def beam_power(x: np.ndarray, rows: int, cols: int, oversampling: int) -> np.ndarray:
    """Return ``|a(u_q, v_q)^H x|^2 / M`` ``(*, Q)`` for element data ``x (*, rows*cols)``.

    ``a^H x = sum_m x_m exp(-j 2 pi (u y_m + v z_m))``; with ``x`` conjugated the 2-D FFT
    computes it on the codebook of :func:`beam_grid` up to a unit-modulus factor.
    """
    pr = oversampling * rows if rows > 1 else 1
    pc = oversampling * cols if cols > 1 else 1
    X = sfft.fft2(np.conj(x).reshape(x.shape[:-1] + (rows, cols)), s=(pr, pc))
    return (np.abs(X) ** 2).reshape(x.shape[:-1] + (pr * pc,)) / (rows * cols)


def uv_to_angles(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(theta, phi)`` [rad] of spatial frequencies on the front side (``k_x >= 0``)."""
    kx = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, None))
    return np.arccos(np.clip(v, -1.0, 1.0)), np.arctan2(u, kx)


def angles_to_k(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Return local unit directions ``(*, 3)`` of zenith/azimuth ``(*)`` [rad]."""
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], -1)


def refine_uv(s: np.ndarray, yz: np.ndarray, u0: np.ndarray, v0: np.ndarray, *,
              iterations: int = 6, fix_u: bool = False, fix_v: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(u, v, gain)`` ``(L,)`` maximising ``|a(u, v)^H s|^2`` from ``(u0, v0)``.

    ``s (L, M)`` spatial signatures, ``yz (M, 2)`` element positions [wavelengths]. Newton's
    method on the 2-D periodogram (the single-source ML), with the step halved whenever it
    would not increase the objective; ``gain = a^H s / M`` at the optimum (the LS amplitude).
    ``fix_u``/``fix_v`` keep a coordinate the array cannot observe (one column/row).
    """
    y, z = yz[:, 0], yz[:, 1]
    u, v = u0.astype(float).copy(), v0.astype(float).copy()

    def evaluate(u, v):
        e = np.exp(-2j * np.pi * (u[:, None] * y + v[:, None] * z))
        g = np.sum(s * e, axis=1)
        gy = np.sum(s * e * (-2j * np.pi * y), axis=1)
        gz = np.sum(s * e * (-2j * np.pi * z), axis=1)
        gyy = np.sum(s * e * (-(2 * np.pi * y) ** 2), axis=1)
        gzz = np.sum(s * e * (-(2 * np.pi * z) ** 2), axis=1)
        gyz = np.sum(s * e * (-(2 * np.pi) ** 2 * y * z), axis=1)
        f = np.abs(g) ** 2
        grad = np.stack([2 * np.real(np.conj(g) * gy), 2 * np.real(np.conj(g) * gz)], -1)
        H = np.empty(u.shape + (2, 2))
        H[:, 0, 0] = 2 * np.real(np.abs(gy) ** 2 + np.conj(g) * gyy)
        H[:, 1, 1] = 2 * np.real(np.abs(gz) ** 2 + np.conj(g) * gzz)
        H[:, 0, 1] = H[:, 1, 0] = 2 * np.real(np.conj(gy) * gz + np.conj(g) * gyz)
        return f, grad, H, g

    mask = np.array([not fix_u, not fix_v], float)
    f, grad, H, g = evaluate(u, v)
    for _ in range(iterations):
        grad_m = grad * mask
        Hm = H * mask[:, None] * mask[None, :] - np.diag(1.0 - mask)
        # Newton where the Hessian is negative definite, else a gradient step of bounded size
        ok = np.all(np.linalg.eigvalsh(-Hm) > 0, axis=-1)
        safe = np.where(ok[:, None, None], Hm, -np.eye(2))
        step = -np.linalg.solve(safe, grad_m[..., None])[..., 0]
        fallback = 1e-3 * grad_m / np.maximum(np.linalg.norm(grad_m, axis=-1, keepdims=True),
                                              1e-300)
        step = np.where(ok[:, None], step, fallback)
        for _half in range(4):
            un, vn = u + step[:, 0], v + step[:, 1]
            fn, gn, Hn, g_n = evaluate(un, vn)
            better = fn >= f
            u, v = np.where(better, un, u), np.where(better, vn, v)
            f = np.where(better, fn, f)
            grad = np.where(better[:, None], gn, grad)
            H = np.where(better[:, None, None], Hn, H)
            g = np.where(better, g_n, g)
            step = np.where(better[:, None], 0.0, step * 0.5)
            if not np.any(step):
                break
    return u, v, g / yz.shape[0]


def coarse_uv(s: np.ndarray, rows: int, cols: int, d: float, oversampling: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Return the visible codebook beam ``(u, v)`` ``(L,)`` of highest power for ``s (L, M)``."""
    u, v, vis = beam_grid(rows, cols, d, oversampling)
    p = np.where(vis, beam_power(s, rows, cols, oversampling), -np.inf)
    q = np.argmax(p, axis=-1)
    return u[q], v[q]


def _steer_uv(yz, u, v):
    """``exp(j 2 pi (u y + v z))`` ``(*, M)`` for spatial frequencies ``u, v (*)``."""
    return np.exp(2j * np.pi * (u[..., None] * yz[:, 0] + v[..., None] * yz[:, 1]))


def extract_angles(s: np.ndarray, yz: np.ndarray, rows: int, cols: int, d: float, *,
                   noise_var: np.ndarray, threshold: float, max_sources: int = 2,
                   oversampling: int = 4, cycles: int = 2
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(u, v, g)`` ``(L, max_sources)`` of the plane waves in signatures ``s (L, M)``.

    Successive 2-D ML extraction: the strongest source (FFT codebook peak, Newton refinement),
    then the next one in the residual, with joint least-squares amplitudes and each direction
    re-refined with the others subtracted (``cycles`` rounds). A source is kept when its SNR
    ``M |g|^2 / noise_var`` clears ``threshold``; the first one always is. Unused slots are
    NaN / 0. Sources one beamwidth apart or more are resolved.
    """
    L, M = s.shape
    U = np.full((L, max_sources), np.nan)
    V = np.full((L, max_sources), np.nan)
    G = np.zeros((L, max_sources), complex)
    fix_u, fix_v = cols == 1, rows == 1

    def lsq(uu, vv):
        A = _steer_uv(yz, np.nan_to_num(uu), np.nan_to_num(vv)) * np.isfinite(uu)[..., None]
        A = np.swapaxes(A, 1, 2)                                        # (L, M, n)
        Gm = np.einsum("lmn,lmp->lnp", np.conj(A), A) + 1e-9 * M * np.eye(A.shape[2])
        return A, np.linalg.solve(Gm, np.einsum("lmn,lm->ln", np.conj(A), s)[..., None])[..., 0]

    active = np.ones(L, bool)
    for n in range(max_sources):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        uu, vv = U[idx, :n + 1].copy(), V[idx, :n + 1].copy()
        A, g = lsq(uu, vv)
        resid = s[idx] - np.einsum("lmn,ln->lm", A, g)
        u0, v0 = coarse_uv(resid, rows, cols, d, oversampling)
        uu[:, n], vv[:, n], _ = refine_uv(resid, yz, u0, v0, fix_u=fix_u, fix_v=fix_v)
        for _ in range(cycles if n else 0):
            for j in range(n + 1):
                A, g = lsq(uu, vv)
                others = np.einsum("lmn,ln->lm", A, g) - A[:, :, j] * g[:, j, None]
                uu[:, j], vv[:, j], _ = refine_uv(s[idx] - others, yz, uu[:, j], vv[:, j],
                                                  fix_u=fix_u, fix_v=fix_v)
        A, g = lsq(uu, vv)
        keep = (M * np.abs(g[:, n]) ** 2 / noise_var[idx] >= threshold) | (n == 0)
        k = idx[keep]
        U[k, :n + 1], V[k, :n + 1], G[k, :n + 1] = uu[keep], vv[keep], g[keep]
        active[idx[~keep]] = False
    return U, V, G
