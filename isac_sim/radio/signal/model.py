"""The signal-level measurement model: ``measure_signal(table, radio, rng)``.

Per (epoch, BS) link, in chunks of links that fit ``max_memory_mb``:

1. the pilot response of every BS x UE element pair from the traced paths, with AWGN at the
   link-budget SNR and the configured impairments (:mod:`.synth`);
2. a digital beam sweep over the DFT codebook of both arrays, coherent over the pilots: the
   ``sweep_taps`` strongest delay taps of the per-element delay profiles are beamformed on
   every codebook beam; the best beams give coarse angles (:mod:`.beams`);
3. multipath delay extraction on the best pair's beamformed response and first-path detection
   against the CFAR threshold (:mod:`.delay`);
4. the first path's spatial signature (least squares over the delays of every detected
   component), its AoA at the BS (and AoD at the UE) by 2-D ML around the best codebook beam;
5. re-beamforming towards the refined first-path angles and a final ML delay refinement there,
   so the delay sees the full array gain;
6. standard deviations from the CRLB at the *estimated* SNR, plus the CRLB at the true first
   path's SNR (for scoring), the K-factor and a LOS hint.

Uplink by reciprocity, as in the geometric model: ``aoa_*`` at the BS, ``aod_*`` at the UE.
The receiver's delay window is ``[tau_start, tau_start + N / (comb B))``; a detectable path
beyond it would alias, which is an input error (never silent nonsense).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.fft as sfft

from ...errors import InputError
from ..crlb import angle_std_corr, pilot_delay_std_s, upa_angle_cov
from ..measurements import SPEED_OF_LIGHT, RadioMeasurements
from ..models import unit_vector
from .beams import beam_grid, beam_power, coarse_uv, extract_angles, refine_uv, uv_to_angles
from .delay import _basis, centred_freqs, cfar_threshold, extract_esprit, extract_ml, \
    ls_amplitudes, newton_delay
from .grid import PilotGrid, link_bytes, pilot_grid
from .synth import element_yz, steering, synthesize

_REFINE_OVERSAMPLING = 4       # codebook density of the angle search around the first path


class SignalModelWarning(UserWarning):
    """The signal model ran but its output is degenerate (e.g. nothing detected)."""


def _noise_dbm(radio) -> float:
    from ..measure import noise_power_dbm  # noqa: PLC0415

    return noise_power_dbm(radio.bandwidth_hz, radio.noise_figure_db, radio.temperature_k)


def detection_threshold(radio, grid: PilotGrid) -> float:
    """Return the linear threshold on a component's post-processing SNR: the higher of
    ``detection_snr_db`` and the CFAR threshold for ``false_alarm_prob`` over the delay cells
    of all ``delay_beams`` searched (``ln(K * beams / P_fa)``)."""
    m = radio.measurement
    return max(10 ** (m.detection_snr_db / 10),
               cfar_threshold(grid.num_pilots * m.signal.delay_beams, m.signal.false_alarm_prob))


def _k_of_uv(u, v):
    return np.stack([np.sqrt(np.clip(1 - u * u - v * v, 0, None)), u, v], -1)


def measure_signal(table, radio, rng: np.random.Generator) -> RadioMeasurements:
    """Return signal-level first-path measurements for every (epoch, base station) link.

    Same interface and result as :func:`isac_sim.radio.measure.measure`, with the optional
    ``k_factor_db``, ``los_hint``, ``crlb_*`` and ``notes`` fields filled.
    """
    m = radio.measurement
    sig = m.signal
    grid = pilot_grid(radio)
    E, B = table.num_epochs, len(table.bs_names)
    df = table.paths
    ua = radio.ue_array
    ue_yz = element_yz(ua.rows, ua.cols, ua.spacing_wavelengths)
    m_ue = ua.num_elements
    gamma = detection_threshold(radio, grid)
    scale = np.sqrt(10 ** ((radio.tx_power_dbm - _noise_dbm(radio)) / 10) * grid.power_boost)

    # impairments, drawn in a fixed order so one seed fixes every number
    clock = rng.normal(0.0, m.clock_offset_std_s, E) if m.clock_offset_std_s > 0 else np.zeros(E)
    sync = (rng.normal(0.0, sig.bs_sync_error_std_s, B) if sig.bs_sync_error_std_s > 0
            else np.zeros(B))
    elem_phase = [rng.normal(0.0, sig.element_phase_error_std_rad, bs.array.num_elements)
                  if sig.element_phase_error_std_rad > 0 else None for bs in radio.base_stations]
    seeds = rng.integers(0, 2 ** 63, B)

    offset_std = np.hypot(m.clock_offset_std_s, sig.bs_sync_error_std_s)
    period = grid.unambiguous_delay_s
    tau_start = -(5.0 * offset_std + 0.02 * period)
    _check_delays(df, radio, grid, gamma, scale, clock, sync, tau_start, period)

    out = {k: np.full((E, B), np.nan) for k in (
        "toa", "th", "ph", "dth", "dph", "snr", "kf", "c_toa", "bias")}
    valid = np.zeros((E, B), bool)
    los = np.zeros((E, B), bool)
    cov_bs = np.full((E, B, 2, 2), np.inf)
    cov_ue = np.full((E, B, 2, 2), np.inf)
    for b, bs in enumerate(radio.base_stations):
        sub = df[df["bs"].to_numpy() == b]
        if sub.empty:
            continue
        _measure_bs(b, bs, sub, table, radio, grid, gamma, scale, clock, sync[b],
                    elem_phase[b], tau_start, ue_yz, np.random.default_rng(seeds[b]),
                    out, valid, los, cov_bs, cov_ue)

    crlb = first_path_crlb(table, radio)
    ct_a, cp_a, cc_a = angle_std_corr(crlb["aoa_cov"])
    ua_cov = _with_floor(cov_ue, m.min_std_angle_rad)
    bs_cov = _with_floor(cov_bs, m.min_std_angle_rad)
    s_at, s_ap, c_a = angle_std_corr(bs_cov)
    s_dt, s_dp, c_d = angle_std_corr(ua_cov)
    fin_b = np.isfinite(s_at) & np.isfinite(s_ap)
    fin_u = np.isfinite(s_dt) & np.isfinite(s_dp)
    std_toa = np.sqrt(out["c_toa"] ** 2 + m.min_std_toa_s ** 2 + sig.bs_sync_error_std_s ** 2)
    notes = []
    if not valid.any():
        msg = (f"signal model: no link of {E * B} detected a path (threshold "
               f"{10 * np.log10(gamma):.1f} dB post-processing SNR); check tx_power_dbm, "
               "noise_figure_db, the arrays or measurement.signal.false_alarm_prob")
        warnings.warn(msg, SignalModelWarning, stacklevel=2)
        notes.append(msg)
    elif valid.mean() < 0.1:
        notes.append(f"signal model: only {valid.mean():.1%} of links detected a path")

    def mask(x, extra=None):
        ok = valid if extra is None else valid & extra
        return np.where(ok, x, np.nan)

    return RadioMeasurements(
        t_s=table.t_s, bs_names=tuple(table.bs_names), bs_pos_m=table.bs_pos_m,
        bs_rot=table.bs_rot, valid=valid, toa_s=mask(out["toa"]),
        aoa_theta_rad=mask(out["th"], fin_b), aoa_phi_rad=mask(out["ph"], fin_b),
        aod_theta_rad=mask(out["dth"], fin_u), aod_phi_rad=mask(out["dph"], fin_u),
        std_toa_s=mask(std_toa), std_aoa_theta_rad=mask(s_at), std_aoa_phi_rad=mask(s_ap),
        corr_aoa=mask(c_a), std_aod_theta_rad=mask(s_dt), std_aod_phi_rad=mask(s_dp),
        corr_aod=mask(c_d), snr_db=mask(out["snr"]), los=los & valid, clock_offset_s=clock,
        bias_m=mask(out["bias"]), k_factor_db=mask(out["kf"]),
        los_hint=valid & (np.nan_to_num(out["kf"], nan=-np.inf) >= 0.0),
        crlb_std_toa_s=crlb["std_toa_s"],
        crlb_std_aoa_theta_rad=np.where(crlb["valid"], ct_a, np.nan),
        crlb_std_aoa_phi_rad=np.where(crlb["valid"], cp_a, np.nan),
        crlb_corr_aoa=np.where(crlb["valid"], cc_a, np.nan), notes=tuple(notes))


def _with_floor(cov, floor):
    out = cov.copy()
    out[..., 0, 0] += floor ** 2
    out[..., 1, 1] += floor ** 2
    return out


def _path_snr_post(df, radio, scale, grid):
    """Per-path post-processing SNR (linear) with both arrays' full gain (the geometric
    model's ``SNR N M_bs M_ue``; the comb's boost keeps ``K * boost = N``)."""
    g2 = df["gain_re"].to_numpy() ** 2 + df["gain_im"].to_numpy() ** 2
    m_bs = np.array([bs.array.num_elements for bs in radio.base_stations])[df["bs"].to_numpy()]
    return g2 * scale ** 2 * grid.num_pilots * m_bs * radio.ue_array.num_elements


def _check_delays(df, radio, grid, gamma, scale, clock, sync, tau_start, period):
    if df.empty:
        return
    snr = _path_snr_post(df, radio, scale, grid)
    det = snr >= gamma
    if not det.any():
        return
    tau = (df["tau_s"].to_numpy() + clock[df["epoch"].to_numpy()]
           + sync[df["bs"].to_numpy()])[det]
    hi = tau.max()
    if hi >= tau_start + period:
        raise InputError(
            "radio.measurement.signal.pilot_comb",
            f"a detectable path arrives at {hi * 1e9:.0f} ns, beyond the pilot grid's "
            f"unambiguous delay window ({tau_start * 1e9:.0f} .. "
            f"{(tau_start + period) * 1e9:.0f} ns = num_subcarriers / (pilot_comb * "
            "bandwidth_hz)); it would alias onto an early delay",
            "lower pilot_comb, or raise num_subcarriers at the same bandwidth")


def first_path_crlb(table, radio) -> dict:
    """Return the signal-model CRLB of every link's true first detectable path.

    The first path is the earliest traced path whose post-processing SNR with both arrays'
    full gain clears the detection threshold (the geometric model's choice). Keys: ``valid``
    ``(E, B)``, ``std_toa_s`` ``(E, B)`` [s] (:func:`~isac_sim.radio.crlb.pilot_delay_std_s` on
    the pilot grid), ``aoa_cov`` ``(E, B, 2, 2)`` [rad^2] (UPA bound at the true local angles,
    inf where missing), ``snr_db`` ``(E, B)``, ``los`` ``(E, B)``. These are the bounds of the
    joint (delay, angles) problem: :func:`~isac_sim.radio.crlb.signal_fim` is block diagonal.
    """
    grid = pilot_grid(radio)
    E, B = table.num_epochs, len(table.bs_names)
    df = table.paths
    gamma = detection_threshold(radio, grid)
    scale = np.sqrt(10 ** ((radio.tx_power_dbm - _noise_dbm(radio)) / 10) * grid.power_boost)
    snr = _path_snr_post(df, radio, scale, grid) if len(df) else np.zeros(0)
    det = snr >= gamma
    first = df[det].assign(snr=snr[det]).groupby(["epoch", "bs"], sort=True).head(1)
    e = first["epoch"].to_numpy().astype(int)
    b = first["bs"].to_numpy().astype(int)
    valid = np.zeros((E, B), bool)
    valid[e, b] = True
    snr_post = np.full((E, B), np.nan)
    snr_post[e, b] = first["snr"].to_numpy()
    los = np.zeros((E, B), bool)
    los[e, b] = first["los"].to_numpy().astype(bool)
    std_toa = np.where(valid, pilot_delay_std_s(np.nan_to_num(snr_post) / grid.num_pilots,
                                                grid.freqs_hz), np.nan)
    k = np.full((E, B, 3), np.nan)
    k[e, b] = unit_vector(first["theta_t"].to_numpy(), first["phi_t"].to_numpy())
    k = np.einsum("ebi,bij->ebj", k, table.bs_rot)
    th = np.arccos(np.clip(k[..., 2], -1, 1))
    ph = np.arctan2(k[..., 1], k[..., 0])
    cov = np.full((E, B, 2, 2), np.inf)
    for j, bs in enumerate(radio.base_stations):
        a = bs.array
        c = upa_angle_cov(th[:, j], ph[:, j], a.rows, a.cols, a.spacing_wavelengths,
                          np.nan_to_num(snr_post[:, j]) / a.num_elements)
        cov[:, j] = np.where(valid[:, j, None, None], c, np.inf)
    return dict(valid=valid, std_toa_s=std_toa, aoa_cov=cov,
                snr_db=10 * np.log10(snr_post), los=los)


def _pad_links(sub, E):
    """Group a BS's path rows (sorted by epoch, tau) into padded ``(L, P)`` arrays."""
    ep = sub["epoch"].to_numpy()
    links, start, counts = np.unique(ep, return_index=True, return_counts=True)
    P = int(counts.max())
    pos = np.arange(len(ep)) - np.repeat(start, counts)
    row = np.repeat(np.arange(len(links)), counts)

    def pad(col, fill=0.0, dtype=float):
        a = np.full((len(links), P), fill, dtype=dtype)
        a[row, pos] = sub[col].to_numpy()
        return a

    return links, row, pos, P, pad


def _chunks(n, size):
    return [np.arange(i, min(i + size, n)) for i in range(0, n, size)]


def _measure_bs(b, bs, sub, table, radio, grid, gamma, scale, clock, sync_b, elem_phase,
                tau_start, ue_yz, rng, out, valid, los, cov_bs, cov_ue):
    sig = radio.measurement.signal
    arr, ua = bs.array, radio.ue_array
    bs_yz = element_yz(arr.rows, arr.cols, arr.spacing_wavelengths)
    M, Mu = arr.num_elements, ua.num_elements
    links, row, pos, P, pad = _pad_links(sub, table.num_epochs)
    gain = pad("gain_re") + 1j * pad("gain_im")
    tau_true = pad("tau_s", np.nan)
    present = np.isfinite(tau_true)
    los_p = pad("los", False, bool)
    R_b = table.bs_rot[b]
    k_bs = unit_vector(pad("theta_t"), pad("phi_t")) @ R_b              # world -> local
    k_ue_w = unit_vector(pad("theta_r"), pad("phi_r"))
    k_ue = np.einsum("lpi,lij->lpj", k_ue_w, table.ue_rot[links])
    offset = clock[links] + sync_b
    amp = np.where(present, gain * scale, 0.0)
    tau = np.where(present, tau_true, 0.0) + offset[:, None]

    per_link = link_bytes(M, Mu, sig, grid) + 16.0 * P * (M * Mu + grid.num_pilots)
    size = max(1, int(sig.max_memory_mb * 2 ** 20 // per_link))
    for idx in _chunks(len(links), size):
        Y = synthesize(amp[idx], tau[idx], k_bs[idx], k_ue[idx], grid, bs_yz, ue_yz, rng,
                       elem_phase_rad=elem_phase,
                       phase_noise_linewidth_hz=sig.phase_noise_linewidth_hz)
        res = estimate_links(Y, grid, arr, ua, sig, gamma, tau_start)
        e = links[idx]
        ok = res["valid"]
        valid[e, b] = ok
        out["toa"][e, b] = res["tau"]
        out["th"][e, b], out["ph"][e, b] = res["theta_bs"], res["phi_bs"]
        out["dth"][e, b], out["dph"][e, b] = res["theta_ue"], res["phi_ue"]
        out["snr"][e, b] = 10 * np.log10(np.maximum(res["snr_post"], 1e-30))
        out["kf"][e, b] = res["k_factor_db"]
        snr_pilot = res["snr_post"] / grid.num_pilots
        out["c_toa"][e, b] = np.where(ok, pilot_delay_std_s(snr_pilot, grid.freqs_hz), np.nan)
        cov_bs[e, b] = upa_angle_cov(res["theta_bs"], res["phi_bs"], arr.rows, arr.cols,
                                     arr.spacing_wavelengths, res["snr_post"] / M)
        cov_ue[e, b] = upa_angle_cov(res["theta_ue"], res["phi_ue"], ua.rows, ua.cols,
                                     ua.spacing_wavelengths, res["snr_post"] / Mu)
        # truth for scoring: the traced path the estimate locked onto
        t_est = res["tau"] - offset[idx]
        err = np.where(present[idx], np.abs(tau_true[idx] - t_est[:, None]), np.inf)
        j = np.argmin(err, axis=1)
        r = np.arange(len(idx))
        dist = np.linalg.norm(table.ue_pos_m[e] - table.bs_pos_m[b], axis=-1)
        locked = tau_true[idx][r, j]
        out["bias"][e, b] = np.where(ok, SPEED_OF_LIGHT * locked - dist, np.nan)
        los[e, b] = ok & los_p[idx][r, j] & (err[r, j] < 0.5 / grid.bandwidth_hz)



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
               phi_ue=np.full(L, np.nan), snr_post=np.zeros(L), k_factor_db=np.full(L, np.nan),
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
    # K-factor from the components' total received power over all elements (beam-independent)
    p_all = np.sum(np.abs(Sg) ** 2, axis=-1) * np.isfinite(tau_i)
    p1 = p_all[np.arange(len(i)), j1i]
    rest = p_all.sum(axis=1) - p1
    with np.errstate(divide="ignore"):
        res["k_factor_db"][i] = np.where(rest > 0, 10 * np.log10(p1 / np.where(rest > 0, rest,
                                                                              1.0)), np.inf)
    s_bs = np.einsum("lmn,ln->lm", s1, np.conj(w_ue[i]))
    # noise variance of the LS signature per element: diag((D^H D)^-1) of the first path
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
    # --- 5. re-beamform towards the first path, refine its delay with the rest subtracted
    z1 = _combine(Yf[i], a1, b1)
    c = ls_amplitudes(z1, f, tau_i)
    r_i = np.arange(len(i))
    others = np.einsum("lkn,ln->lk", D, c) - D[r_i, :, j1i] * c[r_i, j1i, None]
    t1 = newton_delay(z1 - others, f, tau_i[r_i, j1i])
    tau_i = tau_i.copy()
    tau_i[r_i, j1i] = t1
    c = ls_amplitudes(z1, f, tau_i)
    # disturbance power per pilot from the fit residual: the thermal floor (1) unless phase
    # noise ICI or unresolved residue raise it, which then lowers the SNR behind the stds
    n_fit = np.isfinite(tau_i).sum(axis=1)
    resid = z1 - np.einsum("lkn,ln->lk", _basis(f, tau_i), c)
    s2 = np.maximum(1.0, np.sum(np.abs(resid) ** 2, axis=1) / np.maximum(K - n_fit, 1))
    res["tau"][i] = t1
    res["snr_post"][i] = K * np.abs(c[r_i, j1i]) ** 2 / s2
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
