"""Trajectory metrics: alignment, absolute position errors and KITTI relative errors.

Pure numerics on :class:`~isac_sim.geometry.Trajectory` objects, except :func:`eval_traj`, the
library function behind ``isac-sim eval-traj``, which reads the two files first.

- ATE and percentiles are over the epochs where the estimate is valid, ground truth being
  interpolated at the estimate's time stamps (:func:`associate`).
- ``t_rel`` / ``r_rel`` follow the KITTI odometry devkit (``evaluate_odometry.cpp``) exactly,
  see :func:`kitti_errors`.
- Alignment (Umeyama 1991) is optional and matches evo's ``--align`` / ``--correct_scale``.
"""

from __future__ import annotations

import math
import os
from typing import Any, Literal

import numpy as np

from .geometry import InputError, Trajectory, detect_format, read_trajectory
# the KITTI devkit metric and Umeyama alignment live in vo (standalone); re-exported here
from vo.kitti_metrics import (KITTI_LENGTHS_M, KittiErrors, kitti_errors,  # noqa: F401
                              trajectory_distances, umeyama_alignment)

AlignMode = Literal["none", "se3", "sim3", "scale"]
ALIGN_MODES = ("none", "se3", "sim3", "scale")

#: The percentile levels 3GPP reports positioning accuracy at [%] (TR 38.855 §6.2, TR 38.857).
HV_PERCENTILES = (50, 67, 80, 90, 95)
#: Horizontal and vertical error percentiles of :func:`compare` [m], 3GPP style:
#: ``p50_h_m`` ... ``p95_h_m``, ``p50_v_m`` ... ``p95_v_m``.
HV_KEYS = tuple(f"p{q}_{a}_m" for a in ("h", "v") for q in HV_PERCENTILES)

#: Keys of :func:`compare`'s result, in the order tables show them (the 3GPP horizontal /
#: vertical percentiles :data:`HV_KEYS` last; :func:`format_metrics_table` shows them apart).
METRIC_KEYS = ("ate_rmse_m", "mean_m", "p50_m", "p90_m", "p95_m", "max_m", "t_rel_pct",
               "r_rel_deg_per_100m", "n_segments", "availability", "num_epochs",
               "path_length_m") + HV_KEYS

# Estimate epochs may lie this far [s] outside ground truth's time span (float round-off of
# k / rate_hz time stamps), no further: interpolate() would clamp them to the end poses.
_TIME_TOL_S = 1e-6


# --------------------------------------------------------------------------------------------
# alignment


def _check_times(gt: Trajectory, t_s: np.ndarray) -> None:
    tg = gt.t_s[gt.valid]
    if len(tg) == 0:
        raise InputError("ground truth", "holds no valid pose", "pass a ground-truth trajectory")
    out = (t_s < tg[0] - _TIME_TOL_S) | (t_s > tg[-1] + _TIME_TOL_S)
    if out.any():
        raise InputError("estimate time stamps",
                         f"{int(out.sum())} of {len(t_s)} epochs (first at {float(t_s[out][0]):g} s)"
                         f" lie outside ground truth's [{float(tg[0]):g}, {float(tg[-1]):g}] s",
                         "put both on one clock (a KITTI file is timed k / rate_hz from the "
                         "start: check the rate)")


def associate(gt: Trajectory, est: Trajectory) -> tuple[Trajectory, Trajectory]:
    """Return ``(gt_at_est, est_valid)``: the valid estimate epochs, and ground truth at their times.

    Ground truth is interpolated (linear position, slerp rotation) at the estimate's time stamps,
    so the estimate may run at any rate at or below ground truth's. Both results have
    ``M = est.valid.sum()`` rows. Raises :class:`InputError` if an estimate epoch lies outside
    ground truth's time span.
    """
    est_valid = Trajectory(est.t_s[est.valid], est.T_world_body[est.valid])
    _check_times(gt, est_valid.t_s)
    if len(est_valid) == 0:
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4))), est_valid
    return gt.interpolate(est_valid.t_s), est_valid


