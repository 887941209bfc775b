"""VO evaluation as in the paper's Section 4: KITTI t_rel / r_rel per sequence and combined, ATE, plots.

- :func:`score_trajectory`: one estimate against ground truth (both ``(N, 4, 4)`` camera poses,
  frame-aligned): the KITTI devkit errors (:func:`vo.kitti_metrics.kitti_errors`), the ATE
  RMSE after SE(3) and after Sim(3) Umeyama alignment of the positions, and the Sim(3) scale.
- :func:`combine`: several sequences of one method, **two ways**, labelled: ``pooled`` (every
  segment of every sequence in one plain mean, what the KITTI server reports for a submission)
  and ``mean_of_sequences`` (the plain mean of the per-sequence values, what the paper's Table 2
  "mean" row is).
- :func:`errors_by_length` / :func:`errors_by_speed`: the devkit's plot data (Figs. 6-7 of the
  paper): mean errors of the segments of each length, and of the segments within +-2 m/s of
  each speed 2, 4, ... 24 m/s.
- :func:`evaluate_sequences`: runs :func:`vo.api.estimate_kitti` for each method on each
  sequence folder and scores it; :func:`table_markdown` prints the Table-2-style comparison;
  :func:`plot_errors` draws the two figures.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .api import KITTI_CAMERA_HEIGHT_M, estimate, read_kitti_input
from .geometric import nees
from .kitti_metrics import KITTI_LENGTHS_M, KittiErrors, kitti_errors, trajectory_distances, \
    umeyama_alignment

#: Speeds [m/s] at which the devkit plots errors, and the half-width of each bin.
DEVKIT_SPEEDS_MPS = tuple(float(v) for v in range(2, 25, 2))
DEVKIT_SPEED_HALF_WIDTH_MPS = 2.0
METHOD_TITLES = {"geometric_stereo": "stereo geometric (VISO2-S-like)",
                 "geometric_mono": "mono geometric (VISO2-M-like)",
                 "deepvo": "DeepVO", "clstm": "C-LSTM"}


def ate_rmse(gt_T: np.ndarray, est_T: np.ndarray, *, align: str) -> tuple[float, float]:
    """Return ``(ATE RMSE [m], scale)`` of the estimate's positions after ``align``.

    ``align``: ``"none"``, ``"se3"`` (rotation + translation) or ``"sim3"`` (also scale), fitted
    by Umeyama on the positions of all frames. ``scale`` is 1 except for Sim(3). Frames whose
    estimate is not finite are left out. NaN when the fit is impossible (under 3 frames, or a
    straight line for se3/sim3).
    """
    p_gt = np.asarray(gt_T, float)[:, :3, 3]
    p_es = np.asarray(est_T, float)[:, :3, 3]
    ok = np.isfinite(p_es).all(axis=1)
    p_gt, p_es = p_gt[ok], p_es[ok]
    if len(p_gt) == 0:
        return math.nan, math.nan
    if align == "none":
        R, t, s = np.eye(3), np.zeros(3), 1.0
    elif align in ("se3", "sim3"):
        try:
            R, t, s = umeyama_alignment(p_es, p_gt, with_scale=align == "sim3")
        except ValueError:
            return math.nan, math.nan
    else:
        raise ValueError(f"ate_rmse: align {align!r}; want none, se3 or sim3")
    e = p_gt - (s * p_es @ R.T + t)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), float(s)


@dataclass(frozen=True)
class TrajectoryScore:
    """Scores of one estimate of one sequence (units in the names; NaN when undefined)."""

    t_rel_pct: float
    r_rel_deg_per_100m: float
    n_segments: int
    ate_none_m: float
    ate_se3_m: float
    ate_sim3_m: float
    sim3_scale: float
    path_length_m: float
    n_frames: int
    kitti: KittiErrors = field(repr=False)

    def as_dict(self) -> dict:
        """Return the scalar scores as a dict (no per-segment arrays)."""
        return {k: getattr(self, k) for k in ("t_rel_pct", "r_rel_deg_per_100m", "n_segments",
                                               "ate_none_m", "ate_se3_m", "ate_sim3_m",
                                               "sim3_scale", "path_length_m", "n_frames")}


def score_trajectory(gt_T: np.ndarray, est_T: np.ndarray, *,
                     lengths=KITTI_LENGTHS_M, step: int = 10) -> TrajectoryScore:
    """Return the :class:`TrajectoryScore` of camera poses ``est_T`` against ``gt_T`` ``(N, 4, 4)``.

    Both are put in the frame of their first pose first (KITTI's convention, poses.txt line 0
    = I), so a VO trajectory starting at the identity compares directly.
    """
    gt_T = np.asarray(gt_T, float)
    est_T = np.asarray(est_T, float)
    gt0 = np.linalg.inv(gt_T[0]) @ gt_T
    es0 = np.linalg.inv(est_T[0]) @ est_T
    k = kitti_errors(gt0, es0, lengths=lengths, step=step)
    a0, _ = ate_rmse(gt0, es0, align="none")
    a1, _ = ate_rmse(gt0, es0, align="se3")
    a2, s = ate_rmse(gt0, es0, align="sim3")
    return TrajectoryScore(k.t_rel_pct, k.r_rel_deg_per_100m, int(len(k.t_err)), a0, a1, a2, s,
                           float(trajectory_distances(gt0)[-1]), len(gt0), k)


def combine(scores: list[TrajectoryScore]) -> dict[str, dict[str, float]]:
    """Return ``{"pooled": {...}, "mean_of_sequences": {...}}`` of several sequences' scores.

    ``pooled``: t_rel / r_rel as the plain mean over all segments of all sequences (the KITTI
    server's figure); ATE as the RMSE over all frames. ``mean_of_sequences``: plain means of the
    per-sequence values (the paper's Table 2 "mean" row); sequences without a segment are left
    out of the t_rel / r_rel means.
    """
    t = np.concatenate([s.kitti.t_err for s in scores]) if scores else np.zeros(0)
    r = np.concatenate([s.kitti.r_err for s in scores]) if scores else np.zeros(0)
    nf = np.array([s.n_frames for s in scores], float)

    def pooled_ate(key):
        v = np.array([getattr(s, key) for s in scores], float)
        ok = np.isfinite(v)
        return float(np.sqrt(np.sum(nf[ok] * v[ok] ** 2) / nf[ok].sum())) if ok.any() else math.nan

    def mean(key):
        v = np.array([getattr(s, key) for s in scores], float)
        v = v[np.isfinite(v)]
        return float(v.mean()) if v.size else math.nan

    pooled = dict(t_rel_pct=float(t.mean() * 100) if t.size else math.nan,
                  r_rel_deg_per_100m=float(r.mean() * 18000 / math.pi) if r.size else math.nan,
                  n_segments=int(t.size), ate_se3_m=pooled_ate("ate_se3_m"),
                  ate_sim3_m=pooled_ate("ate_sim3_m"), n_sequences=len(scores))
    mos = dict(t_rel_pct=mean("t_rel_pct"), r_rel_deg_per_100m=mean("r_rel_deg_per_100m"),
               n_segments=int(t.size), ate_se3_m=mean("ate_se3_m"), ate_sim3_m=mean("ate_sim3_m"),
               n_sequences=len(scores))
    return {"pooled": pooled, "mean_of_sequences": mos}


def errors_by_length(errs: list[KittiErrors]) -> dict[str, np.ndarray]:
    """Return ``{"length_m", "t_rel_pct", "r_rel_deg_per_100m", "n"}`` per segment length (pooled)."""
    L = np.concatenate([e.length_m for e in errs]) if errs else np.zeros(0)
    t = np.concatenate([e.t_err for e in errs]) if errs else np.zeros(0)
    r = np.concatenate([e.r_err for e in errs]) if errs else np.zeros(0)
    u, inv, cnt = np.unique(L, return_inverse=True, return_counts=True)
    return {"length_m": u, "t_rel_pct": np.bincount(inv, t, len(u)) / np.maximum(cnt, 1) * 100,
            "r_rel_deg_per_100m": np.bincount(inv, r, len(u)) / np.maximum(cnt, 1) * 18000 / math.pi,
            "n": cnt}


def errors_by_speed(errs: list[KittiErrors], *, speeds=DEVKIT_SPEEDS_MPS,
                    half_width: float = DEVKIT_SPEED_HALF_WIDTH_MPS) -> dict[str, np.ndarray]:
    """Return the devkit's errors against speed: per speed ``v``, the mean over segments with
    ``|speed - v| < half_width`` (bins overlap, as in ``evaluate_odometry.cpp``); NaN where empty.

    Segment speed is the devkit's ``length / (0.1 s * frames)`` (10 Hz frames)."""
    sp = np.concatenate([e.speed_mps for e in errs]) if errs else np.zeros(0)
    t = np.concatenate([e.t_err for e in errs]) if errs else np.zeros(0)
    r = np.concatenate([e.r_err for e in errs]) if errs else np.zeros(0)
    v = np.asarray(speeds, float)
    m = np.abs(sp[None, :] - v[:, None]) < half_width
    n = m.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tt = (m * t).sum(axis=1) / n * 100
        rr = (m * r).sum(axis=1) / n * 18000 / math.pi
    return {"speed_mps": v, "t_rel_pct": np.where(n > 0, tt, np.nan),
            "r_rel_deg_per_100m": np.where(n > 0, rr, np.nan), "n": n}


# --------------------------------------------------------------------------------------------
# running methods on folders


@dataclass
class MethodRun:
    """One method on one sequence: the score, the run time and the estimate."""

    sequence: str
    method: str
    score: TrajectoryScore | None
    runtime_s: float
    frames_per_s: float
    availability: float
    est_T: np.ndarray | None = field(default=None, repr=False)
    nees_mean: float = math.nan
    nees_median: float = math.nan
    """Normalised estimation error squared of the valid steps' covariance (6 if consistent)."""


def evaluate_sequences(folders: list[str | os.PathLike], methods: list[str], *,
                       checkpoints: dict[str, str] | None = None,
                       camera_height_m: float | None = None, lengths=KITTI_LENGTHS_M,
                       max_frames: int | None = None, progress: bool = False,
                       log=print, seed: int = 0) -> list[MethodRun]:
    """Return a :class:`MethodRun` for each (sequence folder, method).

    Each sequence needs ground truth (``poses.txt``). A method that cannot run on a sequence
    (no right camera for stereo, no checkpoint) raises :class:`~vo.VOInputError` - nothing is
    silently skipped. ``seed`` seeds the geometric methods' RANSAC per sequence.
    """
    checkpoints = checkpoints or {}
    runs = []
    for i, folder in enumerate(folders):
        stereo = "geometric_stereo" in methods
        # geometric methods read frames one at a time; the learned ones get the whole array
        inp = read_kitti_input(folder, stereo=stereo, require_poses=True, max_frames=max_frames,
                               lazy=True)
        name = Path(folder).name
        for m in methods:
            h = camera_height_m if camera_height_m is not None else inp.camera_height_m
            if m == "geometric_mono" and h is None:
                h = KITTI_CAMERA_HEIGHT_M
            t0 = time.perf_counter()
            res = estimate(inp.left, method=m, K=inp.K, t_s=inp.t_s, right=inp.right,
                           baseline_m=inp.baseline_m, camera_height_m=h,
                           checkpoint=checkpoints.get(m), progress=progress,
                           rng=np.random.default_rng([seed, i]))
            dt = time.perf_counter() - t0
            est = res.poses()
            sc = score_trajectory(inp.T_world_cam, est, lengths=lengths)
            gt_rel = np.linalg.inv(inp.T_world_cam[:-1]) @ inp.T_world_cam[1:]
            v = res.valid
            ne = nees(res.T_rel[v], res.cov[v], gt_rel[v]) if v.any() else np.zeros(0)
            runs.append(MethodRun(name, m, sc, dt, (len(inp.left) - 1) / dt,
                                  float(res.valid.mean()), est,
                                  float(ne.mean()) if ne.size else math.nan,
                                  float(np.median(ne)) if ne.size else math.nan))
            log(f"{name} {m}: t_rel {sc.t_rel_pct:.2f} %, r_rel {sc.r_rel_deg_per_100m:.3f} "
                f"deg/100m, ATE sim3 {sc.ate_sim3_m:.2f} m ({dt:.1f} s)")
    return runs


def summary(runs: list[MethodRun]) -> dict:
    """Return ``{"sequences": {seq: {method: scores}}, "combined": {method: combine(...)}, ...}``
    plus the per-length and per-speed curves, JSON-ready (NaN kept as float nan)."""
    seqs: dict[str, dict] = {}
    by_method: dict[str, list[MethodRun]] = {}
    for r in runs:
        d = r.score.as_dict() if r.score is not None else {}
        d.update(runtime_s=r.runtime_s, frames_per_s=r.frames_per_s, availability=r.availability,
                 nees_mean=r.nees_mean, nees_median=r.nees_median)
        seqs.setdefault(r.sequence, {})[r.method] = d
        by_method.setdefault(r.method, []).append(r)
    comb = {m: combine([r.score for r in rs if r.score is not None]) for m, rs in by_method.items()}
    curves = {}
    for m, rs in by_method.items():
        errs = [r.score.kitti for r in rs if r.score is not None]
        curves[m] = {"by_length": {k: v.tolist() for k, v in errors_by_length(errs).items()},
                     "by_speed": {k: v.tolist() for k, v in errors_by_speed(errs).items()}}
    return {"sequences": seqs, "combined": comb, "curves": curves}


def _fmt(a: float, b: float) -> str:
    f = lambda x: "-" if x is None or not math.isfinite(x) else f"{x:.2f}"  # noqa: E731
    return f"{f(a)} / {f(b)}"


def table_markdown(summ: dict, methods: list[str]) -> str:
    """Return the Table-2-style Markdown table: one row per sequence, then both combined rows.

    Cells are ``t_rel [%] / r_rel [deg/100 m]``; a second table gives ATE [m] after SE(3) /
    Sim(3); a third per method the speed, valid share and the covariance's NEES (means over
    sequences; 6 is consistent).
    """
    heads = [METHOD_TITLES.get(m, m) for m in methods]
    lines = ["| sequence | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(methods)]
    for s, per in summ["sequences"].items():
        lines.append(f"| {s} | " + " | ".join(
            _fmt(per.get(m, {}).get("t_rel_pct", math.nan),
                 per.get(m, {}).get("r_rel_deg_per_100m", math.nan)) for m in methods) + " |")
    for key, title in (("mean_of_sequences", "mean of sequences"),
                       ("pooled", "pooled segments")):
        lines.append(f"| **{title}** | " + " | ".join(
            _fmt(summ["combined"][m][key]["t_rel_pct"],
                 summ["combined"][m][key]["r_rel_deg_per_100m"])
            if m in summ["combined"] else "-" for m in methods) + " |")
    lines += ["", "| sequence | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(methods)]
    for s, per in summ["sequences"].items():
        lines.append(f"| {s} | " + " | ".join(
            _fmt(per.get(m, {}).get("ate_se3_m", math.nan),
                 per.get(m, {}).get("ate_sim3_m", math.nan)) for m in methods) + " |")
    lines.append("| **mean of sequences** | " + " | ".join(
        _fmt(summ["combined"][m]["mean_of_sequences"]["ate_se3_m"],
             summ["combined"][m]["mean_of_sequences"]["ate_sim3_m"])
        if m in summ["combined"] else "-" for m in methods) + " |")
    lines += ["", "| method | frames/s | valid steps [%] | NEES mean | NEES median |",
              "|---|---:|---:|---:|---:|"]
    for m in methods:
        vals = [per[m] for per in summ["sequences"].values() if m in per]
        if not vals:
            continue
        def g(k, vals=vals):
            a = np.array([v.get(k, math.nan) for v in vals], float)
            return float(a[np.isfinite(a)].mean()) if np.isfinite(a).any() else math.nan

        lines.append(f"| {METHOD_TITLES.get(m, m)} | {g('frames_per_s'):.1f} | "
                     f"{100 * g('availability'):.1f} | {g('nees_mean'):.1f} | "
                     f"{g('nees_median'):.1f} |")
    return "\n".join(lines) + "\n"


def plot_errors(summ: dict, out_dir: str | os.PathLike) -> list[Path]:
    """Write ``errors_vs_length.png`` and ``errors_vs_speed.png`` (t_rel and r_rel panels, one
    line per method; the devkit's curves, pooled over sequences) into ``out_dir``; return the paths."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, xkey, xlabel, fname in (("by_length", "length_m", "path length [m]",
                                      "errors_vs_length.png"),
                                     ("by_speed", "speed_mps", "speed [m/s]",
                                      "errors_vs_speed.png")):
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
        for m, c in summ["curves"].items():
            d = c[key]
            x = np.asarray(d[xkey], float)
            n = np.asarray(d["n"])
            keep = n > 2 if key == "by_length" else n > 0    # the devkit plots lengths with > 2.5
            for a, yk in zip(ax, ("t_rel_pct", "r_rel_deg_per_100m")):
                a.plot(x[keep], np.asarray(d[yk], float)[keep], "o-",
                       label=METHOD_TITLES.get(m, m))
        for a in ax:     # methods far apart (a failing one): a log axis keeps all readable
            ys = [y for ln in a.get_lines() for y in ln.get_ydata() if np.isfinite(y) and y > 0]
            if ys and max(ys) / min(ys) > 30:
                a.set_yscale("log")
        ax[0].set_ylabel("translation error [%]")
        ax[1].set_ylabel("rotation error [deg/100 m]")
        for a in ax:
            a.set_xlabel(xlabel)
            a.grid(alpha=0.3)
        ax[0].legend(fontsize=8)
        fig.tight_layout()
        p = out / fname
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


__all__ = ["ate_rmse", "TrajectoryScore", "score_trajectory", "combine", "errors_by_length",
           "errors_by_speed", "MethodRun", "evaluate_sequences", "summary", "table_markdown",
           "plot_errors", "METHOD_TITLES"]
