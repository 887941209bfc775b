"""Cost and outcome of the comms stage (beam selection by strategy) on the flagship route.

    .venv/bin/python benchmarks/comms.py [--oversampling 1,2,4] [--numerology fr2_120khz_400mhz]

Runs ``scenes/default.yaml`` (caches warm after the first run: trace, frames, VO) once without
``comms`` and once per DFT oversampling with it, on the NR numerology given (``none``: the
scenario's own 400 MHz / 1024-subcarrier grid), all in one process, side by side. Reported per
run: the comms stage's wall time (``comms_s``) and the run's total, the codebook size, and per
strategy the mean spectral efficiency after beam training, the training overhead, the median
SNR and the mean SNR loss against the exhaustive sweep. Writes
``benchmarks/results/comms.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))   # before benchmarks/ (its fusion.py would shadow the fusion package)

from isac_sim.pipeline import run_scenario  # noqa: E402
from isac_sim.scenario import load_scenario  # noqa: E402

OUT = ROOT / "benchmarks" / "results"


def _run(overrides: list[str], tmp: Path, tag: str) -> dict:
    scn = load_scenario(ROOT / "scenes/default.yaml",
                        [f"output.cache_dir={ROOT / 'runs/.cache'}", "output.plots=false",
                         *overrides])
    res = run_scenario(scn, out=tmp / tag, progress=False, log=lambda *a: None)
    return dict(metrics=res.metrics.get("comms"), comms_s=res.timings.get("comms_s"),
                total_s=res.timings["total_s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--oversampling", default="1,2,4")
    ap.add_argument("--numerology", default="fr2_120khz_400mhz")
    args = ap.parse_args()
    grid = ([] if args.numerology == "none" else
            [f"radio.numerology={{preset: {args.numerology}}}", "radio.bandwidth_hz=null",
             "radio.num_subcarriers=null"])
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        _run(grid, tmp, "warm")                       # fills the caches; not reported
        base = _run(grid, tmp, "none")
        rows.append(dict(oversampling=None, **base))
        for o in (int(v) for v in args.oversampling.split(",")):
            r = _run(grid + [f"comms={{codebook: {{oversampling: [{o}, {o}]}}}}"], tmp, f"o{o}")
            rows.append(dict(oversampling=o, **r))
    lines = [f"# comms stage on scenes/default.yaml ({args.numerology})", "",
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.machine()} "
             f"{os.cpu_count()} cores", "",
             "| oversampling | beams / BS | comms_s | run total_s | strategy | SE after training "
             "[bit/s/Hz] | overhead | median SNR [dB] | SNR loss [dB] | outage |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["metrics"] is None:
            lines.append(f"| no comms | - | - | {r['total_s']:.1f} | - | - | - | - | - | - |")
            continue
        m = r["metrics"]
        for s in m["strategies"]:
            b = m[s]
            lines.append(
                f"| {r['oversampling']} | {max(m['codebook_size'].values())} | {r['comms_s']:.2f} "
                f"| {r['total_s']:.1f} | {s} | {b['mean_effective_se_bps_hz']:.3f} | "
                f"{100 * b['training_overhead']:.2f} % | {b['median_snr_db']:.2f} | "
                f"{b['mean_snr_loss_db']:.2f} | {100 * b['outage']:.1f} % |")
    text = "\n".join(lines) + "\n"
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "comms.md").write_text(text)
    (OUT / "comms.json").write_text(json.dumps(dict(numerology=args.numerology, runs=rows),
                                               indent=2) + "\n")


if __name__ == "__main__":
    main()
