"""Scoring: every estimate of a run against ground truth, computed once.

``score(ctx, radio, vo, fused)`` returns :class:`Scores`: the ``metrics.json`` blocks (each
:func:`~isac_sim.metrics.compare`'s keys plus its stage's extras) and the per-epoch series the
report plots (position errors of each estimate, the fused position NEES). Ground truth, LOS
labels and true biases are read here and only here, and only to score.

Blocks: ``radio`` (+ ``crlb_rmse_m``, ``los_share``); ``vo`` (metric scale, as estimated,
anchored at the true pose of the first frame, + the step covariance's NEES); ``vo_sim3`` (after a
Sim(3) alignment, the usual monocular VO score); ``fused`` (+ NEES/NIS consistency, the gate's
NLOS-rejection scores, resets, final scale); ``smoothed`` (RTS); ``gating``: precision/recall of
NLOS rejection per observable against the ray tracer's LOS flags; ``conditions``: each
estimator's p50/p90 by radio condition of the epochs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from fusion import FilterResult, VOIncrements, consistency_summary, nees, nlos_rejection_scores

from ..geometry import InputError, Trajectory, se3_inv
from ..metrics import METRIC_KEYS, compare, json_safe, position_errors
from ..radio.measurements import PositionFixes, RadioMeasurements
from .context import RunContext
from .fusion import FusionResult
from .radio import RadioResult
from .vo import VOStageResult


@dataclass(frozen=True)
class Scores:
    """The scores of one run.

    ``metrics``: the ``metrics.json`` content (JSON-safe); ``estimates``: the trajectories by
    name (``radio``, ``vo``, ``fused``, ``smoothed``: those the run has); ``errors``: per
    estimate the position error [m] of each of its rows ``(N,)``, NaN where it has no estimate;
    ``epochs``: the radio condition of each radio epoch; ``links``: counts over the links;
    ``fused_nees_pos``: the fused position NEES (3 dof) at its valid epochs ``fused_nees_t_s``.
    """

    metrics: dict
    estimates: dict[str, Trajectory]
    errors: dict[str, np.ndarray]
    epochs: "EpochConditions"
    links: "LinkCounts"
    fused_nees_pos: np.ndarray | None = None
    fused_nees_t_s: np.ndarray | None = None


@dataclass(frozen=True)
class EpochConditions:
    """The radio condition of each radio epoch ``(E,)``: ``los`` at least one detected LOS
    link, ``nlos_only`` detected links but none LOS, ``no_link`` none detected, ``radio_fix``
    radio-only has a fix; ``los_share`` the LOS-labelled links over the detected links (NaN
    without one; the ray tracer labels only detected links, so it is their LOS share)."""

    los: np.ndarray
    nlos_only: np.ndarray
    no_link: np.ndarray
    radio_fix: np.ndarray
    los_share: np.ndarray

    @classmethod
    def of(cls, meas: RadioMeasurements, fixes: PositionFixes) -> "EpochConditions":
        v = meas.valid
        los = (v & meas.los).any(1)
        share = np.where(v.any(1), meas.los.sum(1) / np.maximum(v.sum(1), 1), np.nan)
        return cls(los=los, nlos_only=v.any(1) & ~los, no_link=~v.any(1),
                   radio_fix=np.asarray(fixes.valid, bool), los_share=share)


@dataclass(frozen=True)
class LinkCounts:
    """Counts over the (epoch, base station) links: ``total``, ``detected``, ``los`` (detected
    and LOS), ``nlos`` (detected, NLOS), ``nlos_rejected`` / ``los_rejected`` by the
    radio-only positioning's robust solver."""

    total: int
    detected: int
    los: int
    nlos: int
    nlos_rejected: int
    los_rejected: int

    @classmethod
    def of(cls, meas: RadioMeasurements, fixes: PositionFixes) -> "LinkCounts":
        v = meas.valid
        nlos = v & ~meas.los
        rej = fixes.rejected
        return cls(total=int(v.size), detected=int(v.sum()), los=int((v & meas.los).sum()),
                   nlos=int(nlos.sum()), nlos_rejected=int(rej[nlos].sum()),
                   los_rejected=int(rej[v & meas.los].sum()))


def gate_scores(log: pd.DataFrame) -> dict:
    """Return precision/recall of NLOS rejection over the gated radio links (``los`` known),
    over all and per observable kind."""
    lab = log[log["los"].notna()]
    out = {}
    for name, part in [("all", lab)] + [(k, lab[lab["kind"] == k]) for k in sorted(set(lab["kind"]))]:
        s = nlos_rejection_scores(~part["accepted"].to_numpy(bool), ~part["los"].to_numpy(bool))
        out[name] = dict(s, measurements=int(len(part)))
    return out


