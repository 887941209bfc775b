"""Check a route (ground-truth positions) against the world: inside the scene, above the ground,
outside every building.

:func:`check_route` is what ``trajectory.kind: file`` runs on the poses it placed in the scene
(and ``isac-sim validate`` through it); it uses the world's own questions
(:attr:`World.bounds_xy`, :meth:`World.ground_z`, :meth:`World.building_names_at`) and raises
one :class:`~isac_sim.geometry.InputError` naming the first offending pose.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..geometry import InputError
from .model import World

OUTSIDE_TOL_M = 1.0
"""How far beyond the scene's bounds (``World.bounds_xy``) a route may stray [m]."""
UNDERGROUND_TOL_M = 1e-3
"""How far below the ground a route position may lie before it is "under the ground" [m]."""


def route_problems(world: World, pos_m: np.ndarray) -> tuple[int, str, str] | None:
    """Return ``(index, what, kind)`` of the first position ``(N, 3)`` [m] outside the scene,
    under the ground or inside a building, or None when every position is fine.

    ``kind`` is ``"outside"``, ``"underground"`` or ``"building"``; ``what`` says it in words.
    """
    p = np.asarray(pos_m, dtype=float).reshape(-1, 3)
    if len(p) == 0:
        return None
    lo, hi = world.bounds_xy
    out = np.linalg.norm(np.maximum(lo - p[:, :2], 0) + np.maximum(p[:, :2] - hi, 0), axis=1)
    bad_out = out > OUTSIDE_TOL_M
    inside = ~bad_out
    ground = np.full(len(p), np.nan)
    names: list[str | None] = [None] * len(p)
    if inside.any():  # the ground and buildings only where the scene is
        ground[inside] = world.ground_z(p[inside, :2])
        for k, n in zip(np.flatnonzero(inside), world.building_names_at(p[inside])):
            names[k] = n
    with np.errstate(invalid="ignore"):
        bad_under = inside & (p[:, 2] < ground - UNDERGROUND_TOL_M)
    bad_bldg = np.array([n is not None for n in names])
    bad = bad_out | bad_under | bad_bldg
    if not bad.any():
        return None
    k = int(np.argmax(bad))
    if bad_out[k]:
        return k, (f"is {out[k]:.0f} m outside the scene (x {lo[0]:.0f}..{hi[0]:.0f} m, "
                   f"y {lo[1]:.0f}..{hi[1]:.0f} m)"), "outside"
    if bad_bldg[k] and not bad_under[k]:
        return k, f"is inside building {names[k]}", "building"
    return k, f"is {ground[k] - p[k, 2]:.2f} m under the ground (ground at {ground[k]:.2f} m)", \
        "underground"


def check_route(world: World, pos_m: np.ndarray, t_s: np.ndarray, *, field: str,
                where: Callable[[int], str] | None = None,
                fix: Callable[[str], str] | None = None) -> None:
    """Raise :class:`InputError` (``field``) for the first position ``(N, 3)`` [m] outside the
    scene (beyond :data:`OUTSIDE_TOL_M`), under the ground or inside a building.

    The message names the pose: its index, ``where(index)`` (e.g. ``"gt.txt:13"``), its time
    ``t_s`` [s] and position; ``fix(kind)`` gives the fix for a problem of ``kind``
    (:func:`route_problems`), with a generic one by default.
    """
    found = route_problems(world, pos_m)
    if found is None:
        return
    k, what, kind = found
    x, y, z = np.asarray(pos_m, dtype=float).reshape(-1, 3)[k]
    loc = f", {where(k)}" if where is not None else ""
    default = {"outside": "move the route into the scene",
               "underground": "raise the route above the ground",
               "building": "move the route into the streets"}[kind]
    raise InputError(field, f"pose {k} ({'t = ' + format(float(t_s[k]), '.2f')} s{loc}) at "
                            f"({x:.1f}, {y:.1f}, {z:.1f}) {what}",
                     fix(kind) if fix is not None else default)
