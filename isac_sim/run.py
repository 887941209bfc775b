"""One run of a scenario, end to end, written to a run folder (the contract of DESIGN.md).

Stages: world -> ground-truth trajectory -> ray tracing (cached) -> measurements -> radio-only
positioning + PEB -> VO (a file, or camera frames + ``vo.estimate``) -> fusion EKF (+ RTS) ->
metrics (radio, vo, vo_sim3, fused, smoothed, gating) -> run folder. Each stochastic stage gets
its own generator spawned from the scenario seed, so changing one stage never changes another's
random numbers.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .poses import Trajectory, pose_from_xyz_yaw
from .scenario import Scenario, resolved_yaml

# Fixed indices: adding a stage later must not shift the random numbers of existing ones.
STAGES = {"world": 0, "trajectory": 1, "radio": 2, "positioning": 3, "camera": 4, "vo": 5,
          "fusion": 6}


def stage_rng(seed: int, stage: str) -> np.random.Generator:
    """Return the generator of ``stage`` for a run seeded with ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(STAGES[stage],)))


def run_id(scn: Scenario) -> str:
    """Return the run folder name: the seed and a hash of the resolved scenario."""
    return f"seed{scn.seed}-{scn.digest()[:8]}"


@dataclass
class RunResult:
    run_dir: Path
    metrics: dict
    timings: dict = field(default_factory=dict)


def _git_hash() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=Path(__file__).resolve().parent, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def provenance() -> dict:
    """Return versions of isac-sim and its key dependencies, the git hash and the machine."""
    from importlib.metadata import PackageNotFoundError, version  # noqa: PLC0415

    vers = {}
    for pkg in ("isac-sim", "sionna-rt", "mitsuba", "drjit", "numpy"):
        try:
            vers[pkg] = version(pkg)
        except PackageNotFoundError:
            vers[pkg] = None
    return dict(versions=vers, git=_git_hash(), python=platform.python_version(),
                machine=f"{platform.machine()} {os.cpu_count()} cores")


def radio_trajectory(t_s: np.ndarray, pos_m: np.ndarray, valid: np.ndarray) -> Trajectory:
    """Return the radio-only estimate as poses: fixes with the heading of the fixes' motion.

    A radio fix has no orientation; the heading is that of the central difference of
    neighbouring fixes (what a radio-only navigator would report). Rows without a fix are NaN.
    """
    T = np.full((len(t_s), 4, 4), np.nan)
    idx = np.flatnonzero(valid)
    if len(idx) == 0:
        return Trajectory(t_s, T)
    p = pos_m[idx]
    if len(idx) > 1:
        v = np.gradient(p, t_s[idx], axis=0)
        yaw = np.arctan2(v[:, 1], v[:, 0])
    else:
        yaw = np.zeros(1)
    T[idx] = pose_from_xyz_yaw(p, yaw)
    return Trajectory(t_s, T)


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


