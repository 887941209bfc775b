"""The fusion stage: simulator objects in, :mod:`fusion` filter run, Trajectory objects out.

``fusion/`` is a standalone library that knows nothing of the simulator; this adapter turns
:class:`~isac_sim.radio.measurements.RadioMeasurements` (tight coupling) or
:class:`~isac_sim.radio.measurements.PositionFixes` (loose coupling) and a VO result (camera
frame, from ``vo.estimate``) or an external VO file into the library's inputs, runs the filter
(and the RTS smoother), and returns fused / smoothed :class:`~isac_sim.poses.Trajectory` objects
at the radio epochs, the gate log with the ray tracer's true LOS labels, and consistency figures.
The fusion library's own ``ValueError`` subclasses become :class:`~isac_sim.errors.InputError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import InputError
from .poses import Trajectory, pose_from_xyz_yaw
from .radio.measurements import SPEED_OF_LIGHT, PositionFixes, RadioMeasurements


# --------------------------------------------------------------------------------------------
# VO inputs


def _input_error(field: str, exc: ValueError) -> InputError:
    problem = getattr(exc, "problem", str(exc))
    fix = getattr(exc, "fix", None)
    return InputError(field, problem, fix)


def vo_increments_from_camera(t_s: np.ndarray, T_rel_cam: np.ndarray, cov_cam: np.ndarray,
                              valid: np.ndarray, T_body_cam: np.ndarray):
    """Return :class:`fusion.VOIncrements` in the body frame from camera-frame VO steps.

    ``T_rel_cam (N-1, 4, 4)`` = ``inv(T_world_cam[k]) T_world_cam[k+1]`` and ``cov_cam
    (N-1, 6, 6)`` over ``[t, rotvec]`` (the ``vo.VOResult`` contract) are conjugated by
    ``T_body_cam`` and rotated by its adjoint (:func:`fusion.camera_to_body`).
    """
    from fusion import VOIncrements, camera_to_body  # noqa: PLC0415

    T_rel, cov = camera_to_body(T_rel_cam, cov_cam, T_body_cam)
    valid = np.asarray(valid, bool).copy()
    bad = ~np.isfinite(T_rel).all(axis=(1, 2)) | ~np.isfinite(cov).all(axis=(1, 2))
    valid &= ~bad
    T_rel[~valid] = np.eye(4)
    cov[~valid] = np.eye(6)
    try:
        return VOIncrements(np.asarray(t_s, float), T_rel, cov, valid)
    except ValueError as e:
        raise _input_error("vo", e) from None


def vo_increments_from_file(path, *, t_span_s: tuple[float, float], format: str = "auto",
                            rate_hz: float | None = None, time_offset_s: float = 0.0,
                            T_body_x: np.ndarray | None = None, cov_kw: dict | None = None):
    """Return body-frame :class:`fusion.VOIncrements` from a KITTI/TUM VO or SLAM file.

    The file's frames inside ``t_span_s`` (the ground truth's span) are used; KITTI frames are
    timed ``t_span_s[0] + time_offset_s + k / rate_hz``. ``T_body_x`` is the pose of the file's
    frame in the body (``T_body_cam`` for a camera trajectory, None for body poses). Raises
    :class:`InputError` (field ``vo.path``) for unreadable files, rates, or no overlap.
    """
    from fusion import overlap, poses_to_increments, read_vo_file  # noqa: PLC0415

    try:
        t, T = read_vo_file(path, format=format, rate_hz=rate_hz, t0_s=t_span_s[0],
                            time_offset_s=time_offset_s)
        t, T = overlap(t, T, t_span_s[0], t_span_s[1], name=f"VO file {path}")
        return poses_to_increments(t, T, T_body_x=T_body_x, **(cov_kw or {}))
    except ValueError as e:
        raise _input_error("vo.path", e) from None


def chain_body(inc, T0_world_body: np.ndarray) -> Trajectory:
    """Return VO-only dead reckoning: ``T0`` composed with every increment, at ``inc.t_s``.

    Failed steps (``valid`` False) contribute no motion, as a VO that lost track reports.
    """
    T = np.empty((len(inc.t_s), 4, 4))
    T[0] = T0_world_body
    for k in range(len(inc)):
        T[k + 1] = T[k] @ (inc.T_rel[k] if inc.valid[k] else np.eye(4))
    return Trajectory(inc.t_s, T)


def scale_covariance(inc, factor: float):
    """Return ``inc`` with every step covariance multiplied by ``factor``."""
    from fusion import VOIncrements  # noqa: PLC0415

    return VOIncrements(inc.t_s, inc.T_rel, inc.cov * factor, inc.valid)


# --------------------------------------------------------------------------------------------
# radio inputs


MAX_ANGLE_STD_RAD = 0.5
"""Angle measurements with a larger std (about 29 deg) are not fused: they carry no information."""


def _angle_cov(s_t, s_p, corr):
    c = corr * s_t * s_p
    return np.array([[s_t * s_t, c], [c, s_p * s_p]])


def tight_measurements(meas: RadioMeasurements, use: Sequence[str], *,
                       known_z: float | None = None, height_std_m: float | None = None):
    """Return per-link measurements ``[fusion.Measurement]`` and their ``(epoch, bs)`` ids.

    ``use`` picks observables: ``toa`` (range ``c toa``), ``tdoa`` (the same pseudorange with the
    clock-bias state), ``aoa`` (at the BS array), ``aod`` (at the UE, body frame). Links with
    non-finite values or stds are skipped. With ``known_z`` and ``height_std_m`` a height
    measurement per epoch is added (id ``(epoch, -1)``).
    """
    from fusion import AoA, AoD, Measurement, PositionFix, TDoA, ToA  # noqa: PLC0415

    out, ids = [], []
    E, B = meas.valid.shape
    for e in range(E):
        t = float(meas.t_s[e])
        for b in np.flatnonzero(meas.valid[e]):
            s = meas.bs_pos_m[b]
            src = meas.bs_names[b]
            for u in use:
                if u in ("toa", "tdoa"):
                    z, sd = SPEED_OF_LIGHT * meas.toa_s[e, b], SPEED_OF_LIGHT * meas.std_toa_s[e, b]
                    if not (np.isfinite(z) and np.isfinite(sd) and sd > 0):
                        continue
                    m = (ToA if u == "toa" else TDoA)(s, sd, source=src)
                    zz = np.array([z])
                elif u in ("aoa", "aod"):
                    pre = "aoa" if u == "aoa" else "aod"
                    zz = np.array([getattr(meas, f"{pre}_theta_rad")[e, b],
                                   getattr(meas, f"{pre}_phi_rad")[e, b]])
                    C = _angle_cov(getattr(meas, f"std_{pre}_theta_rad")[e, b],
                                   getattr(meas, f"std_{pre}_phi_rad")[e, b],
                                   getattr(meas, f"corr_{pre}")[e, b])
                    # An estimate at the array's end-fire edge (e.g. a path from behind the
                    # panel, mirrored by the planar array) has an unobservable azimuth: its
                    # std runs to 1e13 rad, which carries no information and makes S singular.
                    if not (np.isfinite(zz).all() and np.isfinite(C).all()) or \
                            np.linalg.eigvalsh(C).min() <= 0 or \
                            np.sqrt(np.diag(C)).max() > MAX_ANGLE_STD_RAD:
                        continue
                    m = AoA(s, meas.bs_rot[b], C, source=src) if u == "aoa" else \
                        AoD(s, C, source=src)
                else:
                    raise InputError("fusion.use", f"unknown observable {u!r}",
                                     "use toa, tdoa, aoa or aod")
                out.append(Measurement(t, m, zz))
                ids.append((e, b))
        if known_z is not None and height_std_m is not None:
            out.append(Measurement(t, PositionFix(np.array([[height_std_m ** 2]]), dims=(2,),
                                                  source="height"), np.array([known_z]),
                                   track=False))
            ids.append((e, -1))
    return out, np.array(ids, dtype=int).reshape(-1, 2)


def loose_measurements(fixes: PositionFixes, *, known_z: float | None = None,
                       height_std_m: float | None = None):
    """Return one position-fix measurement per valid fix (``(epoch, -2)`` ids), 2-D where the
    fix's height was taken as known (zero row in its covariance), plus the height measurement."""
    from fusion import Measurement, PositionFix  # noqa: PLC0415

    out, ids = [], []
    for e in np.flatnonzero(fixes.valid):
        C = fixes.cov_m2[e]
        dims = [d for d in range(3) if C[d, d] > 0]
        Cd = C[np.ix_(dims, dims)]
        if not (np.isfinite(Cd).all() and np.isfinite(fixes.pos_m[e, dims]).all()) or \
                np.linalg.eigvalsh(Cd).min() <= 0:
            continue
        t = float(fixes.t_s[e])
        out.append(Measurement(t, PositionFix(Cd, dims=dims, source="fix",
                                              num_sources=int(fixes.num_bs[e])),
                               fixes.pos_m[e, dims]))
        ids.append((e, -2))
        if known_z is not None and height_std_m is not None and 2 not in dims:
            out.append(Measurement(t, PositionFix(np.array([[height_std_m ** 2]]), dims=(2,),
                                                  source="height"), np.array([known_z]),
                                   track=False))
            ids.append((e, -1))
    return out, np.array(ids, dtype=int).reshape(-1, 2)


