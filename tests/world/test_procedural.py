"""Procedural city: layout rules, closed meshes, XML, cache (no Sionna beyond material names)."""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from isac_sim.cache import materialise
from isac_sim.geometry import InputError
from isac_sim.scenario import ProceduralScene
from isac_sim.world import build_world, world_key
from isac_sim.world.ply import prism_parts, read_ply
from isac_sim.world.procedural import generate_layout

CFG = ProceduralScene()  # 4 x 3 blocks of 60 m, 14 m streets


def _rects(layout):
    fp = np.array([b.footprint_xy for b in layout.buildings])
    return fp.min(axis=1), fp.max(axis=1)


@pytest.mark.parametrize("cfg", [CFG, ProceduralScene(blocks=(2, 2), block_size_m=(40, 90),
                                                      lot_width_m=(8, 14), sidewalk_m=2),
                                 ProceduralScene(blocks=(3, 1), block_size_m=(18, 25),
                                                 lot_width_m=(5, 9))])
def test_layout_rules(cfg):
    lay = generate_layout(cfg, seed=3)
    lo, hi = _rects(lay)
    w, s = cfg.street_width_m, cfg.sidewalk_m
    bx, by = cfg.block_size_m
    # every building lies in one block, set back by the pavement
    pitch = np.array([bx + w, by + w])
    blk = np.floor((lo - 0.5 * w) / pitch)
    x0 = blk * pitch + 0.5 * w + s
    x1 = x0 + np.array([bx, by]) - 2 * s
    assert np.all(lo >= x0 - 1e-9) and np.all(hi <= x1 + 1e-9)
    assert np.all(blk >= 0) and np.all(blk < np.array(cfg.blocks))
    # no two buildings overlap (axis-aligned rectangles: overlap of open intervals)
    ov = ((lo[:, None, 0] < hi[None, :, 0] - 1e-9) & (lo[None, :, 0] < hi[:, None, 0] - 1e-9)
          & (lo[:, None, 1] < hi[None, :, 1] - 1e-9) & (lo[None, :, 1] < hi[:, None, 1] - 1e-9))
    np.fill_diagonal(ov, False)
    assert not ov.any()
    h = np.array([b.z_max for b in lay.buildings])
    assert h.min() >= cfg.building_height_m[0] and h.max() <= cfg.building_height_m[1]
    assert {b.radio_material for b in lay.buildings} <= set(cfg.facade_materials)
    # footprints are CCW (positive shoelace area)
    for b in lay.buildings:
        x, y = b.footprint_xy.T
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_layout_varied_and_seeded():
    a, b, c = generate_layout(CFG, 1), generate_layout(CFG, 1), generate_layout(CFG, 2)
    fa = np.concatenate([x.footprint_xy for x in a.buildings])
    assert np.array_equal(fa, np.concatenate([x.footprint_xy for x in b.buildings]))
    assert len(a.buildings) != len(c.buildings) or not np.array_equal(
        fa, np.concatenate([x.footprint_xy for x in c.buildings]))
    lo, hi = _rects(a)
    widths = np.sort(np.concatenate([hi - lo]).ravel())
    assert widths.std() > 3.0  # not one repeated lot
    h = np.array([x.z_max for x in a.buildings])
    assert h.std() > 3.0
    assert len(a.buildings) >= 4 * 12  # several buildings per block, not monoliths
    # a courtyard: the centre of each block is free
    bx, by = CFG.block_size_m
    w = CFG.street_width_m
    centres = np.array([[(i + 0.5) * bx + (i + 0.5) * w, (j + 0.5) * by + (j + 0.5) * w]
                        for i in range(4) for j in range(3)])
    inside = (lo[None] <= centres[:, None]) & (centres[:, None] <= hi[None])
    assert not inside.all(axis=2).any()


