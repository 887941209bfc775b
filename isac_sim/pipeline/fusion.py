"""The fusion stage: the EKF (and RTS smoother) over VO increments and radio measurements.

``fusion_stage(ctx, radio, vo)`` builds the filter's inputs (:mod:`.fusion_inputs`), its start
state, runs :func:`fusion.run_filter` and returns fused / smoothed
:class:`~isac_sim.geometry.Trajectory` objects at the radio epochs and the gate log: one row per
gate decision, joined to its measurement by id, with the ray tracer's true LOS label and bias
(for scoring only: no gate reads them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from fusion import (FilterConfig, FilterResult, GateConfig, ProcessNoise, StateLayout, rts_smooth,
                    run_filter, wrap_angle)

from ..geometry import InputError, Trajectory, pose_from_xyz_yaw
from ..radio.measurements import PositionFixes, RadioMeasurements
from ..scenario import SCALE_RW_BY_VO, SCALE_STD_BY_VO
from .context import RunContext, scenario_input_error
from .fusion_inputs import (FIX_ID, aoa_bias_stds, loose_measurements, radio_anchors,
                            tight_measurements, toa_bias_stds)
from .radio import RadioResult
from .vo import VOStageResult

GATE_LOG_COLUMNS = ["t_s", "epoch", "bs", "kind", "nis", "dof", "threshold", "accepted",
                    "weight", "forced", "los", "bias_m"]


@dataclass(frozen=True)
class FusionResult:
    """What the fusion stage returns. Trajectories are at the radio epochs.

    ``result`` / ``smoothed_result``: the :class:`fusion.FilterResult` of the causal filter and
    of the RTS smoother (None without one); ``gate_log``: one row per radio gate decision
    (:data:`GATE_LOG_COLUMNS`); ``info``: start time, state names, counts, final scale.
    """

    fused: Trajectory
    smoothed: Trajectory | None
    result: FilterResult
    smoothed_result: FilterResult | None
    gate_log: pd.DataFrame
    info: dict = field(default_factory=dict)


def initial_state(cfg, gt: Trajectory, fixes: PositionFixes, known_z: float | None,
                  layout: StateLayout, rng: np.random.Generator, vo_method: str | None = None,
                  aoa_bias_std: np.ndarray | None = None,
                  toa_bias_std: np.ndarray | None = None, carrier_hz: float | None = None
                  ) -> tuple[float, np.ndarray, np.ndarray]:
    """Return the filter's start ``(t0_s, x0 (n,), P0 (n, n))`` for ``fusion.init``.

    ``source: truth``: the true pose and velocity at the first ground-truth epoch, the start
    VO-only is anchored at too (the same knowledge, so the two compare fairly), with P0 from
    the stated stds; ``init.perturb`` adds an error drawn from P0 (an uncertain start);
    The scale std is ``init.scale_std`` or, unset, that of the VO source ``vo_method``
    (:data:`~isac_sim.scenario.SCALE_STD_BY_VO`); ``source: radio``: the first radio fix, heading
    and speed from the first fix at least ``min_baseline_m`` away. AoA-bias states (if the
    layout has them) start at zero with the stds ``aoa_bias_std (B, 2)`` [rad], range biases
    with ``toa_bias_std (B,)`` [m], the carrier offset (with Doppler) with ``init.cfo_std_ppm`` of
    ``carrier_hz``.
    """
    ini = cfg.init
    n = layout.dim
    sd = np.zeros(n)
    sd[0:3] = ini.pos_std_m
    sd[3] = np.deg2rad(ini.yaw_std_deg)
    sd[4:7] = ini.speed_std_mps
    sd[6] = min(ini.speed_std_mps, 0.5)
    sd[7] = 0.2
    sd[8] = ini.scale_std if ini.scale_std is not None else \
        SCALE_STD_BY_VO[vo_method if vo_method in SCALE_STD_BY_VO else None]
    if layout.clock:
        sd[9] = 1.0e3
    if layout.aoa_bias:                 # AoA biases start at zero with their stationary stds
        i0 = layout.aoa_bias_index(0)
        sd[i0:i0 + 2 * layout.aoa_bias] = np.maximum(np.asarray(aoa_bias_std).ravel(), 1e-9)
    if layout.toa_bias:                 # range biases [m] likewise
        i0 = layout.toa_bias_index(0)
        sd[i0:i0 + layout.toa_bias] = np.maximum(np.asarray(toa_bias_std).ravel(), 1e-9)
    if layout.cfo:                      # the carrier offset starts at zero, its prior in Hz
        sd[layout.cfo_index] = ini.cfo_std_ppm * 1e-6 * float(carrier_hz)
    x0 = np.zeros(n)
    if ini.source == "truth":
        t0 = float(gt.t_s[0])
        g = gt.interpolate(np.array([t0, t0 + 0.1]))
        x0[0:3] = g.pos_m[0]
        x0[3] = g.yaw_rad[0]
        x0[4:7] = (g.pos_m[1] - g.pos_m[0]) / 0.1
        if ini.perturb:                         # an uncertain start: drawn from the stated P0
            x0[:7] += rng.normal(0.0, sd[:7])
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


def _at_epochs(r: FilterResult, t_s: np.ndarray, t0: float, dim: int) -> Trajectory:
    """The filter's states at the radio epochs ``t_s`` (NaN before its start ``t0``)."""
    x = np.full((len(t_s), dim), np.nan)
    keep = t_s >= t0 - 1e-9
    x[keep] = r.x[r.at(t_s[keep])]
    return states_to_trajectory(t_s, x)


