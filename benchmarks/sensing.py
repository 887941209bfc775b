"""Cost of the sensing stage per radar frame: Sionna's RCS solve and the radar processing.

    .venv/bin/python benchmarks/sensing.py [--targets 0,4,8,16] [--frames 10]

On ``scenes/default.yaml`` (trace cached after the first run) with ``traffic`` of N moving
cars and one monostatic radar (``gnb-c``, 8 x 8 array, 1024 subcarriers x 64 symbols), the
sensing stage runs ``--frames`` frames per N, all in one process, side by side: the RCS solve
(targets posed and moving, echoes extracted) and the processing (echo synthesis, noise,
clutter filter, 26 receive beams, range-Doppler maps, CA-CFAR, ML refinement, positions) per
frame. Each N runs twice with the same cars: ``cold`` (new poses, for which Dr.Jit compiles the
RCS solver's kernels, frame by frame: Sionna bakes a moved target's pose into them) and
``warm`` (the same poses again: Dr.Jit's kernel cache). Writes
``benchmarks/results/sensing.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))   # before benchmarks/ (its fusion.py would shadow the fusion package)

from isac_sim.pipeline.context import build_context  # noqa: E402
from isac_sim.pipeline.radio import radio_stage  # noqa: E402
from isac_sim.pipeline.sensing import sensing_stage  # noqa: E402
from isac_sim.scenario import load_scenario  # noqa: E402

OUT = ROOT / "benchmarks" / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", default="0,4,8,16")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--traffic-seed", type=int, default=None,
                    help="seed of the cars' routes (default: drawn, so that pass 1 is cold)")
    args = ap.parse_args()
    seed = args.traffic_seed if args.traffic_seed is not None else int(time.time()) % 100_000
    rows = []
    for n in (int(v) for v in args.targets.split(",")):
        for run in ("cold", "warm"):
            scn = load_scenario(ROOT / "scenes/default.yaml", [
                "camera=null", "vo=null", f"traffic={{vehicles: {n}, parked: 0}}",
                f"sensing={{base_stations: [gnb-c], rate_hz: {args.frames / 55.4:.6f}}}"])
            ctx = build_context(scn, cache_dir=ROOT / "runs/.cache", progress=False)
            radio = radio_stage(ctx)
            # the traffic of this seed: new poses the first time (Dr.Jit compiles the RCS
            # solver's kernels for each), the same poses the second (its kernel cache)
            ctx.rng = lambda stage, _s=ctx.rng: (np.random.default_rng(seed) if stage == "traffic"
                                                 else _s(stage))
            t0 = time.perf_counter()
            res = sensing_stage(ctx, radio)
            wall = time.perf_counter() - t0
            i = res.info
            rows.append(dict(targets=n, run=run, frames=i["frames"], wall_s=wall,
                             rcs_s=i["rcs_s_per_frame"], processing_s=i["processing_s_per_frame"],
                             detections=int(len(res.detections)), traffic_seed=seed))
            print(rows[-1], flush=True)
    lines = ["# sensing stage cost per frame (scenes/default.yaml, monostatic gnb-c)", "",
             f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.machine()} "
             f"{os.cpu_count()} cores", "",
             "| moving cars | run | frames | RCS solve [s/frame] | processing [s/frame] | "
             "detections | stage wall [s] |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['targets']} | {r['run']} | {r['frames']} | {r['rcs_s']:.3f} | "
                     f"{r['processing_s']:.3f} | {r['detections']} | {r['wall_s']:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "sensing.md").write_text(text)
    (OUT / "sensing.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