def run_scenario(scn: Scenario, *, out: str | Path | None = None, progress: bool = True,
                 log=print) -> RunResult:
    """Run ``scn`` end to end and return where its run folder is and its metrics.

    With ``out`` the run folder is ``out`` itself, else ``output.dir/<name>/<run-id>``.
    Bad input raises :class:`~isac_sim.errors.InputError` before anything is written.
    """
    from .metrics import compare, json_safe  # noqa: PLC0415
    from .radio.crlb import peb_m  # noqa: PLC0415
    from .radio.locate import locate  # noqa: PLC0415
    from .radio.measure import measure  # noqa: PLC0415
    from .radio.trace import resolve_materials, trace  # noqa: PLC0415
    from .trajectory import make_trajectory  # noqa: PLC0415
    from .world import build_world, check_base_stations  # noqa: PLC0415

    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    run_dir = Path(out) if out else Path(scn.output.dir) / scn.name / run_id(scn)
    cache = Path(scn.output.cache_dir) if scn.output.cache_dir else Path(scn.output.dir) / ".cache"
    radio = scn.radio

    t0 = time.perf_counter()
    world = build_world(scn.scene, seed=scn.scene.seed if getattr(scn.scene, "seed", None)
                        is not None else scn.seed, cache_dir=cache)
    check_base_stations(world, radio.base_stations)
    resolve_materials(world.radio_materials(), radio.frequency_hz, radio.materials)
    timings["world_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    gt = make_trajectory(scn.trajectory, world, stage_rng(scn.seed, "trajectory"))
    ue = gt.resample(radio.rate_hz)
    timings["trajectory_s"] = time.perf_counter() - t0
    log(f"{scn.name}: {len(gt)} poses, {gt.path_length_m():.0f} m; "
        f"{len(ue)} radio epochs x {len(radio.base_stations)} base stations")

    t0 = time.perf_counter()
    table, tstats = trace(world, radio, ue, cache_dir=cache, progress=progress)
    timings["trace_s"] = time.perf_counter() - t0
    how = "cache hit" if tstats["cache_hit"] else f"{tstats['solver_calls']} solver calls"
    log(f"ray tracing: {len(table.paths)} paths ({how}, {timings['trace_s']:.1f} s)")

    t0 = time.perf_counter()
    meas = measure(table, radio, stage_rng(scn.seed, "radio"))
    pos_cfg = scn.positioning
    use = tuple(u for u in radio.measurement.use if u in ("toa", "tdoa", "aoa"))
    known_z = None
    if not pos_cfg.solve_height:
        known_z = _known_height(scn, world, gt)
    fixes = locate(meas, use=use, solve_height=pos_cfg.solve_height, known_z=known_z,
                   robust=pos_cfg.robust, gate_chi2=pos_cfg.gate_chi2,
                   max_iterations=pos_cfg.max_iterations)
    peb = peb_m(ue.pos_m, meas.bs_pos_m, meas.bs_rot, meas.std_toa_s, _aoa_cov(meas),
                meas.valid, use=use, solve_height=pos_cfg.solve_height,
                clock_bias="tdoa" in use)
    timings["radio_s"] = time.perf_counter() - t0

    est = radio_trajectory(fixes.t_s, fixes.pos_m, fixes.valid)
    m_radio = compare(gt, est)
    ok = fixes.valid & np.isfinite(peb)
    m_radio["crlb_rmse_m"] = float(np.sqrt(np.mean(peb[ok] ** 2))) if ok.any() else None
    m_radio["los_share"] = float(meas.los[meas.valid].mean()) if meas.valid.any() else None
    metrics = json_safe({"radio": m_radio})

    # VO and fusion (isac_sim/fuse.py): VO-only, fused and smoothed estimates next to radio-only
    from .fuse import fusion_stage  # noqa: PLC0415

    fz = fusion_stage(scn, world, gt, meas, fixes, known_z, cache_dir=cache,
                      rng=stage_rng(scn.seed, "fusion"), progress=progress, log=log)
    timings.update(fz.timings)
    metrics.update(json_safe(fz.metrics))

    cam_seq = None
    if scn.camera is not None and scn.output.plots:  # the report's camera preview (after VO:
        from .camera.preview import preview_sequence  # noqa: PLC0415 -- reuses its frames)

        t0 = time.perf_counter()
        cam_seq = preview_sequence(scn, world, gt, cache_dir=cache, progress=progress, log=log)
        timings["camera_preview_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    parent = run_dir.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{run_dir.name}.tmp-", dir=parent))
    try:
        _write_run(tmp, scn, world, gt, est, meas, fixes, peb, metrics, tstats, progress, fz)
        if cam_seq is not None:
            from .camera.preview import add_preview_to_run  # noqa: PLC0415

            add_preview_to_run(tmp, scn, cam_seq)
        timings["write_s"] = time.perf_counter() - t0
        timings["total_s"] = time.perf_counter() - t_all
        (tmp / "timings.json").write_text(json.dumps(
            dict(timings, trace_cache_hit=tstats["cache_hit"],
                 solver_calls=tstats["solver_calls"]), indent=2) + "\n")
        replace_dir(tmp, run_dir.resolve())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return RunResult(run_dir=run_dir, metrics=metrics, timings=timings)


def _aoa_cov(meas) -> np.ndarray:
    from .radio.crlb import angle_cov  # noqa: PLC0415

    return angle_cov(meas.std_aoa_theta_rad, meas.std_aoa_phi_rad, meas.corr_aoa)


def _known_height(scn, world, gt) -> float:
    """Height of the UE antenna taken as known when z is not solved for (a car on the road)."""
    h = getattr(scn.trajectory, "height_m", None)
    if h is None:  # file trajectories carry their own heights: use the road's typical one
        return float(np.median(gt.pos_m[:, 2]))
    ground = float(np.median(world.ground_z(gt.pos_m[:, :2])))
    return ground + float(h)


def _write_run(d: Path, scn, world, gt, est, meas, fixes, peb, metrics, tstats, progress,
               fz=None):
    from .metrics import json_safe  # noqa: PLC0415
    from .radio.measure import measurements_frame  # noqa: PLC0415
    from .trajio import write_trajectory  # noqa: PLC0415

    (d / "scenario.yaml").write_text(resolved_yaml(scn, extra=provenance()))
    write_trajectory(d, "ground_truth", gt)
    if est.valid.any():  # a KITTI file cannot hold a trajectory without a single pose
        write_trajectory(d, "radio", est)
    frame = measurements_frame(meas, peb)
    frame["fix_valid"] = fixes.valid[frame["epoch"].to_numpy()]
    frame["rejected"] = fixes.rejected.ravel()
    frame.to_parquet(d / "radio_measurements.parquet", index=False)
    estimates = {"radio": est}
    if fz is not None:
        for name, traj in fz.estimates.items():
            if traj.valid.any():
                write_trajectory(d, name, traj)
        estimates.update(fz.estimates)
        if fz.gate_log is not None:
            fz.gate_log.to_parquet(d / "gate_log.parquet", index=False)
    (d / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    if scn.output.plots:
        from .report import write_report  # noqa: PLC0415

        write_report(d, scn=scn, world=world, gt=gt, estimates=estimates, meas=meas,
                     fixes=fixes, peb=peb, metrics=metrics, trace_stats=json_safe(tstats),
                     fusion=fz)
