"""The run folder: stage results and scores written to disk, computing nothing.

Layout (the contract sweeps and reports read)::

    scenario.yaml                 the resolved scenario + versions, git hash, machine
    ground_truth.{kitti,tum}      radio / vo / fused / smoothed .{kitti,tum} where they have a pose
    radio_measurements.parquet    one row per (epoch, base station), with the PEB and fix flags
    gate_log.parquet              one row per gate decision of the filter (when it ran)
    comms.parquet                 one row per (epoch, beam strategy) (with ``comms``)
    targets.parquet               the traffic's truth at the radar frames (with ``sensing``)
    detections.parquet            one row per radar detection, labelled against the truth
    tracks.parquet, ospa.parquet  the confirmed tracks per frame, OSPA per frame
    metrics.json                  one block per estimator (``Scores.metrics``)
    report.md, plots/*.png        the report (figures only with ``output.plots``)
    timings.json                  wall time per stage [s] and the cache hits

The folder is written under a temporary name next to its final place and renamed when complete
(:func:`replace_dir`), so a killed run never leaves a half-written folder, nor loses an older one.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import tempfile
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from ..geometry import write_trajectory
from ..radio.measure import measurements_frame
from ..report import write_report
from ..scenario import resolved_yaml
from .camera import CameraResult
from .comms import CommsResult
from .context import RunContext
from .fusion import FusionResult
from .radio import RadioResult
from .sensing import SensingResult
from .scoring import Scores


def _git_hash() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=Path(__file__).resolve().parent, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def provenance() -> dict:
    """Return versions of isac-sim and its key dependencies, the git hash and the machine."""
    vers = {}
    for pkg in ("isac-sim", "sionna-rt", "mitsuba", "drjit", "numpy"):
        try:
            vers[pkg] = version(pkg)
        except PackageNotFoundError:
            vers[pkg] = None
    return dict(versions=vers, git=_git_hash(), python=platform.python_version(),
                machine=f"{platform.machine()} {os.cpu_count()} cores")


def replace_dir(tmp: Path, final: Path) -> None:
    """Move the finished folder ``tmp`` to ``final``, replacing an older one only once complete."""
    final.parent.mkdir(parents=True, exist_ok=True)
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}-{time.time_ns()}")
        final.rename(old)
    tmp.rename(final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_run_files(d: Path, ctx: RunContext, radio: RadioResult, scores: Scores,
                    fusion: FusionResult | None, camera: CameraResult | None,
                    comms: CommsResult | None = None,
                    sensing: SensingResult | None = None) -> None:
    """Write the run's files (all but ``timings.json``) into folder ``d``."""
    scn = ctx.scenario
    (d / "scenario.yaml").write_text(resolved_yaml(scn, extra=provenance()))
    write_trajectory(d, "ground_truth", ctx.gt)
    for name, traj in scores.estimates.items():
        if traj.valid.any():  # a KITTI file cannot hold a trajectory without a single pose
            write_trajectory(d, name, traj)
    frame = measurements_frame(radio.meas, radio.peb_m)
    frame["fix_valid"] = radio.fixes.valid[frame["epoch"].to_numpy()]
    frame["rejected"] = radio.fixes.rejected.ravel()
    frame.to_parquet(d / "radio_measurements.parquet", index=False)
    if fusion is not None:
        fusion.gate_log.to_parquet(d / "gate_log.parquet", index=False)
    if comms is not None:
        comms.table.to_parquet(d / "comms.parquet", index=False)
    if sensing is not None:
        sensing.targets.to_parquet(d / "targets.parquet", index=False)
        sensing.detections.to_parquet(d / "detections.parquet", index=False)
        sensing.tracks.to_parquet(d / "tracks.parquet", index=False)
        sensing.ospa.to_parquet(d / "ospa.parquet", index=False)
    (d / "metrics.json").write_text(json.dumps(scores.metrics, indent=2, sort_keys=True) + "\n")
    write_report(d, scn=scn, world=ctx.world, gt=ctx.gt, radio=radio, scores=scores,
                 fusion=fusion, camera=camera, comms=comms, sensing=sensing)


def write_run_folder(run_dir: Path, ctx: RunContext, radio: RadioResult, scores: Scores,
                     fusion: FusionResult | None, camera: CameraResult | None,
                     comms: CommsResult | None = None, sensing: SensingResult | None = None,
                     *, t_start: float) -> None:
    """Write the run folder ``run_dir`` atomically, with ``timings.json`` (``total_s`` from
    ``t_start``, a :func:`time.perf_counter` reading)."""
    parent = run_dir.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{run_dir.name}.tmp-", dir=parent))
    try:
        with ctx.timed("write_s"):
            write_run_files(tmp, ctx, radio, scores, fusion, camera, comms, sensing)
        ctx.timings["total_s"] = time.perf_counter() - t_start
        ts = radio.trace_stats
        (tmp / "timings.json").write_text(json.dumps(
            dict(ctx.timings, trace_cache_hit=ts["cache_hit"], solver_calls=ts["solver_calls"]),
            indent=2) + "\n")
        replace_dir(tmp, run_dir.resolve())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
