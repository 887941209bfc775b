"""The geometric model's realistic receiver: what the signal chain's estimator makes of a link's
traced paths, without synthesising the channel (``measurement.geometric.receiver: realistic``).

The ideal receiver (``ideal``) reports the earliest path above ``detection_snr_db`` at its own
delay and direction, with CRLB-sized errors, however close the next path is. This one follows
the signal chain (:mod:`isac_sim.radio.signal`) step by step, in closed form per link:

1. **Sweep and beams.** The chain ranks its delay taps by their energy on the orthogonal DFT
   beams and keeps ``signal.sweep_taps``: a path whose tap energy (with the orthogonal grid's
   scalloping and the tap grid's straddle loss) falls below the ``sweep_taps``-th largest of
   the ``K M`` noise cells is not swept. Delays are extracted only in the ``signal.delay_beams``
   strongest beams (at least a beamwidth apart): paths outside all of them are not seen. A
   path ``q`` seen in the beam steered at path ``p`` keeps the array factors of both arrays,
   ``alpha_q AF(k_p, k_q)``; the sweep measures ``p`` in the best of the 2 x 2 codebook beams
   around it (``signal.beam_oversampling``), their noises correlated by the beams' overlap.
2. **Resolution.** In ``p``'s beam the paths within one resolution cell ``1/B`` of ``tau_p`` act
   on its delay through the pilot grid's delay kernel
   ``R(d) = sin(pi K df d) / (K sin(pi df d))`` (``K`` pilots ``df`` apart). A one-component ML
   fit of their sum ``y(tau) = sum_q alpha_q R(tau - tau_q)`` peaks at ``tau_hat``, amplitude
   ``y(tau_hat)``. If the residual still holds a component above the threshold, the chain's
   successive extraction takes a second one and resolves them: ``p`` keeps its own delay, with
   the delay CRLB that has the other paths as nuisance parameters. Otherwise the merged,
   biased component is what the chain reports. Where another path the beam sees above the
   threshold lies within two cells (three comparable paths defeat the two-path picture), the
   chain's own delay extraction (:func:`isac_sim.radio.signal.delay.extract_ml`) runs on the
   beam's pilot response with noise, and its earliest component is the first path.
3. **Detection.** A component of amplitude ``c`` is detected when its measured power
   ``max_b |sqrt(K) c AF_b + w_b|^2`` (step 1's codebook beams; the nearest beam's noise is the
   one its tap saw) clears the chain's CFAR threshold
   (:func:`isac_sim.radio.signal.grid.detection_threshold`: ``signal.false_alarm_prob`` over
   its pilots and beams, or ``detection_snr_db`` if higher; components outside the sweep's
   strongest beam face the threshold of the whole delay x beam search, as in the chain). The
   first path is the earliest detected component within ``signal.dynamic_range_db`` of the
   strongest.
4. **Threshold region.** Noise alone crosses the threshold with probability ``P_fa`` per link
   search; such a false alarm, uniform over the delay window, becomes the first path when it
   falls before the true one (the outliers of the threshold effect; a link with no detected
   path reports one at that rate too).
5. **Angles.** A merged component's spatial signature ``sum_q alpha_q R(tau_hat - tau_q) a(k_q)``
   gives its AoA by the chain's own 2-D ML extraction (:func:`isac_sim.radio.signal.beams.
   extract_angles`, the strongest plane wave); on a crowded link (step 2) each path enters the
   signature with its share of the first component in the LS fit over the extracted delays; a
   resolved or lone path keeps its direction.
   A planar array cannot tell front from back: every estimate is the front-side mirror
   (``phi -> pi - phi`` for ``|phi| > pi/2``), as the chain's are.

Errors on top: Gaussian at the CRLB of the component's true SNR (a crowded link's delay
carries the extraction's own noise instead); the reported stds and SNR are those of its
*measured* power (what a receiver knows). Calibrated against the signal chain on
the same traced links in ``benchmarks/geometric_vs_signal.py`` (docs/radio.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .crlb import pilot_delay_std_s
from .models import unit_vector
from .signal.beams import beam_grid, extract_angles, refine_uv, uv_to_angles
from .signal.delay import cfar_threshold, centred_freqs, extract_ml, first_delay_std_s, \
    residual_power
from .signal.grid import PilotGrid
from .signal.synth import element_yz, steering

_GRID_STEPS = 48          # delay grid of the merged-component search per resolution cell
_REFINE_OVERSAMPLING = 4  # as the signal chain's angle refinement


def dirichlet(x: np.ndarray, n: int) -> np.ndarray:
    """Return ``sin(pi n x) / (n sin(pi x))`` (1 at integer ``x``): the normalised response of
    ``n`` evenly spaced, centred unit phasors at phase step ``2 pi x``."""
    x = np.asarray(x, dtype=float)
    s = np.sin(np.pi * x)
    small = np.abs(s) < 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.sin(np.pi * n * x) / (n * np.where(small, 1.0, s))
    # at integer x the limit is cos(pi n x) / cos(pi x) = (+-1)^(n-1)
    return np.where(small, np.cos(np.pi * n * x) / np.cos(np.pi * x), out)


def upa_factor(du: np.ndarray, dv: np.ndarray, rows: int, cols: int, d: float) -> np.ndarray:
    """Return the normalised array factor ``a(u, v)^H a(u + du, v + dv) / M`` of a centred UPA
    (real: the element grid is symmetric), ``du`` along its ``cols``, ``dv`` its ``rows``."""
    return dirichlet(d * du, cols) * dirichlet(d * dv, rows)


def codebook_loss(u: np.ndarray, v: np.ndarray, rows: int, cols: int, d: float,
                  oversampling: int) -> np.ndarray:
    """Return the power factor ``|AF|^2 <= 1`` of the DFT codebook beam nearest to ``(u, v)``
    (the sweep's scalloping loss; beam spacing ``1 / (O n d)`` per axis)."""
    def offset(x, n):
        step = 1.0 / (oversampling * n * d)
        return x - step * np.round(x / step) if n > 1 else np.zeros_like(x)
    return upa_factor(offset(u, cols), offset(v, rows), rows, cols, d) ** 2


def codebook_power(u: np.ndarray, v: np.ndarray, snr: np.ndarray, w0: np.ndarray, rows: int,
                   cols: int, d: float, oversampling: int, rng: np.random.Generator
                   ) -> np.ndarray:
    """Return the power ``max_b |sqrt(snr) AF_b + w_b|^2`` the sweep measures for a plane wave at
    ``(u, v)`` of post-processing SNR ``snr`` (all ``(L, P)``): the best of the (up to 2 x 2)
    DFT codebook beams around it, ``AF_b`` its array factor towards beam ``b``, the beams'
    noises ``w_b`` complex Gaussian with the beams' mutual array factors as correlations, the
    nearest beam's equal to ``w0`` (``(L, P)``, shared with the caller's other statistics).
    Draws ``(L, P, n_beams - 1)`` complex from ``rng``."""
    def around(x, n):
        if n == 1:
            return np.zeros(x.shape + (1,))
        step = 1.0 / (oversampling * n * d)
        lo = step * np.floor(x / step)
        two = np.stack([lo, lo + step], -1)
        # nearest first
        swap = np.abs(x - two[..., 1]) < np.abs(x - two[..., 0])
        return np.where(swap[..., None], two[..., ::-1], two)
    bu, bv = around(u, cols), around(v, rows)
    BU = np.repeat(bu, bv.shape[-1], axis=-1)
    BV = np.tile(bv, bu.shape[-1])
    nb = BU.shape[-1]
    af = upa_factor(BU - u[..., None], BV - v[..., None], rows, cols, d)     # (L, P, nb)
    C = upa_factor(BU[..., :, None] - BU[..., None, :], BV[..., :, None] - BV[..., None, :],
                   rows, cols, d)
    Lc = np.linalg.cholesky(C + 1e-9 * np.eye(nb))
    z = np.concatenate([w0[..., None], (rng.standard_normal(u.shape + (nb - 1,))
                                        + 1j * rng.standard_normal(u.shape + (nb - 1,)))
                        / np.sqrt(2)], -1)
    w = np.einsum("...ij,...j->...i", Lc, z)
    return np.max(np.abs(np.sqrt(snr)[..., None] * af + w) ** 2, axis=-1)


@dataclass(frozen=True)
class ReceiverResult:
    """The first-path estimates of ``L`` links (each ``(L,)``; NaN where not detected).

    ``tau_s`` [s] without clock offsets; ``k_bs`` / ``k_ue`` ``(L, 3)`` the estimated local
    directions (before the front-side mirror, which the geometric model applies); ``snr_true`` the component's true post-processing SNR and
    ``snr_meas`` its measured one (linear); ``std_tau_s`` the delay CRLB at the true SNR
    (nuisance paths included where resolved), ``std_tau_meas_s`` the same at the measured SNR;
    ``path`` the traced path (slot) the estimate belongs to (-1: a false alarm);
    ``merged`` whether another path shares the component; ``false_alarm``; ``detected``
    ``(L, P)`` the components detected in the search (the multipath a receiver sees);
    ``snr_elem_bs`` the per-element SNR of a crowded link's first component in its LS
    spatial signature over the extracted delays, over the fit's residual floor ``s2``,
    ``|g|^2 / (M_bs nv s2)`` (the chain's AoA-bound input: lower than the post-processing SNR
    over ``M_bs`` where another component shares the delay cell; NaN on other links).
    """

    valid: np.ndarray
    tau_s: np.ndarray
    noise_std_s: np.ndarray
    k_bs: np.ndarray
    k_ue: np.ndarray
    snr_true: np.ndarray
    snr_meas: np.ndarray
    std_tau_s: np.ndarray
    std_tau_meas_s: np.ndarray
    path: np.ndarray
    merged: np.ndarray
    crowded: np.ndarray
    false_alarm: np.ndarray
    detected: np.ndarray
    snr_elem_bs: np.ndarray


def _visible_beams(arr, oversampling: int) -> int:
    """The number of visible beams of an array's DFT codebook (:func:`beam_grid`)."""
    return int(np.count_nonzero(beam_grid(arr.rows, arr.cols, arr.spacing_wavelengths,
                                           oversampling)[2]))


def _beam_members(k: np.ndarray, power: np.ndarray, present: np.ndarray, arr, n_beams: int
                  ) -> np.ndarray:
    """Return ``(L, P)`` bool: the paths inside one of the ``n_beams`` strongest beams (greedy
    non-maximum suppression over the paths' own directions, one beamwidth per axis)."""
    u, v = k[..., 1], k[..., 2]
    bw_u = 1.0 / (arr.cols * arr.spacing_wavelengths)
    bw_v = 1.0 / (arr.rows * arr.spacing_wavelengths)
    p = np.where(present, power, -np.inf)
    seen = np.zeros(present.shape, bool)
    r = np.arange(len(p))
    for _ in range(n_beams):
        j = np.argmax(p, axis=1)
        live = np.isfinite(p[r, j])
        near = (np.abs(u - u[r, j, None]) < bw_u) & (np.abs(v - v[r, j, None]) < bw_v)
        near &= present & live[:, None]
        seen |= near
        p = np.where(near, -np.inf, p)
    return seen


def emulate_links(tau: np.ndarray, alpha: np.ndarray, k_bs: np.ndarray, k_ue: np.ndarray,
                  present: np.ndarray, *, grid: PilotGrid, arr, ua, sig, threshold: float,
                  tau_start_s: float, rng: np.random.Generator) -> ReceiverResult:
    """Return the realistic receiver's first-path estimate of ``L`` links.

    ``tau (L, P)`` path delays [s], ``alpha (L, P)`` complex per-pilot amplitudes in units of
    the noise std with both arrays' full gain (``K |alpha|^2`` = the post-processing SNR),
    ``k_bs``/``k_ue`` ``(L, P, 3)`` local directions at the BS / UE array, ``present (L, P)``
    the real (non-padding) slots, sorted by delay. ``arr``/``ua`` the BS / UE array configs,
    ``sig`` the signal-model settings (beams, oversampling, ``P_fa``, dynamic range),
    ``threshold`` the linear CFAR threshold, ``tau_start_s`` the start of the delay window.
    Draws from ``rng`` in a fixed order: the detection noise ``(L, P)`` complex (shared with the
    sweep's nearer tap), the farther tap's ``(L, P)``, the sweep's noise floor ``(L,)`` and
    noise maximum ``(L,)``, false alarms ``(L,)`` uniform x 2, the crowded links' pilot noise.
    """
    L, P = tau.shape
    K, df = grid.num_pilots, grid.pilot_spacing_hz
    cell = 1.0 / (K * df)
    period = grid.unambiguous_delay_s
    d_bs, d_ue = arr.spacing_wavelengths, ua.spacing_wavelengths
    a = np.where(present, alpha, 0.0)
    t = np.where(present, tau, 0.0)
    # 1. beam-domain amplitudes: path q in the beam steered at path p, (L, P, P)
    du_b = k_bs[:, None, :, 1] - k_bs[:, :, None, 1]
    dv_b = k_bs[:, None, :, 2] - k_bs[:, :, None, 2]
    # (in u, v: a planar array sees a path and its back-side mirror alike)
    af = upa_factor(du_b, dv_b, arr.rows, arr.cols, d_bs)
    if ua.num_elements > 1:
        af = af * upa_factor(k_ue[:, None, :, 1] - k_ue[:, :, None, 1],
                             k_ue[:, None, :, 2] - k_ue[:, :, None, 2], ua.rows, ua.cols, d_ue)
    A = a[:, None, :] * af                                                 # (L, p, q)
    # the codebook's scalloping: a UE array's as a fixed loss, the BS's in codebook_power
    loss_ue = 1.0
    if ua.num_elements > 1:
        loss_ue = codebook_loss(k_ue[..., 1], k_ue[..., 2], ua.rows, ua.cols, d_ue,
                                sig.beam_oversampling)
    loss = codebook_loss(k_bs[..., 1], k_bs[..., 2], arr.rows, arr.cols, d_bs,
                         sig.beam_oversampling) * loss_ue
    # the sweep ranks delay taps (a 2K-point IFFT) by their energy on the orthogonal DFT
    # beams and keeps the sweep_taps strongest: a path whose tap (with the orthogonal grid's
    # scalloping and the tap grid's straddle loss) falls below the sweep_taps-th largest of
    # the K x M independent noise cells (the 2K zero-padded taps hold K independent ones) is
    # not swept. Upper order statistics of N exponential cells: the T-th largest is
    # ln N - ln Gamma(T, 1).
    loss_o1 = codebook_loss(k_bs[..., 1], k_bs[..., 2], arr.rows, arr.cols, d_bs, 1)
    n_cells = K * arr.num_elements          # independent cells: K taps x M beams
    if ua.num_elements > 1:
        loss_o1 = loss_o1 * codebook_loss(k_ue[..., 1], k_ue[..., 2], ua.rows, ua.cols, d_ue, 1)
        n_cells *= ua.num_elements
    step = 1.0 / (2 * K * df)
    # the two taps on either side of the path's delay both hold its energy; the nearer one
    # sees the same noise as the later detection (the same samples, matched in delay and
    # beam), the other an independent draw
    w = (rng.standard_normal((L, P)) + 1j * rng.standard_normal((L, P))) / np.sqrt(2)
    w_far = (rng.standard_normal((L, P)) + 1j * rng.standard_normal((L, P))) / np.sqrt(2)
    below = t - step * np.floor(t / step)
    near_off, far_off = np.minimum(below, step - below), np.maximum(below, step - below)
    s_tap = K * np.abs(a) ** 2 * loss_o1
    x_tap = np.maximum(np.abs(np.sqrt(s_tap * dirichlet(df * near_off, K) ** 2) + w) ** 2,
                       np.abs(np.sqrt(s_tap * dirichlet(df * far_off, K) ** 2) + w_far) ** 2)
    tap_floor = np.log(n_cells) - np.log(rng.gamma(sig.sweep_taps, 1.0, L))
    swept = present & (x_tap >= tap_floor[:, None])
    seen = _beam_members(k_bs, np.abs(a), swept, arr, sig.delay_beams)
    # 2. resolution: the paths within a cell of tau_p in p's beam, merged by the kernel
    dt = t[:, None, :] - t[:, :, None]                                     # tau_q - tau_p
    near = (np.abs(dt) < cell) & present[:, None, :] & present[:, :, None]
    An = np.where(near, A, 0.0)
    offs = np.linspace(-cell, cell, 2 * _GRID_STEPS + 1)                   # tau - tau_p
    # y[l, p, g] = sum_q An[l, p, q] R(tau_p + offs_g - tau_q)
    Rk = dirichlet(df * (offs[None, None, None, :] - dt[..., None]), K)    # (L, p, q, G)
    y = np.einsum("lpq,lpqg->lpg", An, Rk)
    g = np.argmax(np.abs(y), axis=2)
    g = np.clip(g, 1, offs.size - 2)
    ll, pp = np.meshgrid(np.arange(L), np.arange(P), indexing="ij")
    f0, f1, f2 = (np.abs(y[ll, pp, g + s]) ** 2 for s in (-1, 0, 1))
    curv = f0 - 2 * f1 + f2
    frac = np.where(curv < 0, 0.5 * (f0 - f2) / np.where(curv < 0, curv, -1.0), 0.0)
    t_off = offs[g] + np.clip(frac, -1, 1) * (offs[1] - offs[0])           # (L, P)
    R_hat = dirichlet(df * (t_off[..., None] - dt), K)                     # (L, p, q)
    c_hat = np.einsum("lpq,lpq->lp", An, R_hat)
    # residual peak after subtracting the merged component: a second one above threshold?
    resid = y - c_hat[..., None] * dirichlet(df * (offs[None, None, :] - t_off[..., None]), K)
    p2 = K * np.max(np.abs(resid) ** 2, axis=2) * loss
    multi = near.sum(axis=2) > 1
    resolved = multi & (p2 >= threshold)
    merged = multi & ~resolved
    amp2 = np.where(merged, np.abs(c_hat) ** 2, np.abs(a) ** 2)            # per-pilot SNR
    t_est = np.where(merged, t + t_off, t)
    # 3. detection on the measured power, first = earliest within the dynamic range
    # the sweep's best codebook beam around the path, with the noise it shares with the tap
    meas = codebook_power(k_bs[..., 1], k_bs[..., 2], K * amp2 * loss_ue, w, arr.rows,
                          arr.cols, d_bs, sig.beam_oversampling, rng)
    # the sweep's strongest beam (the primary one) is tested against the plain threshold, the
    # others, picked for looking strong somewhere in the sweep, against the CFAR threshold of
    # the whole delay x beam search; at low SNR a noise cell of the sweep (the maximum of
    # n_vis x sweep_taps exponential cells, a Gumbel draw) can be the primary beam
    n_vis = _visible_beams(arr, sig.beam_oversampling) * (
        _visible_beams(ua, sig.beam_oversampling) if ua.num_elements > 1 else 1)
    gamma_sec = max(threshold, cfar_threshold(K * n_vis, sig.false_alarm_prob))
    noise_max = np.log(n_vis * sig.sweep_taps) - np.log(-np.log(rng.uniform(size=L)))
    best = np.argmax(np.where(present & seen, meas, -np.inf), axis=1)
    primary = (meas[np.arange(L), best] > noise_max)[:, None] & \
        (np.abs(k_bs[..., 1] - k_bs[np.arange(L), best, None, 1])
         < 1.0 / (arr.cols * d_bs)) & \
        (np.abs(k_bs[..., 2] - k_bs[np.arange(L), best, None, 2]) < 1.0 / (arr.rows * d_bs))
    cand = present & seen & (meas >= np.where(primary, threshold, gamma_sec))
    strongest = np.max(np.where(cand, meas, 0.0), axis=1, keepdims=True)
    cand &= meas >= strongest * 10 ** (-sig.dynamic_range_db / 10)
    t_cand = np.where(cand, t_est, np.inf)
    j = np.argmin(t_cand, axis=1)
    r = np.arange(L)
    valid = np.isfinite(t_cand[r, j])
    # 4. a false alarm (rate P_fa per link search, uniform over the window) before the first
    u_fa, u_pos = rng.uniform(size=L), rng.uniform(size=L)
    t_fa = tau_start_s + u_pos * period
    fa = u_fa < sig.false_alarm_prob       # kept where it falls before the first path (below)
    # the estimate's bounds
    std_true = pilot_delay_std_s(amp2[r, j], grid.freqs_hz)
    snr_meas = meas[r, j] / np.maximum(loss[r, j], 1e-300)
    res_j = resolved[r, j] & valid
    if res_j.any():
        i = np.flatnonzero(res_j)
        f = centred_freqs(K, df)
        tn = np.where(near[i, j[i]], t[i], np.nan)
        an = np.where(near[i, j[i]], A[i, j[i]], 0.0)
        std_true[i] = first_delay_std_s(f, tn, an, j[i], np.ones(i.size))
    std_meas = std_true * np.sqrt(np.maximum(K * amp2[r, j], 1e-300)
                                  / np.maximum(snr_meas, 1e-300))
    t_first = t_est[r, j]
    noise_std = std_true.copy()
    snr_elem = np.full(L, np.nan)
    kb = k_bs[r, j].copy()
    ku = k_ue[r, j].copy()
    yz = element_yz(arr.rows, arr.cols, d_bs)
    q_beams = (_REFINE_OVERSAMPLING * arr.rows) * (_REFINE_OVERSAMPLING * arr.cols)
    gamma_ang = cfar_threshold(q_beams, sig.false_alarm_prob)
    # 2b. a cluster: another path the beam sees above the threshold within two resolution
    # cells. There the chain's successive extraction and joint fit are not the ideal
    # two-path resolution of step 2 (three comparable paths within two cells defeat it), so
    # its own delay extraction (extract_ml) runs on the beam's pilot response with noise:
    # its earliest component within the dynamic range is the first path
    dt_j = np.abs(dt[r, j])                                                # (L, q)
    seen_j = present & (K * np.abs(A[r, j]) ** 2 >= threshold)
    crowd = valid & (np.sum(seen_j & (dt_j < 2 * cell), axis=1) > 1)
    if crowd.any():
        i = np.flatnonzero(crowd)
        f = centred_freqs(K, df)
        Dq = np.exp(-2j * np.pi * f[None, :, None] * t[i][:, None, :]) * present[i][:, None, :]
        z = np.einsum("nkq,nq->nk", Dq, A[i, j[i]])
        z = z + (rng.standard_normal(z.shape) + 1j * rng.standard_normal(z.shape)) / np.sqrt(2)
        te, ae = extract_ml(z, df, threshold=threshold, max_paths=sig.max_paths,
                            tau_start_s=tau_start_s, oversampling=sig.delay_oversampling)
        pw = np.where(np.isfinite(te), K * np.abs(ae) ** 2, 0.0)
        ok = pw >= pw.max(axis=1, keepdims=True) * 10 ** (-sig.dynamic_range_db / 10)
        ok &= pw >= threshold
        tm = np.where(ok, te, np.inf)
        j1 = np.argmin(tm, axis=1)
        n = np.arange(i.size)
        got = np.isfinite(tm[n, j1])
        valid[i[~got]] = False
        i, j1, te, ae, n = i[got], j1[got], te[got], ae[got], n[got]
        n = np.arange(i.size)
        t_first[i] = te[n, j1]
        noise_std[i] = 0.0                    # the extraction drew its own noise
        # the fit's residual floor (unresolved residue of the cluster above the thermal
        # noise), which the chain's reported SNR and bounds are measured against
        s2 = np.maximum(1.0, residual_power(z[got], f, te, ae))
        snr_meas[i] = K * np.abs(ae[n, j1]) ** 2 / s2
        std_meas[i] = first_delay_std_s(f, te, ae, j1, s2)
        std_true[i] = std_meas[i]
        amp2[i, j[i]] = np.abs(ae[n, j1]) ** 2
        # the first component's spatial signature: each path's share of it in the LS fit
        # over the extracted delays, sum_q [G^-1 D^H d_q]_j1 alpha_q a(k_q)
        De = np.exp(-2j * np.pi * f[None, :, None] * np.nan_to_num(te)[:, None, :]) \
            * np.isfinite(te)[:, None, :]
        G = np.einsum("nkc,nkd->ncd", np.conj(De), De) + 1e-9 * K * np.eye(te.shape[1])
        Wq = np.linalg.solve(G, np.einsum("nkc,nkq->ncq", np.conj(De), Dq[got]))[n, j1]
        nv = np.real(np.linalg.inv(G)[n, j1, j1])
        wq = Wq * np.where(present[i], a[i], 0.0)
        if ua.num_elements > 1:
            wq = wq * upa_factor(k_ue[i, :, 1] - k_ue[i, j[i], None, 1],
                                 k_ue[i, :, 2] - k_ue[i, j[i], None, 2], ua.rows, ua.cols, d_ue)
        sgn = np.einsum("nq,nqm->nm", wq, steering(yz, k_bs[i]))
        U, V, Gs = extract_angles(sgn, yz, arr.rows, arr.cols, d_bs, noise_var=nv,
                                  threshold=gamma_ang, max_sources=2,
                                  oversampling=_REFINE_OVERSAMPLING)
        js = np.argmax(np.abs(Gs), axis=1)
        kb[i] = unit_vector(*uv_to_angles(U[n, js], V[n, js]))
        snr_elem[i] = np.abs(Gs[n, js]) ** 2 / (arr.num_elements * np.maximum(nv, 1e-300) * s2)
    # 5. angles of a merged component (not in a crowd): from its spatial signature
    mj = merged[r, j] & valid & ~crowd
    if mj.any():
        i = np.flatnonzero(mj)
        wq = np.where(near[i, j[i]], a[i] * R_hat[i, j[i]], 0.0)          # (n, q)
        if ua.num_elements > 1:
            wq = wq * upa_factor(k_ue[i, :, 1] - k_ue[i, j[i], None, 1],
                                 k_ue[i, :, 2] - k_ue[i, j[i], None, 2], ua.rows, ua.cols, d_ue)
        sgn = np.einsum("nq,nqm->nm", wq, steering(yz, k_bs[i]))
        U, V, Gs = extract_angles(sgn, yz, arr.rows, arr.cols, d_bs,
                                  noise_var=np.full(i.size, 1.0 / K), threshold=gamma_ang,
                                  max_sources=2, oversampling=_REFINE_OVERSAMPLING)
        js = np.argmax(np.abs(Gs), axis=1)
        th, ph = uv_to_angles(U[np.arange(i.size), js], V[np.arange(i.size), js])
        kb[i] = unit_vector(th, ph)
    mj = (merged[r, j] | crowd) & valid
    if ua.num_elements > 1 and mj.any():
        i = np.flatnonzero(mj)
        yzu = element_yz(ua.rows, ua.cols, d_ue)
        wu = np.where(near[i, j[i]], a[i] * R_hat[i, j[i]], 0.0) * upa_factor(
            k_bs[i, :, 1] - kb[i, None, 1], k_bs[i, :, 2] - kb[i, None, 2], arr.rows,
            arr.cols, d_bs)
        su = np.einsum("nq,nqm->nm", wu, steering(yzu, k_ue[i]))
        uu, vu, _ = refine_uv(su, yzu, ku[i, 1], ku[i, 2], fix_u=ua.cols == 1,
                              fix_v=ua.rows == 1)
        ku[i] = unit_vector(*uv_to_angles(uu, vu))
    fa = fa & ~valid | fa & (t_fa < np.where(valid, t_first, np.inf))
    # a false alarm: noise at the threshold, in the beam of the path it displaced
    snr_meas = np.where(fa, threshold, snr_meas)
    std_meas = np.where(fa, pilot_delay_std_s(threshold / K, grid.freqs_hz), std_meas)
    out_valid = valid | fa
    nan = np.where(out_valid, 1.0, np.nan)
    any_path = np.argmax(present, axis=1)
    kb = np.where(valid[:, None], kb, k_bs[r, any_path])
    ku = np.where(valid[:, None], ku, k_ue[r, any_path])
    return ReceiverResult(
        valid=out_valid, tau_s=np.where(fa, t_fa, t_first) * nan,
        noise_std_s=np.where(fa, 0.0, noise_std) * nan,
        k_bs=kb, k_ue=ku,
        snr_true=np.where(fa, 0.0, K * amp2[r, j]) * nan, snr_meas=snr_meas * nan,
        std_tau_s=np.where(fa, std_meas, std_true) * nan, std_tau_meas_s=std_meas * nan,
        path=np.where(fa | ~valid, -1, j), merged=mj & ~fa, crowded=crowd & valid & ~fa,
        false_alarm=fa, detected=cand,
        snr_elem_bs=np.where(crowd & valid & ~fa, snr_elem, np.nan))


_CHUNK_BYTES = 128 * 2 ** 20   # working set of the merged-component search per chunk


def realistic_first_paths(table, radio, snr_post_lin: np.ndarray, grid: PilotGrid,
                          thresholds: np.ndarray, tau_start_s: float,
                          rng: np.random.Generator) -> dict:
    """Run :func:`emulate_links` on every link of a path table; return ``(E, B)`` grids.

    ``snr_post_lin (rows,)`` each path's post-processing SNR with both arrays' full gain
    (linear); ``thresholds (B,)`` each base station's linear CFAR threshold. Keys: ``valid``, ``tau_s`` [s], ``k_bs`` / ``k_ue`` ``(E, B, 3)`` estimated local
    directions, ``snr_true`` / ``snr_meas`` (linear), ``std_tau_s`` / ``std_tau_meas_s`` [s],
    ``row`` the path-table row the estimate belongs to (-1: none or a false alarm),
    ``merged``, ``false_alarm``; and ``detected_rows`` ``(rows,)`` bool. Base stations in
    order, links in chunks of bounded memory, each drawing from ``rng`` in turn.
    """
    df = table.paths
    E, B = table.num_epochs, len(table.bs_names)
    K = grid.num_pilots
    out = dict(valid=np.zeros((E, B), bool), tau_s=np.full((E, B), np.nan),
               k_bs=np.full((E, B, 3), np.nan), k_ue=np.full((E, B, 3), np.nan),
               snr_true=np.full((E, B), np.nan), snr_meas=np.full((E, B), np.nan),
               std_tau_s=np.full((E, B), np.nan), std_tau_meas_s=np.full((E, B), np.nan),
               noise_std_s=np.full((E, B), np.nan), crowded=np.zeros((E, B), bool),
               row=np.full((E, B), -1), merged=np.zeros((E, B), bool),
               false_alarm=np.zeros((E, B), bool), snr_elem_bs=np.full((E, B), np.nan))
    detected_rows = np.zeros(len(df), bool)
    phase = np.angle(df["gain_re"].to_numpy() + 1j * df["gain_im"].to_numpy())
    alpha_all = np.sqrt(np.maximum(snr_post_lin, 0.0) / K) * np.exp(1j * phase)
    bs_col = df["bs"].to_numpy()
    for b, bs in enumerate(radio.base_stations):
        rows = np.flatnonzero(bs_col == b)
        if not rows.size:
            continue
        ep = df["epoch"].to_numpy()[rows]
        links, start, counts = np.unique(ep, return_index=True, return_counts=True)
        P = int(counts.max())
        pos = np.arange(rows.size) - np.repeat(start, counts)
        li = np.repeat(np.arange(links.size), counts)
        row_pad = np.full((links.size, P), -1)
        row_pad[li, pos] = rows
        present = row_pad >= 0
        take = np.where(present, row_pad, 0)

        def col(name):
            return df[name].to_numpy()[take]

        tau = np.where(present, col("tau_s"), np.inf)
        alpha = np.where(present, alpha_all[take], 0.0)
        k_bs = unit_vector(col("theta_t"), col("phi_t")) @ table.bs_rot[b]
        k_ue = np.einsum("lpi,lij->lpj", unit_vector(col("theta_r"), col("phi_r")),
                         table.ue_rot[links])
        size = max(1, int(_CHUNK_BYTES // (16.0 * P * P * (2 * _GRID_STEPS + 1))))
        for c0 in range(0, links.size, size):
            sl = slice(c0, min(c0 + size, links.size))
            r = emulate_links(tau[sl], alpha[sl], k_bs[sl], k_ue[sl], present[sl], grid=grid,
                              arr=bs.array, ua=radio.ue_array, sig=radio.measurement.signal,
                              threshold=thresholds[b], tau_start_s=tau_start_s, rng=rng)
            e = links[sl]
            for name in ("valid", "tau_s", "k_bs", "k_ue", "snr_true", "snr_meas",
                         "std_tau_s", "std_tau_meas_s", "noise_std_s", "merged", "crowded",
                         "false_alarm", "snr_elem_bs"):
                out[name][e, b] = getattr(r, name)
            n = np.arange(e.size)
            out["row"][e, b] = np.where(r.path >= 0, row_pad[sl][n, np.maximum(r.path, 0)], -1)
            det = r.detected & present[sl]
            detected_rows[row_pad[sl][det]] = True
    out["detected_rows"] = detected_rows
    return out
