"""The world: inert description of one scene's geometry, for radio, camera, trajectories and plots.

A :class:`World` names the Mitsuba/Sionna XML that both the ray tracer and the renderer load,
lists its surfaces with their radio materials, and answers geometric questions (is a point inside
a building, where is the ground, what does the city look like from above) through the
:class:`WorldGeometry` registered for its ``kind`` (:func:`register_geometry`): procedural
worlds answer them exactly from their building footprints (:class:`PrismGeometry`); mesh scenes
(a bundled Sionna scene or a user's XML) by casting rays against the loaded meshes with Mitsuba
(:class:`~isac_sim.world.mesh.MeshGeometry`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from .mesh import MeshGeometry
from .surface import Surface, SurfaceKind

__all__ = ["Building", "PrismGeometry", "StreetGraph", "Surface", "SurfaceKind", "World",
           "WorldGeometry", "WorldKind", "geometry_of", "register_geometry"]

WorldKind = Literal["procedural", "sionna", "file"]


@dataclass(frozen=True, eq=False)
class Building:
    """A procedural building: a vertical prism. ``footprint_xy (K, 2)`` CCW [m], z range [m]."""

    name: str
    footprint_xy: np.ndarray
    z_min: float
    z_max: float
    radio_material: str
    """Facade material (ITU name); the roof uses the scene's ``roof_material``."""


@dataclass(frozen=True, eq=False)
class StreetGraph:
    """Street centre lines: ``nodes_xy (M, 2)`` intersection centres [m], ``edges (K, 2)`` node
    index pairs, all streets ``width_m`` wide (kerb to kerb)."""

    nodes_xy: np.ndarray
    edges: np.ndarray
    width_m: float

    def neighbours(self) -> list[np.ndarray]:
        """Return, per node, the indices of the nodes joined to it by a street."""
        out: list[list[int]] = [[] for _ in range(len(self.nodes_xy))]
        for a, b in self.edges:
            out[a].append(int(b))
            out[b].append(int(a))
        return [np.array(sorted(n), dtype=int) for n in out]

    def edge_lengths_m(self) -> np.ndarray:
        """Return ``(K,)`` centre-line lengths [m] of the edges."""
        a, b = self.nodes_xy[self.edges[:, 0]], self.nodes_xy[self.edges[:, 1]]
        return np.linalg.norm(b - a, axis=1)

    def on_street(self, xy: np.ndarray, *, tol_m: float = 1e-6) -> np.ndarray:
        """Return ``(N,)`` True where ``xy (N, 2)`` lies on the road surface (kerb to kerb).

        The road is the union of each edge's rectangle, widened by half the street width at both
        ends so that intersections are covered.
        """
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        a, b = self.nodes_xy[self.edges[:, 0]], self.nodes_xy[self.edges[:, 1]]
        length = np.linalg.norm(b - a, axis=1)
        d = (b - a) / length[:, None]
        rel = xy[:, None, :] - a[None]  # (N, K, 2)
        along = np.einsum("nkj,kj->nk", rel, d)
        lateral = rel[..., 0] * d[None, :, 1] - rel[..., 1] * d[None, :, 0]
        h = 0.5 * self.width_m + tol_m
        ok = (along >= -h) & (along <= length[None] + h) & (np.abs(lateral) <= h)
        return ok.any(axis=1)


