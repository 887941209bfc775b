"""Make the stress suite's VO file with injected failures (scenes/stress/data/default_vo_failures.tum).

Runs the shipped C-LSTM on the rendered frames of scenes/default.yaml (frames and VO come from
the cache when present; rendering the route cold takes a few minutes on 2 cores), turns its
steps into the camera poses a VO program would write (first pose the identity, OpenCV axes,
TUM lines ``t x y z qx qy qz qw`` on the simulation clock), and injects three failures:

- scale drift: step translations times ``1 + 0.10 t / T`` (1.00 at the start, 1.10 at the end);
- a heading jump: one step at 20 s turns 10 deg more (about the camera's y axis, i.e. yaw);
- a dropout with re-initialisation: the frames of 30-32 s are missing and the motion during
  them is lost (the pose after the gap continues from the pose before it, as a VO that lost
  track and restarted its map reports).

    .venv/bin/python benchmarks/make_stress_vo_file.py [--out scenes/stress/data/default_vo_failures.tum]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))   # before benchmarks/ (its vo.py would shadow the vo package)

from isac_sim.camera.model import mount_transform  # noqa: E402
from isac_sim.geometry import Trajectory, se3_inv  # noqa: E402
from isac_sim.geometry.trajfile import write_tum_trajectory_file  # noqa: E402
from isac_sim.pipeline import build_context  # noqa: E402
from isac_sim.pipeline.camera import camera_stage  # noqa: E402
from isac_sim.pipeline.vo import vo_stage  # noqa: E402
from isac_sim.scenario import load_scenario  # noqa: E402
SCALE_DRIFT = 0.10
JUMP_T_S, JUMP_DEG = 20.0, 10.0
GAP_S = (30.0, 32.0)


def inject(t_s: np.ndarray, T_rel_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return frame times and camera poses ``(M,), (M, 4, 4)`` with the failures injected into
    the camera-frame steps ``T_rel_cam (N-1, 4, 4)`` at frames ``t_s (N,)``."""
    T_rel = T_rel_cam.copy()
    span = t_s[-1] - t_s[0]
    T_rel[:, :3, 3] *= (1.0 + SCALE_DRIFT * (t_s[1:] - t_s[0]) / span)[:, None]
    k = int(np.searchsorted(t_s, JUMP_T_S))
    T_rel[k, :3, :3] = Rotation.from_euler("y", JUMP_DEG, degrees=True).as_matrix() @ T_rel[k, :3, :3]
    gap = (t_s[1:] > GAP_S[0]) & (t_s[1:] <= GAP_S[1])
    T_rel[gap] = np.eye(4)                     # motion during the gap is lost
    T = np.empty((len(t_s), 4, 4))
    T[0] = np.eye(4)
    for i, S in enumerate(T_rel):
        T[i + 1] = T[i] @ S
    keep = ~((t_s > GAP_S[0]) & (t_s < GAP_S[1]))
    return t_s[keep], T[keep]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "scenes/stress/data/default_vo_failures.tum")
    args = ap.parse_args(argv)
    scn = load_scenario(ROOT / "scenes/default.yaml")
    ctx = build_context(scn)
    vo = vo_stage(ctx, camera_stage(ctx))
    inc = vo.increments
    T_body_cam = mount_transform(scn.camera.mount)
    # body-frame steps back to the camera frame: T_rel_cam = T_cb^-1 T_rel_body T_cb
    T_rel_cam = se3_inv(T_body_cam)[None] @ inc.T_rel @ T_body_cam[None]
    T_rel_cam[~inc.valid] = np.eye(4)
    t, T = inject(inc.t_s, T_rel_cam)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_tum_trajectory_file(args.out, Trajectory(t, T))
    print(f"{args.out}: {len(t)} poses, {t[0]:.1f}-{t[-1]:.1f} s (VO {vo.info['method']}; "
          f"scale drift {SCALE_DRIFT:.0%}, {JUMP_DEG:g} deg jump at {JUMP_T_S:g} s, gap "
          f"{GAP_S[0]:g}-{GAP_S[1]:g} s)")


if __name__ == "__main__":
    main()