def _true_states(gt: Trajectory, res: FilterResult, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filter's rows at times ``t`` and copies of them with the true position and yaw."""
    i = res.at(t)
    g = gt.interpolate(t)
    xt = res.x[i].copy()
    xt[:, 0:3] = g.pos_m
    xt[:, 3] = g.yaw_rad
    return i, xt


#: The NEES the run reports: name and the state indices it covers (position; position + yaw).
NEES_STATES = (("nees_pos", [0, 1, 2]), ("nees_pos_yaw", [0, 1, 2, 3]))


def nees_series(gt: Trajectory, res: FilterResult, t: np.ndarray) -> dict[str, np.ndarray]:
    """Return the filter's NEES at times ``t`` [s] against ground truth, one ``(len(t),)``
    array per :data:`NEES_STATES` entry."""
    i, xt = _true_states(gt, res, t)
    return {name: nees(xt, res.x[i], res.P[i], idx=idx) for name, idx in NEES_STATES}


def consistency(gt: Trajectory, res: FilterResult, *, times=None,
                series: dict[str, np.ndarray] | None = None) -> dict:
    """Return NEES of position (3 dof) and position+yaw (4 dof), and NIS of the radio updates
    accepted inside the gate (height aiding left out: the road height is exact here), as
    :func:`fusion.consistency_summary` dicts (mean vs expected, share inside the per-sample
    95 % chi-square interval). ``series``: :func:`nees_series` at ``times`` when already
    computed."""
    if series is None:
        series = nees_series(gt, res, res.t_s if times is None else times)
    out = {}
    for name, idx in NEES_STATES:
        out[name] = consistency_summary(series[name], len(idx))
    g = [r for r in res.gates if r.accepted and r.nis <= r.threshold and r.kind != "vo"
         and r.source != "height"]
    out["nis"] = consistency_summary(np.array([r.nis for r in g]), np.array([r.dof for r in g]))
    return out


def _flat_consistency(c: dict) -> dict:
    out = {}
    for name, s in c.items():
        out[f"{name}_mean"] = s["mean"]
        out[f"{name}_expected"] = s["expected"]
        out[f"{name}_inside95"] = s["inside_share"]
    return out


def vo_step_nees(gt: Trajectory, inc: VOIncrements) -> dict:
    """Return the consistency of the VO's declared step covariance against ground truth: the
    6-dof NEES of each valid body-frame step (error ``[t - t_gt, rotvec(R_gt^T R)]``), as
    :func:`fusion.consistency_summary` (mean expected 6). A mean far above 6 means the VO
    claims more certainty than it has, and the fused NEES will show it."""
    T = gt.interpolate(inc.t_s).T_world_body
    Tg = se3_inv(T[:-1]) @ T[1:]
    v = np.flatnonzero(inc.valid)
    e = np.concatenate([inc.T_rel[v, :3, 3] - Tg[v, :3, 3],
                        Rotation.from_matrix(np.swapaxes(Tg[v, :3, :3], 1, 2)
                                             @ inc.T_rel[v, :3, :3]).as_rotvec()], axis=1)
    n = np.einsum("ki,ki->k", e, np.linalg.solve(inc.cov[v], e[..., None])[..., 0])
    return consistency_summary(n, 6)


def condition_breakdown(meas: RadioMeasurements, epochs: EpochConditions,
                        estimates: dict[str, Trajectory], errors: dict[str, np.ndarray]) -> dict:
    """Return, per radio condition of the epochs, each estimator's p50/p90 error and the epochs'
    share: ``los`` (at least one LOS link), ``nlos_only`` (links, none LOS), ``no_link``; and
    ``radio_fix`` (the epochs where radio-only has a fix: the epochs its own p90 is over).

    Every estimate is taken at the radio epochs (nearest of its own epochs; VO runs at the
    camera's), so all are scored on the same epochs. Explains a p90: where the errors are.
    """
    cond = {"los": epochs.los, "nlos_only": epochs.nlos_only, "no_link": epochs.no_link,
            "radio_fix": epochs.radio_fix}
    at_epochs = {}
    for name, est in estimates.items():
        i = np.clip(np.searchsorted(est.t_s, meas.t_s - 1e-9), 0, len(est.t_s) - 1)
        at_epochs[name] = errors[name][i]
    out = {}
    for cname, mask in cond.items():
        row = {"share": float(mask.mean())}
        for name, e in at_epochs.items():
            e = e[mask & np.isfinite(e)]
            row[name] = (dict(p50_m=float(np.percentile(e, 50)), p90_m=float(np.percentile(e, 90)),
                              epochs=int(e.size)) if e.size else None)
        out[cname] = row
    return out


def _radio_block(gt: Trajectory, radio: RadioResult) -> dict:
    m = compare(gt, radio.estimate)
    peb, fixes, meas = radio.peb_m, radio.fixes, radio.meas
    ok = fixes.valid & np.isfinite(peb)
    m["crlb_rmse_m"] = float(np.sqrt(np.mean(peb[ok] ** 2))) if ok.any() else None
    m["los_share"] = float(meas.los[meas.valid].mean()) if meas.valid.any() else None
    return m


def _vo_blocks(gt: Trajectory, vo: VOStageResult) -> dict:
    method = vo.info["method"]
    sn = vo_step_nees(gt, vo.increments)
    blocks = {"vo": dict(compare(gt, vo.trajectory), alignment="none (metric scale)",
                         method=method, step_nees_mean=sn["mean"],
                         step_nees_inside95=sn["inside_share"],
                         failed_steps=int((~vo.increments.valid).sum()))}
    try:
        blocks["vo_sim3"] = dict(compare(gt, vo.trajectory, align="sim3"), alignment="sim3",
                                 method=method)
    except InputError as e:  # e.g. a straight drive: the alignment is undetermined
        blocks["vo_sim3"] = dict(dict.fromkeys(METRIC_KEYS), method=method,
                                 alignment=f"sim3 not possible: {e.problem}")
    return blocks


def _fusion_blocks(ctx: RunContext, fz: FusionResult, vo: VOStageResult | None,
                   fused_nees: dict[str, np.ndarray]) -> dict:
    """The ``fused``, ``gating`` and ``smoothed`` blocks; ``fused_nees``: :func:`nees_series`
    of the causal filter at the fused estimate's valid epochs."""
    gt = ctx.gt
    scores = gate_scores(fz.gate_log)
    valid_t = fz.fused.t_s[fz.fused.valid]
    allsc = scores.get("all", {})
    blocks = {"fused": dict(compare(gt, fz.fused),
                            **_flat_consistency(consistency(gt, fz.result, series=fused_nees)),
                            gate_precision=allsc.get("precision"),
                            gate_recall=allsc.get("recall"),
                            gate_false_rejection_rate=allsc.get("false_rejection_rate"),
                            resets=len(fz.result.resets), scale_final=fz.info["scale_final"],
                            mode=ctx.scenario.fusion.mode,
                            vo_source=vo.info["method"] if vo is not None else "none (CV)"),
              "gating": scores}
    if fz.smoothed is not None:
        blocks["smoothed"] = dict(compare(gt, fz.smoothed), **_flat_consistency(
            consistency(gt, fz.smoothed_result, times=valid_t)))
    return blocks


def score(ctx: RunContext, radio: RadioResult, vo: VOStageResult | None,
          fz: FusionResult | None) -> Scores:
    """Return the :class:`Scores` of a run's stage results against its ground truth."""
    gt = ctx.gt
    metrics = {"radio": _radio_block(gt, radio)}
    estimates = {"radio": radio.estimate}
    if vo is not None:
        metrics.update(_vo_blocks(gt, vo))
        estimates["vo"] = vo.trajectory
    nees_pos = nees_t = None
    if fz is not None:
        nees_t = fz.fused.t_s[fz.fused.valid]
        fused_nees = nees_series(gt, fz.result, nees_t)   # the metrics' NEES and the plot's
        metrics.update(_fusion_blocks(ctx, fz, vo, fused_nees))
        estimates["fused"] = fz.fused
        if fz.smoothed is not None:
            estimates["smoothed"] = fz.smoothed
        nees_pos = fused_nees["nees_pos"]
    errors = {name: position_errors(gt, est, keep_missing=True) for name, est in estimates.items()}
    epochs = EpochConditions.of(radio.meas, radio.fixes)
    if fz is not None:
        metrics["conditions"] = condition_breakdown(radio.meas, epochs, estimates, errors)
    return Scores(metrics=json_safe(metrics), estimates=estimates, errors=errors, epochs=epochs,
                  links=LinkCounts.of(radio.meas, radio.fixes), fused_nees_pos=nees_pos,
                  fused_nees_t_s=nees_t)
