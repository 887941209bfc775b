"""Scenario schema: the YAML a user writes, validated once at the edge (pydantic v2).

Unknown keys are errors, every quantity is SI unless its key says otherwise (``yaw_deg``), and
each section is its own model so that later sections (``camera``, ``vo``, ``fusion``, ``sweep``)
slot in without touching the others. :func:`load_scenario` turns any validation problem into an
:class:`~isac_sim.errors.InputError` naming the field and the fix.
"""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import (BaseModel, ConfigDict, Field, ValidationError, field_validator,
                      model_validator)

from .errors import InputError

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec3 = tuple[float, float, float]


class Strict(BaseModel):
    """Base of every section: unknown keys are errors, values are immutable once validated."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- scene
class ProceduralScene(Strict):
    """A seeded street grid: ``blocks`` city blocks of buildings separated by streets."""

    kind: Literal["procedural"] = "procedural"
    blocks: tuple[Annotated[int, Field(ge=1, le=50)], Annotated[int, Field(ge=1, le=50)]] = (4, 3)
    block_size_m: tuple[PosFloat, PosFloat] = (60.0, 60.0)
    street_width_m: Annotated[float, Field(ge=4, le=100)] = 14.0
    building_height_m: tuple[PosFloat, PosFloat] = (8.0, 40.0)
    lot_width_m: tuple[PosFloat, PosFloat] = (12.0, 30.0)
    """Range of building footprint widths along the block edge [m]; footprints vary within it."""
    sidewalk_m: NonNegFloat = 3.0
    """Setback of the buildings from the kerb [m] (pavement width)."""
    facade_materials: tuple[str, ...] = ("concrete", "brick", "glass")
    ground_material: str = "concrete"
    roof_material: str = "concrete"
    street_furniture: bool = True
    """Lamp posts (metal) along the kerbs."""
    seed: int | None = None
    """Seed of the geometry; defaults to the scenario seed."""

    @model_validator(mode="after")
    def _ranges(self):
        for key in ("building_height_m", "lot_width_m"):
            lo, hi = getattr(self, key)
            if lo > hi:
                raise ValueError(f"{key}: lower bound {lo} exceeds upper bound {hi} "
                                 "(fix: write [low, high])")
        if self.lot_width_m[0] > min(self.block_size_m):
            raise ValueError("lot_width_m: smallest lot is wider than a block "
                             "(fix: lower lot_width_m or enlarge block_size_m)")
        if 2 * self.sidewalk_m >= min(self.block_size_m):
            raise ValueError("sidewalk_m: pavements leave no room for buildings "
                             "(fix: narrow the sidewalk or enlarge block_size_m)")
        if not self.facade_materials:
            raise ValueError("facade_materials: empty (fix: give at least one material)")
        return self


class SionnaScene(Strict):
    """One of Sionna RT's bundled scenes, by name (``simple_street_canyon``, ``munich``, ...)."""

    kind: Literal["sionna"]
    name: str


class FileScene(Strict):
    """A user's own Mitsuba/Sionna XML scene (e.g. a Blender export)."""

    kind: Literal["file"]
    path: Path


SceneConfig = Annotated[Union[ProceduralScene, SionnaScene, FileScene], Field(discriminator="kind")]


# --------------------------------------------------------------------------- trajectory
class DriveTrajectory(Strict):
    """A car driving along the streets, with turns at intersections."""

    kind: Literal["drive"] = "drive"
    length_m: Annotated[float, Field(gt=0, le=1e5)] = 400.0
    speed_mps: Annotated[float, Field(gt=0, le=70)] = 10.0
    rate_hz: Annotated[float, Field(gt=0, le=1000)] = 10.0
    max_accel_mps2: PosFloat = 2.0
    max_lat_accel_mps2: PosFloat = 3.0
    """Lateral acceleration limit; sets the speed through turns."""
    turn_radius_m: PosFloat = 8.0
    lane_offset_m: float = 3.5
    """Distance of the driving line from the street centre line [m] (positive: right-hand)."""
    height_m: NonNegFloat = 1.5
    """Height of the UE (antenna / body origin) above ground [m]."""
    turn_probability: Annotated[float, Field(ge=0, le=1)] = 0.5
    start: Literal["random", "corner"] = "random"


class WaypointTrajectory(Strict):
    """A path through user-given 2-D or 3-D waypoints, smoothed, driven at constant speed."""

    kind: Literal["waypoints"]
    waypoints: list[tuple[float, float] | tuple[float, float, float]] = Field(min_length=2)
    speed_mps: Annotated[float, Field(gt=0, le=70)] = 10.0
    rate_hz: Annotated[float, Field(gt=0, le=1000)] = 10.0
    height_m: NonNegFloat = 1.5
    """Height used for 2-D waypoints [m]."""
    max_accel_mps2: PosFloat = 2.0


class FileTrajectory(Strict):
    """Ground-truth poses from a KITTI (12 numbers a line) or TUM file."""

    kind: Literal["file"]
    path: Path
    format: Literal["auto", "kitti", "tum"] = "auto"
    rate_hz: Annotated[float, Field(gt=0, le=1000)] = 10.0
    """Pose rate for KITTI files, which carry no timestamps."""