# --------------------------------------------------------------------------------------------
# the run


@dataclass
class FusionOutput:
    """What the fusion stage returns. Trajectories are at the radio epochs ``t_s``."""

    fused: Trajectory
    smoothed: Trajectory | None
    result: object                  # fusion.FilterResult of the causal filter
    smoothed_result: object | None
    gate_log: object                # pandas.DataFrame, one row per gate decision
    info: dict = field(default_factory=dict)


def _initial_state(cfg, gt: Trajectory, fixes: PositionFixes, known_z, layout, rng):
    from fusion.state import wrap_angle  # noqa: PLC0415

    ini = cfg.init
    n = layout.dim
    sd = np.zeros(n)
    sd[0:3] = ini.pos_std_m
    sd[3] = np.deg2rad(ini.yaw_std_deg)
    sd[4:7] = ini.speed_std_mps
    sd[6] = min(ini.speed_std_mps, 0.5)
    sd[7] = 0.2
    sd[8] = ini.scale_std
    if layout.clock:
        sd[9] = 1.0e3
    x0 = np.zeros(n)
    if ini.source == "truth":
        t0 = float(gt.t_s[0])
        g = gt.interpolate(np.array([t0, t0 + 0.1]))
        x0[0:3] = g.pos_m[0]
        x0[3] = g.yaw_rad[0]
        x0[4:7] = (g.pos_m[1] - g.pos_m[0]) / 0.1
        x0[:7] += rng.normal(0.0, sd[:7])       # an honest start: drawn from the stated P0
        x0[3] = wrap_angle(x0[3])
    else:
        idx = np.flatnonzero(fixes.valid)
        if len(idx) == 0:
            raise InputError("fusion.init.source", "radio: no radio fix to start from",
                             "use init.source: truth")
        e0 = idx[0]
        p0 = fixes.pos_m[e0]
        far = idx[np.linalg.norm(fixes.pos_m[idx] - p0, axis=1) >= ini.min_baseline_m]
        if len(far) == 0:
            raise InputError("fusion.init.min_baseline_m", "radio: the fixes never move that far",
                             "lower init.min_baseline_m or use init.source: truth")
        d = fixes.pos_m[far[0]] - p0
        t0 = float(fixes.t_s[e0])
        x0[0:3] = p0
        if known_z is not None:
            x0[2] = known_z
        x0[3] = np.arctan2(d[1], d[0])
        x0[4:7] = d / max(fixes.t_s[far[0]] - t0, 1e-3)
        sd[0:3] = np.maximum(np.sqrt(np.clip(np.diag(fixes.cov_m2[e0]), 0, None)), ini.pos_std_m)
        sd[3] = max(sd[3], np.deg2rad(15.0))
    x0[8] = ini.scale
    return t0, x0, np.diag(sd ** 2)


