"""The sweep file a user writes (``isac-sim sweep SWEEP.yaml``), validated once at the edge.

A sweep is a base scenario (a path, relative to the sweep file, or an inline mapping), fixed
overrides (``set``), axes over dotted scenario keys, zipped axis groups, the seeds (Monte Carlo
drops) of every grid point, the metrics to aggregate and report options::

    name: bw-carrier
    base: ../smoke.yaml
    set: {output.plots: false}
    axes:
      radio.bandwidth_hz: [100.0e6, 400.0e6]                 # a list
      radio.frequency_hz: {logspace: [28.0e9, 140.0e9], num: 3}
      radio.max_depth: {start: 1, stop: 3, step: 1}          # stop included when on the grid
      radio.tx_power_dbm: {linspace: [10, 30], num: 3}
      radio.base_stations: {values: [[...], [...]], labels: [1, 2]}
    zip:                                                     # keys that vary together
      - {radio.frequency_hz: [28.0e9, 140.0e9], radio.bandwidth_hz: [400.0e6, 2.0e9]}
    seeds: 4                       # or [1, 5, 9], or {start: 100, count: 10}
    metrics: [radio.ate_rmse_m, radio.p90_m, "*.availability"]

The grid is the Cartesian product of the axes (in file order), then of the zipped groups; every
grid point runs once per seed. Axis specs are parsed here (:func:`parse_axis`); whether their
keys and values fit the scenario schema is checked by :mod:`isac_sim.sweep.grid` before any run.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..geometry import InputError
from ..scenario import _input_error, _resolve_paths, apply_overrides, read_yaml

Scalar = str | int | float | bool


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PlotSpec(_Strict):
    """A line plot of ``metric`` (a summary column such as ``radio.ate_rmse_m``) against the
    axis ``x``, one line per value of the axis ``hue`` (optional); other axes make one figure
    each."""

    metric: str = Field(min_length=3)
    x: str
    hue: str | None = None
    stat: str = Field("mean", pattern=r"^(mean|median|p90)$")
    logx: bool | None = None
    """Log-scaled x axis; default: when the x values span more than a factor 20."""


class ReportConfig(_Strict):
    """How ``isac-sim report`` aggregates the seeds of each grid point."""

    confidence: Annotated[float, Field(gt=0.5, lt=1)] = 0.95
    """Level of the confidence intervals: t interval for the mean, percentile bootstrap for the
    median and the 90th percentile."""
    bootstrap_resamples: Annotated[int, Field(ge=100, le=100_000)] = 2000
    plots: list[PlotSpec] = []
    """Line plots; default: each aggregated metric against the first axis, one line per value of
    the second."""
    cdf: bool = True
    """Per grid point, the CDF of the per-epoch position errors pooled over seeds."""
    max_plots: Annotated[int, Field(ge=0, le=1000)] = 24
    """Upper bound on the number of figures (large grids would make thousands)."""


class SweepConfig(_Strict):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")
    base: str | dict[str, Any]
    """The base scenario: a YAML path (relative to the sweep file) or an inline mapping."""
    set: dict[str, Any] = {}
    """Dotted overrides applied to the base scenario for every run."""
    axes: dict[str, Any] = {}
    """Dotted scenario key -> values (a list, or ``{values, labels}``, ``{start, stop, step}``,
    ``{linspace: [a, b], num}``, ``{logspace: [a, b], num}``)."""
    zip: list[dict[str, Any]] = []
    """Groups of axes that vary together (equal lengths); each group is one grid dimension."""
    seeds: Any = 1
    """Seeds per grid point: a count (starting at the base scenario's seed), a list, or
    ``{start, count}``."""
    metrics: list[str] = []
    """Metrics to aggregate (summary columns like ``radio.ate_rmse_m``, shell patterns like
    ``*.p90_m`` allowed); default: the metrics.json contract of every estimator (ATE,
    percentiles, max, CRLB, t_rel, r_rel, availability); ``["*"]``: every numeric column."""
    report: ReportConfig = ReportConfig()


@dataclass(frozen=True)
class Axis:
    """One grid dimension: ``keys`` vary together through ``values[i]`` (one tuple per step);
    ``labels[i]`` are what the summary shows: given labels, or None for "the value itself, as
    the validated scenario holds it" (see :func:`isac_sim.sweep.grid.plan_runs`)."""

    keys: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]
    labels: tuple[tuple[Scalar | None, ...], ...]
    field: str

    def __len__(self) -> int:
        return len(self.values)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file: the config, the base scenario mapping (overrides of ``set``
    applied) and where it came from."""

    config: SweepConfig
    base: dict
    source: str
    path: Path | None
    axes: tuple[Axis, ...]
    seeds: tuple[int, ...]

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def axis_keys(self) -> list[str]:
        return [k for a in self.axes for k in a.keys]

    @property
    def num_points(self) -> int:
        return math.prod(len(a) for a in self.axes)

    @property
    def num_runs(self) -> int:
        return self.num_points * len(self.seeds)


def _clean(v: float) -> float | int:
    """Round a computed grid value to 12 significant digits so that 3e9 prints as 3e9."""
    return float(f"{v:.12g}")


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def parse_axis(field: str, spec: Any) -> tuple[list[Any], list[Scalar]]:
    """Return ``(values, labels)`` of one axis spec; raise InputError naming ``field``."""
    fix_forms = ("write a list, or {values: [...]}, {start, stop, step}, "
                 "{linspace: [a, b], num: n} or {logspace: [a, b], num: n}")
    if isinstance(spec, list):
        values, labels = list(spec), None
    elif isinstance(spec, dict):
        keys = set(spec)
        if "values" in keys:
            if not keys <= {"values", "labels"}:
                raise InputError(field, f"unexpected keys {sorted(keys - {'values', 'labels'})}",
                                 "a values axis takes only values and labels")
            values, labels = spec["values"], spec.get("labels")
            if not isinstance(values, list):
                raise InputError(field + ".values", "not a list", "write values: [a, b, ...]")
            if labels is not None:
                if not isinstance(labels, list) or len(labels) != len(values):
                    raise InputError(field + ".labels", "must be a list as long as values",
                                     f"give {len(values)} labels")
                if not all(isinstance(x, (str, int, float, bool)) for x in labels):
                    raise InputError(field + ".labels", "labels must be numbers or strings",
                                     "use short scalar labels, e.g. the number of base stations")
        elif keys == {"start", "stop", "step"}:
            a, b, s = spec["start"], spec["stop"], spec["step"]
            if not all(_is_num(x) for x in (a, b, s)):
                raise InputError(field, "start, stop and step must be numbers", "give numbers")
            if s == 0:
                raise InputError(field + ".step", "is zero", "give a non-zero step")
            n = math.floor((b - a) / s + 1e-9) + 1
            if all(isinstance(x, int) for x in (a, b, s)):
                values = list(range(a, b + (1 if s > 0 else -1), s))
            else:
                values = [_clean(a + i * s) for i in range(max(n, 0))]
            labels = None
        elif keys in ({"linspace", "num"}, {"logspace", "num"}):
            kind = "linspace" if "linspace" in keys else "logspace"
            ab, num = spec[kind], spec["num"]
            if (not isinstance(ab, list) or len(ab) != 2 or not all(_is_num(x) for x in ab)):
                raise InputError(f"{field}.{kind}", "must be [first, last]", "give two numbers")
            if not isinstance(num, int) or isinstance(num, bool) or num < 0:
                raise InputError(field + ".num", f"{num!r} is not a count", "give an integer >= 1")
            a, b = float(ab[0]), float(ab[1])
            if kind == "logspace" and (a <= 0 or b <= 0):
                raise InputError(field + ".logspace", "needs positive end points",
                                 "give the first and last values themselves, both > 0")
            if num == 1:
                values = [_clean(a)]
            elif kind == "linspace":
                values = [_clean(a + (b - a) * i / (num - 1)) for i in range(num)]
            else:
                la, lb = math.log(a), math.log(b)
                values = [_clean(math.exp(la + (lb - la) * i / (num - 1))) for i in range(num)]
            labels = None
        else:
            raise InputError(field, f"unknown axis spec with keys {sorted(keys)}", fix_forms)
    else:
        raise InputError(field, f"a single value {spec!r}, not a list of values",
                         f"write [{spec!r}] or put fixed values under set:")
    if not values:
        raise InputError(field, "no values: the grid would be empty", "give at least one value")
    # no labels: None, filled in by the grid with the value as the validated scenario holds it
    labels = labels if labels is not None else [None] * len(values)
    return values, labels


def _check_key(field: str, key: str) -> None:
    if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
        raise InputError(field, f"{key!r} is not a dotted scenario key",
                         "write keys like radio.bandwidth_hz")


def _axes(cfg: SweepConfig) -> tuple[Axis, ...]:
    axes: list[Axis] = []
    for key, spec in cfg.axes.items():
        field = f"axes.{key}"
        _check_key(field, key)
        values, labels = parse_axis(field, spec)
        axes.append(Axis((key,), tuple((v,) for v in values), tuple((x,) for x in labels), field))
    for g, group in enumerate(cfg.zip):
        field = f"zip[{g}]"
        if not group:
            raise InputError(field, "empty group", "give two or more keys that vary together")
        cols = []
        for key, spec in group.items():
            _check_key(f"{field}.{key}", key)
            cols.append(parse_axis(f"{field}.{key}", spec))
        lengths = {len(v) for v, _ in cols}
        if len(lengths) > 1:
            detail = ", ".join(f"{k}: {len(v)}" for k, (v, _) in zip(group, cols))
            raise InputError(field, f"zipped axes have different lengths ({detail})",
                             "give every key of a zip group the same number of values")
        n = lengths.pop()
        axes.append(Axis(tuple(group), tuple(tuple(v[i] for v, _ in cols) for i in range(n)),
                         tuple(tuple(lab[i] for _, lab in cols) for i in range(n)), field))
    keys = [(k, a.field) for a in axes for k in a.keys]
    keys += [(k, f"set.{k}") for k in cfg.set]
    seen: dict[str, str] = {}
    for k, f in keys:
        for other, of in seen.items():
            if k == other or k.startswith(other + ".") or other.startswith(k + "."):
                raise InputError(f, f"overlaps {of}", "vary or set each scenario key in one place")
        seen[k] = f
    return tuple(axes)


def _is_seed(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _seeds(cfg: SweepConfig, base_seed: int) -> tuple[int, ...]:
    s = cfg.seeds
    fix = "write seeds: 10 (a count), seeds: [1, 2, 3] or seeds: {start: 100, count: 10}"
    if _is_seed(s):
        seeds = tuple(range(base_seed, base_seed + s))
    elif isinstance(s, dict) and set(s) <= {"start", "count"} and "count" in s:
        start, count = s.get("start", 0), s["count"]
        if not (_is_seed(start) and _is_seed(count)):
            raise InputError("seeds", f"{s} needs integers >= 0", fix)
        seeds = tuple(range(start, start + count))
    elif isinstance(s, list):
        bad = [v for v in s if not _is_seed(v)]
        if bad:
            raise InputError("seeds", f"{bad[0]!r} is not a seed (an integer >= 0)", fix)
        seeds = tuple(s)
        if len(set(seeds)) != len(seeds):
            raise InputError("seeds", "repeated seeds", "list each seed once")
    else:
        raise InputError("seeds", f"{s!r} is not a seed count, list or range", fix)
    if not seeds:
        raise InputError("seeds", "no seeds: the grid would be empty", "give seeds: 1 or more")
    return seeds


def parse_sweep(data: dict, *, source: str = "<sweep>", folder: Path | None = None,
                overrides: list[str] | dict[str, Any] | None = None) -> Sweep:
    """Validate a sweep mapping; ``folder`` anchors a relative ``base`` path. Raise InputError."""
    try:
        cfg = SweepConfig.model_validate(data)
    except ValidationError as err:
        raise _input_error(err, source) from None
    folder = Path(folder) if folder is not None else Path.cwd()
    if isinstance(cfg.base, str):
        bpath = Path(cfg.base).expanduser()
        if not bpath.is_absolute():
            bpath = (folder / bpath).resolve()
        if not bpath.is_file():
            raise InputError(f"{source}: base", f"scenario file not found: {bpath}",
                             "give a path relative to the sweep file, or an inline scenario")
        base = _resolve_paths(read_yaml(bpath), bpath.parent)
    else:
        base = _resolve_paths(json.loads(json.dumps(cfg.base)), folder)
    try:
        if cfg.set:
            base = apply_overrides(base, dict(cfg.set))
        if overrides:
            base = apply_overrides(base, overrides)
    except InputError as e:
        raise InputError(f"{source}: set ({e.field})", e.problem, e.fix) from None
    try:
        axes = _axes(cfg)
        seed0 = base.get("seed", 0)
        seeds = _seeds(cfg, seed0 if isinstance(seed0, int) and seed0 >= 0 else 0)
    except InputError as e:
        raise InputError(f"{source}: {e.field}", e.problem, e.fix) from None
    keys = [k for a in axes for k in a.keys]
    for i, p in enumerate(cfg.report.plots):
        for what in ("x", "hue"):
            k = getattr(p, what)
            if k is not None and k not in keys:
                raise InputError(f"{source}: report.plots[{i}].{what}",
                                 f"{k!r} is not an axis of this sweep",
                                 "use one of: " + (", ".join(keys) or "(no axes)"))
    for i, m in enumerate(cfg.metrics):
        if "." not in m and m != "*":
            raise InputError(f"{source}: metrics[{i}]", f"{m!r} names no metric block",
                             "write block.metric, e.g. radio.ate_rmse_m or *.p90_m")
    return Sweep(config=cfg, base=base, source=source, path=None, axes=axes, seeds=seeds)


def load_sweep(path: str | Path, overrides: list[str] | dict[str, Any] | None = None) -> Sweep:
    """Return the validated :class:`Sweep` in ``path``; ``overrides`` apply to the base scenario
    after the file's own ``set``."""
    p = Path(path)
    data = read_yaml(p)
    sw = parse_sweep(data, source=p.name, folder=p.resolve().parent, overrides=overrides)
    return Sweep(config=sw.config, base=sw.base, source=sw.source, path=p.resolve(),
                 axes=sw.axes, seeds=sw.seeds)
