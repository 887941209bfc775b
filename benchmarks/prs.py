"""The signal chain with NR DL-PRS resources against the one-symbol pilot grid, same links.

    .venv/bin/python benchmarks/prs.py [--resources 1x1,2x2,4x12,12x12] [--offset-db -40]

On the ray-traced links of ``scenes/default_signal.yaml`` (trace cached after the first run;
the scenario's own grid, 400 MHz in 1024 subcarriers), the signal model runs once per
resource, ``KxL`` = comb size x symbols (``1x1``: the one-symbol comb-1 grid), each with the
same seed. The transmit power is lowered by ``--offset-db`` so that the links reach down to
the detection threshold, where the resource's energy shows. Reported per resource: wall time
of the measurement model (and its ratio to ``1x1``, side by side in one run), detected
links, and on line-of-sight first paths the ToA error quantiles (scenario floors and
impairments off: the estimator alone, as ``benchmarks/geometric_vs_signal.py``). Writes
``benchmarks/results/prs.{json,md}``.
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
from isac_sim.radio.measurements import SPEED_OF_LIGHT
from isac_sim.radio.signal.model import SignalModel
from isac_sim.radio.trace import trace
from isac_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "scenes/default_signal.yaml"
OFF = ["radio.measurement.signal.bs_sync_error_std_s=0",
       "radio.measurement.signal.element_phase_error_std_rad=0",
       "radio.measurement.min_std_toa_s=0", "radio.measurement.min_std_angle_rad=0",
       "radio.measurement.signal.pilot_comb=1"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resources", default="1x1,2x2,4x12,12x12")
    ap.add_argument("--offset-db", type=float, default=-40.0)
    args = ap.parse_args()
    base = load_scenario(ROOT / SCENARIO, OFF)
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "isac-sim/traces"
    ctx = build_context(base, cache_dir=cache, progress=False)
    table, _ = trace(ctx.world, base.radio, ctx.ue, cache_dir=ctx.cache_dir,
                     materials=radio_materials(ctx.world, base.radio), progress=False)
    dist = np.linalg.norm(table.ue_pos_m[:, None, :] - table.bs_pos_m[None], axis=-1)
    tx = base.radio.tx_power_dbm + args.offset_db
    rows = []
    for res in args.resources.split(","):
        k, n = (int(x) for x in res.split("x"))
        over = OFF + [f"radio.tx_power_dbm={tx}"]
        if (k, n) != (1, 1):
            over.append(f"radio.measurement.signal.prs={{comb_size: {k}, symbols: {n}}}")
        scn = load_scenario(ROOT / SCENARIO, over)
        model = SignalModel(scn.radio)
        t0 = time.perf_counter()
        m = model(table, np.random.default_rng(5))
        wall = time.perf_counter() - t0
        los = m.valid & m.los
        err = np.abs(SPEED_OF_LIGHT * (m.toa_s - m.clock_offset_s[:, None]) - dist)[los]
        rows.append(dict(resource=res, comb_size=k, symbols=n, wall_s=wall,
                         detected=int(m.valid.sum()), los_first=int(los.sum()),
                         toa_err_cm={q: float(100 * np.percentile(err, q))
                                     for q in (50, 90, 95)},
                         median_snr_db=float(np.nanmedian(m.snr_db[m.valid]))))
        print(rows[-1], flush=True)
    w0 = rows[0]["wall_s"]
    for r in rows:
        r["wall_ratio"] = r["wall_s"] / w0
    meta = dict(date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                machine=f"{platform.node()} ({os.cpu_count()} cores)",
                links=int(table.num_epochs * len(table.bs_names)), offset_db=args.offset_db)
    lines = [f"# DL-PRS resources vs the one-symbol grid ({meta['date']}, {meta['machine']}; "
             f"{SCENARIO}, {meta['links']} links, tx power {args.offset_db:+g} dB)", "",
             "| resource (comb x symbols) | model wall [s] | vs 1x1 | detected links | "
             "LOS first paths | median SNR [dB] | ToA err p50 / p90 / p95 [cm] |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        e = r["toa_err_cm"]
        lines.append(f"| {r['resource']} | {r['wall_s']:.1f} | {r['wall_ratio']:.2f}x | "
                     f"{r['detected']} | {r['los_first']} | {r['median_snr_db']:.1f} | "
                     f"{e[50]:.2f} / {e[90]:.2f} / {e[95]:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    out = ROOT / "benchmarks/results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "prs.json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=2) + "\n")
    (out / "prs.md").write_text(text)


if __name__ == "__main__":
    main()