def states_to_trajectory(t_s: np.ndarray, x: np.ndarray) -> Trajectory:
    """Return level poses from filter states ``x (N, n)`` (NaN rows stay NaN)."""
    return Trajectory(t_s, pose_from_xyz_yaw(x[:, 0:3], x[:, 3]))


def fuse(meas: RadioMeasurements, fixes: PositionFixes, vo_inc, gt: Trajectory, cfg,
         rng: np.random.Generator, *, known_z: float | None = None,
         clock_offset_std_s: float = 0.0) -> FusionOutput:
    """Run the EKF of ``cfg`` (a :class:`~isac_sim.scenario.FusionConfig`) and return its output.

    ``vo_inc``: body-frame :class:`fusion.VOIncrements` or None (then the constant-velocity model
    carries the state between radio epochs). ``gt`` is used only for ``init.source: truth`` (the
    start pose) and nothing else; ``rng`` draws the initial error. ``known_z``: the road height
    when the positioning does not solve for it (height aiding).
    """
    import pandas as pd  # noqa: PLC0415

    from fusion import GateConfig, ProcessNoise, StateLayout, rts_smooth, run_filter  # noqa: PLC0415

    use = tuple(cfg.use)
    layout = StateLayout(clock=cfg.mode == "tight" and "tdoa" in use)
    if cfg.mode == "tight":
        ms, ids = tight_measurements(meas, use, known_z=known_z, height_std_m=cfg.height_aiding_std_m)
    else:
        ms, ids = loose_measurements(fixes, known_z=known_z, height_std_m=cfg.height_aiding_std_m)
    t0, x0, P0 = _initial_state(cfg, gt, fixes, known_z, layout, rng)
    # the schema mirrors fusion.ProcessNoise field by field (fusion may not import the schema)
    noise = ProcessNoise(**cfg.process_noise.model_dump())
    gate = GateConfig(probability=cfg.gate_probability, huber=cfg.huber, huber_k=cfg.huber_k,
                      recover_after_s=cfg.recover_after_s)
    t_out = meas.t_s[meas.t_s >= t0 - 1e-9]
    clock_model = "white" if clock_offset_std_s > 0 else "random_walk"
    clock_prior = max(5.0 * SPEED_OF_LIGHT * clock_offset_std_s, 1.0)
    try:
        res = run_filter(x0, P0, t0, vo=vo_inc, measurements=ms, t_out=t_out, layout=layout,
                         noise=noise, gate=gate, clock_model=clock_model,
                         clock_prior_std_m=clock_prior, t_end_s=float(meas.t_s[-1]), order="nis")
    except ValueError as e:
        raise _input_error("fusion", e) from None
    sm = rts_smooth(res) if cfg.smoother == "rts" else None

    def traj(r):
        x = np.full((len(meas.t_s), layout.dim), np.nan)
        keep = meas.t_s >= t0 - 1e-9
        x[keep] = r.x[r.at(meas.t_s[keep])]
        return states_to_trajectory(meas.t_s, x)

    # the gate log, with the links' true LOS flags (scoring only)
    rows = []
    radio_gates = [g for g in res.gates if g.kind != "vo"]
    # gates come in time order, measurements per instant possibly re-ordered: match by identity
    order = _match_gates(ms, radio_gates)
    for g, i in zip(radio_gates, order):
        e, b = ids[i]
        los = bool(meas.los[e, b]) if b >= 0 else None
        if b == -2:   # a fix: NLOS when a link it used was NLOS
            used = meas.valid[e] & ~fixes.rejected[e]
            los = bool(np.all(meas.los[e][used]))
        rows.append(dict(t_s=g.t_s, epoch=int(e), bs=g.source, kind=g.kind, nis=g.nis, dof=g.dof,
                         threshold=g.threshold, accepted=g.accepted, weight=g.weight,
                         forced=g.forced, los=los,
                         bias_m=float(meas.bias_m[e, b]) if b >= 0 else np.nan))
    log = pd.DataFrame(rows, columns=["t_s", "epoch", "bs", "kind", "nis", "dof", "threshold",
                                      "accepted", "weight", "forced", "los", "bias_m"])
    info = dict(t0_s=t0, layout=layout.names, num_measurements=len(ms),
                vo_steps=int(res.vo_step.sum()), steps=len(res.t_s),
                scale_final=float(res.x[-1, 8]), scale_final_std=float(np.sqrt(res.P[-1, 8, 8])))
    return FusionOutput(traj(res), traj(sm) if sm is not None else None, res, sm, log, info)


