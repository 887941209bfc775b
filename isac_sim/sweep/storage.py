"""The sweep folder on disk: layout, manifest, run status, a lock, atomic writes.

::

    DIR/
      sweep.yaml        the sweep file as given
      manifest.json     the plan: every run's id, grid point, seed and axis values; provenance
      runs/<run-id>/    one run folder per (grid point, seed), the usual run-folder contract;
                        a failed run holds error.json + traceback.txt (+ scenario.yaml)
      cache/            traces, worlds and renders shared by all runs (unless output.cache_dir)
      summary.parquet   one row per run (and summary.csv)
      report.md, aggregate.parquet/.csv, errors.parquet, plots/   from ``isac-sim report DIR``

The state of a run is read from its folder, never from a journal that a kill could leave
behind: a folder appears by an atomic rename only once complete, so ``metrics.json`` means
finished, ``error.json`` means failed, and no folder means still to run.

Only the standard library here: local sweep workers import this before they pin their threads.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from ..geometry import InputError
from ..pipeline.writer import replace_dir

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1
STATUSES = ("ok", "failed", "pending")


def runs_dir(sweep_dir: str | Path) -> Path:
    return Path(sweep_dir) / "runs"


def run_status(run_dir: str | Path) -> str:
    """Return ``"ok"``, ``"failed"`` or ``"pending"`` for a run folder (see module docstring)."""
    d = Path(run_dir)
    if (d / "metrics.json").is_file():
        return "ok"
    if (d / "error.json").is_file():
        return "failed"
    return "pending"


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_failure(run_dir: str | Path, *, error: str, traceback: str, scenario: dict | None,
                  wall_s: float | None, where: str | None = None) -> None:
    """Record a failed run: ``error.json`` (+ ``traceback.txt``, ``scenario.yaml``), atomically."""
    import yaml  # noqa: PLC0415

    run_dir = Path(run_dir).resolve()
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{run_dir.name}.tmp-", dir=run_dir.parent))
    try:
        info = dict(status="failed", error=error, wall_s=wall_s,
                    worker=where or f"{socket.gethostname()}:{os.getpid()}",
                    time=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        (tmp / "error.json").write_text(json.dumps(info, indent=2) + "\n")
        (tmp / "traceback.txt").write_text(traceback)
        if scenario is not None:
            (tmp / "scenario.yaml").write_text(yaml.safe_dump(scenario, sort_keys=False))
        replace_dir(tmp, run_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_error(run_dir: str | Path) -> dict:
    try:
        return json.loads((Path(run_dir) / "error.json").read_text())
    except (OSError, ValueError):
        return {}


def read_manifest(sweep_dir: str | Path) -> dict:
    """Return the manifest of a sweep folder; InputError when there is none."""
    p = Path(sweep_dir) / MANIFEST
    if not p.is_file():
        raise InputError(str(sweep_dir), "not a sweep folder (no manifest.json)",
                         "give the --out folder of an isac-sim sweep")
    try:
        return json.loads(p.read_text())
    except ValueError:
        raise InputError(str(p), "unreadable manifest", "re-run the sweep with --resume") from None


def write_manifest(sweep_dir: str | Path, manifest: dict) -> None:
    text = json.dumps(manifest, indent=1, default=str)
    write_text_atomic(Path(sweep_dir) / MANIFEST, text + "\n")


def clean_temporaries(sweep_dir: str | Path) -> int:
    """Remove half-written run folders left by a killed sweep; return how many went."""
    n = 0
    d = runs_dir(sweep_dir)
    if not d.is_dir():
        return 0
    for p in d.iterdir():
        if p.name.startswith(".") and (".tmp-" in p.name or ".old-" in p.name):
            shutil.rmtree(p, ignore_errors=True)
            n += 1
    return n


@contextmanager
def sweep_lock(sweep_dir: str | Path):
    """Hold an exclusive lock on the sweep folder; InputError if another sweep holds it.

    ``flock`` locks die with their process, so a killed sweep never leaves a stale lock.
    """
    import fcntl  # noqa: PLC0415

    p = Path(sweep_dir) / ".sweep.lock"
    p.parent.mkdir(parents=True, exist_ok=True)
    f = open(p, "a+")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            who = f.read().strip() or "another process"
            raise InputError(str(sweep_dir), f"in use by another sweep ({who})",
                             "wait for it to finish, or choose another --out") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        f.flush()
        yield
    finally:
        f.close()
