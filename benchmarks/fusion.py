"""Fusion throughput (filter epochs per second, loose and tight) and the end-to-end stage
breakdown of ``make demo``.

    .venv/bin/python benchmarks/fusion.py [--scenario scenes/default.yaml] [--repeat 3] [--no-demo]

1. Filter throughput on the scenario's own radio measurements (ray-traced once, cached): the
   tight filter (per-link ToA + AoA updates through the gate), the loose one (one position fix
   per epoch) and, for reference, the radio-only least-squares positioning of the same epochs.
   VO is a synthetic body-frame stream drawn from the ground truth (2 % translation noise,
   2 mrad rotation noise per 10 Hz step), so the figure is the filter's cost, not the VO's.
   "Epochs" are radio epochs; each also carries one or more VO prediction steps.
2. ``make demo`` end to end: ``isac-sim run SCENARIO`` in a child process (``--cold``: with
   an empty cache, so the trace, the frames and the VO are all computed), its
   ``timings.json`` printed stage by stage (world, trajectory, trace, radio, render, VO
   (with its estimate), fusion, smoother, write).

Prints the figures and writes ``benchmarks/results/fusion.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fusion import VOIncrements, rts_smooth  # noqa: E402
from isac_sim.geometry import se3_inv  # noqa: E402
from isac_sim.metrics import compare  # noqa: E402
from isac_sim.pipeline import build_context  # noqa: E402
from isac_sim.pipeline.fusion import fusion_stage  # noqa: E402
from isac_sim.pipeline.radio import radio_stage  # noqa: E402
from isac_sim.pipeline.vo import VOStageResult, chain_body  # noqa: E402
from isac_sim.scenario import load_scenario  # noqa: E402


def _inputs(scenario: str, cache: Path):
    """The default run's context and radio stage (trace cached), as ``isac-sim run`` makes them."""
    scn = load_scenario(scenario)
    ctx = build_context(scn, cache_dir=cache, progress=False, log=lambda *a, **k: None)
    radio = radio_stage(ctx)
    return ctx, radio, ctx.timings["radio_s"]   # the stage's own timing: measure, locate, PEB


def _synthetic_vo(gt, rng) -> VOStageResult:
    """VO at 10 Hz with 2 % translation and 0.002 rad rotation noise, covariance to match."""
    cam = gt.resample(10.0)
    T = cam.T_world_body
    Tr = se3_inv(T[:-1]) @ T[1:]
    n = len(Tr)
    t = Tr[:, :3, 3] * (1 + 0.02 * rng.standard_normal((n, 3)))
    r = Rotation.from_matrix(Tr[:, :3, :3]).as_rotvec() + rng.normal(0, 0.002, (n, 3))
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(r).as_matrix()
    out[:, :3, 3] = t
    cov = np.zeros((n, 6, 6))
    sd_t = np.maximum(0.02 * np.abs(Tr[:, :3, 3]), 0.005)
    cov[:, [0, 1, 2], [0, 1, 2]] = sd_t ** 2
    cov[:, [3, 4, 5], [3, 4, 5]] = 0.002 ** 2
    inc = VOIncrements(cam.t_s, out, cov, np.ones(n, bool))
    return VOStageResult(inc, chain_body(inc, T[0]), {"method": "synthetic"})


