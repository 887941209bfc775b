"""Mesh scenes (a bundled Sionna scene or a user's XML): loading, surface kinds and ray casting.

Geometric questions are answered by casting rays with Mitsuba against sub-scenes that hold only
the relevant meshes (buildings and roofs; ground), so cars, lamp posts or an enclosing room do
not count as buildings.

*Inside a building* is decided by crossing parity along three upward rays (vertical and two
tilted 30 deg): a point inside a closed surface crosses it an odd number of times on the way out.
Parity does not depend on the winding of the triangles (Sionna's own simple_street_canyon has
inward-facing normals, so a "normal along the ray" test would fail there), and upward rays leave
through roofs, so a mesh without a bottom face is still handled. The majority of the three rays
decides, which tolerates one ray grazing an edge or a pair of coincident walls.

:class:`MeshGeometry` answers a mesh world's questions for :class:`~isac_sim.world.model.World`
(registered there for the ``sionna`` and ``file`` kinds), loading the scene once per world.
"""

from __future__ import annotations

import hashlib
import re
import sys
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import InputError
from ..llvm import use_variant
from .surface import Surface

_GROUND_RE = re.compile(r"(^|[^a-z])(ground|floor|terrain|plane|road|street|pavement|sidewalk"
                        r"|asphalt)", re.I)
_ROOF_RE = re.compile(r"roof", re.I)
_FURNITURE_RE = re.compile(r"(^|[^a-z])(pole|lamp|lamppost|streetlight|post|sign|bench)s?"
                           r"($|[^a-z])", re.I)
_OTHER_RE = re.compile(r"(^|[^a-z])(car|vehicle|truck|bus|tree|person|human|pedestrian)s?"
                       r"($|[^a-z\d]|\d)", re.I)

TILT_RAD = np.deg2rad(30.0)
MAX_CROSSINGS = 32
EPS_M = 1e-3  # step past a hit before casting on


@dataclass(eq=False)
class MeshScene:
    """A mesh scene loaded in Sionna RT, with per-object data for the ray-casting queries.

    ``names``/``kinds`` are per object (Sionna's order), ``ids (O,)`` their Mitsuba shape ids,
    ``z_range (O, 2)`` and ``bbox_xy (O, 2, 2)`` [m] their extents.
    """

    scene: object            # sionna.rt.Scene
    names: list[str]
    kinds: list[str]
    radio_materials: list[str]
    ids: np.ndarray
    z_range: np.ndarray
    bbox_xy: np.ndarray
    bounds: np.ndarray       # (2, 3) scene bounding box [m]
    buildings: object        # mi.Scene of building + roof meshes, or None
    ground: object           # mi.Scene of ground meshes, or None

    def vertices(self, i: int) -> np.ndarray:
        """Return ``(V, 3)`` vertex positions [m] of object ``i``."""
        mesh = self.scene.objects[self.names[i]].mi_mesh
        return np.asarray(mesh.vertex_positions_buffer().numpy(), float).reshape(-1, 3)


@contextmanager
def radio_variant():
    """Select Mitsuba's radio variant for the block, then restore the one that was active."""
    # Mitsuba must not be imported before use_variant has pointed Dr.Jit at a libLLVM.
    loaded = sys.modules.get("mitsuba")
    before = loaded.variant() if loaded is not None else None
    mi = use_variant("radio")
    try:
        yield mi
    finally:
        if before is not None and before != mi.variant():
            mi.set_variant(before)


