"""Trajectories against independent truth: finite differences of the sampled poses, closed-form
profiles, the street area and the buildings of the world."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.geometry import InputError
from isac_sim.scenario import (DriveTrajectory, FileTrajectory, ProceduralScene, SionnaScene,
                               WaypointTrajectory)
from isac_sim.trajectory import (WAYPOINT_CORNER_RADIUS_M, make_trajectory, plan_drive,
                                 rounded_polyline, speed_profile)
from isac_sim.world import World, build_world
from isac_sim.world.procedural import generate_layout


def layout_world(cfg: ProceduralScene, seed: int = 0) -> World:
    """A procedural World straight from the layout (no files: trajectories need none)."""
    lay = generate_layout(cfg, seed)
    return World(name="test", kind="procedural", xml_path=Path("unused.xml"), surfaces=(),
                 bounds_xy=lay.bounds_xy, digest="0" * 16, buildings=lay.buildings,
                 streets=lay.streets)


CITY = layout_world(ProceduralScene())


def finite_differences(traj, rate_hz):
    """Chord speed (N-1,), tangential and lateral acceleration (N-2,), chord heading (N-1,)."""
    dt = 1.0 / rate_hz
    p = traj.pos_m
    dp = np.diff(p, axis=0)
    v = np.linalg.norm(dp, axis=1) / dt
    acc = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt ** 2
    vel = (p[2:] - p[:-2]) / (2 * dt)
    sp = np.linalg.norm(vel, axis=1)
    tan = vel / np.where(sp > 0, sp, 1.0)[:, None]
    a_t = np.diff(v) / dt
    a_n = np.linalg.norm(acc - np.einsum("ij,ij->i", acc, tan)[:, None] * tan, axis=1)
    heading = np.arctan2(dp[:, 1], dp[:, 0])
    return v, a_t, a_n, heading, sp


def envelope_speed(s, plan, cfg):
    """Independent speed limit along the path: v(s)^2 = min over every constraint of its speed^2
    plus 2 a times the distance to it (start and end at rest, cruise, each turn)."""
    a, L = cfg.max_accel_mps2, plan.path.total_length_m
    v2 = np.minimum(np.minimum(2 * a * s, 2 * a * (L - s)), cfg.speed_mps ** 2)
    cum = plan.path.cum_length
    for i in np.flatnonzero(plan.path.curvature > 0):
        u2 = cfg.max_lat_accel_mps2 / plan.path.curvature[i]
        dist = np.maximum(np.maximum(cum[i] - s, s - cum[i + 1]), 0.0)
        v2 = np.minimum(v2, u2 + 2 * a * dist)
    return np.sqrt(np.maximum(v2, 0.0))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_drive_dynamics(seed):
    cfg = DriveTrajectory(rate_hz=50.0, length_m=400.0, turn_probability=0.7)
    traj = make_trajectory(cfg, CITY, np.random.default_rng(seed))
    plan = plan_drive(cfg, CITY.streets, np.random.default_rng(seed))
    assert np.allclose(traj.t_s, np.arange(len(traj)) / cfg.rate_hz)
    v, a_t, a_n, heading, sp = finite_differences(traj, cfg.rate_hz)
    assert v.max() <= cfg.speed_mps + 1e-6
    assert v.max() > 0.99 * cfg.speed_mps  # it does reach cruise speed
    # from rest; to rest within the last sample interval (the stop falls between two samples)
    dv = cfg.max_accel_mps2 / cfg.rate_hz
    assert v[0] <= dv and v[-1] <= 2 * dv
    assert np.abs(a_t).max() <= cfg.max_accel_mps2 * (1 + 1e-3)
    assert a_n.max() <= cfg.max_lat_accel_mps2 * (1 + 1e-2)
    assert (plan.path.curvature > 0).sum() >= 1  # at least one turn in 400 m at p = 0.7
    # speed = the planned profile (independent envelope at the chord arc length)
    s = np.concatenate([[0.0], np.cumsum(v / cfg.rate_hz)])
    s_mid = 0.5 * (s[1:] + s[:-1])
    # (near the ends sqrt(2 a s) is too steep for the chord lengths' 1e-3 m error; v[0] and
    # v[-1] are checked above)
    inner = (s_mid > 1.0) & (s_mid < cfg.length_m - 1.0)
    assert np.abs(v - envelope_speed(s_mid, plan, cfg))[inner].max() < 0.02
    # heading = direction of motion
    moving = v > 0.05
    yaw = np.unwrap(traj.yaw_rad)
    mid_yaw = 0.5 * (yaw[1:] + yaw[:-1])
    err = np.angle(np.exp(1j * (mid_yaw - heading)))[moving]
    # exact on lines and arcs (a chord's heading is the mean of its end tangents); a chord that
    # straddles a line/arc joint is off by up to kappa v dt / 4
    assert np.median(np.abs(err)) < 1e-9
    v_turn = np.sqrt(cfg.max_lat_accel_mps2 * cfg.turn_radius_m)
    assert np.abs(err).max() < 0.25 * v_turn / cfg.turn_radius_m / cfg.rate_hz
    # length, level poses at the UE height
    assert traj.path_length_m() == pytest.approx(cfg.length_m, abs=0.05)
    assert np.allclose(traj.pos_m[:, 2], cfg.height_m)
    assert np.allclose(traj.T_world_body[:, 2, :3], [0, 0, 1])


def test_drive_right_hand_lane():
    cfg = DriveTrajectory(rate_hz=10.0, length_m=1500.0, lane_offset_m=3.5)
    traj = make_trajectory(cfg, CITY, np.random.default_rng(7))
    g = CITY.streets
    p = traj.pos_m[:, :2]
    d = np.diff(p, axis=0)
    ok = np.linalg.norm(d, axis=1) > 1e-3
    mid, d = 0.5 * (p[1:] + p[:-1])[ok], d[ok] / np.linalg.norm(d[ok], axis=1)[:, None]
    # away from intersections the car is 3.5 m right of the nearest centre line
    dist_node = np.linalg.norm(mid[:, None] - g.nodes_xy[None], axis=2).min(axis=1)
    far = dist_node > 0.5 * g.width_m + cfg.turn_radius_m + 2
    gx = np.round(mid[:, 0] / 74) * 74
    gy = np.round(mid[:, 1] / 74) * 74
    along_x = np.abs(d[:, 0]) > 0.99
    lateral = np.where(along_x, (mid[:, 1] - gy) * -np.sign(d[:, 0]),
                       (mid[:, 0] - gx) * np.sign(d[:, 1]))
    assert far.sum() > 100
    assert np.allclose(lateral[far], 3.5, atol=1e-6)


def test_drive_same_seed_same_route():
    cfg = DriveTrajectory()
    a = make_trajectory(cfg, CITY, np.random.default_rng(5))
    b = make_trajectory(cfg, CITY, np.random.default_rng(5))
    c = make_trajectory(cfg, CITY, np.random.default_rng(6))
    assert np.array_equal(a.T_world_body, b.T_world_body) and np.array_equal(a.t_s, b.t_s)
    assert len(a) != len(c) or not np.allclose(a.pos_m, c.pos_m)


def test_turn_probability_zero_turns_only_where_forced():
    cfg = DriveTrajectory(length_m=2000.0, turn_probability=0.0, start="corner")
    plan = plan_drive(cfg, CITY.streets, np.random.default_rng(1))
    deg = np.array([len(n) for n in CITY.streets.neighbours()])
    arcs = np.flatnonzero(plan.path.curvature > 0)
    assert len(arcs) >= 4
    mid = plan.path.evaluate(plan.path.cum_length[arcs] + 0.5 * plan.path.length[arcs])[0][:, :2]
    node = np.linalg.norm(mid[:, None] - CITY.streets.nodes_xy[None], axis=2).argmin(axis=1)
    assert np.all(deg[node] == 2)  # from a corner, straight on forever: turns at corners only
    cfg1 = cfg.model_copy(update={"turn_probability": 1.0})
    plan1 = plan_drive(cfg1, CITY.streets, np.random.default_rng(1))
    assert (plan1.path.curvature > 0).sum() > len(arcs)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), nx=st.integers(1, 4), ny=st.integers(1, 3),
       bx=st.floats(20, 90), by=st.floats(20, 90), w=st.floats(8, 24),
       p=st.floats(0, 1), length=st.floats(20, 800))
def test_drive_stays_on_streets(seed, nx, ny, bx, by, w, p, length):
    world = layout_world(ProceduralScene(blocks=(nx, ny), block_size_m=(bx, by), street_width_m=w,
                                         lot_width_m=(8.0, 20.0)), seed)
    o = w / 4
    r = min(8.0, 0.95 * (w / 2 - o) / (1 - np.sqrt(0.5)))
    cfg = DriveTrajectory(length_m=length, lane_offset_m=o, turn_radius_m=r, turn_probability=p,
                          rate_hz=20.0)
    traj = make_trajectory(cfg, world, np.random.default_rng(seed))
    assert not world.inside_building(traj.pos_m).any()
    assert world.streets.on_street(traj.pos_m[:, :2]).all()
    assert traj.path_length_m() == pytest.approx(length, abs=0.05)
    v = np.linalg.norm(np.diff(traj.pos_m, axis=0), axis=1) * cfg.rate_hz
    assert v.max() <= cfg.speed_mps + 1e-6


def test_drive_errors():
    mesh_world = World(name="m", kind="sionna", xml_path=Path("x.xml"), surfaces=(),
                       bounds_xy=np.zeros((2, 2)), digest="0" * 16)
    with pytest.raises(InputError) as e:
        make_trajectory(DriveTrajectory(), mesh_world, np.random.default_rng(0))
    assert e.value.field == "trajectory.kind" and "waypoints" in e.value.fix
    with pytest.raises(InputError) as e:
        make_trajectory(DriveTrajectory(lane_offset_m=7.5), CITY, np.random.default_rng(0))
    assert e.value.field == "trajectory.lane_offset_m"
    with pytest.raises(InputError) as e:
        make_trajectory(DriveTrajectory(turn_radius_m=15.0), CITY, np.random.default_rng(0))
    assert e.value.field == "trajectory.turn_radius_m" and "11.9" in e.value.fix


def test_speed_profile_closed_form():
    trap = speed_profile(np.array([100.0]), np.array([10.0]), 2.0)
    assert trap.duration_s == pytest.approx(100 / 10 + 10 / 2)
    tri = speed_profile(np.array([16.0]), np.array([10.0]), 2.0)
    assert tri.duration_s == pytest.approx(2 * np.sqrt(16 / 2))
    s, v = tri.at(np.array([0.0, 2 * np.sqrt(2), 4 * np.sqrt(2)]))
    assert np.allclose(s, [0, 8, 16]) and np.allclose(v, [0, np.sqrt(32), 0], atol=1e-6)
    # a slow middle section: brake to 3 m/s before it, hold it through, speed up after
    prof = speed_profile(np.array([100.0, 10.0, 100.0]), np.array([10.0, 3.0, 10.0]), 2.0)
    s, v = prof.at(np.linspace(0, prof.duration_s, 5001))
    in_mid = (s > 100 + 1e-6) & (s < 110 - 1e-6)
    assert np.allclose(v[in_mid], 3.0)
    # time: two (rest -> 10 -> 3) legs of 100 m, plus 10 m at 3 m/s
    leg = (10 / 2) + (10 - 3) / 2 + (100 - 25 - (100 - 9) / 4) / 10
    assert prof.duration_s == pytest.approx(2 * leg + 10 / 3)


def test_rounded_corner_geometry():
    pts = np.array([[0.0, 0, 0], [50, 0, 0], [50, 30, 0]])
    path = rounded_polyline(pts, 8.0)
    assert path.total_length_m == pytest.approx(50 + 30 - 2 * 8 + np.pi * 8 / 2)
    s = np.linspace(0, path.total_length_m, 20001)
    pos, tan, k = path.evaluate(s)
    # continuous position and heading, arc at distance 8 from its centre (42, 8)
    assert np.abs(np.diff(pos, axis=0)).max() < 1e-2
    assert np.abs(np.diff(np.unwrap(np.arctan2(tan[:, 1], tan[:, 0])))).max() < 1e-3
    on_arc = k > 0
    assert np.allclose(np.linalg.norm(pos[on_arc, :2] - [42, 8], axis=1), 8.0)
    assert np.allclose(pos[-1], [50, 30, 0]) and np.allclose(tan[-1], [0, 1, 0])
    # short legs shrink the radius so the arcs never overlap
    short = rounded_polyline(np.array([[0.0, 0, 0], [4, 0, 0], [4, 4, 0], [8, 4, 0]]), 8.0)
    radii = 1 / short.curvature[short.curvature > 0]
    assert np.all(short.length > -1e-12) and len(radii) == 2 and np.all(radii <= 2.0 + 1e-9)


def test_waypoints_procedural():
    wps = [(0.0, 0.0), (148.0, 0.0), (148.0, 74.0, 4.0), (0.0, 74.0)]
    cfg = WaypointTrajectory(kind="waypoints", waypoints=wps, speed_mps=8.0, rate_hz=50.0)
    traj = make_trajectory(cfg, CITY, np.random.default_rng(0))
    v, a_t, a_n, heading, _ = finite_differences(traj, cfg.rate_hz)
    assert v.max() <= cfg.speed_mps + 1e-6 and v.max() > 0.999 * cfg.speed_mps
    assert np.abs(a_t).max() <= cfg.max_accel_mps2 * (1 + 1e-3)
    assert v[0] < 0.05 and v[-1] < 0.05
    moving = v > 0.05
    yaw = np.unwrap(traj.yaw_rad)
    err = np.angle(np.exp(1j * (0.5 * (yaw[1:] + yaw[:-1]) - heading)))[moving]
    assert np.abs(err).max() < 0.25 * cfg.speed_mps / WAYPOINT_CORNER_RADIUS_M / cfg.rate_hz
    p = traj.pos_m
    assert np.allclose(p[0], [0, 0, 1.5]) and np.allclose(p[-1], [0, 74, 1.5], atol=1e-3)
    # rounded corners pass within r (sqrt 2 - 1) of the corner waypoints
    for w in (np.array([148.0, 0, 1.5]), np.array([148.0, 74, 4.0])):
        gap = np.linalg.norm(p - w, axis=1).min()
        assert gap <= WAYPOINT_CORNER_RADIUS_M * (np.sqrt(2) - 1) + 0.05
    assert not CITY.inside_building(p).any()
    length = 148 + np.hypot(74, 2.5) + 148 - 2 * (2 - np.pi / 2) * WAYPOINT_CORNER_RADIUS_M
    assert traj.path_length_m() == pytest.approx(length, rel=0.01)


def test_waypoint_errors():
    x, y = CITY.buildings[3].footprint_xy.mean(axis=0)
    with pytest.raises(InputError) as e:
        make_trajectory(WaypointTrajectory(kind="waypoints",
                                           waypoints=[(0, 0), (74, 0), (x, y), (74, 74)]),
                        CITY, np.random.default_rng(0))
    assert e.value.field == "trajectory.waypoints[2]" and "inside building bldg_" in e.value.problem
    assert e.value.fix == "move the waypoint into a street"
    with pytest.raises(InputError) as e:  # both ends in streets, the leg cuts a block
        make_trajectory(WaypointTrajectory(kind="waypoints", waypoints=[(0, 0), (74, 74)]),
                        CITY, np.random.default_rng(0))
    assert e.value.field == "trajectory.waypoints[0]"
    assert "passes inside building" in e.value.problem
    with pytest.raises(InputError) as e:
        make_trajectory(WaypointTrajectory(kind="waypoints", waypoints=[(1, 1), (1, 1)]),
                        CITY, np.random.default_rng(0))
    assert e.value.field == "trajectory.waypoints"
    # a repeated waypoint is harmless; a reversal stops and turns
    traj = make_trajectory(WaypointTrajectory(kind="waypoints", rate_hz=50.0,
                                              waypoints=[(0, 0), (30, 0), (30, 0), (10, 0)]),
                           CITY, np.random.default_rng(0))
    v = np.linalg.norm(np.diff(traj.pos_m, axis=0), axis=1) * 50
    k = np.argmax(traj.pos_m[:, 0])
    assert traj.pos_m[k, 0] == pytest.approx(30, abs=1e-3) and v[k - 1:k + 1].max() < 0.05


def test_waypoints_on_sionna_scene(tmp_path):
    world = build_world(SionnaScene(kind="sionna", name="simple_street_canyon"), seed=0,
                        cache_dir=tmp_path)
    traj = make_trajectory(WaypointTrajectory(kind="waypoints", waypoints=[(-50, 0), (50, 0)]),
                           world, np.random.default_rng(0))
    assert np.allclose(traj.pos_m[:, 2], world.ground_z(np.zeros((1, 2)))[0] + 1.5)
    with pytest.raises(InputError) as e:
        make_trajectory(WaypointTrajectory(kind="waypoints",
                                           waypoints=[(-50, 0), (-46.5, -22.5)]),
                        world, np.random.default_rng(0))
    assert e.value.field == "trajectory.waypoints[1]" and "building_1" in e.value.problem
    with pytest.raises(InputError):
        make_trajectory(DriveTrajectory(), world, np.random.default_rng(0))


def test_file_trajectory(tmp_path):
    f = tmp_path / "gt.tum"
    t = np.arange(5) * 0.1
    rows = [f"{ti:.3f} {2 * ti:.3f} 0.5 1.5 0 0 0 1" for ti in t]
    f.write_text("\n".join(rows) + "\n")
    traj = make_trajectory(FileTrajectory(kind="file", path=f), CITY, np.random.default_rng(0))
    assert np.allclose(traj.t_s, t) and np.allclose(traj.pos_m[:, 0], 2 * t)
    x, y = CITY.buildings[0].footprint_xy.mean(axis=0)
    rows.append(f"0.500 {x:.3f} {y:.3f} 1.5 0 0 0 1")  # in the middle of a building
    f.write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError) as e:
        make_trajectory(FileTrajectory(kind="file", path=f), CITY, np.random.default_rng(0))
    assert e.value.field == "trajectory.path" and "pose 5" in e.value.problem
    assert "bldg_0000" in e.value.problem
