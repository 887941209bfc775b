"""The procedural XML in Sionna RT and plain Mitsuba; mesh scenes by ray casting (a second
implementation of the procedural world's exact geometry)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from scipy.constants import speed_of_light

from isac_sim.geometry import InputError
from isac_sim.llvm import use_variant
from isac_sim.scenario import BaseStation, FileScene, ProceduralScene, SionnaScene
from isac_sim.world import build_world, check_base_stations
from isac_sim.world.mesh import classify_object

TINY = ProceduralScene(blocks=(1, 1), block_size_m=(30.0, 30.0), lot_width_m=(8.0, 15.0),
                       building_height_m=(6.0, 25.0))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return build_world(TINY, seed=11, cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def rt():
    use_variant("radio")
    import sionna.rt  # noqa: PLC0415

    return sionna.rt


def test_loads_in_sionna_with_itu_materials(tiny, rt):
    scene = rt.load_scene(str(tiny.xml_path), merge_shapes=False)
    assert set(scene.objects) == {s.name for s in tiny.surfaces}
    for s in tiny.surfaces:
        mat = scene.objects[s.name].radio_material
        assert mat.itu_type == s.radio_material and mat.name == f"itu_{s.radio_material}"
    assert {b.radio_material for b in tiny.buildings} <= set(TINY.facade_materials)


def test_los_delay_is_distance_over_c(tiny, rt):
    from sionna.rt import PathSolver, PlanarArray, Receiver, Transmitter  # noqa: PLC0415
    from sionna.rt.constants import InteractionType  # noqa: PLC0415

    scene = rt.load_scene(str(tiny.xml_path), merge_shapes=False)
    scene.tx_array = PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
    scene.rx_array = scene.tx_array
    tx, rx = np.array([0.0, -3.0, 6.0]), np.array([40.0, 3.0, 1.5])  # both in the south street
    assert tiny.streets.on_street(np.stack([tx[:2], rx[:2]])).all()
    scene.add(Transmitter("tx", position=tx.tolist()))
    scene.add(Receiver("rx", position=rx.tolist()))
    paths = PathSolver()(scene, max_depth=1, samples_per_src=10**4)
    tau = np.asarray(paths.tau.numpy()).reshape(-1)
    inter = np.asarray(paths.interactions.numpy()).reshape(1, -1)
    valid = np.asarray(paths.valid.numpy()).reshape(-1)
    los = valid & np.all(inter == InteractionType.NONE, axis=0)
    assert los.sum() == 1
    d = np.linalg.norm(rx - tx)
    assert abs(tau[los][0] - d / speed_of_light) / (d / speed_of_light) < 1e-6
    assert (valid & ~los).any()  # and the street reflects (ground, facades)


def test_loads_in_plain_mitsuba(tiny):
    mi = use_variant("rgb")
    try:
        scene = mi.load_file(str(tiny.xml_path), optimize=False)
        assert len(scene.shapes()) == len(tiny.surfaces)
        assert len(mi.load_file(str(tiny.xml_path)).shapes()) >= 1  # merged per BSDF
        assert all(s.bsdf() is not None for s in scene.shapes())
        mesh = next(s for s in scene.shapes() if s.id() == "mesh-ground")
        assert mesh.has_vertex_texcoords() and mesh.has_vertex_normals()
    finally:
        use_variant("radio")


def test_default_city_loads_fast(tmp_path, rt):
    t0 = time.perf_counter()
    w = build_world(ProceduralScene(), seed=0, cache_dir=tmp_path)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    scene = rt.load_scene(str(w.xml_path), merge_shapes=False)
    t_load = time.perf_counter() - t0
    print(f"default 4x3 city: {len(w.buildings)} buildings, {len(scene.objects)} objects; "
          f"build {t_build:.2f} s, Sionna load {t_load:.2f} s")
    assert len(scene.objects) == len(w.surfaces)
    assert t_load < 5.0


def test_simple_street_canyon(tmp_path):
    w = build_world(SionnaScene(kind="sionna", name="simple_street_canyon"), seed=0,
                    cache_dir=tmp_path)
    kinds = {s.name: s.kind for s in w.surfaces}
    assert kinds["floor"] == "ground"
    assert all(kinds[f"building_{i}"] == "building" for i in range(1, 7))
    assert w.radio_materials() == {"glass", "wood", "marble", "brick", "concrete"}
    assert w.buildings == () and w.streets is None
    # building_1 spans x -62..-31, y -36.5..-8.6, z up to 21.8; the street runs along y = 0
    pts = np.array([[-46.5, -22.5, 5.0], [0.0, 0.0, 1.5], [-46.5, -22.5, 23.0], [-46.5, -5, 5]])
    assert w.inside_building(pts).tolist() == [True, False, False, False]
    assert w.building_names_at(pts)[0] == "building_1"
    assert np.allclose(w.ground_z(pts[:, :2]), -0.0308, atol=1e-3)
    assert w.top_z(pts[:1, :2])[0] == pytest.approx(21.815, abs=1e-2)
    polys = w.plan_polygons()
    assert len(polys) == 6
    areas = sorted(_area(p) for p in polys)
    assert areas[0] == pytest.approx(31.12 * 27.89, rel=0.02)
    with pytest.raises(InputError) as e:
        check_base_stations(w, [BaseStation(name="g1", position=(0, 0, 10)),
                                BaseStation(name="g2", position=(-46.5, -22.5, 10))])
    assert e.value.field == "radio.base_stations[1] (g2)" and "building_1" in e.value.problem
    assert "21.8 m" in e.value.fix
    check_base_stations(w, [BaseStation(name="g2", position=(-46.5, -22.5, 23))])  # on the roof


@pytest.mark.parametrize("name,z,area,kind", [
    ("floor", (0, 0), 100, "ground"), ("Plane", (0, 0.1), 10, "ground"),
    ("anything", (0, 0.2), 5000, "ground"), ("Coit_Tower-roof", (20, 30), 50, "roof"),
    ("element_001-itu_metal", (16.8, 16.8), 300, "roof"), ("kerb", (0, 0.3), 10, "other"),
    ("car_3", (0, 1.5), 8, "other"), ("lamp_post_2", (0, 6), 0.1, "furniture"),
    ("Postamt", (0, 20), 400, "building"), ("room", (0, 3), 9000, "other"),
    ("building_1", (0, 21), 870, "building"),
])
def test_classify_object(name, z, area, kind):
    assert classify_object(name, z, area, 10000.0) == kind


def _area(p):
    """Shoelace area of a polygon (K, 2) [m^2]."""
    return abs(0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def _ambiguous(world, pts, margin=0.1):
    """Points within ``margin`` of a building's surface (either answer is fair there)."""
    fp = np.array([b.footprint_xy for b in world.buildings])
    lo, hi = fp.min(axis=1), fp.max(axis=1)
    zt = np.array([b.z_max for b in world.buildings])
    x, z = pts[:, None, :2], pts[:, None, 2]

    def inside(m):
        return (np.all((x > lo - m) & (x < hi + m), axis=2) & (z < zt + m)).any(axis=1)

    return inside(margin) != inside(-margin)