def classify_object(name: str, z_range: tuple[float, float], bbox_area_m2: float,
                    scene_area_m2: float, ground_level_m: float = 0.0) -> str:
    """Return the surface kind of a mesh object from its name and extent.

    Flat objects named like the ground, or flat ones covering a fifth of the scene, are ground;
    names say roof, furniture or vehicles/trees; a thin object (< 2 m tall) well above the ground
    is a roof (bundled scenes such as munich keep roofs as separate flat meshes), one near the
    ground is other; anything taller is a building, except one that spans half the scene (an
    enclosing room, as in Sionna's ``box``), which is other.
    """
    dz = z_range[1] - z_range[0]
    flat = dz < 0.5
    if (_GROUND_RE.search(name) and dz < 5.0) or (flat and bbox_area_m2 >= 0.2 * scene_area_m2):
        return "ground"
    if _ROOF_RE.search(name):
        return "roof"
    if _FURNITURE_RE.search(name):
        return "furniture"
    if _OTHER_RE.search(name):
        return "other"
    if dz < 2.0:
        return "roof" if z_range[0] > ground_level_m + 2.0 else "other"
    if bbox_area_m2 >= 0.5 * scene_area_m2:
        return "other"
    return "building"


def _xml_shapes(xml_path: Path) -> dict[str, Path | None]:
    """Return ``{Sionna object name: mesh file}`` from the shapes of a scene XML."""
    root = ET.parse(xml_path).getroot()
    out: dict[str, Path | None] = {}
    for shape in root.iter("shape"):
        sid = shape.get("id")
        if not sid:
            continue
        fn = shape.find("string[@name='filename']")
        name = sid[5:] if sid.startswith("mesh-") else sid
        out[name] = (xml_path.parent / fn.get("value")).resolve() if fn is not None else None
    return out


def parse_check(xml_path: Path, *, field: str) -> ET.Element:
    """Return the parsed XML root, or raise InputError naming the file."""
    try:
        root = ET.parse(xml_path).getroot()
    except ET.ParseError as exc:
        raise InputError(field, f"{xml_path} is not valid XML ({exc})",
                         "fix the file; it must be a Mitsuba 3 scene") from None
    if root.tag != "scene":
        raise InputError(field, f"{xml_path} is not a Mitsuba scene (root element <{root.tag}>)",
                         "give a Mitsuba 3 / Sionna scene XML (root element <scene>)")
    return root


def load_mesh_scene(xml_path: Path, *, field: str) -> MeshScene:
    """Load ``xml_path`` in Sionna RT (``merge_shapes=False``) and prepare the ray-casting data.

    Raises InputError naming ``field`` when the file cannot be parsed or Sionna cannot load it.
    """
    xml_path = Path(xml_path)
    parse_check(xml_path, field=field)
    with radio_variant() as mi:
        import sionna.rt as rt  # noqa: PLC0415  # deferred: sionna

        try:
            scene = rt.load_scene(str(xml_path), merge_shapes=False)
        except Exception as exc:  # noqa: BLE001 -- Mitsuba/Sionna raise several types
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(field, f"Sionna RT cannot load {xml_path}: {first}",
                             "check the mesh files it names and that every BSDF is a radio "
                             "material (id itu_<material>)") from None
        names = list(scene.objects)
        objs = [scene.objects[n] for n in names]
        ids = np.array([o.object_id for o in objs], dtype=np.uint32)
        z_range = np.zeros((len(objs), 2))
        bbox_xy = np.zeros((len(objs), 2, 2))
        for i, o in enumerate(objs):
            bb = o.mi_mesh.bbox()
            lo, hi = np.array(bb.min, float).ravel(), np.array(bb.max, float).ravel()
            z_range[i] = lo[2], hi[2]
            bbox_xy[i] = lo[:2], hi[:2]
        sb = scene.mi_scene.bbox()
        bounds = np.stack([np.array(sb.min, float).ravel(), np.array(sb.max, float).ravel()])
        scene_area = float(np.prod(np.maximum(bounds[1, :2] - bounds[0, :2], 1e-9)))
        areas = np.prod(bbox_xy[:, 1] - bbox_xy[:, 0], axis=1)
        kinds = [classify_object(n, tuple(z), float(a), scene_area, float(bounds[0, 2]))
                 for n, z, a in zip(names, z_range, areas)]
        mats = [getattr(o.radio_material, "itu_type", None) or o.radio_material.name for o in objs]

        def sub(keep: set[str]):
            sel = {f"s{i}": objs[i].mi_mesh for i, k in enumerate(kinds) if k in keep}
            return mi.load_dict({"type": "scene", **sel}) if sel else None

        return MeshScene(scene, names, kinds, mats, ids, z_range, bbox_xy, bounds,
                         sub({"building", "roof"}), sub({"ground"}))


