"""Bring-your-own trajectory files (``trajectory.kind: file``): camera-frame KITTI ground truth and
body-frame files placed in the scene, against independent truth (the known body poses the files
are made from, closed-form placements), and the route checks (outside the scene, under the
ground, inside a building) as one-line exit-2 errors of ``isac-sim validate``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from isac_sim.camera.model import mount_transform
from isac_sim.geometry import InputError, Trajectory, pose_from_xyz_yaw, se3, se3_inv
from isac_sim.geometry.lie import yaw_of
from isac_sim.geometry.trajfile import write_kitti_poses_file, write_tum_trajectory_file
from isac_sim.pipeline.vo import chain_body, vo_increments_from_file
from isac_sim.scenario import (CameraMount, DriveTrajectory, FileTrajectory, ProceduralScene,
                               parse_scenario)
from isac_sim.trajectory import camera_file_to_body, make_trajectory
from isac_sim.world import World
from isac_sim.world.route import route_problems

from ..test_trajectory import layout_world

ROOT = Path(__file__).resolve().parents[2]
RNG = np.random.default_rng(0)


CITY = layout_world(ProceduralScene())
#: a flat, empty ground 20 km across: every placement is legal
OPEN = World(name="open", kind="procedural", xml_path=Path("unused.xml"), surfaces=(),
             bounds_xy=np.array([[-1e4, -1e4], [1e4, 1e4]]), digest="0" * 16)
MOUNT = CameraMount(position_m=(1.0, 0.2, 0.3), yaw_deg=3.0, pitch_deg=5.0, roll_deg=-1.0)


def kitti_gt(T_world_body: np.ndarray, T_body_cam: np.ndarray) -> np.ndarray:
    """What KITTI ships: the camera's poses relative to its first one (OpenCV axes)."""
    T_cam = T_world_body @ T_body_cam
    return se3_inv(T_cam[0]) @ T_cam


def drive_gt() -> Trajectory:
    return make_trajectory(DriveTrajectory(length_m=150), CITY, np.random.default_rng(3))


# ----------------------------------------------------------------------------- camera frame
def test_kitti_camera_file_loads_back_to_the_body_poses(tmp_path):
    gt = drive_gt()
    Tbc = mount_transform(MOUNT)
    f = tmp_path / "00.txt"
    write_kitti_poses_file(f, kitti_gt(gt.T_world_body, Tbc))
    x0, y0, z0 = gt.pos_m[0]
    cfg = FileTrajectory(kind="file", path=f, frame="camera", origin_m=(x0, y0),
                         yaw_deg=float(np.degrees(gt.yaw_rad[0])), height_m=z0)
    back = make_trajectory(cfg, CITY, RNG, T_body_cam=Tbc)
    np.testing.assert_allclose(back.t_s, gt.t_s)
    np.testing.assert_allclose(back.T_world_body, gt.T_world_body, atol=1e-9)
    # the same file as a camera-frame VO result dead-reckons onto the same poses
    inc = vo_increments_from_file(f, t_span_s=(gt.t_s[0], gt.t_s[-1]), rate_hz=10.0,
                                  T_body_x=Tbc)
    np.testing.assert_allclose(chain_body(inc, back.T_world_body[0]).T_world_body,
                               back.T_world_body, atol=1e-9)


def test_camera_file_closed_form_placement(tmp_path):
    """A camera driving 1 m per frame along its z (forward), default mount (level, 0.1 m up),
    placed at (10, 20) heading north: the body runs north along x = 10, 1.5 m above the ground."""
    n = 6
    T = se3(np.tile(np.eye(3), (n, 1, 1)), np.c_[np.zeros(n), np.zeros(n), np.arange(n)])
    f = tmp_path / "gt.kitti"
    write_kitti_poses_file(f, T)
    cfg = FileTrajectory(kind="file", path=f, frame="camera", origin_m=(10, 20), yaw_deg=90)
    tr = make_trajectory(cfg, OPEN, RNG, T_body_cam=mount_transform(CameraMount()))
    np.testing.assert_allclose(tr.pos_m, np.c_[np.full(n, 10.0), 20.0 + np.arange(n),
                                               np.full(n, 1.5)], atol=1e-12)
    np.testing.assert_allclose(yaw_of(tr.T_world_body), np.pi / 2, atol=1e-12)
    np.testing.assert_allclose(tr.T_world_body[:, 2, :3], [[0, 0, 1]] * n, atol=1e-12)  # level
    # [x, y, z] sets the height itself; follow_ground keeps a descending route on the ground
    up = make_trajectory(cfg.model_copy(update={"origin_m": (10, 20, 4.0)}), OPEN, RNG,
                         T_body_cam=mount_transform(CameraMount()))
    np.testing.assert_allclose(up.pos_m[:, 2], 4.0, atol=1e-12)
    T[:, 1, 3] = 0.5 * np.arange(n)        # camera y is down: the route descends 0.5 m a frame
    write_kitti_poses_file(f, T)
    with pytest.raises(InputError, match="under the ground.*follow_ground"):
        make_trajectory(cfg, OPEN, RNG, T_body_cam=mount_transform(CameraMount()))
    flat = make_trajectory(cfg.model_copy(update={"follow_ground": True}), OPEN, RNG,
                           T_body_cam=mount_transform(CameraMount()))
    np.testing.assert_allclose(flat.pos_m[:, 2], 1.5)


