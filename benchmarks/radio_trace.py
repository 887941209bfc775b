"""Ray-tracing throughput: batched PathSolver calls vs one call per epoch, side by side.

    .venv/bin/python benchmarks/radio_trace.py [--scenario scenes/default.yaml] [--loop-epochs 40]

Traces every (epoch, base station) link of the scenario's trajectory twice, each in a fresh
child process (so peak memory is per mode and JIT warm-up is counted fairly):

* batched: ``radio.max_receivers_per_call`` epochs per call (the default path of isac-sim);
* loop: one ``PathSolver`` call per epoch and base station, on the first ``--loop-epochs``
  epochs (the full loop would take minutes; its rate is per link, so the ratio is fair).

Prints links/s, wall time and peak RSS of each and their ratio; writes
``benchmarks/results/radio_trace.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(scenario: str, mode: str, loop_epochs: int) -> dict:
    sys.path.insert(0, str(ROOT))
    from isac_sim.pipeline import build_context
    from isac_sim.pipeline.radio import radio_materials
    from isac_sim.radio.trace import trace
    from isac_sim.scenario import load_scenario

    over = ["radio.max_receivers_per_call=1"] if mode == "loop" else []
    scn = load_scenario(scenario, over)
    ctx = build_context(scn, cache_dir=ROOT / ".cache" / "bench", progress=False,
                        log=lambda *a, **k: None)
    world, ue = ctx.world, ctx.ue
    materials = radio_materials(world, scn.radio)
    if mode == "loop":
        ue = type(ue)(ue.t_s[:loop_epochs], ue.T_world_body[:loop_epochs])
    t0 = time.perf_counter()
    table, stats = trace(world, scn.radio, ue, cache_dir=None, materials=materials,
                         progress=False)
    dt = time.perf_counter() - t0
    links = len(ue) * len(scn.radio.base_stations)
    return dict(mode=mode, epochs=len(ue), base_stations=len(scn.radio.base_stations),
                links=links, paths=len(table.paths), solver_calls=stats["solver_calls"],
                wall_s=dt, links_per_s=links / dt,
                peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenes" / "default.yaml"))
    ap.add_argument("--loop-epochs", type=int, default=40)
    ap.add_argument("--child", choices=["batched", "loop"])
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_child(args.scenario, args.child, args.loop_epochs)))
        return 0
    res = {}
    for mode in ("batched", "loop"):
        out = subprocess.run([sys.executable, __file__, "--scenario", args.scenario,
                              "--loop-epochs", str(args.loop_epochs), "--child", mode],
                             capture_output=True, text=True, check=True)
        res[mode] = json.loads(out.stdout.strip().splitlines()[-1])
        r = res[mode]
        print(f"{mode:8s}: {r['links']:5d} links ({r['epochs']} epochs x {r['base_stations']} BS) "
              f"in {r['wall_s']:7.2f} s = {r['links_per_s']:7.1f} links/s, "
              f"{r['solver_calls']} solver calls, peak RSS {r['peak_rss_mb']:.0f} MB")
    ratio = res["batched"]["links_per_s"] / res["loop"]["links_per_s"]
    print(f"batched / per-epoch loop throughput: {ratio:.1f}x")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}"
    out = dict(scenario=args.scenario, machine=machine, speedup=ratio, **res)
    d = ROOT / "benchmarks" / "results"
    d.mkdir(parents=True, exist_ok=True)
    (d / "radio_trace.json").write_text(json.dumps(out, indent=2) + "\n")
    print(f"machine: {machine}; wrote {d / 'radio_trace.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