def surfaces_of(ms: MeshScene, xml_path: Path) -> tuple[Surface, ...]:
    """Return the scene's surfaces (Sionna names, mesh files from the XML, kinds, materials)."""
    files = _xml_shapes(Path(xml_path))
    return tuple(Surface(n, files.get(n), k, m)  # type: ignore[arg-type]
                 for n, k, m in zip(ms.names, ms.kinds, ms.radio_materials))


def content_digest(xml_path: Path) -> str:
    """Return a 16-hex hash of the XML and every file its shapes name (the geometry's content)."""
    h = hashlib.sha256(Path(xml_path).read_bytes())
    for name, f in sorted(_xml_shapes(Path(xml_path)).items()):
        h.update(name.encode())
        if f is not None and f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


# ------------------------------------------------------------------------------ ray casting
def _cast(mi, scene, o: np.ndarray, d: np.ndarray):
    """Return ``(t (N,), shape id (N,))`` of the first hits; t = inf and id 0 where none."""
    import drjit as dr  # noqa: PLC0415  # deferred: drjit

    ray = mi.Ray3f(mi.Point3f(*(o[:, k].astype(np.float32) for k in range(3))),
                   mi.Vector3f(*(d[:, k].astype(np.float32) for k in range(3))))
    pi = scene.ray_intersect_preliminary(ray)
    valid = pi.is_valid().numpy()
    t = np.where(valid, pi.t.numpy(), np.inf)
    sid = np.where(valid, dr.reinterpret_array(mi.UInt32, pi.shape).numpy(), 0)
    return t.astype(float), sid.astype(np.uint32)