def filter_throughput(scenario: str, repeat: int) -> dict:
    cache = ROOT / ".cache" / "bench"
    ctx, radio, t_radio = _inputs(scenario, cache)
    meas = radio.meas
    vo = _synthetic_vo(ctx.gt, np.random.default_rng(0))
    out = {"radio_epochs": int(meas.num_epochs), "base_stations": int(meas.num_bs),
           "vo_steps": len(vo.increments.T_rel), "radio_only_s": t_radio,
           "radio_only_epochs_per_s": meas.num_epochs / t_radio}
    for mode in ("tight", "loose"):
        scn = ctx.scenario
        cfg = scn.fusion.model_copy(update={"mode": mode, "smoother": "none"})
        run = replace(ctx, scenario=scn.model_copy(update={"fusion": cfg}), timings={})
        walls = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = fusion_stage(run, radio, vo)
            walls.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rts_smooth(res.result)
        t_rts = time.perf_counter() - t0
        w = float(np.min(walls))
        m = compare(ctx.gt, res.fused)
        out[mode] = dict(wall_s=w, epochs_per_s=meas.num_epochs / w,
                         filter_steps=int(len(res.result.t_s)),
                         steps_per_s=len(res.result.t_s) / w,
                         updates=int(len(res.result.gates)),
                         updates_per_s=len(res.result.gates) / w, rts_s=t_rts,
                         p90_m=m["p90_m"], ate_rmse_m=m["ate_rmse_m"])
    out["tight_over_loose_cost"] = out["tight"]["wall_s"] / out["loose"]["wall_s"]
    return out


def demo_breakdown(scenario: str, cold: bool) -> dict:
    with tempfile.TemporaryDirectory() as d:
        extra = ["--set", f"output.cache_dir={Path(d) / 'cache'}"] if cold else []
        t0 = time.perf_counter()
        p = subprocess.run([str(ROOT / ".venv" / "bin" / "isac-sim"), "run", scenario,
                            "--out", str(Path(d) / "run"), *extra], cwd=ROOT,
                           capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise SystemExit(f"isac-sim run failed ({p.returncode}): {p.stderr[-2000:]}")
        timings = json.loads((Path(d) / "run" / "timings.json").read_text())
        metrics = json.loads((Path(d) / "run" / "metrics.json").read_text())
    keep = ("ate_rmse_m", "p50_m", "p90_m", "p95_m", "availability")
    return dict(wall_s=wall, cold_caches=cold, timings=timings,
                metrics={k: {kk: v.get(kk) for kk in keep} for k, v in metrics.items()
                         if k not in ("gating", "conditions")})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenes" / "default.yaml"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-demo", action="store_true", help="skip the end-to-end run")
    ap.add_argument("--cold", action="store_true",
                    help="end-to-end run with empty caches (trace, frames, VO all computed)")
    a = ap.parse_args()
    machine = f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"
    res = {"machine": machine, "scenario": a.scenario,
           "filter": filter_throughput(a.scenario, a.repeat)}
    f = res["filter"]
    print(f"machine: {machine}")
    print(f"{f['radio_epochs']} radio epochs x {f['base_stations']} BS, {f['vo_steps']} VO steps")
    for mode in ("tight", "loose"):
        m = f[mode]
        print(f"  {mode:5s}: {m['wall_s']:.3f} s, {m['epochs_per_s']:.0f} radio epochs/s, "
              f"{m['steps_per_s']:.0f} filter steps/s, {m['updates_per_s']:.0f} gated updates/s; "
              f"RTS {m['rts_s']:.3f} s; p90 {m['p90_m']:.2f} m")
    print(f"  radio-only (measure, locate, PEB): {f['radio_only_s']:.3f} s, "
          f"{f['radio_only_epochs_per_s']:.0f} epochs/s; tight/loose cost "
          f"{f['tight_over_loose_cost']:.2f}x")
    if not a.no_demo:
        d = demo_breakdown(a.scenario, a.cold)
        res["demo"] = d
        print(f"isac-sim run {a.scenario} ({'cold' if a.cold else 'warm'} caches): "
              f"{d['wall_s']:.1f} s wall")
        for k, v in d["timings"].items():
            if k.endswith("_s"):
                print(f"  {k:20s} {v:8.2f} s")
        for k, v in d["metrics"].items():
            print(f"  {k:9s} p90 {v['p90_m']} m, ATE {v['ate_rmse_m']} m")
    out = ROOT / "benchmarks" / "results" / "fusion.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