def _rotation(draw_angles):
    return Rotation.from_euler("zyx", draw_angles, degrees=True).as_matrix()


angles = st.tuples(st.floats(-180, 180), st.floats(-30, 30), st.floats(-30, 30))


@settings(max_examples=40, deadline=None)
@given(x0=st.floats(-500, 500), y0=st.floats(-500, 500), z0=st.floats(30, 40),
       yaw0=st.floats(-180, 180), mount_pos=st.tuples(*[st.floats(-2, 2)] * 3),
       mount_ang=st.tuples(st.floats(-45, 45), st.floats(-30, 30), st.floats(-10, 10)),
       steps=st.lists(st.tuples(st.floats(0, 3), st.floats(-0.3, 0.3), st.floats(-0.2, 0.2),
                                angles), min_size=1, max_size=8))
def test_camera_file_round_trip(tmp_path_factory, x0, y0, z0, yaw0, mount_pos, mount_ang, steps):
    """Any body path starting level at (x0, y0, z0) heading yaw0, any mount: body -> KITTI camera
    file -> body is the identity."""
    T = [pose_from_xyz_yaw(np.array([[x0, y0, z0]]), np.radians([yaw0]))[0]]
    for dx, dy, dz, ang in steps:
        T.append(T[-1] @ se3(_rotation(ang), np.array([dx, dy, dz])))
    T = np.array(T)
    mount = CameraMount(position_m=mount_pos, yaw_deg=mount_ang[0], pitch_deg=mount_ang[1],
                        roll_deg=mount_ang[2])
    Tbc = mount_transform(mount)
    f = tmp_path_factory.mktemp("rt") / "gt.kitti"
    write_kitti_poses_file(f, kitti_gt(T, Tbc))
    cfg = FileTrajectory(kind="file", path=f, frame="camera", origin_m=(x0, y0, z0),
                         yaw_deg=yaw0)
    back = make_trajectory(cfg, OPEN, RNG, T_body_cam=Tbc)
    np.testing.assert_allclose(back.T_world_body, T, atol=1e-8)
    # the closed form itself: any file frame (not only the first camera's) gives the same
    A = se3(_rotation((10.0, 20.0, -5.0)), np.array([3.0, -4.0, 5.0]))
    np.testing.assert_allclose(camera_file_to_body(A @ T @ Tbc, Tbc, T[0]), T, atol=1e-8)


