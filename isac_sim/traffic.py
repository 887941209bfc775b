"""Other vehicles: seeded cars driving the street graph and parked at the kerbs.

Traffic is one scene element with one truth: :func:`make_traffic` draws every vehicle's route
(the ego's drive planner, :func:`isac_sim.trajectory.make_trajectory`, with each car's own
speed, lane and generator) and :meth:`Traffic.at` gives their poses and velocities at any time,
for whichever modality asks (the base stations' radar here). Vehicles do not see each other or
the ego: two routes may overlap in space and time (no car-following model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .geometry import InputError, Trajectory
from .scenario import DriveTrajectory
from .trajectory import make_trajectory

TARGETS_COLUMNS = ["t_s", "target", "kind", "x_m", "y_m", "z_m", "yaw_rad", "vx_mps", "vy_mps",
                   "speed_mps"]
"""Columns of ``targets.parquet``: one row per (time, target); ``kind`` ``moving`` | ``parked``,
position of the vehicle's centre [m], heading, velocity [m/s]."""


@dataclass(frozen=True)
class Traffic:
    """Vehicles ``names[i]`` of ``kinds[i]`` (``moving`` | ``parked``) with ground-truth
    trajectories ``tracks[i]`` (centre of the body, heading along +x of the body), box
    ``size_m = (length, width, height)``."""

    names: tuple[str, ...]
    kinds: tuple[str, ...]
    tracks: tuple[Trajectory, ...]
    size_m: tuple[float, float, float]

    def __len__(self) -> int:
        return len(self.names)

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return positions ``(V, 3)`` [m], headings ``(V,)`` [rad] and velocities ``(V, 3)``
        [m/s] at time ``t_s`` (velocity by a 100 ms difference of the route)."""
        pos, yaw, vel = [], [], []
        for tr in self.tracks:
            T = tr.interpolate(np.array([t_s])).T_world_body[0]
            pos.append(T[:3, 3])
            yaw.append(np.arctan2(T[1, 0], T[0, 0]))
            if len(tr) < 2:
                vel.append(np.zeros(3))
                continue
            # a central difference over ±50 ms, one-sided at the ends of the route
            lo = min(max(t_s - 0.05, tr.t_s[0]), tr.t_s[-1] - 0.1)
            p = tr.interpolate(np.array([lo, lo + 0.1])).pos_m
            vel.append((p[1] - p[0]) / 0.1)
        return np.array(pos).reshape(-1, 3), np.array(yaw), np.array(vel).reshape(-1, 3)

    def frame(self, t_s: np.ndarray) -> pd.DataFrame:
        """Return the truth table (:data:`TARGETS_COLUMNS`) at times ``t_s``."""
        rows = []
        for t in t_s:
            pos, yaw, vel = self.at(float(t))
            for i in range(len(self)):
                rows.append((float(t), self.names[i], self.kinds[i], *pos[i], yaw[i], vel[i, 0],
                             vel[i, 1], float(np.hypot(vel[i, 0], vel[i, 1]))))
        return pd.DataFrame(rows, columns=TARGETS_COLUMNS)


def make_traffic(cfg, world, duration_s: float, rng: np.random.Generator) -> Traffic:
    """Return the vehicles of ``cfg`` (:class:`~isac_sim.scenario.TrafficConfig`) in ``world``
    for a run of ``duration_s`` [s].

    Moving cars drive at a speed drawn uniformly from ``cfg.speed_mps`` in the right-hand lane
    (``lane_offset_m``), far enough to last the run; parked cars stand at the kerb of a random
    street position, facing along it. Needs a procedural scene (a street graph).
    """
    if world.streets is None:
        raise InputError("traffic", "vehicles drive the street graph of a procedural scene",
                         "use scene.kind: procedural, or drop the traffic section")
    length, width, height = cfg.size_m
    kerb = world.streets.width_m / 2 - width / 2 - 0.3
    names, kinds, tracks = [], [], []
    for i in range(cfg.vehicles):
        speed = float(rng.uniform(*cfg.speed_mps))
        drive = DriveTrajectory(length_m=speed * duration_s + 2 * length + 1.0, speed_mps=speed,
                                rate_hz=10.0, height_m=height / 2,
                                lane_offset_m=cfg.lane_offset_m, turn_probability=0.5)
        try:
            tracks.append(make_trajectory(drive, world, rng))
        except InputError as e:        # the drive planner names its own keys: say whose
            raise InputError("traffic.lane_offset_m", f"the cars' lane does not fit ({e.problem})",
                             "use a lane offset within the street, e.g. 3.5") from None
        names.append(f"car-{i}")
        kinds.append("moving")
    for i in range(cfg.parked):
        # only the first pose is used: a short straight "drive" at the kerb
        spot = DriveTrajectory(length_m=1.0, speed_mps=1.0, rate_hz=10.0, height_m=height / 2,
                               lane_offset_m=kerb, turn_radius_m=0.5)
        first = make_trajectory(spot, world, rng)
        tracks.append(Trajectory(np.array([0.0]), first.T_world_body[:1]))
        names.append(f"parked-{i}")
        kinds.append("parked")
    return Traffic(names=tuple(names), kinds=tuple(kinds), tracks=tuple(tracks),
                   size_m=(float(length), float(width), float(height)))
