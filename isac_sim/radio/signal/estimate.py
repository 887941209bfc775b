"""The per-link estimator chain of the signal model: beam sweep, delays, angles, refinement.

:func:`estimate_links` takes the pilot responses ``Y (L, K, M, Mu)`` of ``L`` links (from
:func:`.synth.synthesize`) and returns each link's first-path estimate:

2. a digital beam sweep over the DFT codebook of both arrays, coherent over the pilots: the
   ``sweep_taps`` strongest delay taps of the per-element delay profiles are beamformed on
   every codebook beam; the best beams give coarse angles (:mod:`.beams`);
3. multipath delay extraction on the strongest beams' responses and first-path detection
   against the CFAR threshold (:mod:`.delay`);
4. the first path's spatial signature (least squares over the delays of every detected
   component), its AoA at the BS (and AoD at the UE) by 2-D ML around the best codebook beam;
5. re-beamforming towards the refined first-path angles and a final ML delay refinement there,
   so the delay sees the full array gain.

(Step 1, the synthesis, and step 6, the standard deviations, belong to :mod:`.model`.)
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

from .beams import beam_grid, beam_power, coarse_uv, extract_angles, refine_uv, uv_to_angles
from .delay import _basis, centred_freqs, cfar_threshold, extract_esprit, extract_ml, \
    first_delay_std_s, ls_amplitudes, newton_delay, residual_power
from .grid import PilotGrid
from .synth import element_yz, steering

_REFINE_OVERSAMPLING = 4       # codebook density of the angle search around the first path


def _k_of_uv(u, v):
    return np.stack([np.sqrt(np.clip(1 - u * u - v * v, 0, None)), u, v], -1)



def estimate_links(Y: np.ndarray, grid: PilotGrid, arr, ua, sig, gamma: float,
                   tau_start_s: float) -> dict:
    """Return per-link estimates of the first path from responses ``Y (L, K, M, Mu)``.

    Keys (each ``(L,)``): ``valid``, ``tau`` [s], ``theta_bs``/``phi_bs``, ``theta_ue``/
    ``phi_ue`` [rad] (NaN for a single-element UE), ``snr_post`` (linear, beamformed towards
    the first path), ``k_factor_db``, ``num_paths`` and the coarse ``beam_theta_bs``/
    ``beam_phi_bs`` of the sweep.
    """
    L, K, M, Mu = Y.shape
    bs_yz = element_yz(arr.rows, arr.cols, arr.spacing_wavelengths)
    ue_yz = element_yz(ua.rows, ua.cols, ua.spacing_wavelengths)
    O = sig.beam_oversampling
    # --- 2. beam sweep, coherent over the pilots: per-element delay profiles (IFFT, 2x
    # zero padding), the delay taps with most energy over the array, and the codebook beams
    # of those taps' spatial vectors (a delay x angle matched filter restricted to the taps)
    prof = sfft.ifft(Y, n=2 * K, axis=1)                               # (L, 2K, M, Mu)
    # tap ranking on the orthogonal (O = 1) DFT beams of both arrays: coherent over pilots
    # and elements, so it sees the full post-processing SNR (an energy sum over the elements
    # would gain only sqrt(M))
    grid5 = prof.reshape(L, 2 * K, arr.rows, arr.cols, ua.rows, ua.cols)
    energy = np.max(np.abs(sfft.fftn(grid5, axes=(2, 3, 4, 5))) ** 2, axis=(2, 3, 4, 5))
    del grid5
    T = min(sig.sweep_taps, 2 * K)
    taps = np.argpartition(-energy, T - 1, axis=1)[:, :T]
    Ys = np.take_along_axis(prof, taps[:, :, None, None], axis=1)       # (L, T, M, Mu)
    del prof
    ub, vb, visb = beam_grid(arr.rows, arr.cols, arr.spacing_wavelengths, O)
    if Mu > 1:
        uu, vu, visu = beam_grid(ua.rows, ua.cols, ua.spacing_wavelengths, O)
        Xb = np.swapaxes(Ys, -1, -2)                                     # (L, S, Mu, M)
        pb = _beam_fft(Xb, arr.rows, arr.cols, O)                        # (L, S, Mu, Qb)
        pbu = _beam_fft(np.swapaxes(pb, -1, -2), ua.rows, ua.cols, O)    # (L, S, Qb, Qu)
        power = np.max(np.abs(pbu) ** 2, axis=1)
        power = np.where(visu[None, None, :], power, -np.inf)
        qu_all = np.argmax(power, axis=2)                                # best UE beam per BS beam
        power = np.max(power, axis=2)
    else:
        power = np.max(beam_power(Ys[..., 0], arr.rows, arr.cols, O), axis=1)
        qu_all = np.zeros(power.shape, int)
        uu = vu = np.zeros(1)
        visu = np.ones(1, bool)
    power = np.where(visb, power, -np.inf)
    beams = _strongest_beams(power, ub, vb, arr, sig.delay_beams)       # (L, nb)
    Yf = Y.reshape(L, K, M * Mu)
    extract = extract_ml if sig.estimator == "ml" else extract_esprit
    # --- 3. delays on each of the strongest (distinct) beams; the first path is the earliest
    # component that any of them detects within the dynamic range of the strongest one
    # A secondary beam was picked *because* it looked strong somewhere in the sweep, so a noise
    # peak in it is the maximum over the whole delay x beam search: its components must clear
    # the CFAR threshold of that search (no selection bias), the primary beam's the plain one.
    n_vis = int(np.count_nonzero(visb)) * (int(np.count_nonzero(visu)) if Mu > 1 else 1)
    gamma_sec = max(gamma, cfar_threshold(K * n_vis, sig.false_alarm_prob))
    cand = []
    r = np.arange(L)
    for jb in range(beams.shape[1]):
        qb = beams[:, jb]
        qu = qu_all[r, qb]
        w_ue = steering(ue_yz, _k_of_uv(uu[qu], vu[qu])) / np.sqrt(Mu)   # (L, Mu)
        w_bs = steering(bs_yz, _k_of_uv(ub[qb], vb[qb])) / np.sqrt(M)    # (L, M)
        z = _combine(Yf, w_bs, w_ue)
        t, a = extract(z, grid.pilot_spacing_hz, threshold=gamma if jb == 0 else gamma_sec,
                       max_paths=sig.max_paths,
                       tau_start_s=tau_start_s, oversampling=sig.delay_oversampling)
        cand.append((t, a, w_bs, w_ue, qb))
    T = np.stack([c[0] for c in cand], 1)                                # (L, nb, P)
    A = np.stack([c[1] for c in cand], 1)
    pw = np.abs(A) ** 2
    strong = pw >= pw.max(axis=(1, 2), keepdims=True) * 10 ** (-sig.dynamic_range_db / 10)
    Tm = np.where(strong & np.isfinite(T), T, np.inf).reshape(L, -1)
    flat = np.argmin(Tm, axis=1)
    ok = np.isfinite(Tm[r, flat])
    jb_sel, j1 = np.unravel_index(flat, T.shape[1:])
    taus = T[r, jb_sel]
    w_bs = np.stack([c[2] for c in cand], 1)[r, jb_sel]
    w_ue = np.stack([c[3] for c in cand], 1)[r, jb_sel]
    u_bs0, v_bs0 = ub[beams[:, 0]], vb[beams[:, 0]]
    res = dict(valid=ok, tau=np.full(L, np.nan), theta_bs=np.full(L, np.nan),
               phi_bs=np.full(L, np.nan), theta_ue=np.full(L, np.nan),
               phi_ue=np.full(L, np.nan), snr_post=np.zeros(L), power_post=np.zeros(L),
               std_tau=np.full(L, np.nan), snr_elem_bs=np.zeros(L),
               k_factor_db=np.full(L, np.nan),
               num_paths=np.isfinite(taus).sum(axis=1))  # in the first-path beam
    th0, ph0 = uv_to_angles(u_bs0, v_bs0)
    res.update(beam_theta_bs=th0, beam_phi_bs=ph0)
    if not ok.any():
        return res
    i = np.flatnonzero(ok)
    res["num_paths"] = np.isfinite(taus).sum(axis=1)
    f = centred_freqs(K, grid.pilot_spacing_hz)
    tau_i, j1i = taus[i], j1[i]
    # --- 4. spatial signature of the first path: LS over every detected delay
    D = _basis(f, tau_i)                                                 # (n, K, P)
    G = np.einsum("lkn,lkp->lnp", np.conj(D), D) + 1e-9 * K * np.eye(D.shape[2])
    DhY = np.einsum("lkn,lkm->lnm", np.conj(D).astype(np.complex64), Yf[i]).astype(complex)
    Sg = np.linalg.solve(G, DhY)                                         # (n, P, M Mu)
    s1 = Sg[np.arange(len(i)), j1i].reshape(len(i), M, Mu)
    # the components' total received power over all elements (beam-independent): K-factor
    p_all = np.sum(np.abs(Sg) ** 2, axis=-1) * np.isfinite(tau_i)
    p1 = p_all[np.arange(len(i)), j1i]
    rest = p_all.sum(axis=1) - p1
    with np.errstate(divide="ignore"):
        res["k_factor_db"][i] = np.where(rest > 0, 10 * np.log10(p1 / np.where(rest > 0, rest,
                                                                              1.0)), np.inf)
    s_bs = np.einsum("lmn,ln->lm", s1, np.conj(w_ue[i]))
    # noise variance of the LS signature per element: diag((D^H D)^-1) of the first path
    # (1/K alone; more where another component shares its delay cell)
    nv = np.real(np.linalg.inv(G)[np.arange(len(i)), j1i, j1i])
    q_beams = (_REFINE_OVERSAMPLING * arr.rows) * (_REFINE_OVERSAMPLING * arr.cols)
    U, V, Gs = extract_angles(s_bs, bs_yz, arr.rows, arr.cols, arr.spacing_wavelengths,
                              noise_var=nv, threshold=cfar_threshold(q_beams,
                                                                     sig.false_alarm_prob),
                              max_sources=2, oversampling=_REFINE_OVERSAMPLING)
    # the first path's direction: the strongest plane wave at its delay (a second one in the
    # same delay cell, e.g. a ground bounce, is fitted jointly so it does not bias it)
    js = np.argmax(np.abs(Gs), axis=1)
    u1, v1 = U[np.arange(len(i)), js], V[np.arange(len(i)), js]
    # its per-element SNR in the signature, |gain|^2 / nv (thermal noise 1): the AoA bound's input
    snr_elem = np.abs(Gs[np.arange(len(i)), js]) ** 2 / np.maximum(nv, 1e-300)
    a1 = steering(bs_yz, _k_of_uv(u1, v1)) / np.sqrt(M)
    if Mu > 1:
        s_ue = np.einsum("lmn,lm->ln", s1, np.conj(a1))
        uu1, vu1 = coarse_uv(s_ue, ua.rows, ua.cols, ua.spacing_wavelengths,
                             _REFINE_OVERSAMPLING)
        uu1, vu1, _ = refine_uv(s_ue, ue_yz, uu1, vu1, fix_u=ua.cols == 1, fix_v=ua.rows == 1)
        b1 = steering(ue_yz, _k_of_uv(uu1, vu1)) / np.sqrt(Mu)
        res["theta_ue"][i], res["phi_ue"][i] = uv_to_angles(uu1, vu1)
    else:
        b1 = np.ones((len(i), 1))
    # --- 5. re-beamform towards the first path and extract the components again there: in
    # the beam where the first path is strongest, a path merged with it in another beam (a
    # ground bounce, a reflection off the next wall) separates, and a first path taken from a
    # weaker beam is re-estimated with full gain. The component nearest the selected first
    # path (within half a resolution cell) is the first path; without one, its delay is
    # refined alone with the other components subtracted.
    z1 = _combine(Yf[i], a1, b1)
    r_i = np.arange(len(i))
    t_sel = tau_i[r_i, j1i]
    cell = 1.0 / (K * grid.pilot_spacing_hz)
    c = ls_amplitudes(z1, f, tau_i)
    others = np.einsum("lkn,ln->lk", D, c) - D[r_i, :, j1i] * c[r_i, j1i, None]
    t1 = newton_delay(z1 - others, f, t_sel)
    tau_i = tau_i.copy()
    tau_i[r_i, j1i] = t1
    # the extraction's threshold is on the disturbance floor left by the sweep's components
    # (thermal unless phase-noise ICI raises it: ICI is no path)
    level = np.ceil(np.log2(np.maximum(residual_power(z1, f, tau_i), 1.0)))
    t_b = np.full((len(i), sig.max_paths), np.nan)
    for lvl in np.unique(level):
        rows = np.flatnonzero(level == lvl)
        t_b[rows], _ = extract(z1[rows], grid.pilot_spacing_hz, threshold=gamma * 2.0 ** lvl,
                               max_paths=sig.max_paths, tau_start_s=tau_start_s,
                               oversampling=sig.delay_oversampling)
    dist = np.where(np.isfinite(t_b), np.abs(t_b - t_sel[:, None]), np.inf)
    jn = np.argmin(dist, axis=1)
    near = dist[r_i, jn] < 0.5 * cell
    # the final components: this beam's, plus the sweep beam's that it does not see (paths
    # from other directions, attenuated here, still leak into the LS signature if left out)
    seen = np.any(np.abs(tau_i[:, :, None] - t_b[:, None, :]) < 0.5 * cell, axis=2)
    extra = np.where(near[:, None] & ~seen, tau_i, np.nan)
    tau_fit = np.concatenate([np.where(near[:, None], t_b, np.nan), extra], axis=1)
    tau_fit[~near, :tau_i.shape[1]] = tau_i[~near]
    j_first = np.where(near, jn, j1i)
    t1 = tau_fit[r_i, j_first]
    # --- 6. the first path's amplitude, disturbance and delay bound in the beam towards it
    # (its angles stay those of step 4: a second signature fit over this beam's components
    # was tried and biased the azimuth of links with a reflection half a beamwidth away)
    c = ls_amplitudes(z1, f, tau_fit)
    # disturbance power per pilot from the fit residual: the thermal floor (1) unless phase
    # noise ICI or unresolved residue raise it, which then lowers the SNR behind the stds
    s2 = np.maximum(1.0, residual_power(z1, f, tau_fit, c))
    c1 = c[r_i, j_first]
    res["tau"][i] = t1
    res["snr_post"][i] = K * np.abs(c1) ** 2 / s2
    rest_frac = np.where(p1 > 0, rest / np.where(p1 > 0, p1, 1.0), 0.0)
    res["power_post"][i] = K * np.abs(c1) ** 2 * (1.0 + rest_frac)
    res["std_tau"][i] = first_delay_std_s(f, tau_fit, c, j_first, s2)
    # per-element SNR behind the AoA bound: the signature's, over the disturbance
    res["snr_elem_bs"][i] = snr_elem / s2
    res["theta_bs"][i], res["phi_bs"][i] = uv_to_angles(u1, v1)
    return res


def _strongest_beams(power: np.ndarray, u: np.ndarray, v: np.ndarray, arr, n: int
                     ) -> np.ndarray:
    """Return ``(L, n)`` codebook indices of the ``n`` strongest beams at least a beamwidth
    apart (non-maximum suppression); where fewer exist the strongest repeats."""
    p = power.copy()
    bw_u = 1.0 / (arr.cols * arr.spacing_wavelengths)
    bw_v = 1.0 / (arr.rows * arr.spacing_wavelengths)
    out = np.empty((p.shape[0], n), int)
    for j in range(n):
        q = np.argmax(p, axis=1)
        dead = ~np.isfinite(p[np.arange(len(q)), q])
        out[:, j] = np.where(dead, out[:, 0] if j else q, q)
        near = (np.abs(u[None, :] - u[q][:, None]) < bw_u) & (np.abs(v[None, :] - v[q][:, None])
                                                              < bw_v)
        p = np.where(near, -np.inf, p)
    return out


def _combine(Yf: np.ndarray, w_bs: np.ndarray, w_ue: np.ndarray) -> np.ndarray:
    """Return ``(L, K)`` beamformed responses ``(w_bs kron w_ue)^H y_k`` of ``Yf (L, K, M Mu)``
    (complex64 product, complex128 result)."""
    w = (w_bs[:, :, None] * w_ue[:, None, :]).reshape(len(w_bs), -1)
    return np.einsum("lkm,lm->lk", Yf, np.conj(w).astype(np.complex64)).astype(complex)


def _beam_fft(x, rows, cols, O):
    """Codebook responses ``a_q^H x`` up to unit-modulus factors, ``(*, Q)`` for ``x (*, M)``."""
    pr = O * rows if rows > 1 else 1
    pc = O * cols if cols > 1 else 1
    X = sfft.fft2(np.conj(x).reshape(x.shape[:-1] + (rows, cols)), s=(pr, pc))
    return np.conj(X).reshape(x.shape[:-1] + (pr * pc,)) / np.sqrt(rows * cols)
