"""The signal-level measurement model: ``SignalModel(radio)(table, rng)``.

Per (epoch, BS) link, in chunks of links that fit ``max_memory_mb``:

1. the pilot response of every BS x UE element pair from the traced paths, with AWGN at the
   link-budget SNR (:mod:`isac_sim.radio.link_budget`) and the configured impairments
   (:mod:`.synth`);
2. - 5. the estimator chain of :func:`.estimate.estimate_links`: a DFT beam sweep, multipath
   delay extraction and first-path detection against the CFAR threshold, the first path's
   AoA (and AoD) by 2-D ML, re-beamforming and a final ML delay refinement;
6. standard deviations from the CRLB at the *estimated* SNR, plus the CRLB at the true first
   path's SNR (for scoring), the K-factor and a LOS hint.

Uplink by reciprocity, as in the geometric model: ``aoa_*`` at the BS, ``aod_*`` at the UE.
The receiver's delay window is ``[tau_start, tau_start + N / (comb B))``; a detectable path
beyond it would alias, which is an input error (never silent nonsense).

Registered as ``signal``; :func:`measure_signal` and :func:`first_path_crlb` are the
one-call forms.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ...geometry.errors import InputError
from ..clock import ue_clock_offsets
from ..crlb import angle_std_corr, pilot_delay_std_s, upa_angle_cov
from ..link_budget import LinkBudget, first_detected_paths, link_leakage_covs, \
    toa_std_with_floors, with_angle_floor
from ..measurement_model import MeasurementModel, register_measurement_model
from ..measurements import SPEED_OF_LIGHT, RadioMeasurements
from ..nlos import los_snr_ref_db
from ..models import unit_vector
from .estimate import estimate_links
from .grid import PilotGrid, detection_threshold, detection_thresholds, link_bytes, pilot_grid
from .prs import destagger, symbol_offsets
from .synth import element_yz, synthesize, wiener_phase

__all__ = ["SignalModel", "SignalModelWarning", "detection_threshold", "estimate_links",
           "first_path_crlb", "measure_signal"]


class SignalModelWarning(UserWarning):
    """The signal model ran but its output is degenerate (e.g. nothing detected)."""


@dataclass(frozen=True)
class _Impairments:
    """The per-run random impairments, drawn once per call in a fixed order."""

    clock_s: np.ndarray            # (E,) UE clock offset [s]
    sync_s: np.ndarray             # (B,) BS synchronisation error [s]
    elem_phase_rad: list           # per BS: (M,) element phase errors [rad] or None
    seeds: np.ndarray              # (B,) seeds of the per-BS synthesis streams


@dataclass(frozen=True)
class BaseStationResult:
    """The estimates of one base station's links, each ``(L,)`` (``cov_*`` ``(L, 2, 2)``).

    ``epochs`` the links' epoch indices; ``toa_s`` [s] incl. the clock and sync offsets;
    angles [rad] in the array frames; ``snr_db`` the estimated post-processing SNR [dB];
    ``link_power_db`` the link's detected power over the thermal noise [dB] (NLOS prior);
    ``crlb_toa_s`` the delay CRLB at that SNR [s] (NaN where not detected); ``cov_bs`` /
    ``cov_ue`` the AoA / AoD CRLB covariances at that SNR [rad²]; ``bias_m`` and ``los`` the
    truth of the traced path the estimate locked onto (scoring only).
    """

    epochs: np.ndarray
    valid: np.ndarray
    toa_s: np.ndarray
    aoa_theta_rad: np.ndarray
    aoa_phi_rad: np.ndarray
    aod_theta_rad: np.ndarray
    aod_phi_rad: np.ndarray
    snr_db: np.ndarray
    k_factor_db: np.ndarray
    link_power_db: np.ndarray
    crlb_toa_s: np.ndarray
    cov_bs: np.ndarray
    cov_ue: np.ndarray
    bias_m: np.ndarray
    los: np.ndarray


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


@register_measurement_model("signal")
class SignalModel(MeasurementModel):
    """OFDM pilots, DFT beam sweeping and ML/ESPRIT estimation on the synthesised channel.

    Configured from a radio configuration (:class:`isac_sim.scenario.RadioConfig`) once: the
    pilot grid, the link budget, the detection threshold and the UE array geometry.
    """

    def __init__(self, radio):
        super().__init__(radio)
        self.grid = pilot_grid(radio)
        self.budget = LinkBudget.from_radio(radio)
        self.thresholds = detection_thresholds(radio, self.grid)      # (B,) per array
        self.threshold = float(self.thresholds.max())
        self.scale = self.budget.amplitude_scale(self.grid.power_boost)
        prs = radio.measurement.signal.prs
        # a DL-PRS resource: each symbol's comb (boosted by the comb size, one symbol's
        # energy), de-staggered into self.grid (prs.py)
        self.prs_grids = ([PilotGrid(self.grid.num_subcarriers, self.grid.bandwidth_hz,
                                     prs.comb_size, int(o))
                           for o in symbol_offsets(prs.comb_size, prs.symbols, prs.re_offset)]
                          if prs is not None else None)
        self.symbol_scale = (self.budget.amplitude_scale(prs.comb_size, symbols=1)
                             if prs is not None else self.scale)
        ua = radio.ue_array
        self.ue_yz = element_yz(ua.rows, ua.cols, ua.spacing_wavelengths)

    # ------------------------------------------------------------------ the measurement
    def __call__(self, table, rng: np.random.Generator) -> RadioMeasurements:
        """Return signal-level first-path measurements for every (epoch, base station) link.

        Same result type as the geometric model, with the optional ``k_factor_db``,
        ``los_hint``, ``crlb_*`` and ``notes`` fields filled.
        """
        radio = self.radio
        m = radio.measurement
        sig = m.signal
        E, B = table.num_epochs, len(table.bs_names)
        df = table.paths
        imp = self._draw_impairments(rng, table.t_s, B)

        offset_std = np.hypot(m.clock_offset_std_s, sig.bs_sync_error_std_s)
        period = self.grid.unambiguous_delay_s
        tau_start = -(5.0 * offset_std + 0.02 * period)
        self._check_delays(df, imp, tau_start, period)

        results = {}
        for b, bs in enumerate(radio.base_stations):
            sub = df[df["bs"].to_numpy() == b]
            if not sub.empty:
                results[b] = self._measure_bs(table, b, bs, sub, imp, tau_start,
                                              np.random.default_rng(imp.seeds[b]))
        g = _link_grids(results, E, B)
        valid = g["valid"]

        crlb = self.first_path_crlb(table)
        ct_a, cp_a, cc_a = angle_std_corr(crlb["aoa_cov"])
        leak_bs, leak_ue = link_leakage_covs(radio, g["aoa_theta_rad"], g["aoa_phi_rad"],
                                             g["aod_theta_rad"], g["aod_phi_rad"],
                                             g["k_factor_db"])
        ua_cov = with_angle_floor(g["cov_ue"] + leak_ue, m.min_std_angle_rad)
        cal = self._calibration_cov(g)
        bs_cov = with_angle_floor(g["cov_bs"] + cal + leak_bs, m.min_std_angle_rad)
        s_at, s_ap, c_a = angle_std_corr(bs_cov)
        s_dt, s_dp, c_d = angle_std_corr(ua_cov)
        fin_b = np.isfinite(s_at) & np.isfinite(s_ap)
        fin_u = np.isfinite(s_dt) & np.isfinite(s_dp)
        std_toa = toa_std_with_floors(g["crlb_toa_s"], m.min_std_toa_s, sig.bs_sync_error_std_s)
        notes = self._notes(valid)

        def mask(x, extra=None):
            ok = valid if extra is None else valid & extra
            return np.where(ok, x, np.nan)

        kf = g["k_factor_db"]
        return RadioMeasurements(
            t_s=table.t_s, bs_names=tuple(table.bs_names), bs_pos_m=table.bs_pos_m,
            bs_rot=table.bs_rot, valid=valid, toa_s=mask(g["toa_s"]),
            aoa_theta_rad=mask(g["aoa_theta_rad"], fin_b),
            aoa_phi_rad=mask(g["aoa_phi_rad"], fin_b),
            aod_theta_rad=mask(g["aod_theta_rad"], fin_u),
            aod_phi_rad=mask(g["aod_phi_rad"], fin_u),
            std_toa_s=mask(std_toa), std_aoa_theta_rad=mask(s_at), std_aoa_phi_rad=mask(s_ap),
            corr_aoa=mask(c_a), std_aod_theta_rad=mask(s_dt), std_aod_phi_rad=mask(s_dp),
            corr_aod=mask(c_d), snr_db=mask(g["snr_db"]), los=g["los"] & valid,
            clock_offset_s=imp.clock_s, bias_m=mask(g["bias_m"]), k_factor_db=mask(kf),
            los_hint=valid & (np.nan_to_num(kf, nan=-np.inf) >= 0.0),
            crlb_std_toa_s=crlb["std_toa_s"],
            crlb_std_aoa_theta_rad=np.where(crlb["valid"], ct_a, np.nan),
            crlb_std_aoa_phi_rad=np.where(crlb["valid"], cp_a, np.nan),
            crlb_corr_aoa=np.where(crlb["valid"], cc_a, np.nan), notes=tuple(notes),
            # free-space LOS reference along the estimated angles (NLOS prior, radio/nlos.py)
            los_snr_ref_db=mask(los_snr_ref_db(radio, self.budget, g["aoa_theta_rad"],
                                               g["aoa_phi_rad"], g["aod_theta_rad"],
                                               g["aod_phi_rad"]), fin_b),
            carrier_hz=float(radio.frequency_hz), link_power_db=mask(g["link_power_db"]),
            bias_std_aoa_theta_rad=mask(np.sqrt(cal[..., 0, 0]), fin_b),
            bias_std_aoa_phi_rad=mask(np.sqrt(cal[..., 1, 1]), fin_b),
            # the per-BS synchronisation error is drawn once per run: a range bias
            bias_std_toa_s=(mask(np.full((E, B), sig.bs_sync_error_std_s))
                            if sig.bs_sync_error_std_s > 0 else None),
            # a UPA cannot tell front from back: its estimates are front-side (beams.py)
            aoa_front_side=tuple(bs.array.num_elements > 1 for bs in radio.base_stations),
            aod_front_side=radio.ue_array.num_elements > 1)

    def _calibration_cov(self, g: dict) -> np.ndarray:
        """Return ``(E, B, 2, 2)`` the AoA covariance [rad²] that the element phase errors
        (``signal.element_phase_error_std_rad`` = ``s``, one draw per run) cause at the
        measured angles. A phase error ``e_m`` turns element ``m``'s signal ``a`` into
        ``a (1 + j e_m)``: for the phase slope it is complex noise of variance ``2 |a|² s²``,
        i.e. the angle CRLB at a per-element SNR of ``1 / (2 s²)``, without the subcarrier
        gain (the error is the same on every subcarrier). It is a bias over the run, not
        noise: a filter that averages it away is overconfident (docs/radio.md)."""
        s = self.radio.measurement.signal.element_phase_error_std_rad
        E, B = g["valid"].shape
        out = np.zeros((E, B, 2, 2))
        if s <= 0:
            return out
        for b, bs in enumerate(self.radio.base_stations):
            a = bs.array
            th = np.nan_to_num(g["aoa_theta_rad"][:, b], nan=np.pi / 2)
            ph = np.nan_to_num(g["aoa_phi_rad"][:, b])
            cov = upa_angle_cov(th, ph, a.rows, a.cols, a.spacing_wavelengths,
                                1.0 / (2.0 * s * s))
            out[:, b] = np.where(np.isfinite(cov), cov, 0.0)
        return out

    def _draw_impairments(self, rng: np.random.Generator, t_s: np.ndarray, B: int
                           ) -> _Impairments:
        """Draw the impairments in a fixed order (clock, sync, element phases, per-BS seeds)
        so one seed fixes every number."""
        m = self.radio.measurement
        sig = m.signal
        clock = ue_clock_offsets(t_s, m, rng)
        sync = (rng.normal(0.0, sig.bs_sync_error_std_s, B) if sig.bs_sync_error_std_s > 0
                else np.zeros(B))
        elem_phase = [rng.normal(0.0, sig.element_phase_error_std_rad, bs.array.num_elements)
                      if sig.element_phase_error_std_rad > 0 else None
                      for bs in self.radio.base_stations]
        seeds = rng.integers(0, 2 ** 63, B)
        return _Impairments(clock_s=clock, sync_s=sync, elem_phase_rad=elem_phase, seeds=seeds)

    def _notes(self, valid: np.ndarray) -> list[str]:
        """Warn (and note for the report) when nothing or very little was detected."""
        notes = []
        if not valid.any():
            msg = (f"signal model: no link of {valid.size} detected a path (threshold "
                   f"{10 * np.log10(self.threshold):.1f} dB post-processing SNR); check "
                   "tx_power_dbm, noise_figure_db, the arrays or "
                   "measurement.signal.false_alarm_prob")
            warnings.warn(msg, SignalModelWarning, stacklevel=3)
            notes.append(msg)
        elif valid.mean() < 0.1:
            notes.append(f"signal model: only {valid.mean():.1%} of links detected a path")
        return notes

    # ------------------------------------------------------------------ the link budget
    def _path_snr_post(self, df) -> np.ndarray:
        """Per-path post-processing SNR (linear) with both arrays' full gain (the geometric
        model's ``SNR N M_bs M_ue``; the comb's boost keeps ``K * boost = N``)."""
        g2 = df["gain_re"].to_numpy() ** 2 + df["gain_im"].to_numpy() ** 2
        return self.budget.path_snr_post(g2, df["bs"].to_numpy(), self.scale,
                                         self.grid.num_pilots)

    def _check_delays(self, df, imp: _Impairments, tau_start: float, period: float) -> None:
        """Raise an :class:`~isac_sim.geometry.errors.InputError` when a detectable path
        (with the clock and sync offsets) arrives beyond the pilot grid's unambiguous delay
        window."""
        if df.empty:
            return
        det = self._path_snr_post(df) >= self.thresholds[df["bs"].to_numpy()]
        if not det.any():
            return
        tau = (df["tau_s"].to_numpy() + imp.clock_s[df["epoch"].to_numpy()]
               + imp.sync_s[df["bs"].to_numpy()])[det]
        hi = tau.max()
        if hi >= tau_start + period:
            raise InputError(
                "radio.measurement.signal.pilot_comb",
                f"a detectable path arrives at {hi * 1e9:.0f} ns, beyond the pilot grid's "
                f"unambiguous delay window ({tau_start * 1e9:.0f} .. "
                f"{(tau_start + period) * 1e9:.0f} ns = num_subcarriers / (pilot_comb * "
                "bandwidth_hz)); it would alias onto an early delay",
                "lower pilot_comb, or raise num_subcarriers at the same bandwidth")

    def first_path_crlb(self, table) -> dict:
        """Return the signal-model CRLB of every link's true first detectable path.

        The first path is the earliest traced path whose post-processing SNR with both arrays'
        full gain clears the detection threshold (the geometric model's choice). Keys:
        ``valid`` ``(E, B)``, ``std_toa_s`` ``(E, B)`` [s]
        (:func:`~isac_sim.radio.crlb.pilot_delay_std_s` on the pilot grid), ``aoa_cov``
        ``(E, B, 2, 2)`` [rad^2] (UPA bound at the true local angles, inf where missing),
        ``snr_db`` ``(E, B)``, ``los`` ``(E, B)``. These are the bounds of the joint (delay,
        angles) problem: :func:`~isac_sim.radio.crlb.signal_fim` is block diagonal.
        """
        grid = self.grid
        E, B = table.num_epochs, len(table.bs_names)
        df = table.paths
        snr = self._path_snr_post(df) if len(df) else np.zeros(0)
        gamma = self.thresholds[df["bs"].to_numpy()] if len(df) else np.zeros(0)
        first = first_detected_paths(df, snr >= gamma, (E, B), snr=snr)
        valid = first.valid
        snr_post = first.grid(first.column("snr"))
        los = first.grid(first.column("los").astype(bool), False, bool)
        std_toa = np.where(valid, pilot_delay_std_s(np.nan_to_num(snr_post) / grid.num_pilots,
                                                    grid.freqs_hz), np.nan)
        k = first.grid(unit_vector(first.column("theta_t"), first.column("phi_t")))
        k = np.einsum("ebi,bij->ebj", k, table.bs_rot)
        th = np.arccos(np.clip(k[..., 2], -1, 1))
        ph = np.arctan2(k[..., 1], k[..., 0])
        cov = np.full((E, B, 2, 2), np.inf)
        for j, bs in enumerate(self.radio.base_stations):
            a = bs.array
            c = upa_angle_cov(th[:, j], ph[:, j], a.rows, a.cols, a.spacing_wavelengths,
                              np.nan_to_num(snr_post[:, j]) / a.num_elements)
            cov[:, j] = np.where(valid[:, j, None, None], c, np.inf)
        return dict(valid=valid, std_toa_s=std_toa, aoa_cov=cov,
                    snr_db=10 * np.log10(snr_post), los=los)

    # ------------------------------------------------------------------ one base station
    def _measure_bs(self, table, b: int, bs, sub, imp: _Impairments, tau_start: float,
                    rng: np.random.Generator) -> BaseStationResult:
        """Synthesise and estimate base station ``b``'s links (its path rows ``sub``), in
        memory-bounded chunks drawn from ``rng`` in order; return their estimates."""
        grid, sig = self.grid, self.radio.measurement.signal
        arr, ua = bs.array, self.radio.ue_array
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
        offset = imp.clock_s[links] + imp.sync_s[b]
        amp = np.where(present, gain * self.scale, 0.0)
        tau = np.where(present, tau_true, 0.0) + offset[:, None]

        per_link = link_bytes(M, Mu, sig, grid) + 16.0 * P * (M * Mu + grid.num_pilots)
        size = max(1, int(sig.max_memory_mb * 2 ** 20 // per_link))
        parts = []
        for idx in _chunks(len(links), size):
            Y = self._synthesize(amp[idx], tau[idx], k_bs[idx], k_ue[idx], bs_yz, rng,
                                 imp.elem_phase_rad[b])
            res = estimate_links(Y, grid, arr, ua, sig, self.thresholds[b], tau_start)
            e = links[idx]
            ok = res["valid"]
            # truth for scoring: the traced path the estimate locked onto
            t_est = res["tau"] - offset[idx]
            err = np.where(present[idx], np.abs(tau_true[idx] - t_est[:, None]), np.inf)
            j = np.argmin(err, axis=1)
            r = np.arange(len(idx))
            dist = np.linalg.norm(table.ue_pos_m[e] - table.bs_pos_m[b], axis=-1)
            locked = tau_true[idx][r, j]
            parts.append(dict(
                epochs=e, valid=ok, toa_s=res["tau"],
                aoa_theta_rad=res["theta_bs"], aoa_phi_rad=res["phi_bs"],
                aod_theta_rad=res["theta_ue"], aod_phi_rad=res["phi_ue"],
                snr_db=10 * np.log10(np.maximum(res["snr_post"], 1e-30)),
                k_factor_db=res["k_factor_db"],
                link_power_db=10 * np.log10(np.maximum(res["power_post"], 1e-30)),
                # the delay CRLB of the first path with the other components of its beam
                # as nuisance parameters (one component: pilot_delay_std_s at snr_pilot)
                crlb_toa_s=np.where(ok, res["std_tau"], np.nan),
                cov_bs=upa_angle_cov(res["theta_bs"], res["phi_bs"], arr.rows, arr.cols,
                                     arr.spacing_wavelengths,
                                     np.minimum(res["snr_elem_bs"], res["snr_post"] / M)),
                cov_ue=upa_angle_cov(res["theta_ue"], res["phi_ue"], ua.rows, ua.cols,
                                     ua.spacing_wavelengths, res["snr_post"] / Mu),
                bias_m=np.where(ok, SPEED_OF_LIGHT * locked - dist, np.nan),
                los=ok & los_p[idx][r, j] & (err[r, j] < 0.5 / grid.bandwidth_hz)))
        return BaseStationResult(**{k: np.concatenate([p[k] for p in parts])
                                    for k in parts[0]})


    def _synthesize(self, amp, tau, k_bs, k_ue, bs_yz, rng, elem_phase) -> np.ndarray:
        """Return the responses ``(L, K, M, Mu)`` on ``self.grid`` of links with amplitudes
        ``amp`` (in ``self.scale`` units): one symbol's comb, or a DL-PRS resource's symbols
        synthesised one by one (each with its own noise; phase noise one continuous Wiener
        process over the resource, cyclic prefixes left out) and de-staggered."""
        lw = self.radio.measurement.signal.phase_noise_linewidth_hz
        if self.prs_grids is None:
            return synthesize(amp, tau, k_bs, k_ue, self.grid, bs_yz, self.ue_yz, rng,
                              elem_phase_rad=elem_phase, phase_noise_linewidth_hz=lw)
        N = self.grid.num_subcarriers
        n_sym = len(self.prs_grids)
        phase = (wiener_phase(rng, (amp.shape[0],), n_sym * N, 2 * lw, self.grid.bandwidth_hz)
                 if lw > 0 else None)
        a_sym = amp * (self.symbol_scale / self.scale)

        def symbols():
            for l, g in enumerate(self.prs_grids):
                y = synthesize(a_sym, tau, k_bs, k_ue, g, bs_yz, self.ue_yz, rng,
                               elem_phase_rad=elem_phase, phase_noise_linewidth_hz=lw,
                               phase_rad=None if phase is None else phase[:, l * N:(l + 1) * N])
                yield y, g.index

        return destagger(symbols(), N)


def _link_grids(results: dict[int, BaseStationResult], E: int, B: int) -> dict[str, np.ndarray]:
    """Scatter the per-base-station results into ``(E, B)`` grids (``(E, B, 2, 2)`` for the
    covariances): NaN (False for ``valid``/``los``, inf for covariances) on links without
    paths."""
    fills = dict(valid=(False, bool), los=(False, bool), cov_bs=(np.inf, float),
                 cov_ue=(np.inf, float))
    out = {}
    for name in BaseStationResult.__dataclass_fields__:
        if name == "epochs":
            continue
        fill, dtype = fills.get(name, (np.nan, float))
        trailing = (2, 2) if name.startswith("cov_") else ()
        grid = np.full((E, B) + trailing, fill, dtype=dtype)
        for b, r in results.items():
            grid[r.epochs, b] = getattr(r, name)
        out[name] = grid
    return out


def measure_signal(table, radio, rng: np.random.Generator) -> RadioMeasurements:
    """One-call form of ``SignalModel(radio)(table, rng)``."""
    return SignalModel(radio)(table, rng)


def first_path_crlb(table, radio) -> dict:
    """One-call form of :meth:`SignalModel.first_path_crlb` for radio configuration ``radio``
    (any ``measurement.model``: the bound uses the signal model's pilot grid)."""
    return SignalModel(radio).first_path_crlb(table)
