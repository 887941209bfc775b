"""Make the example's KITTI files: ground truth of the camera and a noisy VO result.

A known drive (waypoints through the street grid of byo.yaml's scene, 8 m/s, 10 Hz) is turned
into what a KITTI user has: the left camera's poses relative to the first one, OpenCV axes
(x right, y down, z forward), 12 numbers a line (``gt_camera.kitti``), and a VO result of the
same camera (``vo_camera.kitti``): every step's translation 3 % too long, with 1 % + 2 mm
translation noise and 1 mrad rotation noise per axis (seeded).

    .venv/bin/python scenes/examples/byo/make_data.py    # rewrites the two files next to it
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from isac_sim.camera.model import mount_transform
from isac_sim.geometry import se3, se3_inv
from isac_sim.geometry.trajfile import write_kitti_poses_file
from isac_sim.scenario import CameraMount, WaypointTrajectory, load_scenario
from isac_sim.trajectory import make_trajectory
from isac_sim.world import World
from isac_sim.world.procedural import generate_layout

HERE = Path(__file__).resolve().parent
WAYPOINTS = [(0.0, 10.0), (0.0, 148.0), (148.0, 148.0)]   # north along x = 0, then east
SCALE_ERROR = 0.03
TRANS_STD_FRAC, TRANS_STD_MIN_M, ROT_STD_RAD = 0.01, 0.002, 0.001


def main() -> None:
    scn = load_scenario(HERE / "byo.yaml")
    lay = generate_layout(scn.scene, scn.scene.seed if scn.scene.seed is not None else scn.seed)
    world = World(name="byo", kind="procedural", xml_path=Path("unused.xml"), surfaces=(),
                  bounds_xy=lay.bounds_xy, digest="0" * 16, buildings=lay.buildings,
                  streets=lay.streets)
    drive = make_trajectory(WaypointTrajectory(kind="waypoints", waypoints=WAYPOINTS,
                                               speed_mps=8.0, rate_hz=10.0, height_m=1.5),
                            world, np.random.default_rng(0))
    T_cam = drive.T_world_body @ mount_transform(CameraMount())   # the default mount
    gt = se3_inv(T_cam[0]) @ T_cam                                # KITTI: relative to frame 0
    write_kitti_poses_file(HERE / "gt_camera.kitti", gt)

    rng = np.random.default_rng(42)
    step = se3_inv(gt[:-1]) @ gt[1:]                              # camera-frame increments
    t = step[:, :3, 3] * (1.0 + SCALE_ERROR)
    std = np.hypot(TRANS_STD_MIN_M, TRANS_STD_FRAC * np.linalg.norm(t, axis=1))
    t = t + rng.normal(size=t.shape) * std[:, None]
    dR = Rotation.from_rotvec(rng.normal(scale=ROT_STD_RAD, size=(len(step), 3))).as_matrix()
    noisy = se3(step[:, :3, :3] @ dR, t)
    vo = np.empty_like(gt)
    vo[0] = np.eye(4)
    for k, s in enumerate(noisy):
        vo[k + 1] = vo[k] @ s
    write_kitti_poses_file(HERE / "vo_camera.kitti", vo)
    print(f"{len(gt)} poses over {drive.t_s[-1]:.1f} s, {drive.path_length_m():.0f} m: "
          f"gt_camera.kitti, vo_camera.kitti")


if __name__ == "__main__":
    main()