def align_trajectory(gt: Trajectory, est: Trajectory, *, mode: AlignMode) -> Trajectory:
    """Return ``est`` aligned to ``gt``; same time stamps and rows, missing epochs stay missing.

    The transform is fitted (Umeyama) on the positions of the valid epochs against ground truth
    at their times (:func:`associate`) and applied to every pose, as evo does:

    - ``"none"``: ``est`` unchanged;
    - ``"se3"``: ``R_i <- R_a R_i``, ``p_i <- R_a p_i + t_a`` (evo ``--align``);
    - ``"sim3"``: ``p_i <- s R_a p_i + t_a`` as well (evo ``--align --correct_scale``);
    - ``"scale"``: ``p_i <- s p_i`` only, ``s`` from the Sim(3) fit, scaling about the world
      origin (evo ``--correct_scale`` without ``--align``).

    Raises :class:`InputError` for an unknown mode, or when the valid positions cannot fix the
    transform (fewer than 3, or all on one line, e.g. a straight drive).
    """
    if mode not in ALIGN_MODES:
        raise InputError("align", f"unknown alignment {mode!r}",
                         f"use one of {', '.join(ALIGN_MODES)}")
    if mode == "none":
        return est
    gt_at, est_v = associate(gt, est)
    try:
        R, t, s = umeyama_alignment(est_v.pos_m, gt_at.pos_m, with_scale=mode != "se3")
    except ValueError as e:
        raise InputError("align", f"{mode} alignment is not possible: {e}",
                         "use --align none, or an estimate with more non-collinear epochs"
                         ) from None
    T = est.T_world_body.copy()
    if mode == "scale":
        T[:, :3, 3] *= s
    else:
        T[:, :3, :3] = R @ T[:, :3, :3]
        T[:, :3, 3] = s * T[:, :3, 3] @ R.T + t
    return Trajectory(est.t_s, T)


# --------------------------------------------------------------------------------------------
# absolute errors


def position_errors(gt: Trajectory, est: Trajectory, *, keep_missing: bool = False) -> np.ndarray:
    """Return the Euclidean position errors [m] of ``est``: ``(M,)`` at its ``M`` valid epochs.

    Ground truth is interpolated at the estimate's time stamps (:func:`associate`). No alignment.
    With ``keep_missing`` the result is ``(N,)``, one per row of ``est`` and NaN where it has no
    estimate, ready to plot against ``est.t_s``.
    """
    gt_at, est_v = associate(gt, est)
    e = np.linalg.norm(est_v.pos_m - gt_at.pos_m, axis=1)
    return _per_row(est, e) if keep_missing else e