def test_camera_frame_needs_the_mount(tmp_path):
    f = tmp_path / "gt.kitti"
    write_kitti_poses_file(f, np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(TypeError, match="mount"):
        make_trajectory(FileTrajectory(kind="file", path=f, frame="camera"), OPEN, RNG)


# ----------------------------------------------------------------------------- body frame
def test_tum_body_file_with_yaw_and_offset(tmp_path):
    t = np.arange(5) * 0.1
    T = pose_from_xyz_yaw(np.c_[10 * t, np.zeros(5), np.full(5, 1.5)], np.full(5, 0.3))
    f = tmp_path / "gt.tum"
    write_tum_trajectory_file(f, Trajectory(t, T))
    default = make_trajectory(FileTrajectory(kind="file", path=f), OPEN, RNG)
    assert FileTrajectory(kind="file", path=f).frame == "body"   # today's default
    np.testing.assert_allclose(default.T_world_body, T, atol=1e-12)  # read as it is
    cfg = FileTrajectory(kind="file", path=f, yaw_deg=90, offset_m=(100, 200, 0.5))
    tr = make_trajectory(cfg, OPEN, RNG)
    np.testing.assert_allclose(tr.t_s, t)
    # Rz(90) (x, y, z) + offset = (-y, x, z) + offset
    np.testing.assert_allclose(tr.pos_m, np.c_[100 - T[:, 1, 3], 200 + T[:, 0, 3],
                                               T[:, 2, 3] + 0.5], atol=1e-9)
    np.testing.assert_allclose(yaw_of(tr.T_world_body), 0.3 + np.pi / 2, atol=1e-12)


# ----------------------------------------------------------------------------- checks
def test_route_checks_name_the_first_bad_pose(tmp_path):
    f = tmp_path / "gt.tum"
    x, y = CITY.buildings[0].footprint_xy.mean(axis=0)
    f.write_text("# a comment line\n"
                 "0.0 0.0 0.5 1.5 0 0 0 1\n"
                 "0.1 0.5 0.5 -0.5 0 0 0 1\n"                  # under the ground
                 f"0.2 {x:.3f} {y:.3f} 1.5 0 0 0 1\n"          # inside a building
                 "0.3 5000 0 1.5 0 0 0 1\n")                   # outside the scene
    with pytest.raises(InputError) as e:
        make_trajectory(FileTrajectory(kind="file", path=f), CITY, RNG)
    msg = str(e.value)
    assert e.value.field == "trajectory.path" and len(msg.splitlines()) == 1
    assert "pose 1 (t = 0.10 s, gt.tum:3)" in msg and "under the ground" in msg, msg
    assert "offset_m" in e.value.fix
    assert route_problems(CITY, np.array([[x, y, 1.5]]))[2] == "building"
    assert route_problems(CITY, np.array([[5000, 0, 1.5]]))[2] == "outside"
    assert route_problems(CITY, np.array([[0, 0.5, 1.5]])) is None


def test_camera_poses_read_as_body_poses_are_caught(tmp_path):
    """KITTI ground truth with the default frame: the route climbs along the camera's z."""
    gt = drive_gt()
    f = tmp_path / "00.txt"
    write_kitti_poses_file(f, kitti_gt(gt.T_world_body, mount_transform(CameraMount())))
    with pytest.raises(InputError) as e:
        make_trajectory(FileTrajectory(kind="file", path=f), CITY, RNG)
    assert "above the ground" in e.value.problem and "frame: camera" in e.value.fix
    # ... and reversed (driving along -z), under the ground: the fix points at the frame too
    rev = kitti_gt(gt.T_world_body, mount_transform(CameraMount()))
    rev[:, 2, 3] *= -1
    write_kitti_poses_file(f, rev)
    with pytest.raises(InputError) as e:
        make_trajectory(FileTrajectory(kind="file", path=f), CITY, RNG)
    assert "under the ground" in e.value.problem and "frame: camera" in e.value.fix


def test_frame_keys_are_checked():
    base = {"name": "t", "radio": {"base_stations": [{"name": "a", "position": [0, 0, 10]}]}}

    def traj(**kw):
        return parse_scenario({**base, "trajectory": {"kind": "file", "path": "x.tum", **kw}})

    with pytest.raises(InputError, match=r"trajectory.frame.*'body' or 'camera'"):
        traj(frame="cam")
    with pytest.raises(InputError, match="origin_m: is for frame: camera"):
        traj(origin_m=[1, 2])
    with pytest.raises(InputError, match="offset_m: is for frame: body"):
        traj(frame="camera", offset_m=[1, 2, 3])
    with pytest.raises(InputError, match="origin_m"):
        traj(frame="camera", origin_m=[1, 2, 3], height_m=1.5)


# ----------------------------------------------------------------------------- the CLI
def cli(*args):
    return subprocess.run([sys.executable, "-m", "isac_sim.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=600)


def _smoke_with(tmp_path, trajectory: dict, rows: str) -> Path:
    data = yaml.safe_load((ROOT / "scenes" / "smoke.yaml").read_text())
    (tmp_path / "gt.tum").write_text(rows)
    data["trajectory"] = {"kind": "file", "path": "gt.tum", **trajectory}
    data["output"] = {"dir": str(tmp_path / "runs")}
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data))
    return f


# smoke.yaml: street centre lines at x, y = 0 and 52; a block of buildings in between
CLI_BAD = {
    "unknown frame": ({"frame": "enu"}, "0 0 0 1.5 0 0 0 1\n0.1 0.5 0 1.5 0 0 0 1\n",
                      "trajectory.frame"),
    "under the ground": ({}, "0 0 0 1.5 0 0 0 1\n0.1 0.5 0 -1 0 0 0 1\n", "under the ground"),
    "inside a building": ({}, "0 0 0 1.5 0 0 0 1\n0.1 16.5 12.5 1.5 0 0 0 1\n", "inside building"),
    "outside the scene": ({"offset_m": [900, 0, 0]}, "0 0 0 1.5 0 0 0 1\n", "outside the scene"),
}


@pytest.mark.parametrize("case", sorted(CLI_BAD))
def test_validate_rejects_bad_trajectory_files(tmp_path, case):
    traj, rows, needle = CLI_BAD[case]
    r = cli("validate", str(_smoke_with(tmp_path, traj, rows)))
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert needle in lines[0] and "fix" in lines[0], lines[0]
    assert not (tmp_path / "runs").exists()


def test_the_byo_example_validates():
    r = cli("validate", "scenes/examples/byo/byo.yaml")
    assert r.returncode == 0, r.stderr
    assert "ok" in r.stdout
