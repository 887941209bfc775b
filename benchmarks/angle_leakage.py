"""Calibration of the signal chain's multipath error budget (``signal.multipath_leakage``).

    .venv/bin/python benchmarks/angle_leakage.py [--grid 0,0.005,0.01,0.015,0.02,0.03]

The signal chain runs once per scenario with the leakage term off, on the ray-traced links of
``scenes/default_signal.yaml`` (the **calibration** set) and of
``scenes/stress/signal_level.yaml`` (the **validation** set: another seed, so another city
and route, and element phase errors). For every leakage value of ``--grid`` the term
(:func:`isac_sim.radio.link_budget.leakage_angle_cov`) is added to the reported AoA
covariances, and the normalised errors ``z = error / reported std`` of both angles of the
line-of-sight first paths are summarised (p50, p90, p99, RMS; a Gaussian has 0.67, 1.64,
2.58, 1), over all LOS links and over those with a measured K-factor below 0 dB (more power in
the other paths than in the first, where the term matters). The fitted value is the
smallest of the grid at which the calibration set's K < 0 dB links have RMS z <= 1; the
validation set shows it unchanged. The ray tracer's LOS label and the true positions score
the errors; the term itself reads only the measured K-factor and angles. Writes
``benchmarks/results/angle_leakage.{json,md}``.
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
from isac_sim.radio.crlb import angle_cov, angle_std_corr
from isac_sim.radio.link_budget import leakage_angle_cov
from isac_sim.radio.models import aoa_local, wrap_angle
from isac_sim.radio.signal.model import SignalModel
from isac_sim.radio.trace import trace
from isac_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = (("calibration", "scenes/default_signal.yaml"),
             ("validation", "scenes/stress/signal_level.yaml"))
GAUSS = dict(p50=0.674, p90=1.645, p99=2.576, rms=1.0)


def chain_errors(path: str) -> dict:
    """Run the chain (leakage off) on ``path``'s traced links; return the LOS links' angle
    errors, reported covariances without the term, measured angles and K-factors, and the
    arrays."""
    scn = load_scenario(ROOT / path, ["radio.measurement.signal.multipath_leakage=0"])
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "isac-sim/traces"
    ctx = build_context(scn, cache_dir=cache, progress=False)
    table, _ = trace(ctx.world, scn.radio, ctx.ue, cache_dir=ctx.cache_dir,
                     materials=radio_materials(ctx.world, scn.radio), progress=False)
    meas = SignalModel(scn.radio)(table, ctx.rng("radio"))
    E, B = meas.valid.shape
    truth = ctx.ue.interpolate(meas.t_s).pos_m
    err = np.full((E, B, 2), np.nan)
    for b in range(B):
        fs = None if meas.aoa_front_side is None else meas.aoa_front_side[b]
        th, ph = aoa_local(truth, np.repeat(meas.bs_pos_m[b][None], E, 0),
                           np.repeat(meas.bs_rot[b][None], E, 0), fs)
        err[:, b, 0] = meas.aoa_theta_rad[:, b] - th
        err[:, b, 1] = wrap_angle(meas.aoa_phi_rad[:, b] - ph)
    los = meas.valid & meas.los
    return dict(err=err[los], cov=angle_cov(meas.std_aoa_theta_rad, meas.std_aoa_phi_rad,
                                            meas.corr_aoa)[los],
                theta=meas.aoa_theta_rad[los], phi=meas.aoa_phi_rad[los],
                k_db=meas.k_factor_db[los], bs=np.nonzero(los)[1],
                arrays=[bs.array for bs in scn.radio.base_stations], links=int(los.sum()))


def z_stats(d: dict, lam: float) -> dict:
    """Normalised-error quantiles of both angles with leakage ``lam``, all LOS links and K < 0."""
    cov = d["cov"].copy()
    for b, a in enumerate(d["arrays"]):
        m = d["bs"] == b
        cov[m] += leakage_angle_cov(d["theta"][m], d["phi"][m], a.rows, a.cols,
                                    a.spacing_wavelengths, d["k_db"][m], lam)
    s_t, s_p, _ = angle_std_corr(cov)
    z = np.abs(d["err"] / np.stack([s_t, s_p], -1))

    def summary(mask):
        x = z[mask].ravel()
        x = x[np.isfinite(x)]
        return dict(n=int(mask.sum()), p50=float(np.percentile(x, 50)),
                    p90=float(np.percentile(x, 90)), p99=float(np.percentile(x, 99)),
                    rms=float(np.sqrt(np.mean(x ** 2))))

    return dict(leakage=lam, all=summary(np.ones(len(z), bool)),
                k_below_0db=summary(np.nan_to_num(d["k_db"], nan=np.inf) < 0),
                median_std_mrad=float(1e3 * np.nanmedian(np.stack([s_t, s_p]))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", default="0,0.005,0.01,0.015,0.02,0.03")
    args = ap.parse_args()
    grid = [float(x) for x in args.grid.split(",")]
    t0 = time.perf_counter()
    out = dict(meta=dict(date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                         machine=f"{platform.node()} ({os.cpu_count()} cores)",
                         gaussian=GAUSS), sets={})
    for role, path in SCENARIOS:
        d = chain_errors(path)
        out["sets"][role] = dict(scenario=path, links=d["links"],
                                 rows=[z_stats(d, lam) for lam in grid])
    cal = out["sets"]["calibration"]["rows"]
    fit = next((r["leakage"] for r in cal if r["k_below_0db"]["rms"] <= 1.0), None)
    out["fitted_leakage"] = fit
    out["meta"]["wall_s"] = time.perf_counter() - t0
    lines = [f"# Multipath error budget of the signal chain ({out['meta']['date']}, "
             f"{out['meta']['machine']}, {out['meta']['wall_s']:.0f} s)", "",
             "Normalised angle errors |error / reported std| of LOS first paths, both angles "
             "(Gaussian: p50 0.67, p90 1.64, p99 2.58, RMS 1).", ""]
    for role, s in out["sets"].items():
        lines += [f"## {role}: `{s['scenario']}` ({s['links']} LOS links)", "",
                  "| leakage | all p50 | all p90 | all p99 | all RMS | K<0 dB links | "
                  "K<0 p90 | K<0 p99 | K<0 RMS | median std [mrad] |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in s["rows"]:
            a, k = r["all"], r["k_below_0db"]
            lines.append(f"| {r['leakage']:g} | {a['p50']:.2f} | {a['p90']:.2f} | "
                         f"{a['p99']:.2f} | {a['rms']:.2f} | {k['n']} | {k['p90']:.2f} | "
                         f"{k['p99']:.2f} | {k['rms']:.2f} | {r['median_std_mrad']:.1f} |")
        lines.append("")
    lines.append(f"Fitted (smallest leakage with K<0 dB RMS z <= 1 on the calibration set): "
                 f"{fit}")
    text = "\n".join(lines) + "\n"
    print(text)
    res = ROOT / "benchmarks/results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "angle_leakage.json").write_text(json.dumps(out, indent=2) + "\n")
    (res / "angle_leakage.md").write_text(text)


if __name__ == "__main__":
    main()