def position_errors_hv(gt: Trajectory, est: Trajectory, *, keep_missing: bool = False
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Return the horizontal (east-north) and vertical (|up|) position errors [m] of ``est``,
    as :func:`position_errors` (world frame ENU: z is up)."""
    gt_at, est_v = associate(gt, est)
    d = est_v.pos_m - gt_at.pos_m
    h, v = np.linalg.norm(d[:, :2], axis=1), np.abs(d[:, 2])
    return (_per_row(est, h), _per_row(est, v)) if keep_missing else (h, v)


def _per_row(est: Trajectory, values: np.ndarray) -> np.ndarray:
    """Return ``values`` at ``est``'s valid rows spread over all its rows, NaN elsewhere."""
    out = np.full(len(est), np.nan)
    out[est.valid] = values
    return out


# --------------------------------------------------------------------------------------------
# all metrics of one estimate


def json_safe(obj: Any) -> Any:
    """Return ``obj`` with numpy scalars and arrays made Python, and nan/inf made ``None``.

    Recurses into dicts (keys made ``str``), lists and tuples (made lists); other objects are
    returned as they are.
    """
    if isinstance(obj, dict):
        return {str(json_safe(k)): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def compare(gt: Trajectory, est: Trajectory, *, align: AlignMode = "none",
            lengths: tuple[float, ...] | None = None) -> dict[str, float | int | None]:
    """Return the metrics of ``est`` against ``gt`` as a JSON-safe dict (keys :data:`METRIC_KEYS`).

    ``est`` has one row per epoch of its sensor, NaN rows where it gave no estimate; ground
    truth is interpolated at its time stamps. After the chosen alignment
    (:func:`align_trajectory`):

    - ``ate_rmse_m``, ``mean_m``, ``p50_m``, ``p90_m``, ``p95_m``, ``max_m`` [m]: RMSE, mean,
      percentiles (numpy ``linear``) and maximum of the position errors at the valid epochs;
    - ``t_rel_pct`` [%], ``r_rel_deg_per_100m`` [deg / 100 m]: :func:`kitti_errors` on the
      estimate's frames (ground truth at its epochs), ``lengths`` defaulting to KITTI's;
    - ``n_segments``: how many KITTI segments those two averages are over (0: none fits);
    - ``availability``: share of the estimate's epochs that carry an estimate (valid / rows);
    - ``num_epochs``: the estimate's epochs (rows), valid or not;
    - ``path_length_m`` [m]: ground-truth path length over the estimate's epochs, the distance
      the KITTI segments measure;
    - ``p50_h_m`` ... ``p95_h_m`` and ``p50_v_m`` ... ``p95_v_m`` [m]: percentiles at the 3GPP
      levels (:data:`HV_PERCENTILES`) of the horizontal (east-north) and vertical (|up|)
      errors, which 3GPP requirements state separately (TR 38.855, TR 38.857).

    Undefined values (no valid epoch; no KITTI segment, e.g. a run under 100 m) are ``None``.
    """
    _check_times(gt, est.t_s)
    est_a = align_trajectory(gt, est, mode=align)
    gt_all = gt.interpolate(est.t_s)
    v = est_a.valid
    e = np.linalg.norm(est_a.pos_m[v] - gt_all.pos_m[v], axis=1)
    if e.size:
        p50, p90, p95 = np.percentile(e, [50.0, 90.0, 95.0], method="linear")
        stats = dict(ate_rmse_m=np.sqrt(np.mean(e * e)), mean_m=e.mean(), p50_m=p50, p90_m=p90,
                     p95_m=p95, max_m=e.max())
    else:
        stats = dict.fromkeys(METRIC_KEYS[:6], math.nan)
    d = est_a.pos_m[v] - gt_all.pos_m[v]
    for axis, err in (("h", np.linalg.norm(d[:, :2], axis=1)), ("v", np.abs(d[:, 2]))):
        qs = np.percentile(err, HV_PERCENTILES, method="linear") if err.size \
            else [math.nan] * len(HV_PERCENTILES)
        stats.update({f"p{q}_{axis}_m": x for q, x in zip(HV_PERCENTILES, qs)})
    k = kitti_errors(gt_all.T_world_body, est_a.T_world_body,
                     lengths=KITTI_LENGTHS_M if lengths is None else lengths)
    out = dict(stats, t_rel_pct=k.t_rel_pct, r_rel_deg_per_100m=k.r_rel_deg_per_100m,
               n_segments=int(len(k.t_err)),
               availability=float(v.mean()) if len(v) else math.nan,
               num_epochs=int(len(est)),
               path_length_m=float(trajectory_distances(gt_all.T_world_body)[-1])
               if len(est) else 0.0)
    return json_safe({key: out[key] for key in METRIC_KEYS})


def eval_traj(gt_path: str | os.PathLike, est_path: str | os.PathLike, *,
              align: AlignMode = "none", gt_format: Literal["auto", "kitti", "tum"] = "auto",
              est_format: Literal["auto", "kitti", "tum"] = "auto",
              rate_hz: float = 10.0) -> dict[str, float | int | None]:
    """Return :func:`compare`'s metrics of the trajectory file ``est_path`` against ``gt_path``.

    Formats are KITTI or TUM, ``"auto"`` detecting by column count. A KITTI file is timed
    ``k / rate_hz`` [s]; when ground truth is TUM and the estimate KITTI, the estimate's frame 0
    is put at ground truth's first time stamp (KITTI frames are matched to ground-truth frames).
    A TUM estimate holds only the epochs it has, so its availability reads 1. Raises
    :class:`InputError` naming the file for unreadable input or a clock mismatch.
    """
    gfmt = detect_format(gt_path) if gt_format == "auto" else gt_format
    gt = read_trajectory(gt_path, format=gfmt, rate_hz=rate_hz)
    efmt = detect_format(est_path) if est_format == "auto" else est_format
    t0 = float(gt.t_s[0]) if (gfmt == "tum" and efmt == "kitti") else 0.0
    est = read_trajectory(est_path, format=efmt, rate_hz=rate_hz, t0_s=t0)
    try:
        return compare(gt, est, align=align)
    except InputError as e:
        if e.field == "align":
            raise
        raise InputError(f"{est_path} ({e.field})", e.problem, e.fix) from None


# --------------------------------------------------------------------------------------------
# table


# key -> (column title, format of the shown value, factor applied before formatting)
_COLUMNS = {
    "ate_rmse_m": ("ATE RMSE [m]", "{:.3f}", 1.0),
    "mean_m": ("mean [m]", "{:.3f}", 1.0),
    "p50_m": ("p50 [m]", "{:.3f}", 1.0),
    "p90_m": ("p90 [m]", "{:.3f}", 1.0),
    "p95_m": ("p95 [m]", "{:.3f}", 1.0),
    "max_m": ("max [m]", "{:.3f}", 1.0),
    "crlb_rmse_m": ("CRLB RMSE [m]", "{:.3f}", 1.0),
    "t_rel_pct": ("t_rel [%]", "{:.2f}", 1.0),
    "r_rel_deg_per_100m": ("r_rel [deg/100 m]", "{:.3f}", 1.0),
    "n_segments": ("KITTI segments", "{:.0f}", 1.0),
    "availability": ("availability [%]", "{:.1f}", 100.0),
    "num_epochs": ("epochs", "{:.0f}", 1.0),
    "path_length_m": ("path [m]", "{:.1f}", 1.0),
}


def format_metrics_table(metrics: dict[str, dict[str, Any]]) -> str:
    """Return a Markdown table: one row per estimator, one column per metric, units in titles.

    ``metrics`` maps estimator name to a :func:`compare` dict (e.g. ``metrics.json``). Known
    metrics come in :data:`METRIC_KEYS` order (``crlb_rmse_m`` after ``max_m``); other numeric
    keys follow with 4 significant digits. A metric an estimator lacks or that is ``None`` /
    NaN shows as ``-``. Columns no estimator has are left out. The 3GPP horizontal / vertical
    percentiles (:data:`HV_KEYS`) are left to :func:`format_hv_table`.
    """
    present = {k for m in metrics.values() for k in m} - set(HV_KEYS)
    keys = [k for k in _COLUMNS if k in present]
    keys += sorted(k for k in present - set(_COLUMNS)
                   if any(isinstance(m.get(k), (int, float, np.number))
                          and not isinstance(m.get(k), bool) for m in metrics.values()))
    cols = {k: _COLUMNS.get(k, (k, "{:.4g}", 1.0)) for k in keys}

    def cell(value: Any, fmt: str, factor: float) -> str:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            return "-"
        value = float(value)
        return fmt.format(value * factor) if math.isfinite(value) else "-"

    lines = ["| estimator | " + " | ".join(cols[k][0] for k in keys) + " |",
             "|---|" + "---:|" * len(keys)]
    for name, m in metrics.items():
        lines.append(f"| {name} | " + " | ".join(cell(m.get(k), *cols[k][1:]) for k in keys)
                     + " |")
    return "\n".join(lines) + "\n"


def format_hv_table(metrics: dict[str, dict[str, Any]]) -> str:
    """Return a Markdown table of the 3GPP-style horizontal and vertical error percentiles
    (:data:`HV_KEYS`) [m], one row per estimator of ``metrics`` that has them."""
    cols = [f"H p{q} [m]" for q in HV_PERCENTILES] + [f"V p{q} [m]" for q in HV_PERCENTILES]
    lines = ["| estimator | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for name, m in metrics.items():
        if not isinstance(m, dict) or not any(k in m for k in HV_KEYS):
            continue
        vals = [m.get(k) for k in HV_KEYS]
        lines.append(f"| {name} | " + " | ".join(
            f"{float(v):.3f}" if isinstance(v, (int, float)) and math.isfinite(float(v)) else "-"
            for v in vals) + " |")
    return "\n".join(lines) + "\n"