def _in_footprints(xy: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Return ``(N, B)`` True where ``xy (N, 2)`` lies inside footprint ``fp[b] (K, 2)``.

    Even-odd crossing rule. Footprints shorter than K are padded by repeating their last vertex:
    the zero-length edges this adds never straddle a point's y, so they never count.
    """
    xi, yi = fp[None, :, :, 0], fp[None, :, :, 1]
    nxt = np.roll(fp, -1, axis=1)
    xj, yj = nxt[None, :, :, 0], nxt[None, :, :, 1]
    dy = np.where(yj == yi, 1.0, yj - yi)  # edges with yj == yi never straddle
    x, y = xy[:, 0, None, None], xy[:, 1, None, None]
    straddle = (yi > y) != (yj > y)
    xcross = xi + (y - yi) * (xj - xi) / dy
    return (np.count_nonzero(straddle & (x < xcross), axis=2) % 2) == 1


def _points_in_prisms(points: np.ndarray, fp: np.ndarray, zmin: np.ndarray, zmax: np.ndarray,
                      chunk_elems: int = 2_000_000) -> np.ndarray:
    """Return ``(N,)`` the index of the first prism containing each point, or -1.

    ``points (N, 3)``, footprints ``fp (B, K, 2)``, ``zmin``/``zmax (B,)``; z range inclusive.
    """
    n, (nb, k) = points.shape[0], fp.shape[:2]
    out = np.full(n, -1, dtype=int)
    if nb == 0 or n == 0:
        return out
    lo, hi = fp.min(axis=1), fp.max(axis=1)
    step = max(1, chunk_elems // (nb * k))
    for s in range(0, n, step):  # chunks bound the (n, B, K) temporaries
        p = points[s:s + step]
        x, y, z = p[:, 0, None], p[:, 1, None], p[:, 2, None]
        cand = ((x >= lo[None, :, 0]) & (x <= hi[None, :, 0]) & (y >= lo[None, :, 1])
                & (y <= hi[None, :, 1]) & (z >= zmin[None]) & (z <= zmax[None]))
        rows = np.flatnonzero(cand.any(axis=1))
        if rows.size == 0:
            continue
        inside = _in_footprints(p[rows, :2], fp) & cand[rows]
        out[s + rows] = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
    return out


class WorldGeometry(Protocol):
    """How one kind of world answers geometric questions; stateless (per-world data is cached
    on the world's ``_cache``). Points are ``(N, 3)``, ``xy`` ``(N, 2)`` [m]."""

    def plan_polygons(self, world: "World") -> list[np.ndarray]:
        """Top-view outlines ``(K, 2)`` [m] of the buildings."""

    def building_index(self, world: "World", points: np.ndarray
                       ) -> tuple[np.ndarray, list[str]]:
        """``(N,)`` indices into a name list (-1: outside every building) and the list."""

    def top_z(self, world: "World", xy: np.ndarray) -> np.ndarray:
        """``(N,)`` height [m] of the highest building surface, else the ground."""

    def ground_z(self, world: "World", xy: np.ndarray) -> np.ndarray:
        """``(N,)`` ground height [m]."""


class PrismGeometry:
    """The geometric questions of a procedural world, answered exactly from its buildings'
    footprints and height ranges; the ground is the plane z = 0."""

    def prisms(self, world: "World") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the buildings as padded footprints ``(B, K, 2)`` and ``z_min``, ``z_max``
        ``(B,)`` [m] (cached on the world)."""
        if "prisms" not in world._cache:
            k = max((len(b.footprint_xy) for b in world.buildings), default=3)
            fp = np.zeros((len(world.buildings), k, 2))
            for i, b in enumerate(world.buildings):
                f = np.asarray(b.footprint_xy, float)
                fp[i, :len(f)] = f
                fp[i, len(f):] = f[-1]
            zmin = np.array([b.z_min for b in world.buildings], float)
            zmax = np.array([b.z_max for b in world.buildings], float)
            world._cache["prisms"] = (fp, zmin, zmax)
        return world._cache["prisms"]

    def plan_polygons(self, world: "World") -> list[np.ndarray]:
        return [b.footprint_xy.copy() for b in world.buildings]

    def building_index(self, world: "World", points: np.ndarray
                       ) -> tuple[np.ndarray, list[str]]:
        return _points_in_prisms(points, *self.prisms(world)), [b.name for b in world.buildings]

    def top_z(self, world: "World", xy: np.ndarray) -> np.ndarray:
        fp, _, zmax = self.prisms(world)
        if len(fp) == 0:
            return np.zeros(len(xy))
        top = np.where(_in_footprints(xy, fp), zmax[None], 0.0)
        return top.max(axis=1)

    def ground_z(self, world: "World", xy: np.ndarray) -> np.ndarray:
        return np.zeros(len(xy))


_GEOMETRY: dict[str, WorldGeometry] = {}


def register_geometry(kind: str, geometry: WorldGeometry) -> None:
    """Make worlds of ``kind`` answer their geometric questions with ``geometry``."""
    _GEOMETRY[kind] = geometry


def geometry_of(kind: str) -> WorldGeometry:
    """Return the :class:`WorldGeometry` registered for ``kind`` (ValueError if none)."""
    try:
        return _GEOMETRY[kind]
    except KeyError:
        raise ValueError(f"no geometry registered for world kind {kind!r} (fix: use one of "
                         f"{', '.join(sorted(_GEOMETRY))}, or register_geometry it)") from None


register_geometry("procedural", PrismGeometry())
register_geometry("sionna", MeshGeometry())
register_geometry("file", MeshGeometry())


@dataclass(frozen=True, eq=False)
class World:
    """One scene's geometry and materials (inert: methods answer questions, never mutate).

    ``bounds_xy (2, 2)`` is ``[[x_min, y_min], [x_max, y_max]]`` [m] of the whole scene (for a
    procedural city: the ground plane, i.e. the street grid plus a margin). ``digest`` is a
    16-hex content hash of the geometry, for caches downstream. The geometric questions are
    answered by the :class:`WorldGeometry` of ``kind`` (:func:`geometry_of`).
    """

    name: str
    kind: WorldKind
    xml_path: Path
    surfaces: tuple[Surface, ...]
    bounds_xy: np.ndarray
    digest: str
    buildings: tuple[Building, ...] = ()
    streets: StreetGraph | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # Loaded Mitsuba scenes cannot be pickled; a World sent to another process reloads lazily.
    def __getstate__(self):
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    @property
    def geometry(self) -> WorldGeometry:
        """The :class:`WorldGeometry` of this world's kind."""
        return geometry_of(self.kind)

    # ------------------------------------------------------------------ materials, plan
    def radio_materials(self) -> set[str]:
        """Return the radio material names used by the surfaces (ITU names where ITU)."""
        return {s.radio_material for s in self.surfaces}

    def plan_polygons(self) -> list[np.ndarray]:
        """Return top-view outlines ``(K, 2)`` [m] of the buildings, for map plots."""
        return self.geometry.plan_polygons(self)

    # ------------------------------------------------------------------ inside tests
    def _mesh(self):
        """The loaded :class:`~isac_sim.world.mesh.MeshScene` of a mesh world."""
        return MeshGeometry().scene(self)

    def _building_index(self, points: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """Return ``(N,)`` indices into a name list (-1: outside every building) and the list."""
        return self.geometry.building_index(self, np.asarray(points, dtype=float).reshape(-1, 3))

    def inside_building(self, points: np.ndarray) -> np.ndarray:
        """Return ``(N,)`` True where ``points (N, 3)`` [m] lie inside a building.

        Procedural worlds: exact point-in-footprint and ``z_min <= z <= z_max``. Mesh scenes: ray
        casting against the building and roof meshes (:func:`isac_sim.world.mesh.inside_objects`).
        """
        return self._building_index(points)[0] >= 0

    def building_names_at(self, points: np.ndarray) -> list[str | None]:
        """Return, per point ``(N, 3)``, the name of the building containing it, or None."""
        idx, names = self._building_index(points)
        return [names[i] if i >= 0 else None for i in idx]

    def top_z(self, xy: np.ndarray) -> np.ndarray:
        """Return ``(N,)`` the height [m] of the highest building surface above ``xy (N, 2)``
        (the roof a base station would stand on); the ground height where there is none."""
        return self.geometry.top_z(self, np.asarray(xy, dtype=float).reshape(-1, 2))

    def ground_z(self, xy: np.ndarray) -> np.ndarray:
        """Return ``(N,)`` the ground height [m] under ``xy (N, 2)``.

        0 for procedural worlds; for mesh scenes the first ground surface below (rays cast down
        from above the scene through anything that is not ground), 0 where there is none.
        """
        return self.geometry.ground_z(self, np.asarray(xy, dtype=float).reshape(-1, 2))
