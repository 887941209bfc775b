"""Exact geometry of procedural worlds against hand-made boxes, and base-station checks."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.geometry import InputError
from isac_sim.scenario import BaseStation
from isac_sim.world import Building, StreetGraph, World, check_base_stations
from isac_sim.world.model import PrismGeometry, geometry_of, register_geometry


def _world(buildings) -> World:
    return World(name="boxes", kind="procedural", xml_path=Path("/nonexistent/scene.xml"),
                 surfaces=(), bounds_xy=np.array([[-50.0, -50.0], [50.0, 50.0]]), digest="0" * 16,
                 buildings=tuple(buildings),
                 streets=StreetGraph(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[0, 1]]), 6.0))


BOXES = [
    Building("a", np.array([[0, 0], [10, 0], [10, 5], [0, 5.0]]), 0.0, 20.0, "brick"),
    Building("b", np.array([[20, -5], [30, -5], [30, 5], [20, 5.0]]), 2.0, 8.0, "glass"),
    # a CCW triangle and a diamond |x| + |y + 15| < 5: not only axis-aligned boxes
    Building("tri", np.array([[-20, 0], [-10, 0], [-15, 8.0]]), 0.0, 5.0, "metal"),
    Building("rot", np.array([[0, -20], [5, -15], [0, -10], [-5, -15.0]]), 0.0, 30.0, "wood"),
]


def test_hand_made_boxes():
    w = _world(BOXES)
    pts = np.array([[5, 2.5, 10], [5, 2.5, 20], [5, 2.5, 20.01], [10.01, 2.5, 1], [-1e-3, 1, 1],
                    [25, 0, 1], [25, 0, 2], [25, 0, 8.5],
                    [-15, 4, 1], [-12.6, 4, 1], [-12.4, 4, 1],
                    [0, -15, 29], [3.4, -15, 1], [5.1, -15, 1], [2.4, -12.7, 1], [2.6, -12.2, 1]])
    want = [True, True, False, False, False,
            False, True, False,
            True, True, False,
            True, True, False, True, False]
    assert w.inside_building(pts).tolist() == want
    names = w.building_names_at(pts)
    assert names[0] == "a" and names[6] == "b" and names[8] == "tri" and names[11] == "rot"
    assert names[2] is None
    assert w.plan_polygons()[0].shape == (4, 2)
    assert w.radio_materials() == set()  # no surfaces in this hand-made world
    assert np.allclose(w.top_z(np.array([[5, 2.5], [25, 0], [40, 40]])), [20, 8, 0])
    assert np.allclose(w.ground_z(np.zeros((3, 2))), 0)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_inside_matches_brute_force(seed):
    """Vectorised crossing test vs an explicit per-point, per-box check on random boxes."""
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-40, 30, (12, 2))
    hi = lo + rng.uniform(1, 15, (12, 2))
    z1 = rng.uniform(3, 30, 12)
    boxes = [Building(f"b{i}", np.array([[l[0], l[1]], [h[0], l[1]], [h[0], h[1]], [l[0], h[1]]]),
                      0.0, float(z), "concrete") for i, (l, h, z) in enumerate(zip(lo, hi, z1))]
    pts = np.column_stack([rng.uniform(-45, 50, (300, 2)), rng.uniform(-1, 32, 300)])
    got = _world(boxes).building_names_at(pts)
    for p, g in zip(pts, got):
        inside = [f"b{i}" for i in range(12) if np.all(p[:2] > lo[i]) and np.all(p[:2] < hi[i])
                  and 0 <= p[2] <= z1[i]]
        assert (g is None) == (not inside)
        if inside:
            assert g == inside[0]


def test_street_area():
    g = StreetGraph(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 20.0]]), np.array([[0, 1], [1, 2]]),
                    4.0)
    xy = np.array([[5, 1.9], [5, 2.1], [-1.9, 0], [-2.1, 0], [11.9, 10], [12.1, 10],
                   [11.9, 21.9], [11.9, 22.1], [5, 10]])
    assert g.on_street(xy).tolist() == [True, False, True, False, True, False, True, False, False]


def test_check_base_stations():
    w = _world(BOXES)
    ok = [BaseStation(name="gnb-a", position=(15, 0, 10)),
          BaseStation(name="roof", position=(5, 2, 21))]
    check_base_stations(w, ok)
    with pytest.raises(InputError) as e:
        check_base_stations(w, ok + [BaseStation(name="gnb-b", position=(5, 2, 10))])
    assert e.value.field == "radio.base_stations[2] (gnb-b)"
    assert "inside building a" in e.value.problem and "20.0 m" in e.value.fix
    with pytest.raises(InputError) as e:
        check_base_stations(w, [BaseStation(name="far", position=(1100, 0, 10))])
    assert "outside the scene" in e.value.problem and e.value.field.endswith("(far)")
    check_base_stations(w, [BaseStation(name="near", position=(1000, 0, 10))])  # 950 m out


def test_world_pickles_without_cache():
    w = _world(BOXES)
    w.inside_building(np.zeros((1, 3)))
    assert w._cache
    w2 = pickle.loads(pickle.dumps(w))
    assert w2._cache == {} and w2.inside_building(np.array([[5, 2, 1.0]])).tolist() == [True]


def test_geometry_is_looked_up_by_kind():
    """A world's questions go to the geometry registered for its kind: a new kind needs only a
    registration, and a kind without one says which exist."""
    class Terrace:
        """Everything is ground, at a height that rises 1 m per 10 m of x."""

        def plan_polygons(self, world):
            return []

        def building_index(self, world, points):
            return np.full(len(points), -1), []

        def top_z(self, world, xy):
            return self.ground_z(world, xy)

        def ground_z(self, world, xy):
            return xy[:, 0] / 10.0

    register_geometry("terrace", Terrace())
    w = World(name="t", kind="terrace", xml_path=Path("/nonexistent.xml"), surfaces=(),
              bounds_xy=np.array([[0.0, 0.0], [100.0, 100.0]]), digest="1" * 16)
    assert np.allclose(w.ground_z(np.array([[20.0, 3.0], [55.0, 0.0]])), [2.0, 5.5])
    assert not w.inside_building(np.array([[1.0, 1.0, 0.0]])).any()
    assert isinstance(geometry_of("procedural"), PrismGeometry)
    with pytest.raises(ValueError, match="procedural"):
        World(name="x", kind="nowhere", xml_path=Path("/x.xml"), surfaces=(),
              bounds_xy=np.zeros((2, 2)), digest="2" * 16).ground_z(np.zeros((1, 2)))
