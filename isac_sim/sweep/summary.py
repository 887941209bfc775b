"""``summary.parquet``: one row per run of a sweep, rebuilt from the run folders.

Columns, in order: ``point`` (grid index), one column per axis key (the axis value or its
label), ``seed``, ``run_id``, ``status`` (ok / failed / pending), ``error`` (first line, failed
runs), then every metric of ``metrics.json`` flattened as ``<block>.<metric>`` (e.g.
``radio.ate_rmse_m``; whatever blocks the run wrote), then ``exec.*``: how the run went on its
machine (``exec.wall_s``, the stage timings, cache hits). ``exec.*`` columns depend on the machine
and on which worker traced first; everything else depends only on the scenario and seed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from .storage import read_error, read_manifest, run_status, runs_dir

EXEC_PREFIX = "exec."
ID_COLUMNS = ("point", "seed", "run_id", "status", "error")


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """Return ``{"a.b": v}`` for nested mappings; lists become JSON strings, None stays None."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            out[key] = json.dumps(v)
        else:
            out[key] = v
    return out


def _read_json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return {}


def run_row(run: dict, run_dir: Path) -> dict[str, Any]:
    """Return the summary row of one planned run (a manifest entry) from its folder."""
    status = run_status(run_dir)
    row: dict[str, Any] = dict(point=run["point"], **run["labels"], seed=run["seed"],
                               run_id=run["run_id"], status=status, error=None)
    if status == "ok":
        row.update(flatten(_read_json(run_dir / "metrics.json")))
        timings = _read_json(run_dir / "timings.json")
        row[EXEC_PREFIX + "wall_s"] = timings.get("total_s")
        row.update({EXEC_PREFIX + k: v for k, v in flatten(timings).items() if k != "total_s"})
    elif status == "failed":
        err = read_error(run_dir)
        row["error"] = err.get("error")
        row[EXEC_PREFIX + "wall_s"] = err.get("wall_s")
    return row


def build_summary(sweep_dir: str | Path):
    """Return the summary DataFrame of a sweep folder, one row per planned run, grid order."""
    import pandas as pd  # noqa: PLC0415

    sweep_dir = Path(sweep_dir)
    man = read_manifest(sweep_dir)
    rd = runs_dir(sweep_dir)
    rows = [run_row(r, rd / r["run_id"]) for r in man["runs"]]
    axis_keys = list(man["axis_keys"])
    df = pd.DataFrame(rows)
    for c in ID_COLUMNS:
        if c not in df:
            df[c] = None
    metric_cols = [c for c in df.columns if c not in ID_COLUMNS and c not in axis_keys
                   and not c.startswith(EXEC_PREFIX)]
    exec_cols = sorted(c for c in df.columns if c.startswith(EXEC_PREFIX))
    df = df[["point", *axis_keys, "seed", "run_id", "status", "error", *metric_cols, *exec_cols]]
    for c in axis_keys:  # parquet wants one type per column
        kinds = {type(v) for v in df[c] if v is not None}
        if len(kinds) > 1 and not kinds <= {int, float}:
            df[c] = df[c].map(lambda v: None if v is None else str(v))
    for c in metric_cols + exec_cols:
        vals = [v for v in df[c] if v is not None and not (isinstance(v, float) and math.isnan(v))]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
        elif vals and all(isinstance(v, bool) for v in vals):
            df[c] = df[c].astype("boolean")
    df["error"] = df["error"].astype("string")
    return df.sort_values(["point", "seed"], kind="stable").reset_index(drop=True)


def write_summary(sweep_dir: str | Path):
    """Rebuild ``summary.parquet`` and ``summary.csv`` from the run folders (atomically);
    return the DataFrame."""
    import os  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    sweep_dir = Path(sweep_dir)
    df = build_summary(sweep_dir)
    for name, write in (("summary.parquet", lambda p: df.to_parquet(p, index=False)),
                        ("summary.csv", lambda p: df.to_csv(p, index=False))):
        fd, tmp = tempfile.mkstemp(dir=sweep_dir, prefix=f".{name}.", suffix=".tmp")
        os.close(fd)
        try:
            write(tmp)
            os.replace(tmp, sweep_dir / name)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return df


def read_summary(sweep_dir: str | Path):
    """Return ``summary.parquet`` of a sweep folder as a DataFrame (rebuilt when missing)."""
    import pandas as pd  # noqa: PLC0415

    p = Path(sweep_dir) / "summary.parquet"
    return pd.read_parquet(p) if p.is_file() else build_summary(sweep_dir)


def result_columns(df) -> list[str]:
    """Columns that depend only on scenario and seed (all but ``exec.*``): what two executors
    must agree on."""
    return [c for c in df.columns if not c.startswith(EXEC_PREFIX)]


def metric_columns(df, axis_keys: list[str]) -> list[str]:
    """Numeric metric columns (``<block>.<metric>``) of a summary."""
    import pandas as pd  # noqa: PLC0415

    return [c for c in df.columns if c not in ID_COLUMNS and c not in axis_keys
            and not c.startswith(EXEC_PREFIX) and pd.api.types.is_float_dtype(df[c])]