def test_file_scene_agrees_with_procedural(tiny):
    """Ray casting on our own XML loaded as a 'file' scene vs the exact footprint test."""
    as_file = build_world(FileScene(kind="file", path=tiny.xml_path), seed=0, cache_dir=Path("."))
    assert as_file.kind == "file" and as_file.buildings == ()
    kinds = {s.name: s.kind for s in as_file.surfaces}
    assert kinds["ground"] == "ground" and kinds["lamp_posts"] == "furniture"
    assert all(kinds[b.name] == "building" and kinds[b.name + "_roof"] == "roof"
               for b in tiny.buildings)
    rng = np.random.default_rng(0)
    # the block and its streets (the margin of the ground plane holds nothing)
    pts = np.column_stack([rng.uniform(-8, 52, (3000, 2)), rng.uniform(0.2, 26.0, 3000)])
    pts = pts[~_ambiguous(tiny, pts)]
    exact = tiny.inside_building(pts)
    assert 0.05 < exact.mean() < 0.9, exact.mean()
    assert np.array_equal(as_file.inside_building(pts), exact)
    names = as_file.building_names_at(pts[exact])
    assert [n.removesuffix("_roof") for n in names] == tiny.building_names_at(pts[exact])
    assert np.allclose(as_file.ground_z(pts[:50, :2]), 0.0, atol=1e-4)  # float32 rays
    xy = np.array([b.footprint_xy.mean(axis=0) for b in tiny.buildings])
    assert np.allclose(as_file.top_z(xy), [b.z_max for b in tiny.buildings], atol=1e-4)

    walls = sorted(_area(p) for p in as_file.plan_polygons())
    exact_areas = sorted(_area(p) for p in tiny.plan_polygons())
    assert np.allclose(walls[::2], exact_areas, rtol=1e-5)  # walls and roof: same outline


def test_scene_errors(tmp_path):
    with pytest.raises(InputError) as e:
        build_world(SionnaScene(kind="sionna", name="atlantis"), seed=0, cache_dir=tmp_path)
    assert e.value.field == "scene.name" and "'atlantis'" in e.value.problem
    assert "munich" in e.value.fix and "simple_street_canyon" in e.value.fix
    with pytest.raises(InputError) as e:
        build_world(FileScene(kind="file", path=tmp_path / "nope.xml"), seed=0,
                    cache_dir=tmp_path)
    assert e.value.field == "scene.path" and "file not found" in e.value.problem
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='2.1.0'><shape type='ply'>")
    with pytest.raises(InputError) as e:
        build_world(FileScene(kind="file", path=bad), seed=0, cache_dir=tmp_path)
    assert e.value.field == "scene.path" and "bad.xml" in e.value.problem
    missing_mesh = tmp_path / "missing.xml"
    missing_mesh.write_text('<scene version="2.1.0"><bsdf type="diffuse" id="itu_concrete"/>'
                            '<shape type="ply" id="mesh-a"><string name="filename" '
                            'value="meshes/none.ply"/><ref id="itu_concrete" name="bsdf"/>'
                            '</shape></scene>')
    with pytest.raises(InputError) as e:
        build_world(FileScene(kind="file", path=missing_mesh), seed=0, cache_dir=tmp_path)
    assert e.value.field == "scene.path" and "missing.xml" in e.value.problem