def _match_gates(ms, gates) -> list[int]:
    """Return, for each gate record (time order), the index of its measurement in ``ms``."""
    from collections import defaultdict  # noqa: PLC0415

    pool = defaultdict(list)
    for i, m in enumerate(ms):
        pool[(round(float(m.t_s), 9), m.model.source, m.model.kind)].append(i)
    out = []
    for g in gates:
        out.append(pool[(round(g.t_s, 9), g.source, g.kind)].pop(0))
    return out


# --------------------------------------------------------------------------------------------
# scores


def gate_scores(log) -> dict:
    """Return precision/recall of NLOS rejection over the gated radio links (``los`` known)."""
    from fusion import nlos_rejection_scores  # noqa: PLC0415

    lab = log[log["los"].notna()]
    out = {}
    for name, part in [("all", lab)] + [(k, lab[lab["kind"] == k]) for k in sorted(set(lab["kind"]))]:
        s = nlos_rejection_scores(~part["accepted"].to_numpy(bool), ~part["los"].to_numpy(bool))
        out[name] = dict(s, measurements=int(len(part)))
    return out


def consistency(gt: Trajectory, res, *, times=None) -> dict:
    """Return NEES of position (3 dof) and position+yaw (4 dof), and NIS of the radio updates
    accepted inside the gate (height aiding left out: the road height is exact here), as
    :func:`fusion.consistency_summary` dicts (mean vs expected, share inside the per-sample
    95 % chi-square interval)."""
    from fusion import consistency_summary, nees  # noqa: PLC0415

    t = res.t_s if times is None else times
    i = res.at(t)
    g = gt.interpolate(t)
    xt = res.x[i].copy()
    xt[:, 0:3] = g.pos_m
    xt[:, 3] = g.yaw_rad
    out = {}
    for name, idx in (("nees_pos", [0, 1, 2]), ("nees_pos_yaw", [0, 1, 2, 3])):
        out[name] = consistency_summary(nees(xt, res.x[i], res.P[i], idx=idx), len(idx))
    g = [r for r in res.gates if r.accepted and r.nis <= r.threshold and r.kind != "vo"
         and r.source != "height"]
    out["nis"] = consistency_summary(np.array([r.nis for r in g]), np.array([r.dof for r in g]))
    return out


