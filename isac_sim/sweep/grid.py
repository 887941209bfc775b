"""Grid expansion of a sweep into runs, every one validated against the Scenario schema first.

:func:`plan_runs` turns a :class:`~isac_sim.sweep.schema.Sweep` into one :class:`RunSpec` per
(grid point, seed) *before any run starts*: each grid point's scenario is validated, so an axis
naming a key the scenario does not have, or a value of the wrong type, fails at once with one
line naming the axis and the fix.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from ..geometry import InputError
from ..scenario import Scenario, _input_error, _loc, _set_dotted
from .schema import Sweep


@dataclass(frozen=True)
class GridPoint:
    """One point of the grid: ``index`` in grid order, the scenario ``overrides`` it applies
    (dotted key -> value) and the ``labels`` the summary shows (dotted key -> scalar)."""

    index: int
    overrides: dict[str, Any]
    labels: dict[str, Any]
    """Given labels; None where the summary shows the (validated) value itself."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its folder name, grid point, seed and the scenario mapping to run."""

    run_id: str
    point: int
    seed: int
    labels: dict[str, Any]
    scenario: dict
    digest: str


def expand_grid(sweep: Sweep) -> list[GridPoint]:
    """Return the grid points: the Cartesian product of the axes in file order (last fastest)."""
    points = []
    for i, combo in enumerate(itertools.product(*(range(len(a)) for a in sweep.axes))):
        over, labels = {}, {}
        for axis, j in zip(sweep.axes, combo):
            for k, v, lab in zip(axis.keys, axis.values[j], axis.labels[j]):
                over[k] = v
                labels[k] = lab
        points.append(GridPoint(i, over, labels))
    return points


def scenario_digest(scn: Scenario) -> str:
    """Return a hash of everything that makes a run's results: the scenario without ``output``
    (where files go and whether plots are drawn change no number)."""
    data = scn.model_dump(mode="json")
    data.pop("output", None)
    blob = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _get_dotted(data: Any, key: str) -> Any:
    for part in key.split("."):
        data = data[int(part)] if isinstance(data, list) else data[part]
    return data


def _label(v: Any) -> Any:
    """A summary cell for an axis value: scalars as they are, anything else as compact JSON."""
    if v is None or isinstance(v, (str, bool, int, float)):
        return v
    return json.dumps(v, sort_keys=True, separators=(",", ":"))


def _dotted(loc: str) -> str:
    return re.sub(r"\[(\d+)\]", r".\1", loc)


def _unknown_key_hint(base: Scenario | None, key: str) -> tuple[str, str] | None:
    """Return ``(problem, fix)`` when ``key`` leaves the schema, walking the base scenario."""
    if base is None:
        return None
    node: Any = base
    done: list[str] = []
    for part in key.split("."):
        if isinstance(node, BaseModel):
            fields = type(node).model_fields
            if part not in fields:
                where = ".".join(done) or "the scenario"
                close = difflib.get_close_matches(part, list(fields), n=1, cutoff=0.6)
                fix = (f"did you mean {'.'.join(done + [close[0]])}? " if close else "") + \
                    f"keys of {where}: " + ", ".join(fields)
                return f"no such scenario key ({part!r} is not a key of {where})", fix
            node = getattr(node, part)
        elif isinstance(node, (list, tuple)):
            if not part.isdigit() or int(part) >= len(node):
                where = ".".join(done)
                return (f"{where} has {len(node)} items; {part!r} is not an index of it",
                        f"use an index 0..{len(node) - 1}")
            node = node[int(part)]
        elif isinstance(node, dict):
            node = node.get(part)
        else:
            return None
        done.append(part)
    return None


def _try_base(sweep: Sweep) -> Scenario | None:
    try:
        return Scenario.model_validate(sweep.base)
    except ValidationError:
        return None


def _point_error(err: ValidationError, sweep: Sweep, point: GridPoint,
                 base: Scenario | None) -> InputError:
    e = err.errors()[0]
    loc = _dotted(_loc(e["loc"]))
    axis_fields = {k: a.field for a in sweep.axes for k in a.keys}
    for key, field in axis_fields.items():
        unknown = e["type"] == "extra_forbidden" and key.startswith(loc + ".")
        if loc == key or loc.startswith(key + ".") or unknown:
            hint = _unknown_key_hint(base, key) if e["type"] == "extra_forbidden" else None
            if hint:
                return InputError(f"{sweep.source}: {field}", *hint)
            generic = _input_error(err, "x")
            value = json.dumps(point.overrides[key], default=str)
            return InputError(f"{sweep.source}: {field}",
                              f"value {value} is not valid for {loc}: {generic.problem}",
                              generic.fix or "give values of the type the scenario key takes")
    generic = _input_error(err, sweep.source)
    where = ", ".join(f"{k}={v}" for k, v in point.labels.items()) or "the base scenario"
    return InputError(f"{generic.field} (grid point {point.index}: {where})", generic.problem,
                      generic.fix)


def plan_runs(sweep: Sweep, sweep_dir: str | Path) -> list[RunSpec]:
    """Return every run of ``sweep`` in grid order (seeds innermost), validated.

    All runs share one cache folder for traces, worlds and renders: the base scenario's
    ``output.cache_dir`` when it sets one, else ``<sweep_dir>/cache``. Raises
    :class:`~isac_sim.geometry.InputError` for a bad axis key or value (naming the axis), or when
    two grid points would run the same scenario.
    """
    sweep_dir = Path(sweep_dir).resolve()
    base_data = json.loads(json.dumps(sweep.base, default=str))
    out = base_data.get("output") if isinstance(base_data.get("output"), dict) else {}
    base_data["output"] = out
    cache = out.get("cache_dir")
    cache = Path(cache).expanduser().resolve() if cache else sweep_dir / "cache"
    out["cache_dir"] = str(cache)
    out["dir"] = str(sweep_dir / "runs")
    base = _try_base(sweep)
    runs: list[RunSpec] = []
    seen: dict[str, int] = {}
    for point in expand_grid(sweep):
        data = json.loads(json.dumps(base_data))
        for key, value in point.overrides.items():
            try:
                _set_dotted(data, key, json.loads(json.dumps(value)))
            except (IndexError, ValueError, TypeError, KeyError, AttributeError):
                field = next(a.field for a in sweep.axes if key in a.keys)
                hint = _unknown_key_hint(base, key) or (
                    "cannot address this key in the base scenario",
                    "check the key path against the scenario")
                raise InputError(f"{sweep.source}: {field}", *hint) from None
        try:
            scn = Scenario.model_validate(data)
        except ValidationError as err:
            raise _point_error(err, sweep, point, base) from None
        dumped = scn.model_dump(mode="json")
        labels = {k: lab if lab is not None else _label(_get_dotted(dumped, k))
                  for k, lab in point.labels.items()}
        for seed in sweep.seeds:
            s = scn.model_copy(update={"seed": int(seed)})
            digest = scenario_digest(s)
            run_id = f"seed{seed}-{digest[:8]}"
            if run_id in seen:
                raise InputError(f"{sweep.source}: axes",
                                 f"grid points {seen[run_id]} and {point.index} give the same "
                                 "scenario", "remove repeated axis values")
            seen[run_id] = point.index
            runs.append(RunSpec(run_id=run_id, point=point.index, seed=int(seed),
                                labels=labels, scenario=s.model_dump(mode="json"),
                                digest=digest))
    return runs
