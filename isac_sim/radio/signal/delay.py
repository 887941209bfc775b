"""Multipath delay estimation on a beamformed OFDM response, and first-path detection.

Model of one link's beamformed response at ``K`` pilots (noise variance 1 per pilot):
``z_k = sum_l c_l exp(-j 2 pi f_k tau_l) + w_k`` with centred pilot frequencies ``f_k``
(a common frequency offset only rotates the unknown amplitudes). Estimators:

- ``ml``: successive extraction: the strongest component of the residual is found on a
  zero-padded IFFT grid and refined by Newton's method on the periodogram (the single-path
  ML); then all delays are refined jointly by Levenberg-Marquardt with the amplitudes
  projected out (variable projection), which converges where coordinate-wise RELAX updates
  (Li & Stoica 1996) crawl for paths closer than a resolution cell. Extraction stops when a
  new component's SNR ``K |c|^2`` falls below the detection threshold, when it lands within a
  quarter resolution cell of another one (a fit artefact), or at ``max_paths``.
- ``esprit``: forward-backward smoothed ESPRIT on the pilot sequence initialises the delays
  (model order from the eigenvalues against the threshold), followed by the same joint
  refinement, which makes it asymptotically ML too.

With sidelobes subtracted along with the strong component, a weak early path left in the
residual is found if its own SNR clears the threshold and missed otherwise, as in a receiver
with successive interference cancellation.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

_RIDGE = 1e-9
_MIN_SEP_CELLS = 0.25   # components closer than this many resolution cells 1/(K df) are one


def _min_separation(tau: np.ndarray) -> np.ndarray:
    """Return ``(L,)`` the smallest distance between the finite delays of each row (inf if
    fewer than two): closer pairs are a fit artefact (near-cancelling amplitudes), not paths."""
    t = np.where(np.isfinite(tau), tau, np.nan)
    d = np.abs(t[:, :, None] - t[:, None, :])
    n = tau.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    if n < 2:
        return np.full(len(t), np.inf)
    return np.min(np.where(np.isnan(d), np.inf, d), axis=(1, 2))


def centred_freqs(K: int, spacing_hz: float) -> np.ndarray:
    """Return ``(K,)`` pilot frequencies centred on their mean [Hz]."""
    return (np.arange(K) - (K - 1) / 2) * spacing_hz


def cfar_threshold(num_cells: int, false_alarm_prob: float) -> float:
    """Return the linear threshold on a component SNR ``|g|^2 / K`` that noise alone crosses
    with probability ``false_alarm_prob`` over ``num_cells`` resolution cells.

    The estimator maximises the periodogram over continuous delay, not over the ``K`` FFT
    cells, so more than ``num_cells`` independent chances count: by Rice's up-crossing rate of
    a chi-square(2) process with the spectrum of ``K`` flat pilots, about
    ``num_cells * sqrt(pi gamma / 3)`` at threshold ``gamma`` (solved by fixed point).
    """
    g = float(np.log(num_cells / false_alarm_prob))
    for _ in range(4):
        g = float(np.log(num_cells * np.sqrt(np.pi * g / 3.0) / false_alarm_prob))
    return g


def _basis(f: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``exp(-j 2 pi f tau)``: ``tau (L, n)`` -> ``(L, K, n)``; NaN delays give zero columns."""
    ok = np.isfinite(tau)
    D = np.exp(-2j * np.pi * f[None, :, None] * np.where(ok, tau, 0.0)[:, None, :])
    return D * ok[:, None, :]


