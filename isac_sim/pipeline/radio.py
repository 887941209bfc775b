"""The radio stage: ray tracing (cached), the measurement model, radio-only positioning and the PEB.

``radio_stage(ctx)`` traces every (radio epoch, base station) link once, turns the paths into
measurements with the scenario's model (:func:`~isac_sim.radio.measure.make_measurement_model`),
solves the radio-only fixes and evaluates the position error bound per epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import Trajectory, pose_from_xyz_yaw
from ..radio.crlb import angle_cov, peb_m
from ..radio.locate import locate
from ..radio.measure import make_measurement_model
from ..radio.measurements import PositionFixes, RadioMeasurements
from ..radio.trace import PathTable, resolve_materials, trace
from ..world import World, check_base_stations
from .context import RunContext

#: Observables the radio-only positioning and the PEB use (AoD is the filter's only).
POSITIONING_OBSERVABLES = ("toa", "tdoa", "aoa")


@dataclass(frozen=True)
class RadioResult:
    """What the radio stage returns, all at the radio epochs ``meas.t_s (E,)``.

    ``table``: the traced paths; ``trace_stats``: ``{key, cache_hit, solver_calls, trace_s}``;
    ``meas``: the measurements; ``fixes``: the radio-only fixes; ``peb_m (E,)`` [m]: the position
    error bound of each epoch's links (NaN without enough links); ``estimate``: the fixes as
    poses (:func:`radio_trajectory`); ``use``: the observables positioning and PEB used.
    """

    table: PathTable
    trace_stats: dict
    meas: RadioMeasurements
    fixes: PositionFixes
    peb_m: np.ndarray
    estimate: Trajectory
    use: tuple[str, ...]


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


def radio_materials(world: World, radio) -> dict:
    """Return the world's radio materials at the carrier (``{name: {relative_permittivity,
    conductivity_s_per_m, source}}``) after checking the base stations against the world.

    Raises :class:`~isac_sim.geometry.InputError` for a base station inside a building or far
    outside the scene, or a carrier outside a material's data.
    """
    check_base_stations(world, radio.base_stations)
    return resolve_materials(world.radio_materials(), radio.frequency_hz, radio.materials)


def radio_stage(ctx: RunContext) -> RadioResult:
    """Return the radio stage of the run ``ctx`` (timings ``trace_s`` and ``radio_s``)."""
    scn = ctx.scenario
    radio, pos_cfg = scn.radio, scn.positioning
    materials = radio_materials(ctx.world, radio)
    model = make_measurement_model(radio)   # an unknown model name fails before the trace
    with ctx.timed("trace_s"):
        table, tstats = trace(ctx.world, radio, ctx.ue, cache_dir=ctx.cache_dir,
                              materials=materials, progress=ctx.progress, log=ctx.log)
    how = "cache hit" if tstats["cache_hit"] else f"{tstats['solver_calls']} solver calls"
    ctx.log(f"ray tracing: {len(table.paths)} paths ({how}, {ctx.timings['trace_s']:.1f} s)")

    with ctx.timed("radio_s"):
        meas = model(table, ctx.rng("radio"))
        use = tuple(u for u in radio.measurement.use if u in POSITIONING_OBSERVABLES)
        fixes = locate(meas, use=use, solve_height=pos_cfg.solve_height, known_z=ctx.known_z,
                       robust=pos_cfg.robust, gate_chi2=pos_cfg.gate_chi2,
                       max_iterations=pos_cfg.max_iterations)
        aoa_cov = angle_cov(meas.std_aoa_theta_rad, meas.std_aoa_phi_rad, meas.corr_aoa)
        peb = peb_m(ctx.ue.pos_m, meas.bs_pos_m, meas.bs_rot, meas.std_toa_s, aoa_cov,
                    meas.valid, use=use, solve_height=pos_cfg.solve_height,
                    clock_bias="tdoa" in use)
    est = radio_trajectory(fixes.t_s, fixes.pos_m, fixes.valid)
    return RadioResult(table=table, trace_stats=tstats, meas=meas, fixes=fixes, peb_m=peb,
                       estimate=est, use=use)