def test_street_grid_and_posts():
    lay = generate_layout(CFG, 0)
    g = lay.streets
    assert g.nodes_xy.shape == (5 * 4, 2) and len(g.edges) == 4 * 4 + 5 * 3
    assert np.allclose(g.edge_lengths_m(), [74.0] * len(g.edges))
    assert np.allclose(g.nodes_xy[0], 0) and np.allclose(g.nodes_xy[-1], [4 * 74, 3 * 74])
    # posts on the pavement: not on the road, not in a building, about 25 m apart
    p = lay.posts_xy
    assert len(p) == 12 * 4 * 2
    assert not g.on_street(p).any()
    lo, hi = _rects(lay)
    assert not ((lo[None] - 0.15 <= p[:, None]) & (p[:, None] <= hi[None] + 0.15)).all(2).any()
    none = generate_layout(CFG.model_copy(update={"street_furniture": False}), 0)
    assert len(none.posts_xy) == 0


def _closed_outward(meshes):
    """Independent checks of a closed surface: weld vertices, every edge twice in opposite
    directions; divergence theorem volume > 0; stored normals = winding normals."""
    pos = np.concatenate([m.positions for m in meshes])
    off = np.cumsum([0] + [len(m.positions) for m in meshes[:-1]])
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, off)])
    key, inv = np.unique(np.round(pos, 5), axis=0, return_inverse=True)
    f = inv.ravel()[faces]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fwd = {tuple(e) for e in edges}
    assert len(fwd) == len(edges)  # no edge twice in the same direction
    assert all((b, a) in fwd for a, b in fwd)  # each edge has its twin
    a, b, c = (pos[faces[:, k]] for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    nrm = np.concatenate([m.normals for m in meshes])[faces]
    assert np.allclose(nrm, n[:, None, :], atol=1e-6)
    return vol


def test_prism_closed_with_metric_uv():
    fp = np.array([[0, 0], [10, 0], [10, 4], [0, 4.0]])
    parts = prism_parts(fp, 0.0, 7.0)
    vol = _closed_outward(list(parts.values()))
    assert vol == pytest.approx(10 * 4 * 7)
    walls = parts["walls"]
    # u is the distance along the perimeter, v the height: texture scale is 1 unit per metre
    assert walls.uv[:, 0].max() == pytest.approx(28.0) and walls.uv[:, 1].max() == 7.0
    for f in walls.faces:
        p, uv = walls.positions[f], walls.uv[f]
        d3 = np.linalg.norm(p[1] - p[0]), np.linalg.norm(p[2] - p[0])
        d2 = np.linalg.norm(uv[1] - uv[0]), np.linalg.norm(uv[2] - uv[0])
        assert np.allclose(d3, d2)
    assert np.allclose(parts["top"].uv, fp)


def test_world_files(tmp_path):
    cfg = ProceduralScene(blocks=(2, 1), block_size_m=(40, 40))
    w = build_world(cfg, seed=5, cache_dir=tmp_path)
    assert w.xml_path == tmp_path.resolve() / "worlds" / world_key(cfg, 5) / "scene.xml"
    assert len(world_key(cfg, 5)) == 16 and world_key(cfg, 5) != world_key(cfg, 6)
    root = ET.parse(w.xml_path).getroot()
    assert root.tag == "scene" and root.get("version") == "2.1.0"
    bsdf_ids = {b.get("id") for b in root.findall("bsdf")}
    assert bsdf_ids == {f"itu_{m}" for m in w.radio_materials()}
    shapes = {s.get("id")[5:]: s for s in root.findall("shape")}
    assert set(shapes) == {s.name for s in w.surfaces}
    by_name = {s.name: s for s in w.surfaces}
    for b in w.buildings:
        s_w, s_r = by_name[b.name], by_name[b.name + "_roof"]
        assert s_w.kind == "building" and s_r.kind == "roof"
        assert shapes[b.name].find("ref").get("id") == f"itu_{b.radio_material}"
        assert s_r.radio_material == cfg.roof_material
        meshes = [read_ply(s_w.mesh_path), read_ply(s_r.mesh_path)]
        x, y = b.footprint_xy.T
        area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
        assert _closed_outward(meshes) == pytest.approx(area * b.z_max, rel=1e-5)
    g = read_ply(by_name["ground"].mesh_path)
    assert np.allclose(g.positions[:, 2], 0) and np.allclose(g.normals, [0, 0, 1])
    assert np.allclose(g.uv, g.positions[:, :2])
    assert np.allclose(g.positions[:, :2].min(0), w.bounds_xy[0])
    posts = read_ply(by_name["lamp_posts"].mesh_path)
    assert posts.positions[:, 2].max() == pytest.approx(6.0)
    assert by_name["lamp_posts"].radio_material == "metal"
    # same config and seed: same bytes, from a fresh cache
    w2 = build_world(cfg, seed=5, cache_dir=tmp_path / "other")
    for s in w.surfaces:
        other = w2.xml_path.parent / s.mesh_path.relative_to(w.xml_path.parent)
        assert s.mesh_path.read_bytes() == other.read_bytes()
    # scene.seed wins over the scenario seed
    w3 = build_world(cfg.model_copy(update={"seed": 5}), seed=99, cache_dir=tmp_path / "x")
    assert [b.z_max for b in w3.buildings] == [b.z_max for b in w.buildings]


def test_cache_reused_and_atomic(tmp_path):
    folder = tmp_path / "worlds" / "abc"
    calls = []

    def write(tmp: Path):
        calls.append(tmp)
        for k in range(20):
            (tmp / f"f{k}").write_text("x" * 1000)

    with ThreadPoolExecutor(4) as ex:
        results = list(ex.map(lambda _: materialise(folder, write), range(8)))
    assert all(r == folder for r in results)
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"f{k}" for k in range(20))
    assert [p.name for p in (tmp_path / "worlds").iterdir()] == ["abc"]  # no temp folders left
    n = len(calls)
    materialise(folder, write)
    assert len(calls) == n  # reused, not rewritten
    # a failed writer leaves nothing behind
    with pytest.raises(ZeroDivisionError):
        materialise(tmp_path / "worlds" / "bad", lambda tmp: 1 / 0)
    assert [p.name for p in (tmp_path / "worlds").iterdir()] == ["abc"]