TrajectoryConfig = Annotated[Union[DriveTrajectory, WaypointTrajectory, FileTrajectory],
                             Field(discriminator="kind")]


# --------------------------------------------------------------------------- radio
class ArrayConfig(Strict):
    """A uniform planar array (UPA) in the device's local y-z plane, boresight +x."""

    rows: Annotated[int, Field(ge=1, le=256)] = 1
    cols: Annotated[int, Field(ge=1, le=256)] = 1
    spacing_wavelengths: Annotated[float, Field(gt=0, le=10)] = 0.5
    pattern: Literal["iso", "dipole", "hw_dipole", "tr38901"] = "iso"
    polarization: Literal["V", "H", "VH", "cross"] = "V"

    @property
    def num_elements(self) -> int:
        return self.rows * self.cols


class BaseStation(Strict):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")
    position: Vec3
    yaw_deg: float = 0.0
    """Rotation of the array boresight about +z from +x (east) [deg]."""
    tilt_deg: float = 0.0
    """Down-tilt of the boresight [deg]; positive points below the horizon."""
    array: ArrayConfig = ArrayConfig(rows=8, cols=8, pattern="tr38901")


class MeasurementConfig(Strict):
    """How ray-traced paths become measurements (the replaceable measurement layer)."""

    model: Literal["geometric"] = "geometric"
    use: tuple[Literal["toa", "tdoa", "aoa", "aod"], ...] = ("toa", "aoa")
    """Which observables the radio-only positioning uses."""
    clock_offset_std_s: NonNegFloat = 0.0
    """Std of a UE clock offset common to all base stations at an epoch [s]; > 0 makes ToA
    unusable on its own, which is what TDoA is for."""
    detection_snr_db: float = 0.0
    """Post-processing SNR below which a link yields no measurement [dB]."""
    min_std_toa_s: NonNegFloat = 0.0
    """Floor on the ToA standard deviation [s] (hardware/synchronisation limits)."""
    min_std_angle_rad: NonNegFloat = 0.0
    """Floor on the angle standard deviations [rad] (array calibration limits)."""


class MaterialOverride(Strict):
    """User-given radio parameters of a material (replace the built-in table at every carrier)."""

    relative_permittivity: Annotated[float, Field(ge=1)]
    conductivity_s_per_m: NonNegFloat


class RadioConfig(Strict):
    frequency_hz: Annotated[float, Field(gt=1e8, le=1e13)] = 28.0e9
    bandwidth_hz: Annotated[float, Field(gt=0)] = 400.0e6
    num_subcarriers: Annotated[int, Field(ge=1, le=1 << 16)] = 1024
    tx_power_dbm: float = 30.0
    noise_figure_db: NonNegFloat = 7.0
    temperature_k: PosFloat = 290.0
    max_depth: Annotated[int, Field(ge=0, le=8)] = 3
    rate_hz: Annotated[float, Field(gt=0, le=1000)] = 10.0
    samples_per_src: Annotated[int, Field(ge=1000, le=10**8)] = 100_000
    max_receivers_per_call: Annotated[int, Field(ge=1, le=100_000)] = 500
    """Epochs traced per PathSolver call (bounds memory)."""
    diffraction: bool = False
    ue_array: ArrayConfig = ArrayConfig()
    base_stations: list[BaseStation] = Field(min_length=1)
    measurement: MeasurementConfig = MeasurementConfig()
    materials: dict[str, MaterialOverride] = {}
    """Per-material (ε', σ) overrides by ITU name, e.g. for carriers outside the built-in data."""

    @field_validator("base_stations")
    @classmethod
    def _unique_names(cls, v: list[BaseStation]):
        names = [b.name for b in v]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"base station names must be unique, repeated: {sorted(dup)} "
                             "(fix: give every base station its own name)")
        return v

    @model_validator(mode="after")
    def _grid(self):
        if self.bandwidth_hz > 0.5 * self.frequency_hz:
            raise ValueError("bandwidth_hz: more than half the carrier frequency "
                             "(fix: lower bandwidth_hz or raise frequency_hz)")
        return self


class PositioningConfig(Strict):
    """Radio-only positioning (weighted least squares / Gauss-Newton)."""

    solve_height: bool = False
    """Estimate z too; with False the UE height is taken as known (a car on the road)."""
    robust: bool = True
    """Reject one NLOS outlier per epoch by leave-one-out residual tests where redundancy allows."""
    gate_chi2: Annotated[float, Field(gt=0, lt=1)] = 0.99
    max_iterations: Annotated[int, Field(ge=1, le=100)] = 20


class OutputConfig(Strict):
    dir: Path = Path("runs")
    plots: bool = True
    cache_dir: Path | None = None
    """Where traces are cached; default ``<output.dir>/.cache``."""


