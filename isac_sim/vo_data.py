"""``isac-sim vo dataset``: render VO training sequences from varied seeded worlds and routes.

Sequence ``i`` of a dataset with seed ``S`` uses seed ``s = S + i`` for everything it varies, so
any sequence can be regenerated alone, and two datasets with disjoint seed ranges share no world:

- the **city** (``scene.seed = s``): building footprints and heights, textures; the street width
  and the building-height range are drawn too (``_draws``);
- the **route** (``seed = s``): start, turns (turn probability drawn), and its cruise speed drawn
  from ``speed_mps`` (the car still starts from rest and slows for turns);
- the **lighting** (``camera.lighting.variation``): sun elevation, azimuth, turbidity, exposure
  from the camera stage's generator of seed ``s``.

The camera is the base scenario's (``scenes/default.yaml``: 640 x 192, 90 deg, direct, 4 spp)
unless overridden, so the training frames look like the frames the models are used on. Each
sequence is written as ``OUT/NN/`` (KITTI odometry layout, hard links into the frame cache
``OUT/.cache``) and described in ``OUT/dataset.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .camera import export_sequence
from .camera.render import camera_trajectory
from .geometry import InputError
from .pipeline import build_context
from .pipeline.camera import render_scenario
from .scenario import load_scenario

#: The base scenario of a dataset: the flagship scenario, shipped inside the package (a copy of
#: scenes/default.yaml, kept equal by tests/test_vo_data.py) so an installed wheel has it too.
DEFAULT_SCENARIO = Path(__file__).resolve().parent / "data" / "default.yaml"


@dataclass(frozen=True)
class DatasetSpec:
    """What ``isac-sim vo dataset`` renders. ``base_scenario`` (None: scenes/default.yaml);
    ``sequences`` count; ``seed`` of sequence 0 (sequence i: seed + i); ``frames`` per sequence
    (at most; a route that ends sooner gives fewer); ``speed_mps`` cruise-speed range [m/s];
    ``width`` / ``height`` / ``spp`` / ``integrator``: camera overrides (None: the scenario's)."""

    base_scenario: str | None = None
    sequences: int = 10
    seed: int = 0
    frames: int = 300
    speed_mps: tuple[float, float] = (5.0, 12.0)
    width: int | None = None
    height: int | None = None
    spp: int | None = None
    integrator: str | None = None

    def __post_init__(self):
        if self.sequences < 1:
            raise InputError("--sequences", f"{self.sequences} is not positive", "give >= 1")
        if self.frames < 2:
            raise InputError("--frames", f"{self.frames} frames make no motion", "give >= 2")
        lo, hi = self.speed_mps
        if not 0 < lo <= hi <= 40:
            raise InputError("--speed-mps", f"{lo}..{hi} is not a range in (0, 40] m/s",
                             "give LO HI with 0 < LO <= HI, e.g. 5 12")


def _draws(seed: int, spec: DatasetSpec) -> dict:
    """Return the per-sequence random choices of sequence seed ``seed`` (pure function)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x70D474,)))
    lo, hi = spec.speed_mps
    return {"speed_mps": float(rng.uniform(lo, hi)),
            "turn_probability": float(rng.uniform(0.3, 0.8)),
            "street_width_m": float(rng.uniform(12.0, 18.0)),
            "building_height_m": [float(rng.uniform(6.0, 12.0)), float(rng.uniform(22.0, 45.0))]}


def sequence_overrides(seed: int, spec: DatasetSpec, cache_dir: Path) -> dict:
    """Return the dotted scenario overrides of the sequence with seed ``seed``."""
    d = _draws(seed, spec)
    rate = 10.0
    # long enough for `frames` camera epochs at cruise speed plus start/stop and turns
    length = max(20.0, 1.1 * d["speed_mps"] * spec.frames / rate)
    ov = {"seed": seed, "scene.seed": seed,
          "scene.street_width_m": d["street_width_m"],
          "scene.building_height_m": d["building_height_m"],
          "trajectory.kind": "drive", "trajectory.speed_mps": d["speed_mps"],
          "trajectory.turn_probability": d["turn_probability"], "trajectory.length_m": length,
          "camera.lighting.variation": True, "output.cache_dir": str(cache_dir)}
    for key in ("width", "height", "spp", "integrator"):
        v = getattr(spec, key)
        if v is not None:
            ov[f"camera.{key}"] = v
    return ov


def render_dataset(spec: DatasetSpec, out: str | Path, *, progress: bool = True,
                   overwrite: bool = False, log: Callable[..., None] = print) -> list[Path]:
    """Render the sequences of ``spec`` into ``out/NN`` and return their folders.

    Sequences already in ``out`` (same seed and overrides in ``dataset.json``) are kept unless
    ``overwrite``, so an interrupted run continues where it stopped.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / ".cache"
    manifest_path = out / "dataset.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    done = {s["name"]: s for s in manifest.get("sequences", [])}
    base = spec.base_scenario or str(DEFAULT_SCENARIO)
    records, folders = [], []
    for i in range(spec.sequences):
        seed = spec.seed + i
        name = f"{i:02d}"
        folder = out / name
        ov = sequence_overrides(seed, spec, cache)
        ov_json = json.loads(json.dumps(ov))
        prev = done.get(name)
        if (not overwrite and prev is not None and prev.get("overrides") == ov_json
                and (folder / "poses.txt").exists()):
            log(f"sequence {name} (seed {seed}): already there")
            records.append(prev)
            folders.append(folder)
            continue
        scn = load_scenario(base, ov)
        ctx = build_context(scn, cache_dir=cache, progress=progress, log=log)
        n_cam = len(camera_trajectory(ctx.gt, scn.camera)[0])
        n = min(n_cam, spec.frames)
        log(f"sequence {name} (seed {seed}): {n} frames, speed {ov['trajectory.speed_mps']:.1f} m/s")
        seq = render_scenario(scn, ctx=ctx, frames=np.arange(n), progress=progress, log=log)
        export_sequence(seq.folder, folder)
        T = seq.T_world_cam
        path_m = float(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum())
        records.append({"name": name, "seed": seed, "frames": len(seq), "path_length_m": path_m,
                        "lighting": seq.info.get("lighting"), "key": seq.key,
                        "overrides": ov_json})
        folders.append(folder)
        manifest = {"spec": asdict(spec), "base_scenario": base, "sequences": records}
        manifest_path.write_text(json.dumps(manifest, indent=1))
    manifest = {"spec": asdict(spec), "base_scenario": base, "sequences": records}
    manifest_path.write_text(json.dumps(manifest, indent=1))
    return folders