def test_cached_world_not_rewritten(tmp_path):
    cfg = ProceduralScene(blocks=(1, 1))
    w = build_world(cfg, seed=0, cache_dir=tmp_path)
    stamp = w.xml_path.stat().st_mtime_ns
    w2 = build_world(cfg, seed=0, cache_dir=tmp_path)
    assert w2.xml_path.stat().st_mtime_ns == stamp and w2.digest == w.digest


@pytest.mark.parametrize("key,value,field", [
    ("facade_materials", ("concrete", "granite"), "scene.facade_materials[1]"),
    ("roof_material", "itu_concrete", "scene.roof_material"),
])
def test_unknown_material(tmp_path, key, value, field):
    with pytest.raises(InputError) as e:
        build_world(ProceduralScene(**{key: value}), seed=0, cache_dir=tmp_path)
    assert e.value.field == field and "concrete" in e.value.fix


def test_lots_cover_block_edges():
    """Along each block edge the lots leave only alleys, not big holes."""
    lay = generate_layout(CFG, 4)
    lo, hi = _rects(lay)
    s, w = CFG.sidewalk_m, CFG.street_width_m
    for i, j in itertools.product(range(4), range(3)):
        y0 = j * 74 + 0.5 * w + s
        x0 = i * 74 + 0.5 * w + s
        on_south = np.isclose(lo[:, 1], y0) & (lo[:, 0] >= x0 - 1e-9) & (hi[:, 0] <= x0 + 54 + 1e-9)
        covered = np.sum(hi[on_south, 0] - lo[on_south, 0])
        assert covered >= 0.6 * 54


def test_every_scene_kind_of_the_schema_has_a_builder():
    """build_world dispatches on scene.kind through a registry: one builder per schema kind."""
    import typing

    from isac_sim.scenario import Scenario
    from isac_sim.world.build import BUILDERS

    scene_types = typing.get_args(typing.get_args(Scenario.model_fields["scene"].annotation)[0]) \
        or typing.get_args(Scenario.model_fields["scene"].annotation)
    kinds = {typing.get_args(t.model_fields["kind"].annotation)[0] for t in scene_types
             if hasattr(t, "model_fields")}
    assert kinds == {"procedural", "sionna", "file"} == set(BUILDERS)
    with pytest.raises(TypeError, match="unknown scene config"):
        build_world(object(), seed=0, cache_dir=Path("."))