class Scenario(Strict):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")
    seed: Annotated[int, Field(ge=0)] = 0
    scene: SceneConfig = ProceduralScene()
    trajectory: TrajectoryConfig = DriveTrajectory()
    radio: RadioConfig
    positioning: PositioningConfig = PositioningConfig()
    output: OutputConfig = OutputConfig()

    def digest(self, *sections: str) -> str:
        """Return a short hash of the given top-level sections (all when none given)."""
        data = self.model_dump(mode="json")
        if sections:
            data = {k: data[k] for k in sections}
        blob = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# --------------------------------------------------------------------------- loading
_FIXES = {
    "extra_forbidden": "remove it or check its spelling",
    "missing": "add it",
    "greater_than": "use a positive value",
    "greater_than_equal": "use a larger value",
    "less_than_equal": "use a smaller value",
    "float_parsing": "give a number",
    "int_parsing": "give an integer",
    "literal_error": "use one of the allowed values",
    "union_tag_invalid": "use one of the allowed kinds",
    "string_pattern_mismatch": "use letters, digits, '_', '-' or '.' only",
}


_KIND_TAGS = ("procedural", "sionna", "file", "drive", "waypoints")


def _loc(loc: tuple) -> str:
    out = ""
    for p in loc:
        if isinstance(p, int):
            out += f"[{p}]"
        elif p in _KIND_TAGS and out.rsplit(".", 1)[-1] in ("scene", "trajectory"):
            continue  # discriminator tags add nothing for the user
        else:
            p = str(p)
            out += ("." if out else "") + (p if p.isprintable() and " " not in p else repr(p))
    return out or "<scenario>"


def _input_error(err: ValidationError, source: str) -> InputError:
    e = err.errors()[0]
    field = _loc(e["loc"])
    msg = e["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    fix = _FIXES.get(e["type"])
    if " (fix: " in msg:  # our validators carry their own fix
        msg, fix = msg.split(" (fix: ", 1)
        fix = fix.rstrip(")")
    if e["type"] == "extra_forbidden":
        msg = "unknown key"
    more = f" (+{len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return InputError(f"{source}: {field}", msg + more, fix)


def _set_dotted(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node: Any = data
    for i, p in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(node, list):
            node = node[int(p)]
            continue
        if p not in node or node[p] is None:
            node[p] = [] if nxt.isdigit() else {}
        node = node[p]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def apply_overrides(data: dict, overrides: list[str] | dict[str, Any]) -> dict:
    """Return a copy of ``data`` with dotted ``key.path=value`` overrides applied.

    Values are parsed as YAML (``1.4e11`` is a float, ``[1, 2]`` a list, ``true`` a bool);
    list items are addressed by index (``radio.base_stations.0.position=[0,0,30]``).
    """
    out = copy.deepcopy(data)
    items = overrides.items() if isinstance(overrides, dict) else None
    if items is None:
        items = []
        for o in overrides:
            if "=" not in o:
                raise InputError("--set", f"override {o!r} has no '='", "write key.path=value")
            k, v = o.split("=", 1)
            items.append((k.strip(), yaml.safe_load(v)))
    for k, v in items:
        if not k:
            raise InputError("--set", "empty key", "write key.path=value")
        try:
            _set_dotted(out, k, v)
        except (IndexError, ValueError, TypeError, KeyError) as exc:
            raise InputError(f"--set {k}", f"cannot address this key ({exc})",
                             "check the key path against the scenario") from None
    return out


def read_yaml(path: str | Path) -> dict:
    """Return the YAML mapping in ``path`` or raise InputError with the fix."""
    p = Path(path)
    if not p.is_file():
        raise InputError(str(p), "file not found", "check the path")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise InputError(str(p), f"not valid YAML{where}", "fix the YAML syntax") from None
    if not isinstance(data, dict):
        raise InputError(str(p), "top level is not a mapping", "write key: value pairs")
    return data


def _resolve_paths(data: dict, base: Path) -> dict:
    """Make relative file paths in the scenario relative to the YAML's folder."""
    for section, key in (("scene", "path"), ("trajectory", "path")):
        sec = data.get(section)
        if isinstance(sec, dict) and sec.get("kind") == "file" and isinstance(sec.get(key), str):
            p = Path(sec[key])
            if not p.is_absolute():
                sec[key] = str((base / p).resolve())
    return data


def parse_scenario(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a scenario mapping; raise InputError naming the first bad field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise _input_error(err, source) from None


def load_scenario(path: str | Path, overrides: list[str] | dict[str, Any] | None = None
                  ) -> Scenario:
    """Return the validated :class:`Scenario` in ``path`` with dotted overrides applied."""
    p = Path(path)
    data = read_yaml(p)
    if overrides:
        data = apply_overrides(data, overrides)
    data = _resolve_paths(data, p.resolve().parent)
    return parse_scenario(data, source=p.name)


def resolved_yaml(scn: Scenario, extra: dict | None = None) -> str:
    """Return the scenario with every default filled in, as YAML (plus ``extra`` metadata)."""
    data = scn.model_dump(mode="json")
    if extra:
        data["_provenance"] = extra
    return yaml.safe_dump(data, sort_keys=False)