def ls_amplitudes(z: np.ndarray, f: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Return least-squares amplitudes ``(L, n)`` of delays ``tau (L, n)`` (NaN: unused)."""
    D = _basis(f, tau)
    G = np.einsum("lkn,lkp->lnp", np.conj(D), D)
    n = tau.shape[1]
    G = G + (_RIDGE * f.size) * np.eye(n)
    b = np.einsum("lkn,lk->ln", np.conj(D), z)
    return np.linalg.solve(G, b[..., None])[..., 0]


def newton_delay(r: np.ndarray, f: np.ndarray, tau0: np.ndarray, *, iterations: int = 5
                 ) -> np.ndarray:
    """Return delays ``(L,)`` maximising ``|sum_k r_k exp(j 2 pi f_k tau)|^2`` near ``tau0``.

    Newton's method on the periodogram with step halving, started within the main lobe.
    """
    w = 2 * np.pi * f
    tau = tau0.astype(float).copy()

    def ev(t):
        e = r * np.exp(1j * w[None, :] * t[:, None])
        g, g1, g2 = e.sum(1), (1j * w * e).sum(1), (-(w ** 2) * e).sum(1)
        return (np.abs(g) ** 2, 2 * np.real(np.conj(g) * g1),
                2 * np.real(np.abs(g1) ** 2 + np.conj(g) * g2))

    fv, d1, d2 = ev(tau)
    lobe = 0.25 / (f.max() - f.min() + 1e-300)
    for _ in range(iterations):
        step = np.where(d2 < 0, -d1 / np.where(d2 < 0, d2, -1.0), np.sign(d1) * 0.1 * lobe)
        step = np.clip(step, -lobe, lobe)
        for _h in range(4):
            tn = tau + step
            fn, n1, n2 = ev(tn)
            better = fn >= fv
            tau = np.where(better, tn, tau)
            fv = np.where(better, fn, fv)
            d1, d2 = np.where(better, n1, d1), np.where(better, n2, d2)
            step = np.where(better, 0.0, 0.5 * step)
            if not np.any(step):
                break
    return tau


def _grid_peak(r: np.ndarray, spacing_hz: float, tau_start: float, oversampling: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(tau (L,), power (L,))`` of the largest cell of the zero-padded delay profile
    ``|sum_k r_k exp(j 2 pi k df tau)|^2 / K`` over ``[tau_start, tau_start + 1/df)``."""
    L, K = r.shape
    Q = oversampling * K
    k = np.arange(K)
    x = r * np.exp(2j * np.pi * k * spacing_hz * tau_start)
    prof = np.abs(sfft.ifft(x, n=Q, axis=1) * Q) ** 2 / K
    i = np.argmax(prof, axis=1)
    return tau_start + i / (Q * spacing_hz), prof[np.arange(L), i]


def _residual_energy(z: np.ndarray, f: np.ndarray, tau: np.ndarray,
                     amp: np.ndarray | None = None) -> np.ndarray:
    """Return ``(L,)`` ``|z - D(tau) a|^2`` of the fit of delays ``tau (L, n)`` (NaN: unused)
    to ``z (L, K)``, ``a`` = ``amp`` or the LS amplitudes."""
    a = ls_amplitudes(z, f, tau) if amp is None else amp
    return np.sum(np.abs(z - np.einsum("lkn,ln->lk", _basis(f, tau), a)) ** 2, axis=1)


def residual_power(z: np.ndarray, f: np.ndarray, tau: np.ndarray,
                   amp: np.ndarray | None = None) -> np.ndarray:
    """Return ``(L,)`` the residual power per pilot of the fit of delays ``tau (L, n)`` (NaN:
    unused) to ``z (L, K)`` per degree of freedom, ``|z - D(tau) a|^2 / (K - n)`` (``amp``:
    the fit's amplitudes, else the LS ones): the disturbance floor that unresolved residue
    or phase-noise ICI leave above the thermal noise (1)."""
    return _residual_energy(z, f, tau, amp) / np.maximum(z.shape[1]
                                                         - np.isfinite(tau).sum(axis=1), 1)


def _wrap(tau, tau_start, period):
    return tau_start + np.mod(tau - tau_start, period)


def _ls_from(D: np.ndarray, z: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(G, amp)``: the Gram matrix ``D^H D + ridge I`` and LS amplitudes of ``z``."""
    G = np.einsum("lkn,lkp->lnp", np.conj(D), D) + ridge * np.eye(D.shape[2])
    b = np.einsum("lkn,lk->ln", np.conj(D), z)
    return G, np.linalg.solve(G, b[..., None])[..., 0]


def joint_refine(z: np.ndarray, f: np.ndarray, tau: np.ndarray, *, iterations: int = 8
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(tau, amp)`` ``(L, n)``: all delays refined jointly by Levenberg-Marquardt on
    ``|z - D(tau) amp|^2`` with the amplitudes eliminated (variable projection, Kaufman's
    Jacobian). NaN delays are unused slots. Joint steps converge where coordinate-wise
    (RELAX) updates of paths closer than the resolution crawl, and an unconverged fit would
    leave a residual that looks like extra paths. A row stops once its accepted step is below
    1e-5 of a resolution cell."""
    tau = tau.copy()
    n = tau.shape[1]
    ridge = _RIDGE * f.size
    w = -2j * np.pi * f
    tol = 1e-5 / (np.ptp(f) + 1e-300)
    sep_min = _MIN_SEP_CELLS / (np.ptp(f) + 1e-300)
    eye = np.eye(n)

    def evaluate(t, zl):
        D = _basis(f, t)
        G, a = _ls_from(D, zl, ridge)
        r = zl - np.einsum("lkn,ln->lk", D, a)
        return D, G, a, r, np.sum(np.abs(r) ** 2, axis=1)

    live = np.flatnonzero(np.isfinite(tau).any(axis=1))
    D, G, a, r, cost = evaluate(tau[live], z[live])
    lam = np.full(live.size, 1e-3)
    for _ in range(iterations):
        if not live.size:
            break
        use = np.isfinite(tau[live])
        J = w[None, :, None] * D * a[:, None, :]                        # (l, K, n)
        DhJ = np.einsum("lkn,lkp->lnp", np.conj(D), J)
        # Kaufman: J_p = J - D G^-1 D^H J, so J_p^H J_p = J^H J - (D^H J)^H G^-1 D^H J and
        # J_p^H r = J^H r (D^H r = 0 at the LS amplitudes)
        A = np.real(np.einsum("lkn,lkp->lnp", np.conj(J), J)
                    - np.einsum("lqn,lqp->lnp", np.conj(DhJ), np.linalg.solve(G, DhJ)))
        g = np.real(np.einsum("lkn,lk->ln", np.conj(J), r))
        A = np.where(use[:, :, None] & use[:, None, :], A, 0.0) + (~use)[..., None] * eye
        g = np.where(use, g, 0.0)
        Ad = A + lam[:, None, None] * np.diagonal(A, axis1=1, axis2=2)[:, :, None] * eye
        step = np.where(use, np.linalg.solve(Ad, g[..., None])[..., 0], 0.0)
        trial = tau[live] + step
        Dt, Gt, at, rt, ct = evaluate(trial, z[live])
        acc = ct < cost
        # no step into a collapse: two components closer than _MIN_SEP_CELLS act as a delay
        # derivative (huge antiphase amplitudes) that fits any spread cluster better than its
        # paths do, so the fit would slide there and the extraction stop with one merged
        # component (three comparable paths within 1.5 cells: a 50 cm early ghost first path)
        acc &= (_min_separation(trial) >= sep_min) | (_min_separation(tau[live]) < sep_min)
        tau[live[acc]] = trial[acc]
        D, G, a, r = (np.where(acc[:, None, None], Dt, D), np.where(acc[:, None, None], Gt, G),
                      np.where(acc[:, None], at, a), np.where(acc[:, None], rt, r))
        cost = np.where(acc, ct, cost)
        lam = np.where(acc, np.maximum(lam * 0.2, 1e-9), lam * 10.0)
        done = (acc & np.all(np.abs(step) < tol, axis=1)) | (lam > 1e9)
        keep = ~done
        live, D, G, a, r, cost, lam = (live[keep], D[keep], G[keep], a[keep], r[keep],
                                       cost[keep], lam[keep])
    return tau, ls_amplitudes(z, f, tau)


def _relax(z, f, tau, amp, cycles, period, tau_start):
    """Refine all delays jointly (``cycles`` rounds of :func:`joint_refine`) and wrap them into
    the delay window."""
    for _ in range(cycles):
        tau, amp = joint_refine(z, f, tau, iterations=10)
        tau = np.where(np.isfinite(tau), _wrap(tau, tau_start, period), np.nan)
    return tau, ls_amplitudes(z, f, tau)


def extract_ml(z: np.ndarray, spacing_hz: float, *, threshold: float, max_paths: int,
               tau_start_s: float, oversampling: int = 8, cycles: int = 1
               ) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(tau (L, max_paths), amp (L, max_paths))`` of the detected components.

    ``z (L, K)`` beamformed responses with unit noise variance, pilots spaced ``spacing_hz``.
    Undetected slots are NaN (delay) and 0 (amplitude). ``threshold`` is linear, on the
    component SNR ``K |amp|^2``.
    """
    L, K = z.shape
    f = centred_freqs(K, spacing_hz)
    period = 1.0 / spacing_hz
    tau = np.full((L, max_paths), np.nan)
    amp = np.zeros((L, max_paths), complex)
    active = np.ones(L, bool)
    for slot in range(max_paths):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        zt, tt, at = z[idx], tau[idx, :slot + 1].copy(), amp[idx, :slot + 1].copy()
        resid = zt - np.einsum("lkn,ln->lk", _basis(f, tt), at)
        t0, _ = _grid_peak(resid, spacing_hz, tau_start_s, oversampling)
        # the grid uses uncentred frequencies k df; the centring only rotates the phase
        tt[:, slot] = _wrap(newton_delay(resid, f, t0), tau_start_s, period)
        at = ls_amplitudes(zt, f, tt)
        tt, at = _relax(zt, f, tt, at, cycles, period, tau_start_s)
        snr = K * np.abs(at) ** 2
        cell = 1.0 / (K * spacing_hz)
        apart = _min_separation(tt) >= _MIN_SEP_CELLS * cell
        # a new component that the joint fit pulled onto an earlier one (paths closer than a
        # cell, e.g. three within one and a half) is tried once more as a split of that one:
        # both started half a cell apart around it. Kept if the pair is apart, each clears
        # the threshold and the fit's residual drops by at least the threshold (the energy
        # any one component must explain), else the link stops as before.
        if slot > 0 and np.any(~apart):
            bad = np.flatnonzero(~apart)
            tb, ab = tt[bad].copy(), at[bad].copy()
            d = np.abs(tb[:, :slot] - tb[:, slot, None])
            jn = np.nanargmin(np.where(np.isfinite(d), d, np.inf), axis=1)
            rb = np.arange(bad.size)
            centre = tb[rb, jn].copy()
            tb[rb, jn] = centre - 0.25 * cell
            tb[:, slot] = centre + 0.25 * cell
            ab = ls_amplitudes(zt[bad], f, tb)
            tb, ab = _relax(zt[bad], f, tb, ab, cycles, period, tau_start_s)
            prev = np.where(np.arange(tt.shape[1]) < slot, tau[idx[bad], :slot + 1], np.nan)
            r_prev = _residual_energy(zt[bad], f, prev)
            r_new = _residual_energy(zt[bad], f, tb)
            good = ((_min_separation(tb) >= _MIN_SEP_CELLS * cell)
                    & np.all((K * np.abs(ab) ** 2 >= threshold) | ~np.isfinite(tb), axis=1)
                    & (r_prev - r_new >= threshold))
            g = bad[good]
            tt[g], at[g] = tb[good], ab[good]
            snr = K * np.abs(at) ** 2
            apart[g] = True
        keep = (snr[:, slot] >= threshold) & apart
        # a rejected component is dropped and the earlier fit kept; the link stops there
        ok = idx[keep]
        tau[ok, :slot + 1], amp[ok, :slot + 1] = tt[keep], at[keep]
        active[idx[~keep]] = False
    return tau, amp


def first_delay_std_s(f: np.ndarray, tau: np.ndarray, amp: np.ndarray, j: np.ndarray,
                     noise_var: np.ndarray) -> np.ndarray:
    """Return ``(n,)`` the CRLB std [s] of delay ``tau[l, j[l]]`` in the model
    ``z = sum_p amp_p exp(-j 2 pi f tau_p) + w``, ``w ~ CN(0, noise_var)`` per pilot, with all
    other delays and every complex amplitude unknown (nuisance): ``var = noise_var / 2
    [A^-1]_jj``, ``A = Re(J^H P_D^perp J)``, ``J_p = -j 2 pi f amp_p d_p`` (Kay, Fundamentals
    of Statistical Signal Processing I, §3.9 / 8.9: the complex-amplitude columns projected
    out). One component alone gives :func:`isac_sim.radio.crlb.pilot_delay_std_s`; a second
    one within a resolution cell raises it, as it raises the error of any estimator of it.
    ``tau (n, P)`` (NaN: unused slot), ``amp (n, P)``, ``j (n,)``, ``noise_var (n,)``."""
    n, P = tau.shape
    use = np.isfinite(tau)
    D = _basis(f, tau)
    J = (-2j * np.pi * f)[None, :, None] * D * amp[:, None, :]
    G = np.einsum("lkn,lkp->lnp", np.conj(D), D) + (1e-9 * f.size) * np.eye(P)
    DhJ = np.einsum("lkn,lkp->lnp", np.conj(D), J)
    A = np.real(np.einsum("lkn,lkp->lnp", np.conj(J), J)
                - np.einsum("lqn,lqp->lnp", np.conj(DhJ), np.linalg.solve(G, DhJ)))
    A = np.where(use[:, :, None] & use[:, None, :], A, 0.0) + (~use)[..., None] * np.eye(P)
    with np.errstate(invalid="ignore"):
        inv = np.linalg.inv(A + 1e-30 * np.eye(P))
        var = noise_var / 2.0 * inv[np.arange(n), j, j]
    return np.where(var > 0, np.sqrt(np.maximum(var, 0.0)), np.inf)


def esprit_delays(z: np.ndarray, spacing_hz: float, *, threshold: float, max_paths: int,
                  tau_start_s: float, subarray: int | None = None) -> np.ndarray:
    """Return ESPRIT delay estimates ``(L, max_paths)`` (NaN-padded), strongest first.

    Forward-backward spatially smoothed covariance of length-``subarray`` windows of ``z``
    (default ``min(K // 2, 64)``); the model order is the number of eigenvalues whose implied
    component SNR ``K (lambda - 1) / subarray`` clears ``threshold``.
    """
    L, K = z.shape
    Ls = int(subarray or min(K // 2, 64))
    n_win = K - Ls + 1
    idx = np.arange(Ls)[None, :] + np.arange(n_win)[:, None]          # (n_win, Ls)
    X = z[:, idx]                                                     # (L, n_win, Ls)
    R = np.einsum("lwi,lwj->lij", X, np.conj(X)) / n_win
    R = 0.5 * (R + np.conj(R[:, ::-1, ::-1]))           # forward-backward: J R* J
    lam, V = np.linalg.eigh(R)                                         # ascending
    lam, V = lam[:, ::-1], V[:, :, ::-1]
    snr = K * (lam - 1.0) / Ls
    order = np.minimum(np.sum(snr >= threshold, axis=1), min(max_paths, Ls - 1))
    out = np.full((L, max_paths), np.nan)
    period = 1.0 / spacing_hz
    for n in range(1, int(order.max(initial=0)) + 1):
        sel = np.flatnonzero(order == n)
        if not sel.size:
            continue
        Es = V[sel, :, :n]
        Phi = np.linalg.pinv(Es[:, :-1, :]) @ Es[:, 1:, :]
        ev = np.linalg.eigvals(Phi)                                   # exp(-j 2 pi df tau)
        t = -np.angle(ev) / (2 * np.pi * spacing_hz)
        out[sel, :n] = _wrap(t, tau_start_s, period)
    return out


def extract_esprit(z: np.ndarray, spacing_hz: float, *, threshold: float, max_paths: int,
                   tau_start_s: float, cycles: int = 1, **_) -> tuple[np.ndarray, np.ndarray]:
    """ESPRIT-initialised version of :func:`extract_ml` (same outputs)."""
    K = z.shape[1]
    f = centred_freqs(K, spacing_hz)
    tau = esprit_delays(z, spacing_hz, threshold=threshold, max_paths=max_paths,
                        tau_start_s=tau_start_s)
    amp = ls_amplitudes(z, f, tau)
    tau, amp = _relax(z, f, tau, amp, cycles, 1.0 / spacing_hz, tau_start_s)
    weak = K * np.abs(amp) ** 2 < threshold
    tau = np.where(weak, np.nan, tau)
    amp = np.where(weak, 0.0, ls_amplitudes(z, f, tau))
    return tau, amp


def first_path(tau: np.ndarray) -> np.ndarray:
    """Return the slot ``(L,)`` of the earliest detected component (-1 where none)."""
    has = np.isfinite(tau).any(axis=1)
    return np.where(has, np.argmin(np.where(np.isfinite(tau), tau, np.inf), axis=1), -1)
