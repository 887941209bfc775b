"""The geometric model's realistic receiver against the signal chain, on the same traced links.

    .venv/bin/python benchmarks/geometric_vs_signal.py [--offsets=-44,-42,-40,-38,-36,-34,-32,-30,0]

Both measurement models run on the ray-traced path table of ``scenes/default_signal.yaml``'s
route (the trace is cached after the first run). The transmit power is shifted by each of
``--offsets`` [dB] so that the same links sweep through the detection threshold. The
estimator alone is compared: the std floors, the BS synchronisation and element phase errors
are off and the UE clock offset is taken out.

Per bin of the link's SNR (post-processing SNR of its strongest traced path, which decides
whether anything is detected): the detected share in each model, and, on links detected by
both whose first detectable path is above the threshold by 3 dB or more, quantiles of the ToA
error against that path's delay and of the azimuth error against its direction (front-side
mirrored). The ideal geometric receiver runs alongside for scale. Writes
``benchmarks/results/geometric_vs_signal.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from isac_sim.pipeline.context import build_context
from isac_sim.pipeline.radio import radio_materials
from isac_sim.radio.geometric import GeometricModel
from isac_sim.radio.measurements import SPEED_OF_LIGHT
from isac_sim.radio.models import unit_vector
from isac_sim.radio.signal.model import SignalModel
from isac_sim.radio.trace import trace
from isac_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "scenes/default_signal.yaml"
SNR_BINS_DB = (-np.inf, 8, 10, 12, 14, 16, 18, 20, 25, 30, 40, np.inf)
QUANTILES = (50, 75, 90, 95)
OVERRIDES = ["radio.measurement.signal.bs_sync_error_std_s=0",
             "radio.measurement.signal.element_phase_error_std_rad=0",
             "radio.measurement.min_std_toa_s=0", "radio.measurement.min_std_angle_rad=0",
             "radio.measurement.geometric.receiver=realistic"]


def _truth(table, model: SignalModel):
    """Per link: strongest-path SNR [dB], the first detectable path's delay [s] and its local
    azimuth at the BS [rad] ``(E, B, 2)``: front-side mirrored (what the chain and the
    realistic receiver report) and true (the ideal receiver's), NaN where there is none."""
    E, B = table.num_epochs, len(table.bs_names)
    df = table.paths
    snr = model._path_snr_post(df)
    s_max = np.full((E, B), -np.inf)
    np.maximum.at(s_max, (df["epoch"].to_numpy(), df["bs"].to_numpy()), 10 * np.log10(snr))
    first = df.assign(snr=snr)[snr >= model.threshold].groupby(["epoch", "bs"],
                                                                sort=True).head(1)
    e, b = first["epoch"].to_numpy(), first["bs"].to_numpy()
    tau = np.full((E, B), np.nan)
    tau[e, b] = first["tau_s"].to_numpy()
    k = np.einsum("ni,nij->nj", unit_vector(first["theta_t"].to_numpy(),
                                            first["phi_t"].to_numpy()), table.bs_rot[b])
    phi = np.full((E, B, 2), np.nan)
    phi[e, b, 0] = np.arctan2(k[:, 1], np.abs(k[:, 0]))      # front-side mirrored
    phi[e, b, 1] = np.arctan2(k[:, 1], k[:, 0])              # true (the ideal receiver's)
    s_first = np.full((E, B), np.nan)
    s_first[e, b] = 10 * np.log10(first["snr"].to_numpy())
    return s_max, tau, phi, s_first


def compare(table, radio, seed: int) -> dict:
    """One power level: both models on ``table``; per-bin and overall figures."""
    sig = SignalModel(radio)
    t0 = time.perf_counter()
    ms = sig(table, np.random.default_rng(seed))
    t_sig = time.perf_counter() - t0
    t0 = time.perf_counter()
    mg = GeometricModel(radio)(table, np.random.default_rng(seed + 1))
    t_geo = time.perf_counter() - t0
    ideal_radio = radio.model_copy(update=dict(measurement=radio.measurement.model_copy(
        update=dict(geometric=radio.measurement.geometric.model_copy(
            update=dict(receiver="ideal"))))))
    mi = GeometricModel(ideal_radio)(table, np.random.default_rng(seed + 1))
    s_max, tau1, phi1, s_first = _truth(table, sig)
    thr_db = 10 * np.log10(sig.threshold)
    has = np.isfinite(s_max)
    out = dict(threshold_db=thr_db, signal_s=t_sig, geometric_s=t_geo, bins=[])
    err = {}
    for name, m in (("signal", ms), ("geometric", mg), ("ideal", mi)):
        truth = phi1[..., 1 if name == "ideal" else 0]
        err[name] = dict(toa=(m.toa_s - m.clock_offset_s[:, None] - tau1) * SPEED_OF_LIGHT,
                         phi=np.angle(np.exp(1j * (m.aoa_phi_rad - truth))))
    for lo, hi in zip(SNR_BINS_DB[:-1], SNR_BINS_DB[1:]):
        sel = has & (s_max >= lo) & (s_max < hi)
        if not sel.any():
            continue
        out["bins"].append(dict(snr_lo_db=None if not np.isfinite(lo) else lo,
                                snr_hi_db=None if not np.isfinite(hi) else hi,
                                links=int(sel.sum()),
                                detected_signal=float(ms.valid[sel].mean()),
                                detected_geometric=float(mg.valid[sel].mean()),
                                detected_ideal=float(mi.valid[sel].mean())))
    both = ms.valid & mg.valid & (s_first >= thr_db + 3)
    out["scored_links"] = int(both.sum())
    raw = {}
    for name in ("signal", "geometric", "ideal"):
        for q, e in (("toa_m", err[name]["toa"]), ("phi_rad", err[name]["phi"])):
            x = np.abs(e[both & np.isfinite(e)])
            raw[f"{name}_{q}"] = x
            out[f"{name}_{q}"] = _quantiles(x)
    return out, raw


def _quantiles(x: np.ndarray) -> dict | None:
    return {f"p{p}": float(np.percentile(x, p)) for p in QUANTILES} if x.size else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--offsets", default="-44,-42,-40,-38,-36,-34,-32,-30,0",
                    help="transmit power offsets [dB], comma-separated (--offsets=-40,0)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    offsets = [float(x) for x in args.offsets.split(",")]
    scn = load_scenario(ROOT / SCENARIO, OVERRIDES)
    ctx = build_context(scn, progress=False, log=lambda *a, **k: None)
    table, _ = trace(ctx.world, scn.radio, ctx.ue, cache_dir=ctx.cache_dir,
                     materials=radio_materials(ctx.world, scn.radio), progress=False,
                     log=lambda *a, **k: None)
    t0 = time.perf_counter()
    levels = []
    pooled_err: dict[str, list] = {}
    for off in offsets:
        radio = scn.radio.model_copy(update=dict(tx_power_dbm=scn.radio.tx_power_dbm + off))
        r, raw = compare(table, radio, args.seed)
        r["tx_offset_db"] = off
        levels.append(r)
        for k, x in raw.items():
            pooled_err.setdefault(k, []).append(x)
        print(f"tx {off:+.0f} dB: signal {r['signal_s']:.1f} s, geometric {r['geometric_s']:.1f} s")
    # pooled over the levels: detection per SNR bin, error quantiles per model
    pooled = {}
    for r in levels:
        for b in r["bins"]:
            key = (b["snr_lo_db"], b["snr_hi_db"])
            p = pooled.setdefault(key, dict(links=0, sig=0.0, geo=0.0, ideal=0.0))
            p["links"] += b["links"]
            p["ideal"] += b["detected_ideal"] * b["links"]
            p["sig"] += b["detected_signal"] * b["links"]
            p["geo"] += b["detected_geometric"] * b["links"]
    det_rows = [dict(snr_lo_db=k[0], snr_hi_db=k[1], links=v["links"],
                     detected_signal=v["sig"] / v["links"],
                     detected_geometric=v["geo"] / v["links"],
                     detected_ideal=v["ideal"] / v["links"])
                for k, v in sorted(pooled.items(), key=lambda kv: -np.inf if kv[0][0] is None
                                   else kv[0][0])]
    meta = dict(scenario=SCENARIO, overrides=OVERRIDES, offsets_db=offsets, seed=args.seed,
                date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                machine=f"{platform.machine()}, {os.cpu_count()} cores",
                wall_s=time.perf_counter() - t0, links=int(np.isfinite(
                    table.paths.groupby(["epoch", "bs"]).size()).sum()))
    pooled_q = {k: _quantiles(np.concatenate(v)) for k, v in pooled_err.items()}
    pooled_q["scored_links"] = int(sum(r["scored_links"] for r in levels))
    pooled_q["tx_offset_db"] = "all"
    res = dict(meta=meta, detection=det_rows, levels=levels + [pooled_q])
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "geometric_vs_signal.json").write_text(json.dumps(res, indent=2) + "\n")
    md = render(res)
    (out / "geometric_vs_signal.md").write_text(md)
    print(md)


