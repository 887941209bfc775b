"""Signal-level estimators against the Cramer-Rao bound, and their cost.

    .venv/bin/python benchmarks/estimator_vs_crlb.py [--draws 120] [--quick] [--multipath-only]

1. Accuracy: Monte Carlo RMSE of the ToA and AoA (zenith, azimuth at the BS) of the full
   signal-model chain (:func:`isac_sim.radio.signal.estimate.estimate_links`: synthesis with
   AWGN, DFT beam sweep, delay extraction, 2-D ML angles, re-beamformed delay refinement) on
   single-path LOS links, against sqrt(CRLB) at the same SNR, for two carriers:

   * 28 GHz: 400 MHz, 512 subcarriers, comb 2 (256 pilots), 8 x 8 BS array;
   * 140 GHz: 2 GHz, 1024 subcarriers, comb 4 (256 pilots), 16 x 16 BS array.

   SNR on the x axis is the post-processing SNR (all pilots, full gain of the array), i.e. the
   ``snr_db`` the model reports; the per-pilot SNR after beamforming is 24.1 dB lower. Angles
   are drawn per link (azimuth +-45 deg, zenith 80..100 deg), delays uniformly over 5..80 % of
   the pilot grid's unambiguous window.
   The efficiency ratio is RMSE / sqrt(CRLB) (1 = efficient); below the detection threshold
   (CFAR, P_fa 1e-4 per link over 256 pilots x 64 beams x 3 visited: 13.3 dB at 28 GHz) links
   are missed, and near it outliers
   make the ratio explode (the threshold effect of ML delay estimation).

2. Multipath (:func:`multipath`): the chain on the ray-traced links of
   ``scenes/default_signal.yaml``'s route against each link's true first-path bound, by SNR
   bin with 95 % bootstrap intervals and the missed detections (``--multipath-only`` runs
   just this and writes ``benchmarks/results/estimator_multipath.json``).

3. Cost: links (epochs x base stations) per second of the whole chain for 8 x 8 and 32 x 32
   BS arrays at 140 GHz-like settings (1024 subcarriers, comb 1, three paths per link), with
   the peak working set of the chunk.

Writes ``benchmarks/results/estimator_vs_crlb.json`` and ``.png``; prints the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from isac_sim.radio import crlb  # noqa: E402
from isac_sim.radio.signal.beams import angles_to_k  # noqa: E402
from isac_sim.radio.signal.delay import cfar_threshold  # noqa: E402
from isac_sim.radio.signal.grid import PilotGrid  # noqa: E402
from isac_sim.radio.signal.estimate import estimate_links  # noqa: E402
from isac_sim.radio.signal.synth import element_yz, synthesize  # noqa: E402
from isac_sim.scenario import ArrayConfig, SignalConfig  # noqa: E402

CASES = {
    "28GHz": dict(fc_hz=28e9, bandwidth_hz=400e6, num_subcarriers=512, comb=2, rows=8),
    "140GHz": dict(fc_hz=140e9, bandwidth_hz=2e9, num_subcarriers=1024, comb=4, rows=16),
}
UE = ArrayConfig()


def _draw_links(rng, L, grid, arr, snr_post_db, paths=1):
    M = arr.num_elements
    th = rng.uniform(np.radians(80), np.radians(100), (L, paths))
    ph = rng.uniform(-np.pi / 4, np.pi / 4, (L, paths))
    tau = np.sort(rng.uniform(0.05, 0.8, (L, paths)) * grid.unambiguous_delay_s, axis=1)
    snr_sample = 10 ** (snr_post_db / 10) / (grid.num_pilots * M)
    amp = np.sqrt(snr_sample) * np.exp(1j * rng.uniform(-np.pi, np.pi, (L, paths)))
    amp[:, 1:] *= 0.5
    Y = synthesize(amp, tau, angles_to_k(th, ph), np.zeros((L, paths, 3)) + [1, 0, 0], grid,
                   element_yz(arr.rows, arr.cols, 0.5), element_yz(1, 1, 0.5), rng)
    return Y, tau[:, 0], th[:, 0], ph[:, 0]


def accuracy(case: dict, snrs_db, draws: int, estimator: str, seed: int) -> list[dict]:
    grid = PilotGrid(case["num_subcarriers"], case["bandwidth_hz"], case["comb"])
    arr = ArrayConfig(rows=case["rows"], cols=case["rows"])
    sig = SignalConfig(estimator=estimator)
    # the model's threshold (detection_threshold): P_fa per link over its whole search
    gamma = cfar_threshold(grid.num_pilots * arr.num_elements * sig.delay_beams,
                           sig.false_alarm_prob)
    M = arr.num_elements
    rows = []
    for snr_db in snrs_db:
        rng = np.random.default_rng([seed, int(snr_db * 10)])
        Y, tau, th, ph = _draw_links(rng, draws, grid, arr, snr_db)
        r = estimate_links(Y, grid, arr, UE, sig, gamma, -10e-9)
        ok = r["valid"]
        snr = 10 ** (snr_db / 10)
        s_tau = float(crlb.pilot_delay_std_s(snr / grid.num_pilots, grid.freqs_hz))
        cov = crlb.upa_angle_cov(th, ph, arr.rows, arr.cols, 0.5, snr / M)
        s_th = float(np.sqrt(np.mean(cov[:, 0, 0])))
        s_ph = float(np.sqrt(np.mean(cov[:, 1, 1])))

        def rmse(e):
            return float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else None

        e_tau, e_th, e_ph = r["tau"] - tau, r["theta_bs"] - th, r["phi_bs"] - ph
        row = dict(snr_post_db=snr_db, detected=float(ok.mean()),
                   rmse_toa_s=rmse(e_tau), crlb_toa_s=s_tau,
                   rmse_theta_rad=rmse(e_th), crlb_theta_rad=s_th,
                   rmse_phi_rad=rmse(e_ph), crlb_phi_rad=s_ph,
                   bias_toa_s=float(np.mean(e_tau[ok])) if ok.any() else None)
        for k in ("toa", "theta", "phi"):
            rm, cr = row[f"rmse_{k}_{'s' if k == 'toa' else 'rad'}"], row[
                f"crlb_{k}_{'s' if k == 'toa' else 'rad'}"]
            row[f"eff_{k}"] = None if rm is None else rm / cr
        rows.append(row)
    return rows


def cost(rows_cols: int, links: int, seed: int = 0) -> dict:
    grid = PilotGrid(1024, 2e9, 1)
    arr = ArrayConfig(rows=rows_cols, cols=rows_cols)
    sig = SignalConfig()
    gamma = cfar_threshold(grid.num_pilots * arr.num_elements * sig.delay_beams,
                           sig.false_alarm_prob)
    rng = np.random.default_rng(seed)
    Y, *_ = _draw_links(rng, 2, grid, arr, 40.0, paths=3)        # warm-up
    estimate_links(Y, grid, arr, UE, sig, gamma, -10e-9)
    tracemalloc.start()
    t0 = time.perf_counter()
    Y, *_ = _draw_links(rng, links, grid, arr, 40.0, paths=3)
    t1 = time.perf_counter()
    r = estimate_links(Y, grid, arr, UE, sig, gamma, -10e-9)
    t2 = time.perf_counter()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return dict(array=f"{rows_cols}x{rows_cols}", links=links, subcarriers=1024,
                synth_s=t1 - t0, estimate_s=t2 - t1, links_per_s=links / (t2 - t0),
                peak_mb=peak / 2 ** 20, detected=float(r["valid"].mean()))


def plot(results: dict, path: Path) -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, axes = plt.subplots(2, len(CASES), figsize=(6 * len(CASES), 8), squeeze=False)
    for j, name in enumerate(CASES):
        for est, rows in results[name].items():
            x = [r["snr_post_db"] for r in rows]
            mk = "o-" if est == "ml" else "s--"
            ax = axes[0, j]
            ax.semilogy(x, [np.nan if r["rmse_toa_s"] is None else r["rmse_toa_s"] * 3e8
                            for r in rows], mk, label=f"RMSE ToA ({est})")
            ax = axes[1, j]
            ax.semilogy(x, [np.nan if r["rmse_theta_rad"] is None else np.degrees(
                r["rmse_theta_rad"]) for r in rows], mk, label=f"RMSE zenith ({est})")
            ax.semilogy(x, [np.nan if r["rmse_phi_rad"] is None else np.degrees(
                r["rmse_phi_rad"]) for r in rows], mk, alpha=0.6, label=f"RMSE azimuth ({est})")
        rows = results[name]["ml"]
        x = [r["snr_post_db"] for r in rows]
        axes[0, j].semilogy(x, [r["crlb_toa_s"] * 3e8 for r in rows], "k-", lw=1,
                            label="sqrt(CRLB)")
        axes[1, j].semilogy(x, [np.degrees(r["crlb_theta_rad"]) for r in rows], "k-", lw=1,
                            label="sqrt(CRLB) zenith")
        axes[1, j].semilogy(x, [np.degrees(r["crlb_phi_rad"]) for r in rows], "k:", lw=1,
                            label="sqrt(CRLB) azimuth")
        c = CASES[name]
        axes[0, j].set_title(f"{name}: {c['bandwidth_hz'] / 1e6:g} MHz, comb {c['comb']}, "
                             f"{c['rows']}x{c['rows']} BS")
        axes[0, j].set_ylabel("ToA error as range [m]")
        axes[1, j].set_ylabel("AoA error [deg]")
        for ax in axes[:, j]:
            ax.set_xlabel("post-processing SNR [dB]")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


MULTIPATH_SCENARIO = "scenes/default_signal.yaml"
MULTIPATH_BINS_DB = (12.0, 16.0, 20.0, 30.0, 40.0, np.inf)


def bootstrap_rms(z: np.ndarray, rng: np.random.Generator, reps: int = 2000
                  ) -> tuple[float, float, float]:
    """Return ``(rms, lo, hi)``: the RMS of ``z`` and its 95 % percentile-bootstrap interval
    (resampling the links)."""
    z = np.asarray(z, float)
    rms = float(np.sqrt(np.mean(z ** 2)))
    idx = rng.integers(0, len(z), (reps, len(z)))
    boot = np.sqrt(np.mean(z[idx] ** 2, axis=1))
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return rms, float(lo), float(hi)


def multipath(path: str = MULTIPATH_SCENARIO, seed: int = 1) -> dict:
    """The signal chain on the ray-traced multipath links of ``path``'s route, against the
    bound of each link's true first detectable path (``first_path_crlb``).

    The estimator alone is validated, as in the single-path table: synchronisation and element
    phase errors off (they are biases over a run, not estimator error) and the UE clock
    offset taken out. Links whose true first detectable path is the line of sight are scored
    (truth: the geometric delay and the direction of the UE at the array), binned by that
    path's post-processing SNR: detected share (the rest are missed detections), and RMSE /
    sqrt(CRLB) of ToA, zenith and azimuth as the RMS of the normalised errors with a 95 %
    bootstrap interval over the links. A link that locked onto a reflection counts with its
    error (no outlier is dropped); a back-side arrival is scored against its front-side mirror
    (what a planar array reports).
    """
    from isac_sim.pipeline.context import build_context   # deferred: the pipeline (sionna)
    from isac_sim.pipeline.radio import radio_materials
    from isac_sim.radio.models import aoa_local
    from isac_sim.radio.signal.model import SignalModel
    from isac_sim.radio.trace import trace
    from isac_sim.scenario import load_scenario

    scn = load_scenario(ROOT / path, ["radio.measurement.signal.bs_sync_error_std_s=0",
                                      "radio.measurement.signal.element_phase_error_std_rad=0"])
    ctx = build_context(scn, progress=False, log=lambda *a, **k: None)
    t0 = time.perf_counter()
    table, stats = trace(ctx.world, scn.radio, ctx.ue, cache_dir=ctx.cache_dir,
                         materials=radio_materials(ctx.world, scn.radio), progress=False,
                         log=lambda *a, **k: None)
    model = SignalModel(scn.radio)
    t1 = time.perf_counter()
    meas = model(table, np.random.default_rng(seed))
    t_model = time.perf_counter() - t1
    cb = model.first_path_crlb(table)
    dist = np.linalg.norm(table.ue_pos_m[:, None, :] - table.bs_pos_m[None], axis=-1)
    th, ph = aoa_local(table.ue_pos_m[:, None, :], table.bs_pos_m[None], table.bs_rot[None])
    # a planar array cannot tell front from back: the chain reports a back-side arrival
    # mirrored to the front (x -> -x), so that is the truth it is scored against
    ph = np.where(np.abs(ph) > np.pi / 2, np.angle(np.exp(1j * (np.pi - ph))), ph)
    sel = cb["valid"] & cb["los"]
    det = sel & meas.valid
    z_toa = (meas.toa_s - meas.clock_offset_s[:, None] - dist / crlb.SPEED_OF_LIGHT) \
        / cb["std_toa_s"]
    s_th = np.sqrt(cb["aoa_cov"][..., 0, 0])
    s_ph = np.sqrt(cb["aoa_cov"][..., 1, 1])
    z_th = (meas.aoa_theta_rad - th) / s_th
    z_ph = np.angle(np.exp(1j * (meas.aoa_phi_rad - ph))) / s_ph
    rng = np.random.default_rng(0)
    rows = []
    for lo, hi in zip(MULTIPATH_BINS_DB[:-1], MULTIPATH_BINS_DB[1:]):
        inb = sel & (cb["snr_db"] >= lo) & (cb["snr_db"] < hi)
        d = inb & meas.valid
        row = dict(snr_lo_db=lo, snr_hi_db=None if not np.isfinite(hi) else hi,
                   links=int(inb.sum()), detected=float(d.sum() / max(inb.sum(), 1)))
        for name, z, sd in (("toa", z_toa, cb["std_toa_s"] * crlb.SPEED_OF_LIGHT),
                            ("theta", z_th, s_th), ("phi", z_ph, s_ph)):
            ok = d & np.isfinite(z)
            row[name] = bootstrap_rms(z[ok], rng) if ok.sum() >= 10 else None
            # the plain RMSE [m | rad] and the bound's RMS, for scale
            row[f"{name}_rmse"] = float(np.sqrt(np.mean((z[ok] * sd[ok]) ** 2))) if ok.any() \
                else None
            row[f"{name}_crlb_rms"] = float(np.sqrt(np.mean(sd[ok] ** 2))) if ok.any() else None
        rows.append(row)
    return dict(scenario=path, seed=seed, links=int(sel.sum()), detected=int(det.sum()),
                trace_cache_hit=bool(stats["cache_hit"]), model_s=t_model,
                wall_s=time.perf_counter() - t0, bins=rows)


def print_multipath(mp: dict) -> None:
    print(f"\nmultipath ({mp['scenario']}, true LOS first paths, {mp['links']} links, "
          f"{mp['detected']} detected; RMSE / sqrt(CRLB) [95 % bootstrap]):")
    for r in mp["bins"]:
        hi = "inf" if r["snr_hi_db"] is None else f"{r['snr_hi_db']:.0f}"
        cells = []
        for k in ("toa", "theta", "phi"):
            v = r[k]
            cells.append("      -       " if v is None else f"{v[0]:5.2f} [{v[1]:.2f}, {v[2]:.2f}]")
        print(f"  [{r['snr_lo_db']:.0f}, {hi}) dB: {r['links']:4d} links, detected "
              f"{r['detected']:.2f} | ToA {cells[0]} | zenith {cells[1]} | azimuth {cells[2]}")
        if r["toa_rmse"] is not None:
            print(f"      RMSE: ToA {100 * r['toa_rmse']:.2f} cm (bound {100 * r['toa_crlb_rms']:.3f}"
                  f" cm), zenith {1e3 * r['theta_rmse']:.2f} mrad (bound "
                  f"{1e3 * r['theta_crlb_rms']:.3f}), azimuth {1e3 * r['phi_rmse']:.2f} mrad "
                  f"(bound {1e3 * r['phi_crlb_rms']:.3f})")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=120)
    ap.add_argument("--quick", action="store_true", help="fewer SNR points and draws")
    ap.add_argument("--multipath-only", action="store_true",
                    help="only the ray-traced multipath table (benchmarks/results/"
                         "estimator_multipath.json)")
    args = ap.parse_args()
    if args.multipath_only:
        mp = multipath()
        print_multipath(mp)
        out = ROOT / "benchmarks" / "results"
        out.mkdir(parents=True, exist_ok=True)
        (out / "estimator_multipath.json").write_text(json.dumps(mp, indent=2) + "\n")
        print(f"\nwrote {out / 'estimator_multipath.json'} ({mp['wall_s']:.0f} s)")
        return
    snrs = [12, 15, 20, 30, 40] if args.quick else [10, 12, 14, 16, 20, 25, 30, 40]
    draws = 60 if args.quick else args.draws
    results, t0 = {}, time.perf_counter()
    for name, case in CASES.items():
        results[name] = {}
        for est in (("ml", "esprit") if name == "28GHz" else ("ml",)):
            results[name][est] = accuracy(case, snrs, draws, est, seed=1)
            print(f"\n{name} {est}: SNR_post [dB] | detected | ToA RMSE / sqrt(CRLB) | "
                  "zenith | azimuth | ToA RMSE [mm] | sqrt(CRLB) [mm]")
            for r in results[name][est]:
                f = (lambda v: "   -  " if v is None else f"{v:6.2f}")
                print(f"  {r['snr_post_db']:5.1f} | {r['detected']:.2f} | {f(r['eff_toa'])} | "
                      f"{f(r['eff_theta'])} | {f(r['eff_phi'])} | "
                      f"{(r['rmse_toa_s'] or np.nan) * 3e11:9.3f} | {r['crlb_toa_s'] * 3e11:9.3f}")
    mp = multipath()
    print_multipath(mp)
    costs = [cost(8, 64), cost(32, 8 if args.quick else 16)]
    print("\ncost (1024 subcarriers, 3 paths per link, whole chain):")
    for c in costs:
        print(f"  {c['array']:>5}: {c['links_per_s']:7.1f} links/s  (synth {c['synth_s']:.2f} s, "
              f"estimate {c['estimate_s']:.2f} s for {c['links']} links; peak "
              f"{c['peak_mb']:.0f} MiB)")
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(machine=f"{platform.machine()} {os.cpu_count()} cores",
                python=platform.python_version(),
                numpy=np.__version__, draws=draws, wall_s=time.perf_counter() - t0,
                snr_definition="post-processing: all pilots, full BS array gain")
    (out / "estimator_vs_crlb.json").write_text(json.dumps(
        dict(meta=meta, cases=CASES, accuracy=results, multipath=mp, cost=costs), indent=2)
        + "\n")
    plot(results, out / "estimator_vs_crlb.png")
    print(f"\nwrote {out / 'estimator_vs_crlb.json'} and .png ({meta['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
