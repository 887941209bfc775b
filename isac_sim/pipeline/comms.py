"""The comms stage: beam selection by strategy on the traced channels, and what each link gets.

``comms_stage(ctx, radio, fused)`` evaluates, at every radio epoch, the beam each strategy of
``comms.strategies`` would pick (:mod:`isac_sim.comms.beams`) on the ray-traced channels of
every base station (:mod:`isac_sim.comms.channel`), and the serving link's SNR, spectral
efficiency, MCS and beam-training overhead. The position-aided strategies are causal: ``fused``
points from the filter's *prior* at the epoch (the VO-predicted state before that epoch's radio
updates), ``radio`` from the previous epoch's integrity-assured radio-only fix; without one
(before the filter starts, no assured fix) the strategy sweeps the whole codebook, as a real
system would, and when no MCS fits its best candidate (``comms.beam_failure_recovery``: a
beam failure) it sweeps the whole codebook after the candidates. Ground truth is read only to score the estimates' position error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..comms.beams import candidate_beams, select
from ..comms.channel import beam_gains, subcarrier_offsets_hz
from ..comms.codebook import dft_codebook, element_coords
from ..comms.kpi import COMMS_COLUMNS
from ..comms.overhead import ofdm_symbol_s, training_overhead
from ..comms.rate import nr_mcs, nr_se, shannon_se
from ..radio.link_budget import noise_power_dbm
from ..radio.models import unit_vector
from .context import RunContext
from .fusion import FusionResult
from .radio import RadioResult


@dataclass(frozen=True)
class CommsResult:
    """``table``: one row per (radio epoch, strategy), columns
    :data:`~isac_sim.comms.kpi.COMMS_COLUMNS`; ``info``: the set-up the KPIs are under
    (codebook sizes, period, overhead of a full sweep, subcarriers, SSB symbols, α)."""

    table: pd.DataFrame
    info: dict = field(default_factory=dict)


def _link_slices(paths: pd.DataFrame, num_epochs: int, num_bs: int) -> np.ndarray:
    """Return ``(E·B + 1,)`` row offsets of each (epoch, bs) link in the sorted path table."""
    key = paths.epoch.to_numpy().astype(np.int64) * num_bs + paths.bs.to_numpy()
    if np.any(np.diff(key) < 0):
        raise ValueError("the path table is not sorted by (epoch, bs)")
    return np.searchsorted(key, np.arange(num_epochs * num_bs + 1))


def _estimates(strategy: str, radio: RadioResult, fused: FusionResult | None, t_s: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Return the position estimates ``(E, 3)`` [m] and covariances ``(E, 3, 3)`` [m²] a
    position-aided strategy points from at each epoch (NaN rows: none, sweep everything)."""
    E = len(t_s)
    pos = np.full((E, 3), np.nan)
    cov = np.full((E, 3, 3), np.nan)
    if strategy == "fused":
        res = fused.result
        keep = t_s >= res.t_s[0] - 1e-9
        idx = res.at(t_s[keep])
        pos[keep] = res.x_prior[idx, 0:3]
        cov[keep] = res.P_prior[idx, 0:3, 0:3]
    else:                                   # radio: the previous epoch's assured fix
        fx = radio.fixes
        ok = np.zeros(E, bool)
        ok[1:] = fx.valid[:-1]
        pos[1:][ok[1:]] = fx.pos_m[:-1][ok[1:]]
        cov[1:][ok[1:]] = fx.cov_m2[:-1][ok[1:]]
    bad = ~(np.isfinite(pos).all(1) & np.isfinite(cov).all((1, 2)))
    pos[bad] = np.nan
    return pos, cov


