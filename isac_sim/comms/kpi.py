"""The ``comms`` block of ``metrics.json``: one sub-block per beam strategy.

Read from the per-epoch table the comms stage writes (``comms.parquet``, one row per epoch and
strategy; columns in :data:`COMMS_COLUMNS`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

COMMS_COLUMNS = ["t_s", "epoch", "strategy", "bs", "beam", "beams_swept", "beams_swept_total",
                 "fallback", "recovery", "snr_db", "se_shannon_bps_hz", "mcs", "se_nr_bps_hz",
                 "training_overhead", "se_effective_bps_hz", "pos_err_m", "same_as_exhaustive"]
"""``bs``/``beam`` the serving base station (index) and beam; ``beams_swept`` the serving base
station's swept beams (``_total`` over all); ``fallback`` the strategy had no estimate and swept
everything; ``recovery`` no MCS fitted its best candidate and it swept everything after them; ``snr_db`` the wideband SNR ``10 log10(mean_k SNR_k)`` of the serving beam;
``se_*`` [bit/s/Hz] Shannon, NR-MCS, and NR-MCS times ``1 − training_overhead``; ``mcs`` −1 in
outage; ``pos_err_m`` the error of the position estimate the beam came from (NaN for a sweep)."""

SNR_FLOOR_DB = -50.0
"""SNRs are clipped here before differences are taken (a link without paths has no SNR)."""


def strategy_scores(df: pd.DataFrame, exhaustive: pd.DataFrame | None) -> dict:
    """Return the metrics of one strategy's rows ``df`` (``exhaustive``: that strategy's rows,
    epoch-aligned, for the SNR loss and beam agreement; None when it did not run)."""
    snr = df.snr_db.to_numpy()
    eff = df.se_effective_bps_hz.to_numpy()
    out = dict(
        num_epochs=int(len(df)),
        median_snr_db=float(np.median(snr)),
        p10_snr_db=float(np.percentile(snr, 10)),
        mean_se_bps_hz=float(df.se_shannon_bps_hz.mean()),
        mean_nr_se_bps_hz=float(df.se_nr_bps_hz.mean()),
        mean_effective_se_bps_hz=float(eff.mean()),
        p5_effective_se_bps_hz=float(np.percentile(eff, 5)),
        outage=float(np.mean(df.mcs.to_numpy() < 0)),
        training_overhead=float(df.training_overhead.mean()),
        mean_beams_swept=float(df.beams_swept.mean()),
        fallback_rate=float(df.fallback.mean()),
        recovery_rate=float(df.recovery.mean()),
    )
    if exhaustive is not None:
        ex = np.maximum(exhaustive.snr_db.to_numpy(), SNR_FLOOR_DB)
        out["mean_snr_loss_db"] = float(np.mean(ex - np.maximum(snr, SNR_FLOOR_DB)))
        out["beam_agreement"] = float(df.same_as_exhaustive.mean())
        err = df.pos_err_m.to_numpy()
        out["pos_err_p50_m"] = float(np.nanmedian(err)) if np.isfinite(err).any() else None
    return out


def comms_scores(table: pd.DataFrame, info: dict) -> dict:
    """Return the ``comms`` block: ``info`` (codebook size, period, ...) and one sub-block per
    strategy in ``table``."""
    out = dict(info)
    ex = table[table.strategy == "exhaustive"].sort_values("epoch")
    for name in dict.fromkeys(table.strategy):
        rows = table[table.strategy == name].sort_values("epoch")
        out[name] = strategy_scores(rows, ex if len(ex) else None)
    return out