# --------------------------------------------------------------------------------------------
# the VO stage of a run


@dataclass
class VOStage:
    """VO of a run: body-frame increments (for the filter), the VO-only trajectory (dead
    reckoning from the true pose at the first VO frame, in the VO's own metric scale), info."""

    increments: object
    trajectory: Trajectory
    info: dict = field(default_factory=dict)


def _cov_kw(cfg) -> dict:
    c = cfg.vo_file_covariance
    return dict(trans_std_frac=c.trans_std_frac, trans_std_min=c.trans_std_min_m,
                rot_std_rad=c.rot_std_rad, rot_std_per_rad=c.rot_std_per_rad)


def _load_images(folder, sub: str) -> np.ndarray:
    import cv2  # noqa: PLC0415

    paths = sorted((folder / sub).glob("*.png"))
    return np.stack([cv2.imread(str(p), cv2.IMREAD_COLOR)[..., ::-1] for p in paths])


def vo_stage(scn, world, gt: Trajectory, *, cache_dir, progress: bool = True, log=print
             ) -> VOStage | None:
    """Return the VO of scenario ``scn`` (None without a ``vo`` section).

    ``method: file`` reads the user's trajectory file; any other method renders the camera
    frames (cached) and runs ``vo.estimate``; camera-frame steps become body-frame increments
    with the camera mount ``T_body_cam``. The steps' covariance is the method's
    (``vo.cov_model: method``) or a fixed one (``fixed``), times ``vo.cov_scale``; a file's is
    ``fusion.vo_file_covariance`` times ``vo.cov_scale``.
    """
    import time  # noqa: PLC0415

    from .camera.model import mount_transform  # noqa: PLC0415
    from .scenario import CameraMount  # noqa: PLC0415

    v = scn.vo
    if v is None:
        return None
    fcfg = scn.fusion
    T_body_cam = mount_transform(scn.camera.mount if scn.camera is not None else CameraMount())
    info: dict = {"method": v.method}
    t0 = time.perf_counter()
    if v.method == "file":
        rate = v.rate_hz
        if rate is None and (v.format == "kitti" or (v.format == "auto" and _is_kitti(v.path))):
            rate = scn.camera.rate_hz if scn.camera is not None else 10.0
        inc = vo_increments_from_file(v.path, t_span_s=(float(gt.t_s[0]), float(gt.t_s[-1])),
                                      format=v.format, rate_hz=rate, time_offset_s=v.time_offset_s,
                                      T_body_x=T_body_cam if v.frame == "camera" else None,
                                      cov_kw=_cov_kw(fcfg))
        if v.cov_scale != 1.0:
            inc = scale_covariance(inc, v.cov_scale)
        info.update(path=str(v.path), covariance=f"fusion.vo_file_covariance x {v.cov_scale:g}")
    else:
        if scn.camera is None:
            raise InputError("vo.method", f"{v.method} needs camera frames but the scenario has "
                             "no camera section", "add `camera: {}` or use vo.method: file")
        from .camera import render_scenario  # noqa: PLC0415

        seq = render_scenario(scn, cache_dir=cache_dir, world=world, gt=gt, progress=progress,
                              log=log)
        info["render_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        res, hit = _cached_estimate(scn, seq, cache_dir, progress)
        info["estimate_s"] = time.perf_counter() - t1
        info["vo_cache_hit"] = hit
        res = res.with_covariance(v.cov_model, scale=v.cov_scale, fixed_std_m=v.fixed_std_m,
                                  fixed_std_rad=v.fixed_std_rad)
        inc = vo_increments_from_camera(res.t_s, res.T_rel, res.cov, res.valid, seq.T_body_cam)
        info.update(frames=int(len(seq)), frames_cache_hit=bool(seq.cache_hit),
                    failed_steps=int((~np.asarray(res.valid)).sum()),
                    covariance=f"{v.cov_model} x {v.cov_scale:g}")
    T0 = gt.interpolate(np.array([inc.t_s[0]])).T_world_body[0]
    info["total_s"] = time.perf_counter() - t0
    return VOStage(inc, chain_body(inc, T0), info)


def _is_kitti(path) -> bool:
    from fusion.vofile import detect_format  # noqa: PLC0415

    try:
        return detect_format(path) == "kitti"
    except ValueError as e:
        raise _input_error("vo.path", e) from None


def _vo_code_digest() -> str:
    """Hash of the vo package's sources: a code change invalidates cached VO results."""
    import hashlib  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415

    import vo as vo_lib  # noqa: PLC0415

    h = hashlib.sha256()
    for f in sorted(Path(vo_lib.__file__).parent.glob("*.py")):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:16]


