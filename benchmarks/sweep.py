"""Sweep throughput: 1 vs 2 local workers, Dask vs local processes, and the trace cache.

    .venv/bin/python benchmarks/sweep.py [--seeds 8] [--length-m 150]

Three measurements over ``scenes/smoke.yaml`` (radio + fusion, camera and VO off), each sweep
into a fresh folder with a cold cache:

* scaling: a CPU-bound sweep (one grid point x ``--seeds`` seeds; every seed is a new city, so
  every run builds its world and ray traces) on 1 and then 2 local worker processes, one compute
  thread each. Runs per minute over the whole sweep (worker start-up included) and in the steady
  state (from the first finished run to the last); the ratio is the scaling from 1 to 2 workers.
* Dask: the same sweep on ``--dask local`` (a LocalCluster of 2 worker processes) vs 2 local
  processes: the Dask path's overhead. For all three, the worker CPU seconds per run (the
  children's rusage) measure the work itself, whatever else the machine was doing.
* cache: 4 transmit powers x 2 seeds (transmit power is not geometric), 2 workers: share of
  runs that found their trace in the cache, and the median wall time of a run that traced vs one
  that did not.

Prints the figures and writes ``benchmarks/results/sweep.json``. Run it on an idle machine: the
scaling ratio needs two free cores (the load average is recorded with the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _sweep_file(d: Path, name: str, axes: dict, seeds: int, length_m: float) -> Path:
    data = dict(name=name, base=str(ROOT / "scenes" / "smoke.yaml"),
                # radio + fusion runs: camera rendering and VO are cached stages of their own
                # (benchmarks/render.py); here they would only swamp the scheduling figures
                set={"output.plots": False, "trajectory.length_m": length_m, "camera": None,
                     "vo": None},
                axes=axes, seeds=seeds, metrics=["radio.ate_rmse_m"])
    p = d / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _timed(f: Path, out: Path, **kw) -> dict:
    from isac_sim.sweep import run_sweep

    finish: list[float] = []

    def log(msg, *a, **k):
        pass

    import resource

    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = run_sweep(f, out=out, progress=False, log=log, report=False, **kw)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers are reaped children by now
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    df = res.summary
    bad = df[df["status"] != "ok"]
    if len(bad):
        raise RuntimeError(f"{len(bad)} runs did not finish in {out}: "
                           + "; ".join(f"{r.run_id} {r.status}: {r.error}" for r in
                                       bad.itertuples()))
    # steady state: folder completion times (mtime of metrics.json) from the first to the last
    for rid in df["run_id"]:
        finish.append((out / "runs" / rid / "metrics.json").stat().st_mtime)
    finish.sort()
    n = len(df)
    steady = (n - 1) / (finish[-1] - finish[0]) * 60 if n > 1 and finish[-1] > finish[0] else None
    return dict(runs=n, ok=int((df["status"] == "ok").sum()), wall_s=wall,
                worker_cpu_s=cpu, worker_cpu_s_per_run=cpu / n,
                runs_per_min=n / wall * 60, steady_runs_per_min=steady,
                median_run_s=float(df["exec.wall_s"].median()),
                trace_misses=int((~df["exec.trace_cache_hit"].astype(bool)).sum()),
                summary=df)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--length-m", type=float, default=150.0,
                    help="drive length of every run (sets the CPU work per run)")
    args = ap.parse_args()
    import pandas as pd

    from isac_sim.sweep.summary import result_columns

    tmp = Path(tempfile.mkdtemp(prefix="isac-bench-sweep-"))
    load0 = os.getloadavg()
    try:
        cpu = _sweep_file(tmp, "cpu", {}, args.seeds, args.length_m)
        r1 = _timed(cpu, tmp / "w1", workers=1, threads_per_worker=1)
        r2 = _timed(cpu, tmp / "w2", workers=2, threads_per_worker=1)
        rd = _timed(cpu, tmp / "dask", dask="local", workers=2, threads_per_worker=1)
        same = r1["summary"][result_columns(r1["summary"])].equals(
            r2["summary"][result_columns(r2["summary"])]) and \
            r2["summary"][result_columns(r2["summary"])].equals(
            rd["summary"][result_columns(rd["summary"])])
        cache = _sweep_file(tmp, "cache", {"radio.tx_power_dbm": [0.0, 10.0, 20.0, 30.0]}, 2,
                            args.length_m)
        rc = _timed(cache, tmp / "cache", workers=2, threads_per_worker=1)
        dfc = rc["summary"]
        hit = dfc["exec.trace_cache_hit"].astype(bool)
    except BaseException:
        print(f"kept {tmp} for inspection", file=sys.stderr)
        raise
    shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()

    def strip(r):
        return {k: v for k, v in r.items() if k != "summary"}

    out = dict(
        machine=f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
        loadavg_before=load0, loadavg_after=load1, seeds=args.seeds, length_m=args.length_m,
        workers_1=strip(r1), workers_2=strip(r2), dask_local_2=strip(rd),
        scaling_total=r2["runs_per_min"] / r1["runs_per_min"],
        scaling_steady=(r2["steady_runs_per_min"] / r1["steady_runs_per_min"]
                        if r1["steady_runs_per_min"] and r2["steady_runs_per_min"] else None),
        dask_overhead_s=rd["wall_s"] - r2["wall_s"],
        dask_over_local=rd["wall_s"] / r2["wall_s"],
        identical_summaries=bool(same),
        cache=dict(strip(rc), hit_rate=float(hit.mean()),
                   median_run_traced_s=float(dfc.loc[~hit, "exec.wall_s"].median()),
                   median_run_cached_s=float(dfc.loc[hit, "exec.wall_s"].median()),
                   median_trace_traced_s=float(dfc.loc[~hit, "exec.trace_s"].median()),
                   median_trace_cached_s=float(dfc.loc[hit, "exec.trace_s"].median())),
    )
    print(f"CPU-bound sweep: {args.seeds} runs (1 point x {args.seeds} seeds, "
          f"{args.length_m:g} m drives, cold cache)")
    for name, r in (("1 local worker", r1), ("2 local workers", r2), ("Dask LocalCluster x2", rd)):
        st = r["steady_runs_per_min"]
        print(f"  {name:22s} {r['wall_s']:6.1f} s  {r['runs_per_min']:5.1f} runs/min "
              f"(steady {st or float('nan'):5.1f})  median run {r['median_run_s']:.2f} s, "
              f"worker CPU {r['worker_cpu_s_per_run']:.2f} s/run")
    print(f"  scaling 1 -> 2 workers: {out['scaling_total']:.2f}x total, "
          f"{out['scaling_steady'] or float('nan'):.2f}x steady state")
    print(f"  Dask vs local (2 workers): {out['dask_over_local']:.2f}x wall "
          f"({out['dask_overhead_s']:+.1f} s); summaries identical: {same}")
    c = out["cache"]
    print(f"cache sweep: 4 tx powers x 2 seeds: hit rate {c['hit_rate']:.0%} "
          f"({rc['trace_misses']} traces for {rc['runs']} runs); median run "
          f"{c['median_run_traced_s']:.2f} s traced vs {c['median_run_cached_s']:.2f} s cached "
          f"(trace stage {c['median_trace_traced_s']:.2f} s vs {c['median_trace_cached_s']:.3f} s)")
    print(f"machine: {out['machine']}; load average before {load0[0]:.2f}, after {load1[0]:.2f}")
    d = ROOT / "benchmarks" / "results"
    d.mkdir(parents=True, exist_ok=True)
    (d / "sweep.json").write_text(json.dumps(out, indent=2, default=float) + "\n")
    print(f"wrote {d / 'sweep.json'}")
    del pd
    return 0


if __name__ == "__main__":
    sys.exit(main())
