"""A seeded procedural city: a street grid with varied buildings, as PLY meshes and a Mitsuba XML.

Layout (all in metres, ENU): street centre lines form a lattice whose south-west intersection is
the origin, so intersection ``(i, j)`` is at ``(i (bx + w), j (by + w))`` for ``i = 0..nx``,
``j = 0..ny`` (``bx, by`` block size, ``w`` street width). Streets run round the outside of the
grid too, so every block is reachable all round. Each block is set back ``sidewalk_m`` from its
kerbs and filled with a ring of buildings on lots of varied width along each edge, each with its
own depth, so the ring has a courtyard and ragged backs, and now and then an alley between two
lots. Small blocks get a single row of lots instead.

Everything random comes from one ``np.random.default_rng(seed)`` drawn in a fixed order, so the
same config and seed give the same geometry bit for bit.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..scenario import ProceduralScene
from .model import Building, StreetGraph
from .surface import Surface
from .ply import TriMesh, merge_meshes, prism_parts, rectangle_mesh, write_ply

GENERATOR_VERSION = 1
"""Bump when the generated geometry changes for a given config: it is part of the cache key."""

MIN_DEPTH_M = 6.0        # shallowest building worth the name
MIN_COURTYARD_M = 4.0    # rings narrower than this become rows
MIN_LOT_M = 3.0          # leftovers narrower than this stay empty (an alley)
GAP_PROBABILITY = 0.2    # chance of an alley before a lot
GAP_M = (2.0, 5.0)
GROUND_MARGIN_M = 20.0   # ground plane beyond the outer kerbs
POST_SIZE_M = (0.3, 0.3, 6.0)
POST_SPACING_M = 25.0
POST_KERB_OFFSET_M = 0.5

# Display colours of the visual BSDFs (linear RGB). Radio ignores them; plain Mitsuba renders them.
COLOURS = {
    "concrete": (0.50, 0.50, 0.48), "brick": (0.50, 0.22, 0.16), "glass": (0.25, 0.35, 0.40),
    "metal": (0.60, 0.60, 0.62), "wood": (0.42, 0.28, 0.16), "marble": (0.78, 0.77, 0.74),
    "plasterboard": (0.82, 0.80, 0.76), "ceiling_board": (0.85, 0.85, 0.82),
    "chipboard": (0.60, 0.48, 0.30), "plywood": (0.62, 0.50, 0.32),
    "floorboard": (0.50, 0.36, 0.22), "asphalt_concrete": (0.18, 0.18, 0.19),
}
DEFAULT_COLOUR = (0.6, 0.6, 0.6)


@dataclass(frozen=True, eq=False)
class Layout:
    """The procedural city before meshing. ``posts_xy (P, 2)`` are lamp-post centres [m]."""

    buildings: tuple[Building, ...]
    streets: StreetGraph
    posts_xy: np.ndarray
    bounds_xy: np.ndarray
    roof_material: str
    ground_material: str


def street_grid(cfg: ProceduralScene) -> StreetGraph:
    """Return the street lattice of ``cfg`` (nodes row by row from the south-west corner)."""
    nx, ny = cfg.blocks
    px, py = cfg.block_size_m[0] + cfg.street_width_m, cfg.block_size_m[1] + cfg.street_width_m
    ii, jj = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="xy")
    nodes = np.column_stack([ii.ravel() * px, jj.ravel() * py]).astype(float)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    horiz = np.column_stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()])
    vert = np.column_stack([idx[:-1, :].ravel(), idx[1:, :].ravel()])
    return StreetGraph(nodes, np.concatenate([horiz, vert]).astype(int), float(cfg.street_width_m))


def _split(rng: np.random.Generator, length: float, lo: float, hi: float
           ) -> list[tuple[float, float]]:
    """Return ``(start, width)`` lots along an edge of ``length`` [m], widths mostly in [lo, hi].

    A lot that would leave less than ``lo`` behind shares the rest with it in two halves; random
    alleys interrupt the row; leftovers under ``MIN_LOT_M`` stay empty.
    """
    out: list[tuple[float, float]] = []
    pos = 0.0
    while length - pos >= MIN_LOT_M:
        if out and rng.random() < GAP_PROBABILITY:
            pos += rng.uniform(*GAP_M)
            continue
        rest = length - pos
        if rest <= hi:
            w = rest
        else:
            w = rng.uniform(lo, hi)
            if rest - w < lo:
                w = 0.5 * rest
        out.append((pos, w))
        pos += w
    return out


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _block_footprints(rng: np.random.Generator, x0: float, y0: float, lx: float, ly: float,
                      lo: float, hi: float) -> list[np.ndarray]:
    """Return CCW rectangles filling the buildable area ``[x0, x0+lx] x [y0, y0+ly]`` of a block.

    Ring layout: the south and north edges are split corner to corner into lots (their end lots
    are the corner buildings); the west and east edges fill the span left between the south and
    north lots that reach into their strip. Every lot is shallower than half the block, leaving a
    courtyard, so no two buildings overlap.
    """
    x1, y1 = x0 + lx, y0 + ly
    if min(lx, ly) < 2 * MIN_DEPTH_M + MIN_COURTYARD_M:
        # A row of full-depth lots along the longer side.
        along_x = lx >= ly
        lots = _split(rng, lx if along_x else ly, min(lo, max(lx, ly)), hi)
        if along_x:
            return [_rect(x0 + s, y0, x0 + s + w, y1) for s, w in lots]
        return [_rect(x0, y0 + s, x1, y0 + s + w) for s, w in lots]

    # Deepest lot per direction: leaves a courtyard of >= MIN_COURTYARD_M or 20 % of the block.
    dmax_x = 0.5 * (lx - max(MIN_COURTYARD_M, 0.2 * lx))
    dmax_y = 0.5 * (ly - max(MIN_COURTYARD_M, 0.2 * ly))

    def depths(n: int, dmax: float) -> np.ndarray:
        return rng.uniform(max(MIN_DEPTH_M, 0.4 * dmax), dmax, n)

    south = _split(rng, lx, lo, hi)
    d_south = depths(len(south), dmax_y)
    north = _split(rng, lx, lo, hi)
    d_north = depths(len(north), dmax_y)

    def reach(lots, d, a: float, b: float) -> float:
        """Deepest of the lots overlapping [a, b] along the edge (0 if none)."""
        return max([dd for (s, w), dd in zip(lots, d) if s < b and s + w > a], default=0.0)

    out = [_rect(x0 + s, y0, x0 + s + w, y0 + d) for (s, w), d in zip(south, d_south)]
    out += [_rect(x0 + s, y1 - d, x0 + s + w, y1) for (s, w), d in zip(north, d_north)]
    for west in (True, False):
        a, b = (0.0, dmax_x) if west else (lx - dmax_x, lx)
        ys = y0 + reach(south, d_south, a, b)
        ye = y1 - reach(north, d_north, a, b)
        lots = _split(rng, ye - ys, lo, hi)
        for (s, w), d in zip(lots, depths(len(lots), dmax_x)):
            out.append(_rect(x0, ys + s, x0 + d, ys + s + w) if west
                       else _rect(x1 - d, ys + s, x1, ys + s + w))
    return out


def _posts(cfg: ProceduralScene) -> np.ndarray:
    """Return ``(P, 2)`` lamp-post centres on the pavements, ~``POST_SPACING_M`` apart."""
    s = cfg.sidewalk_m
    half = 0.5 * max(POST_SIZE_M[:2])
    off = min(POST_KERB_OFFSET_M, 0.5 * s)
    if not cfg.street_furniture or off < half or off + half > s:
        return np.zeros((0, 2))
    nx, ny = cfg.blocks
    bx, by = cfg.block_size_m
    w = cfg.street_width_m
    kx, ky = max(1, round(bx / POST_SPACING_M)), max(1, round(by / POST_SPACING_M))
    tx, ty = (np.arange(kx) + 0.5) * bx / kx, (np.arange(ky) + 0.5) * by / ky
    pts = []
    for j in range(ny):
        for i in range(nx):
            x0, y0 = i * (bx + w) + 0.5 * w, j * (by + w) + 0.5 * w
            pts += [np.column_stack([x0 + tx, np.full(kx, y0 + off)]),
                    np.column_stack([x0 + tx, np.full(kx, y0 + by - off)]),
                    np.column_stack([np.full(ky, x0 + off), y0 + ty]),
                    np.column_stack([np.full(ky, x0 + bx - off), y0 + ty])]
    return np.concatenate(pts)


def generate_layout(cfg: ProceduralScene, seed: int) -> Layout:
    """Return the buildings, streets and lamp posts of ``cfg`` for ``seed`` (pure numpy)."""
    rng = np.random.default_rng(seed)
    nx, ny = cfg.blocks
    bx, by = cfg.block_size_m
    w, s = cfg.street_width_m, cfg.sidewalk_m
    lo, hi = cfg.lot_width_m
    footprints: list[np.ndarray] = []
    for j in range(ny):
        for i in range(nx):
            x0, y0 = i * (bx + w) + 0.5 * w + s, j * (by + w) + 0.5 * w + s
            footprints += _block_footprints(rng, x0, y0, bx - 2 * s, by - 2 * s, lo, hi)
    n = len(footprints)
    hmin, hmax = cfg.building_height_m
    # Log-uniform: many low buildings, a few towers, as in real skylines.
    heights = np.exp(rng.uniform(math.log(hmin), math.log(hmax), n))
    mats = rng.integers(len(cfg.facade_materials), size=n)
    buildings = tuple(Building(name=f"bldg_{k:04d}", footprint_xy=fp, z_min=0.0,
                               z_max=float(h), radio_material=cfg.facade_materials[m])
                      for k, (fp, h, m) in enumerate(zip(footprints, heights, mats)))
    streets = street_grid(cfg)
    m = 0.5 * w + GROUND_MARGIN_M
    lo_xy = streets.nodes_xy.min(axis=0) - m
    hi_xy = streets.nodes_xy.max(axis=0) + m
    return Layout(buildings, streets, _posts(cfg), np.stack([lo_xy, hi_xy]),
                  cfg.roof_material, cfg.ground_material)


# ------------------------------------------------------------------------------- files
def layout_surfaces(layout: Layout) -> list[tuple[Surface, TriMesh]]:
    """Return every surface of ``layout`` with its mesh (mesh paths relative to the XML)."""
    out = []
    for b in layout.buildings:
        parts = prism_parts(b.footprint_xy, b.z_min, b.z_max)
        # Walls + bottom carry the facade material, the top the roof material; the two
        # shapes together close the building.
        out.append((Surface(b.name, Path(f"meshes/{b.name}.ply"), "building", b.radio_material),
                    merge_meshes([parts["walls"], parts["bottom"]])))
        out.append((Surface(f"{b.name}_roof", Path(f"meshes/{b.name}_roof.ply"), "roof",
                            layout.roof_material), parts["top"]))
    lo, hi = layout.bounds_xy
    out.append((Surface("ground", Path("meshes/ground.ply"), "ground", layout.ground_material),
                rectangle_mesh(lo, hi, 0.0)))
    if len(layout.posts_xy):
        sx, sy, sz = POST_SIZE_M
        posts = []
        for x, y in layout.posts_xy:
            p = prism_parts(_rect(x - sx / 2, y - sy / 2, x + sx / 2, y + sy / 2), 0.0, sz)
            posts.append(merge_meshes([p["walls"], p["top"], p["bottom"]]))
        out.append((Surface("lamp_posts", Path("meshes/lamp_posts.ply"), "furniture", "metal"),
                    merge_meshes(posts)))
    return out


def scene_xml(surfaces: list[Surface]) -> str:
    """Return a Mitsuba 3 scene over ``surfaces``: one BSDF per material, id ``itu_<material>``.

    Each BSDF is a plain two-sided diffuse colour, so the file also loads in plain Mitsuba;
    Sionna turns every ``itu_*`` BSDF into the ITU radio material of that name.
    """
    mats = sorted({s.radio_material for s in surfaces})
    lines = ['<scene version="2.1.0">', "    <!-- isac-sim procedural world; radio materials"
             " are the itu_* BSDF ids -->"]
    for m in mats:
        rgb = " ".join(f"{c:.3f}" for c in COLOURS.get(m, DEFAULT_COLOUR))
        lines += [f'    <bsdf type="twosided" id={quoteattr("itu_" + m)}>',
                  '        <bsdf type="diffuse">',
                  f'            <rgb name="reflectance" value="{rgb}"/>',
                  "        </bsdf>", "    </bsdf>"]
    for s in surfaces:
        lines += [f'    <shape type="ply" id={quoteattr("mesh-" + s.name)}>',
                  f'        <string name="filename" value={quoteattr(s.mesh_path.as_posix())}/>',
                  f'        <ref id={quoteattr("itu_" + s.radio_material)} name="bsdf"/>',
                  "    </shape>"]
    lines.append("</scene>")
    return "\n".join(lines) + "\n"


def write_layout(layout: Layout, folder: Path, *, meta: dict) -> list[Surface]:
    """Write ``scene.xml``, ``meshes/*.ply`` and ``world.json`` of ``layout`` into ``folder``.

    Returns the surfaces with mesh paths relative to ``folder``.
    """
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    pairs = layout_surfaces(layout)
    for surf, mesh in pairs:
        write_ply(folder / surf.mesh_path, mesh)
    surfaces = [s for s, _ in pairs]
    (folder / "scene.xml").write_text(scene_xml(surfaces))
    info = dict(meta, generator_version=GENERATOR_VERSION, num_buildings=len(layout.buildings),
                num_posts=int(len(layout.posts_xy)), bounds_xy=layout.bounds_xy.tolist())
    (folder / "world.json").write_text(json.dumps(info, indent=1, sort_keys=True))
    return surfaces