def _crossings(mi, scene, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(crossings (N,), first shape id (N,))`` of rays from ``o`` along ``d``."""
    n = len(o)
    count = np.zeros(n, dtype=int)
    first = np.zeros(n, dtype=np.uint32)
    live = np.arange(n)
    org = o.copy()
    for _ in range(MAX_CROSSINGS):
        if live.size == 0:
            break
        t, sid = _cast(mi, scene, org[live], d[live])
        hit = np.isfinite(t)
        idx = live[hit]
        first[idx] = np.where(count[idx] == 0, sid[hit], first[idx])
        count[idx] += 1
        org[idx] = org[idx] + d[idx] * (t[hit] + EPS_M)[:, None]
        live = idx
    return count, first


def _directions(n: int) -> list[np.ndarray]:
    s, c = np.sin(TILT_RAD), np.cos(TILT_RAD)
    r = np.sqrt(0.5)
    return [np.tile(v, (n, 1)) for v in ([0.0, 0.0, 1.0], [s * r, s * r, c], [-s * r, -s * r, c])]


def inside_objects(ms: MeshScene, points: np.ndarray) -> np.ndarray:
    """Return ``(N,)`` the index (into ``ms.names``) of the building containing each point, or -1.

    Majority of crossing parities along three upward rays; the named object is the first one
    hit by the first ray that voted inside.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    out = np.full(len(pts), -1, dtype=int)
    if ms.buildings is None or len(pts) == 0:
        return out
    with radio_variant() as mi:
        votes = np.zeros(len(pts), dtype=int)
        first = np.zeros(len(pts), dtype=np.uint32)
        for d in _directions(len(pts)):
            count, sid = _crossings(mi, ms.buildings, pts, d)
            odd = (count % 2) == 1
            votes += odd
            first = np.where((first == 0) & odd, sid, first)
    order = np.argsort(ms.ids)
    pos = np.clip(np.searchsorted(ms.ids[order], first), 0, len(order) - 1)
    obj = np.where(ms.ids[order][pos] == first, order[pos], -1)
    return np.where(votes >= 2, obj, -1)


def _down(ms: MeshScene, scene, xy: np.ndarray) -> np.ndarray:
    """Return ``(N,)`` z [m] of the first surface of ``scene`` below ``xy``; NaN where none."""
    top = ms.bounds[1, 2] + 10.0
    o = np.column_stack([xy, np.full(len(xy), top)])
    d = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    with radio_variant() as mi:
        t, _ = _cast(mi, scene, o, d)
    return np.where(np.isfinite(t), top - t, np.nan)


def ground_z(ms: MeshScene, xy: np.ndarray) -> np.ndarray:
    """Return ``(N,)`` the ground height [m] under ``xy (N, 2)``; 0 where there is no ground."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if ms.ground is None or len(xy) == 0:
        return np.zeros(len(xy))
    return np.nan_to_num(_down(ms, ms.ground, xy), nan=0.0)


def top_z(ms: MeshScene, xy: np.ndarray) -> np.ndarray:
    """Return ``(N,)`` the height [m] of the highest building/roof surface above ``xy``, else the
    ground height."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    g = ground_z(ms, xy)
    if ms.buildings is None or len(xy) == 0:
        return g
    z = _down(ms, ms.buildings, xy)
    return np.where(np.isfinite(z), z, g)


def plan_polygons(ms: MeshScene, *, min_height_m: float = 0.5) -> list[np.ndarray]:
    """Return CCW convex-hull outlines ``(K, 2)`` [m] of the building and roof objects.

    Only vertices more than ``min_height_m`` above the ground under the object's centre count,
    so a mesh's skirt or a plinth at street level does not widen its outline.
    """
    from scipy.spatial import ConvexHull, QhullError  # noqa: PLC0415

    sel = [i for i, k in enumerate(ms.kinds) if k in ("building", "roof")]
    if not sel:
        return []
    centre = ms.bbox_xy[sel].mean(axis=1)
    g = ground_z(ms, centre)
    out = []
    for i, gz in zip(sel, g):
        v = ms.vertices(i)
        v = v[v[:, 2] > gz + min_height_m, :2]
        if len(v) < 3:
            continue
        try:
            hull = ConvexHull(v)
        except (QhullError, ValueError):
            continue  # degenerate (all vertices on a line)
        out.append(v[hull.vertices].copy())  # scipy returns 2-D hulls counter-clockwise
    return out


# ------------------------------------------------------------------------------ world queries
class MeshGeometry:
    """The geometric questions of a mesh world (a bundled Sionna scene or a user's XML),
    answered by ray casting against its meshes; stateless, the loaded :class:`MeshScene` and
    the plan outlines are cached on the world (``world._cache``)."""

    def scene(self, world) -> MeshScene:
        """Return the world's loaded mesh scene (loaded from ``world.xml_path`` on first use,
        e.g. after the world was sent to another process)."""
        if "mesh" not in world._cache:
            world._cache["mesh"] = load_mesh_scene(world.xml_path, field="scene")
        return world._cache["mesh"]

    def plan_polygons(self, world) -> list[np.ndarray]:
        """Return the CCW outlines ``(K, 2)`` [m] of the buildings (see :func:`plan_polygons`)."""
        if "plan" not in world._cache:
            world._cache["plan"] = plan_polygons(self.scene(world))
        return [p.copy() for p in world._cache["plan"]]

    def building_index(self, world, points: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """Return ``(N,)`` object indices of the buildings containing ``points (N, 3)`` [m]
        (-1: none) and the object names they index."""
        ms = self.scene(world)
        return inside_objects(ms, points), ms.names

    def top_z(self, world, xy: np.ndarray) -> np.ndarray:
        """Return ``(N,)`` the highest building surface [m] above ``xy (N, 2)``, else ground."""
        return top_z(self.scene(world), xy)

    def ground_z(self, world, xy: np.ndarray) -> np.ndarray:
        """Return ``(N,)`` the ground height [m] under ``xy (N, 2)`` (0 where none)."""
        return ground_z(self.scene(world), xy)