def _q(d, key, scale):
    return "–" if d is None else f"{d[key] * scale:.2f}"


def render(res: dict) -> str:
    """The Markdown tables of a result."""
    m = res["meta"]
    lines = [f"Geometric `realistic` receiver vs the signal chain, {m['scenario']} "
             f"({m['links']} traced links), transmit power offsets {m['offsets_db']} dB, "
             f"seed {m['seed']}; {m['date']}, {m['machine']}, {m['wall_s']:.0f} s.", "",
             "Detected share by the link's SNR (its strongest path), pooled over the offsets:",
             "", "| link SNR [dB] | links | signal chain | geometric | difference | "
             "ideal geometric |", "|---|---:|---:|---:|---:|---:|"]
    for b in res["detection"]:
        lo = "" if b["snr_lo_db"] is None else f"{b['snr_lo_db']:g}"
        hi = "" if b["snr_hi_db"] is None else f"{b['snr_hi_db']:g}"
        rng = f"< {hi}" if not lo else (f"≥ {lo}" if not hi else f"{lo}–{hi}")
        lines.append(f"| {rng} | {b['links']} | {b['detected_signal']:.3f} | "
                     f"{b['detected_geometric']:.3f} | "
                     f"{b['detected_geometric'] - b['detected_signal']:+.3f} | "
                     f"{b['detected_ideal']:.3f} |")
    lines += ["", "Errors on links both detect, first detectable path ≥ 3 dB above the "
              "threshold (|ToA error| [cm], |azimuth error| [mrad]):", "",
              "| tx offset [dB] | links | model | ToA p50 | p75 | p90 | p95 | azimuth p50 | "
              "p75 | p90 | p95 |", "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in res["levels"]:
        for name in ("signal", "geometric", "ideal"):
            t, p = r[f"{name}_toa_m"], r[f"{name}_phi_rad"]
            off = r["tx_offset_db"]
            off = off if isinstance(off, str) else f"{off:+.0f}"
            lines.append(f"| {off} | {r['scored_links']} | {name} | "
                         + " | ".join(_q(t, f"p{q}", 100) for q in QUANTILES) + " | "
                         + " | ".join(_q(p, f"p{q}", 1e3) for q in QUANTILES) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
