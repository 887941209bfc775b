"""PEB map: the position error bound over a grid of UE positions on the streets.

``peb_map(scenario, out=DIR)`` places UE positions every ``spacing_m`` over the street surface
(kerb to kerb; for mesh scenes every grid point outside the buildings) at the trajectory's
antenna height, traces all of them against every base station in ONE batched trace (the
positions are the "epochs" of one :func:`~isac_sim.radio.trace.trace` call, cached like any
trace), and evaluates per position the signal-model CRLB of each link's first detectable path
(:func:`isac_sim.radio.signal.model.first_path_crlb`: pilot grid, arrays, link-budget SNR) and
the PEB that follows for the scenario's observables (``measurement.use``, known or solved
height, clock bias for TDoA) from the **line-of-sight links only**: an NLOS link with an
unknown bias adds no position information (Shen & Win 2010), so where a point sees no LOS
link, or too few for the unknowns, its PEB is infinite (NaN in the files, uncovered in the
map). The LOS labels are the ray tracer's: a genie bound, as any bound is. Written to DIR:

- ``peb_map.png``  heat map (log colour scale) over the city plan with the base stations;
- ``peb_map.csv`` / ``peb_map.parquet``  one row per grid point: ``x_m, y_m, z_m, peb_m``
  (with the configured hardware limits ``min_std_*`` and ``bs_sync_error_std_s`` added in
  quadrature, as the run's reported stds), ``peb_crlb_only_m`` (the bound alone),
  ``num_links`` (detected links), ``num_los`` (of them in LOS) and per-BS ``snr_db_<name>``;
- ``summary.json``  grid, coverage (share of points with a finite PEB and with PEB below
  0.1 / 1 / 10 m), PEB percentiles and the trace statistics.

This is the view a researcher uses to place base stations: change the deployment, rerun,
compare the maps. ``num_links - num_los`` shows where detected links are NLOS (they count as
no information here, and bias an estimator that takes them as LOS).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..geometry import InputError, Trajectory, pose_from_xyz_yaw
from ..radio.crlb import peb_m
from ..radio.link_budget import toa_std_with_floors, with_angle_floor
from ..radio.signal.model import first_path_crlb
from ..radio.trace import trace
from ..report import draw_base_stations, plot_backend, set_plan_axes
from .context import build_context
from .radio import POSITIONING_OBSERVABLES, radio_materials


def street_points(world, spacing_m: float, height_m: float) -> np.ndarray:
    """Return ``(N, 3)`` UE positions [m] every ``spacing_m`` over the streets of ``world``.

    Procedural worlds: grid points on the road surface (``world.streets.on_street``). Mesh
    scenes: grid points whose antenna position is outside every building. The height is
    ``height_m`` above the ground under each point.
    """
    lo, hi = np.asarray(world.bounds_xy, float)
    xs = np.arange(lo[0] + spacing_m / 2, hi[0], spacing_m)
    ys = np.arange(lo[1] + spacing_m / 2, hi[1], spacing_m)
    xx, yy = np.meshgrid(xs, ys, indexing="xy")
    xy = np.column_stack([xx.ravel(), yy.ravel()])
    if world.streets is not None:
        xy = xy[world.streets.on_street(xy)]
    z = world.ground_z(xy) + height_m
    pts = np.column_stack([xy, z])
    if world.streets is None:
        pts = pts[~world.inside_building(pts)]
    return pts


def peb_map(scn, *, out: str | Path, spacing_m: float = 4.0, height_m: float | None = None,
            progress: bool = True, log=print) -> dict:
    """Compute and write the PEB map of scenario ``scn`` into folder ``out``; return the summary.

    ``spacing_m`` grid spacing [m]; ``height_m`` UE antenna height above ground [m] (default
    the trajectory's ``height_m``, else 1.5 m).
    """
    if not spacing_m > 0:
        raise InputError("--spacing-m", f"{spacing_m} is not positive", "give a spacing > 0 m")
    radio = scn.radio
    out = Path(out)
    t0 = time.perf_counter()
    ctx = build_context(scn, progress=progress, log=log)
    world = ctx.world
    materials = radio_materials(world, radio)
    h = height_m if height_m is not None else getattr(scn.trajectory, "height_m", 1.5)
    pts = street_points(world, spacing_m, float(h))
    if len(pts) == 0:
        raise InputError("--spacing-m", f"no grid point of {spacing_m} m falls on a street",
                         "use a smaller spacing")
    if len(pts) > 200_000:
        raise InputError("--spacing-m", f"{len(pts)} grid points are too many for one trace",
                         "use a larger spacing")
    log(f"{scn.name}: PEB map over {len(pts)} street points every {spacing_m:g} m, "
        f"{len(radio.base_stations)} base stations")
    ue = Trajectory(np.arange(len(pts), dtype=float), pose_from_xyz_yaw(pts, np.zeros(len(pts))))
    table, tstats = trace(world, radio, ue, cache_dir=ctx.cache_dir, materials=materials,
                          progress=progress, log=log)
    t1 = time.perf_counter()
    cb = first_path_crlb(table, radio)
    use = tuple(u for u in radio.measurement.use if u in POSITIONING_OBSERVABLES)
    kw = dict(use=use, solve_height=scn.positioning.solve_height, clock_bias="tdoa" in use)
    # line-of-sight links only (the tracer's label: a genie bound; an NLOS link with an
    # unknown bias adds no position information, docs/radio.md)
    los = cb["valid"] & cb["los"]
    peb_crlb = peb_m(pts, table.bs_pos_m, table.bs_rot, cb["std_toa_s"], cb["aoa_cov"], los,
                     **kw)
    # with the hardware limits the run's reported stds carry (floors, BS sync error)
    m = radio.measurement
    std_toa = toa_std_with_floors(cb["std_toa_s"], m.min_std_toa_s, m.signal.bs_sync_error_std_s)
    cov = with_angle_floor(cb["aoa_cov"], m.min_std_angle_rad)
    peb = peb_m(pts, table.bs_pos_m, table.bs_rot, std_toa, cov, los, **kw)
    t_bound = time.perf_counter() - t1

    cols = dict(x_m=pts[:, 0], y_m=pts[:, 1], z_m=pts[:, 2], peb_m=peb, peb_crlb_only_m=peb_crlb,
                num_links=cb["valid"].sum(axis=1), num_los=(cb["los"] & cb["valid"]).sum(axis=1))
    for j, name in enumerate(table.bs_names):
        cols[f"snr_db_{name}"] = cb["snr_db"][:, j]
    frame = pd.DataFrame(cols)
    out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out / "peb_map.csv", index=False)
    frame.to_parquet(out / "peb_map.parquet", index=False)
    fin = np.isfinite(peb)
    summary = dict(
        scenario=scn.name, num_points=int(len(pts)), spacing_m=float(spacing_m),
        height_m=float(h), use=list(use), solve_height=scn.positioning.solve_height,
        frequency_hz=radio.frequency_hz, bandwidth_hz=radio.bandwidth_hz,
        coverage=float(fin.mean()),
        share_below_m={str(t): float(np.mean(fin & (peb < t))) for t in (0.1, 1.0, 10.0)},
        peb_percentiles_m=({str(p): float(np.percentile(peb[fin], p)) for p in (10, 50, 90, 99)}
                           if fin.any() else None),
        crlb_only_percentiles_m=({str(p): float(np.percentile(peb_crlb[fin], p))
                                  for p in (10, 50, 90, 99)} if fin.any() else None),
        mean_links=float(cb["valid"].sum(axis=1).mean()),
        los_share=float(cb["los"][cb["valid"]].mean()) if cb["valid"].any() else None,
        trace=dict(key=tstats["key"], cache_hit=tstats["cache_hit"],
                   solver_calls=tstats["solver_calls"], trace_s=tstats["trace_s"]),
        bound_s=t_bound, total_s=time.perf_counter() - t0)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_peb_map(out / "peb_map.png", world, pts, peb, table, spacing_m, scn.name)
    log(f"PEB map: median {summary['peb_percentiles_m']['50'] if fin.any() else float('nan'):.3g}"
        f" m, coverage {summary['coverage']:.1%}; written to {out}")
    return summary


def plot_peb_map(path: Path, world, pts, peb, table, spacing_m: float, title: str) -> None:
    """Heat map of ``peb (N,)`` at ``pts (N, 3)`` over the city plan, log colour scale."""
    from matplotlib.colors import LogNorm  # deferred: matplotlib
    from matplotlib.patches import Polygon  # deferred: matplotlib

    plt = plot_backend()
    fig, ax = plt.subplots(figsize=(9, 7))
    for poly in world.plan_polygons():
        ax.add_patch(Polygon(poly, closed=True, fc="0.85", ec="0.55", lw=0.5, zorder=1))
    # the points lie on a regular grid: draw them as a raster, one cell per point
    x0, y0 = pts[:, 0].min(), pts[:, 1].min()
    ix = np.round((pts[:, 0] - x0) / spacing_m).astype(int)
    iy = np.round((pts[:, 1] - y0) / spacing_m).astype(int)
    ext = (x0 - spacing_m / 2, x0 + (ix.max() + 0.5) * spacing_m,
           y0 - spacing_m / 2, y0 + (iy.max() + 0.5) * spacing_m)
    fin = np.isfinite(peb) & (peb > 0)
    img = np.full((iy.max() + 1, ix.max() + 1), np.nan)
    img[iy[fin], ix[fin]] = peb[fin]
    nofix = np.full(img.shape, np.nan)
    nofix[iy[~fin], ix[~fin]] = 1.0
    ax.imshow(nofix, extent=ext, origin="lower", cmap="Greys", vmin=0, vmax=1.4, zorder=2,
              interpolation="nearest")
    if (~fin).any():
        ax.plot([], [], "s", color="0.5", label="no fix possible")
    if fin.any():
        im = ax.imshow(img, extent=ext, origin="lower", cmap="viridis_r", zorder=2,
                       interpolation="nearest",
                       norm=LogNorm(vmin=max(peb[fin].min(), 1e-4), vmax=peb[fin].max()))
        fig.colorbar(im, ax=ax, label="PEB [m]")
    draw_base_stations(ax, table.bs_names, table.bs_pos_m, table.bs_rot, color="tab:red")
    set_plan_axes(ax, world)
    ax.set_title(f"Position error bound (signal-model CRLB): {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