def gate_log(res: FilterResult, ids: np.ndarray, meas: RadioMeasurements,
             fixes: PositionFixes) -> pd.DataFrame:
    """Return one row per radio gate decision of ``res``, with the true LOS label and bias of
    the link its measurement came from (``ids[measurement_id] = (epoch, bs)``). A position fix
    counts as LOS only when every link it used was LOS; height aiding has no label."""
    rows = []
    for g in res.gates:
        if g.kind == "vo":
            continue
        e, b = ids[g.measurement_id]
        los = bool(meas.los[e, b]) if b >= 0 else None
        if b == FIX_ID:
            used = meas.valid[e] & ~fixes.rejected[e]
            los = bool(np.all(meas.los[e][used]))
        rows.append(dict(t_s=g.t_s, epoch=int(e), bs=g.source, kind=g.kind, nis=g.nis, dof=g.dof,
                         threshold=g.threshold, accepted=g.accepted, weight=g.weight,
                         forced=g.forced, los=los,
                         bias_m=float(meas.bias_m[e, b]) if b >= 0 else np.nan))
    return pd.DataFrame(rows, columns=GATE_LOG_COLUMNS)


def process_noise(cfg, vo_method: str | None, aoa_bias_std: np.ndarray | None = None,
                  toa_bias_std: np.ndarray | None = None, *, carrier_hz: float | None = None
                  ) -> ProcessNoise:
    """Return the filter's process noise from ``fusion.process_noise``, the scale random walk
    by VO source where unset (:data:`~isac_sim.scenario.SCALE_RW_BY_VO`), and the AoA-bias
    states' stationary stds ``aoa_bias_std (B, 2)`` [rad] (None: no such states);
    ``carrier_hz``: the state has a carrier-offset entry, whose random walk is
    ``cfo_std_ppm_per_sqrt_s`` of this carrier (None: no such state)."""
    q = cfg.process_noise.model_dump()
    cfo_ppm = q.pop("cfo_std_ppm_per_sqrt_s")
    if carrier_hz is not None:
        q["cfo_std_hz_per_sqrt_s"] = cfo_ppm * 1e-6 * carrier_hz
    if q["scale_std_per_sqrt_s"] is None:
        q["scale_std_per_sqrt_s"] = SCALE_RW_BY_VO[vo_method if vo_method in SCALE_RW_BY_VO
                                                   else None]
    if aoa_bias_std is not None:
        q["aoa_bias_std_rad"] = tuple(float(v) for v in np.asarray(aoa_bias_std).ravel())
    if toa_bias_std is not None:       # range biases [m]: constants (no process noise)
        q["toa_bias_std_m"] = tuple(float(v) for v in np.asarray(toa_bias_std).ravel())
    return ProcessNoise(**q)