def _cached_estimate(scn, seq, cache_dir, progress: bool):
    """Return ``vo.estimate`` of the rendered sequence, cached on disk.

    The key covers the frames (their sequence key), the method and its inputs (checkpoint file,
    camera height, seed) and the vo package's code, so a sweep over radio or EKF settings runs
    VO once. The raw result is cached; ``vo.cov_model``/``cov_scale`` apply afterwards.
    """
    import hashlib  # noqa: PLC0415
    import json  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415

    from vo.api import VOResult  # noqa: PLC0415

    from .world.build import materialise  # noqa: PLC0415

    v = scn.vo
    ck = None
    if v.method in ("clstm", "deepvo"):
        from vo.learned import resolve_checkpoint  # noqa: PLC0415

        import vo as vo_lib  # noqa: PLC0415

        try:
            p = resolve_checkpoint(v.checkpoint)
            ck = [str(p), p.stat().st_size, p.stat().st_mtime_ns]
        except vo_lib.VOInputError:  # estimate() below reports it with the fix
            ck = v.checkpoint
    blob = json.dumps(dict(frames=seq.key, method=v.method, checkpoint=ck,
                           camera_height_m=v.camera_height_m, seed=scn.seed,
                           code=_vo_code_digest()), sort_keys=True, default=str)
    key = hashlib.sha256(blob.encode()).hexdigest()[:20]
    folder = Path(cache_dir) / "vo" / key
    hit = folder.is_dir()

    def write(tmp):
        r = _estimate(scn, seq, progress)
        np.savez(tmp / "vo.npz", t_s=r.t_s, T_rel=r.T_rel, cov=r.cov, valid=r.valid)
        (tmp / "key.json").write_text(blob)

    materialise(folder, write)
    z = np.load(folder / "vo.npz")
    return VOResult(z["t_s"], z["T_rel"], z["cov"], z["valid"], v.method), hit


def _estimate(scn, seq, progress: bool):
    """Run ``vo.estimate`` on the rendered sequence; vo errors become InputError."""
    import vo as vo_lib  # noqa: PLC0415
    from vo.api import estimate  # noqa: PLC0415

    v = scn.vo
    left = _load_images(seq.folder, "image_2")
    right = _load_images(seq.folder, "image_3") if seq.stereo else None
    K = np.array([[seq.camera.fx, 0.0, seq.camera.cx], [0.0, seq.camera.fx, seq.camera.cy],
                  [0.0, 0.0, 1.0]])
    height = getattr(scn.trajectory, "height_m", None)
    cam_h = v.camera_height_m
    if cam_h is None and height is not None:   # on the flat road: the true camera height
        cam_h = float(height + seq.T_body_cam[2, 3])
    from .run import stage_rng  # noqa: PLC0415

    try:
        return estimate(left, method=v.method, K=K, t_s=seq.t_s, right=right,
                        baseline_m=scn.camera.stereo_baseline_m, camera_height_m=cam_h,
                        checkpoint=v.checkpoint if v.method in ("clstm", "deepvo") else None,
                        progress=progress, rng=stage_rng(scn.seed, "vo"))
    except vo_lib.VOInputError as e:
        raise InputError(f"vo.{getattr(e, 'field', 'method')}", getattr(e, "problem", str(e)),
                         getattr(e, "fix", None)) from None