def comms_stage(ctx: RunContext, radio: RadioResult, fused: FusionResult | None
                ) -> CommsResult | None:
    """Return the comms KPIs' per-epoch table of run ``ctx`` (None without ``comms``).

    Timing ``comms_s``.
    """
    scn = ctx.scenario
    cfg = scn.comms
    if cfg is None:
        return None
    with ctx.timed("comms_s"):
        rc, table = scn.radio, radio.table
        E, B = table.num_epochs, len(rc.base_stations)
        scs = rc.subcarrier_spacing_hz
        period = cfg.period_s if cfg.period_s is not None else 1.0 / rc.rate_hz
        books = [dft_codebook(b.array.rows, b.array.cols, b.array.spacing_wavelengths,
                              tuple(cfg.codebook.oversampling)) for b in rc.base_stations]
        bs_coords = [element_coords(b.array.rows, b.array.cols, b.array.spacing_wavelengths)
                     for b in rc.base_stations]
        ue_coords = element_coords(rc.ue_array.rows, rc.ue_array.cols,
                                   rc.ue_array.spacing_wavelengths)
        freqs = subcarrier_offsets_hz(rc.num_subcarriers, scs, cfg.subcarriers)
        snr_per_gain = 10 ** ((rc.tx_power_dbm - noise_power_dbm(
            rc.bandwidth_hz, rc.noise_figure_db, rc.temperature_k)) / 10)
        p = table.paths
        off = _link_slices(p, E, B)
        gain = (p.gain_re.to_numpy() + 1j * p.gain_im.to_numpy())
        tau = p.tau_s.to_numpy()
        k_t = unit_vector(p.theta_t.to_numpy(), p.phi_t.to_numpy())
        k_r = unit_vector(p.theta_r.to_numpy(), p.phi_r.to_numpy())
        est = {s: _estimates(s, radio, fused, table.t_s) for s in cfg.strategies
               if s != "exhaustive"}
        every = [np.arange(cb.size) for cb in books]
        c_max = max(cb.size for cb in books)
        true_pos = ctx.ue.pos_m
        rows = []
        for e in range(E):
            snr = np.zeros((B, len(freqs), c_max))        # linear SNR per bs, subcarrier, beam
            for b in range(B):
                s = slice(off[e * B + b], off[e * B + b + 1])
                g = beam_gains(gain[s], tau[s], k_t[s] @ table.bs_rot[b], k_r[s] @ table.ue_rot[e],
                               bs_coords[b], ue_coords, books[b].weights, freqs)
                snr[b, :, :books[b].size] = snr_per_gain * g
            rsrp = snr.mean(axis=1)      # (B, C) wideband beam power (padding beams: never swept)
            choice = {"exhaustive": (select(rsrp, every), every, False)}
            for sname, (pos, cov) in est.items():
                if np.isnan(pos[e, 0]):
                    choice[sname] = (choice["exhaustive"][0], every, True)
                    continue
                cand = [candidate_beams(pos[e], cov[e], table.bs_pos_m[b], table.bs_rot[b],
                                        bs_coords[b], books[b], cfg.confidence,
                                        cfg.max_candidates) for b in range(B)]
                choice[sname] = (select(rsrp, cand), cand, False)
            ex_pick = choice["exhaustive"][0]
            for sname in cfg.strategies:
                (b, c), cand, fallback = choice[sname]
                se = float(shannon_se(snr[b, :, c]))
                mcs = int(nr_mcs(se, cfg.shannon_attenuation))
                swept = len(cand[b])
                recovery = False
                if mcs < 0 and cand is not every and cfg.beam_failure_recovery:
                    # no MCS fits the best candidate: beam failure, recovered by a full sweep
                    recovery, (b, c) = True, ex_pick
                    se = float(shannon_se(snr[b, :, c]))
                    mcs = int(nr_mcs(se, cfg.shannon_attenuation))
                    swept = len(cand[b]) + books[b].size
                oh = float(training_overhead(swept, cfg.ssb_symbols, scs, period))
                err = (np.nan if sname == "exhaustive" or fallback
                       else float(np.linalg.norm(est[sname][0][e] - true_pos[e])))
                total = int(sum(len(x) for x in cand)) + (sum(cb.size for cb in books)
                                                            if recovery else 0)
                rows.append((float(table.t_s[e]), e, sname, b, c, swept, total, fallback, recovery,
                             float(10 * np.log10(max(snr[b, :, c].mean(), 1e-30))), se, mcs,
                             float(nr_se(mcs)), oh, float((1.0 - oh) * nr_se(mcs)), err,
                             (b, c) == ex_pick))
        df = pd.DataFrame(rows, columns=COMMS_COLUMNS)
        info = dict(strategies=list(cfg.strategies),
                    codebook_size={b.name: cb.size for b, cb in zip(rc.base_stations, books)},
                    full_sweep_overhead={b.name: float(training_overhead(
                        cb.size, cfg.ssb_symbols, scs, period))
                        for b, cb in zip(rc.base_stations, books)},
                    period_s=period, ssb_symbols=cfg.ssb_symbols,
                    symbol_s=ofdm_symbol_s(scs), subcarriers=int(len(freqs)),
                    beam_failure_recovery=cfg.beam_failure_recovery,
                    shannon_attenuation=cfg.shannon_attenuation)
    return CommsResult(table=df, info=info)