def fusion_stage(ctx: RunContext, radio: RadioResult, vo: VOStageResult | None
                 ) -> FusionResult | None:
    """Return the fused estimate of run ``ctx`` (None when ``fusion.enabled`` is false).

    VO increments drive the prediction (without VO, a constant-velocity model carries the state
    between radio epochs); ground truth is read only for ``init.source: truth``. Timings
    ``fusion_s`` (filter) and ``smoother_s``.
    """
    scn = ctx.scenario
    cfg = scn.fusion
    if not cfg.enabled:
        return None
    meas, fixes = radio.meas, radio.fixes
    with ctx.timed("fusion_s"):
        use = tuple(cfg.use)
        # AoA-bias states where the measurement model reports a persistent AoA error (an
        # array's calibration, one draw per run): a white-noise filter would average it away
        bias_std = aoa_bias_stds(meas) if cfg.mode == "tight" and "aoa" in use else None
        # and range-bias states where it reports a persistent ToA part (per-BS timing)
        range_std = (toa_bias_stds(meas) if cfg.mode == "tight"
                     and ("toa" in use or "tdoa" in use) else None)
        # the UE's carrier offset, common to every link's Doppler shift: a state whenever the
        # filter takes Doppler (it cannot know the oscillator is locked)
        cfo = cfg.mode == "tight" and "doppler" in use
        layout = StateLayout(clock=cfg.mode == "tight" and "tdoa" in use,
                             aoa_bias=0 if bias_std is None else len(bias_std),
                             toa_bias=0 if range_std is None else len(range_std), cfo=cfo)
        if cfg.mode == "tight":
            ms, ids = tight_measurements(
                meas, use, known_z=ctx.known_z, height_std_m=cfg.height_aiding_std_m,
                nlos_prior=radio.nlos_prior,
                aoa_bias_base=None if bias_std is None else layout.aoa_bias_index(0),
                toa_bias_base=None if range_std is None else layout.toa_bias_index(0),
                cfo_index=layout.cfo_index if cfo else None,
                doppler_lag_s=(0.5 * float(np.median(np.diff(vo.increments.t_s)))
                               if vo is not None and len(vo.increments.t_s) > 1 else 0.0))
        else:
            ms, ids = loose_measurements(fixes, known_z=ctx.known_z,
                                         height_std_m=cfg.height_aiding_std_m)
        t0, x0, P0 = initial_state(cfg, ctx.gt, fixes, ctx.known_z, layout, ctx.rng("fusion"),
                                   vo_method=scn.vo.method if scn.vo is not None else None,
                                   aoa_bias_std=bias_std, toa_bias_std=range_std,
                                   carrier_hz=scn.radio.frequency_hz)
        filt = FilterConfig(
            layout=layout,
            # the schema mirrors fusion.ProcessNoise field by field (fusion may not import it)
            noise=process_noise(cfg, scn.vo.method if scn.vo is not None else None,
                                bias_std, range_std,
                                carrier_hz=scn.radio.frequency_hz if cfo else None),
            gate=GateConfig(probability=cfg.gate_probability, huber=cfg.huber,
                            huber_k=cfg.huber_k, recover_after_s=cfg.recover_after_s),
            # TDoA assumes nothing about the UE clock: its offset is a new unknown at every
            # epoch (a drifting or re-synchronising clock alike)
            clock_model="white", order="nis")
        t_out = meas.t_s[meas.t_s >= t0 - 1e-9]
        try:
            res = run_filter(x0, P0, t0, vo=vo.increments if vo is not None else None,
                             measurements=ms, t_out=t_out, t_end_s=float(meas.t_s[-1]),
                             config=filt,
                             # integrity-checked fixes are the recovery's evidence; without
                             # integrity monitoring the filter's own snapshot fixes are
                             anchors=radio_anchors(fixes) if scn.positioning.integrity else None)
        except ValueError as e:
            raise scenario_input_error("fusion", e) from None
    with ctx.timed("smoother_s"):
        sm = rts_smooth(res) if cfg.smoother == "rts" else None
    info = dict(t0_s=t0, layout=layout.names, num_measurements=len(ms),
                vo_steps=int(res.vo_step.sum()), steps=len(res.t_s),
                scale_final=float(res.x[-1, 8]), scale_final_std=float(np.sqrt(res.P[-1, 8, 8])))
    return FusionResult(fused=_at_epochs(res, meas.t_s, t0, layout.dim),
                        smoothed=_at_epochs(sm, meas.t_s, t0, layout.dim) if sm is not None
                        else None,
                        result=res, smoothed_result=sm, gate_log=gate_log(res, ids, meas, fixes),
                        info=info)