# --------------------------------------------------------------------------------------------
# the whole stage, as run_scenario calls it


@dataclass
class FusionStage:
    """VO + fusion results of a run: estimates by name (``vo``, ``fused``, ``smoothed``), their
    metrics blocks for ``metrics.json``, the gate log, timings and the raw outputs."""

    estimates: dict
    metrics: dict
    gate_log: object | None
    timings: dict
    vo: VOStage | None
    output: FusionOutput | None


def _flat_consistency(c: dict) -> dict:
    out = {}
    for name, s in c.items():
        out[f"{name}_mean"] = s["mean"]
        out[f"{name}_expected"] = s["expected"]
        out[f"{name}_inside95"] = s["inside_share"]
    return out


def fusion_stage(scn, world, gt: Trajectory, meas: RadioMeasurements, fixes: PositionFixes,
                 known_z: float | None, *, cache_dir, rng: np.random.Generator,
                 progress: bool = True, log=print) -> FusionStage:
    """Run the VO and fusion stages of ``scn`` and score them against ``gt``.

    Metrics blocks (each :func:`~isac_sim.metrics.compare`'s keys): ``vo`` (metric scale, as
    estimated, anchored at the true pose of the first frame), ``vo_sim3`` (after a Sim(3)
    alignment to ground truth, the usual monocular VO score), ``fused`` (+ NEES/NIS consistency
    and the gate's NLOS-rejection scores), ``smoothed`` (RTS); ``gating``: precision/recall of
    NLOS rejection per observable against the ray tracer's LOS flags.
    """
    import time  # noqa: PLC0415

    from .metrics import compare  # noqa: PLC0415

    timings: dict[str, float] = {}
    est: dict[str, Trajectory] = {}
    blocks: dict[str, dict] = {}
    t0 = time.perf_counter()
    vs = vo_stage(scn, world, gt, cache_dir=cache_dir, progress=progress, log=log)
    timings["vo_s"] = time.perf_counter() - t0
    if vs is not None:
        timings.update({f"vo_{k}": v for k, v in vs.info.items() if k.endswith("_s")
                        and k != "total_s"})
        if "vo_cache_hit" in vs.info:
            timings["vo_cache_hit"] = vs.info["vo_cache_hit"]
        est["vo"] = vs.trajectory
        sn = vo_step_nees(gt, vs.increments)
        blocks["vo"] = dict(compare(gt, vs.trajectory), alignment="none (metric scale)",
                            method=vs.info["method"], step_nees_mean=sn["mean"],
                            step_nees_inside95=sn["inside_share"],
                            failed_steps=int((~vs.increments.valid).sum()))
        try:
            blocks["vo_sim3"] = dict(compare(gt, vs.trajectory, align="sim3"), alignment="sim3",
                                     method=vs.info["method"])
        except InputError as e:  # e.g. a straight drive: the alignment is undetermined
            from .metrics import METRIC_KEYS  # noqa: PLC0415

            blocks["vo_sim3"] = dict(dict.fromkeys(METRIC_KEYS), method=vs.info["method"],
                                     alignment=f"sim3 not possible: {e.problem}")
        s3 = blocks["vo_sim3"]["ate_rmse_m"]
        log(f"vo ({vs.info['method']}): {len(vs.increments)} steps, ATE "
            f"{blocks['vo']['ate_rmse_m']:.2f} m metric, "
            f"{'-' if s3 is None else f'{s3:.2f}'} m after Sim(3)")
    out = None
    glog = None
    if scn.fusion.enabled:
        t0 = time.perf_counter()
        out = fuse(meas, fixes, vs.increments if vs is not None else None, gt, scn.fusion, rng,
                   known_z=known_z, clock_offset_std_s=scn.radio.measurement.clock_offset_std_s)
        timings["fusion_s"] = time.perf_counter() - t0
        glog = out.gate_log
        est["fused"] = out.fused
        scores = gate_scores(glog)
        valid_t = out.fused.t_s[out.fused.valid]
        cons = consistency(gt, out.result, times=valid_t)
        allsc = scores.get("all", {})
        blocks["fused"] = dict(compare(gt, out.fused), **_flat_consistency(cons),
                               gate_precision=allsc.get("precision"),
                               gate_recall=allsc.get("recall"),
                               gate_false_rejection_rate=allsc.get("false_rejection_rate"),
                               resets=len(out.result.resets), scale_final=out.info["scale_final"],
                               mode=scn.fusion.mode,
                               vo_source=vs.info["method"] if vs is not None else "none (CV)")
        blocks["gating"] = scores
        if out.smoothed is not None:
            t1 = time.perf_counter()
            est["smoothed"] = out.smoothed
            blocks["smoothed"] = dict(compare(gt, out.smoothed), **_flat_consistency(
                consistency(gt, out.smoothed_result, times=valid_t)))
            timings["smoother_s"] = time.perf_counter() - t1
        blocks["conditions"] = condition_breakdown(gt, meas, {"radio": radio_estimate(fixes),
                                                              **est}, fixes)
        f = blocks["fused"]
        log(f"fusion ({scn.fusion.mode}): ATE {f['ate_rmse_m']:.2f} m, p90 {f['p90_m']:.2f} m; "
            f"gate NLOS precision {_pct(allsc.get('precision'))}, recall "
            f"{_pct(allsc.get('recall'))} ({timings['fusion_s']:.1f} s)")
    return FusionStage(est, blocks, glog, timings, vs, out)


def radio_estimate(fixes: PositionFixes) -> Trajectory:
    """The radio-only estimate as a Trajectory (as run.py scores it)."""
    from .run import radio_trajectory  # noqa: PLC0415

    return radio_trajectory(fixes.t_s, fixes.pos_m, fixes.valid)


def vo_step_nees(gt: Trajectory, inc) -> dict:
    """Return the consistency of the VO's declared step covariance against ground truth: the
    6-dof NEES of each valid body-frame step (error ``[t - t_gt, rotvec(R_gt^T R)]``), as
    :func:`fusion.consistency_summary` (mean expected 6). A mean far above 6 means the VO
    claims more certainty than it has, and the fused NEES will show it."""
    from scipy.spatial.transform import Rotation  # noqa: PLC0415

    from fusion import consistency_summary  # noqa: PLC0415
    from fusion.vofile import se3_inv  # noqa: PLC0415

    T = gt.interpolate(inc.t_s).T_world_body
    Tg = se3_inv(T[:-1]) @ T[1:]
    v = np.flatnonzero(inc.valid)
    e = np.concatenate([inc.T_rel[v, :3, 3] - Tg[v, :3, 3],
                        Rotation.from_matrix(np.swapaxes(Tg[v, :3, :3], 1, 2)
                                             @ inc.T_rel[v, :3, :3]).as_rotvec()], axis=1)
    nees = np.einsum("ki,ki->k", e, np.linalg.solve(inc.cov[v], e[..., None])[..., 0])
    return consistency_summary(nees, 6)


def condition_breakdown(gt: Trajectory, meas: RadioMeasurements, estimates: dict,
                        fixes: PositionFixes) -> dict:
    """Return, per radio condition of the epochs, each estimator's p50/p90 error and the epochs'
    share: ``los`` (at least one LOS link), ``nlos_only`` (links, none LOS), ``no_link``; and
    ``radio_fix`` (the epochs where radio-only has a fix: the epochs its own p90 is over).

    Every estimate is taken at the radio epochs (nearest of its own epochs; VO runs at the
    camera's), so all are scored on the same epochs. Explains a p90: where the errors are.
    """
    from .metrics import position_errors  # noqa: PLC0415

    v = meas.valid
    los = (v & meas.los).any(1)
    cond = {"los": los, "nlos_only": v.any(1) & ~los, "no_link": ~v.any(1),
            "radio_fix": fixes.valid}
    out = {}
    for cname, mask in cond.items():
        row = {"share": float(mask.mean())}
        for name, est in estimates.items():
            e = position_errors(gt, est, keep_missing=True)
            i = np.clip(np.searchsorted(est.t_s, meas.t_s - 1e-9), 0, len(est.t_s) - 1)
            e = e[i]
            e = e[mask & np.isfinite(e)]
            row[name] = (dict(p50_m=float(np.percentile(e, 50)), p90_m=float(np.percentile(e, 90)),
                              epochs=int(e.size)) if e.size else None)
        out[cname] = row
    return out


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"
