"""The task function every executor runs -- local processes and Dask workers alike.

:func:`run_task` takes a plain dict (run id, folder, scenario mapping, threads) and returns a
plain dict, so that results cannot depend on how a task travelled. It is idempotent: a run whose
folder is already complete is not run again (a Dask retry after a lost worker, or two sweeps
resumed at once, cost nothing and change nothing).

This module imports only the standard library at the top: a local worker pins the thread
counts of Dr.Jit, BLAS/OpenMP, torch and OpenCV *before* the heavy libraries load.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
import traceback
from pathlib import Path

from .. import __version__
from ..threads import configure_threads

# Runs set Mitsuba's global variant (radio vs rgb): two runs in one process must not overlap,
# e.g. on a Dask worker started with --nthreads > 1.
_run_lock = threading.Lock()


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(1.0)
        if os.getppid() != parent_pid:  # the sweep died (e.g. SIGKILL): stop, do not linger
            os._exit(3)


def init_local_worker(threads: int | None, parent_pid: int) -> None:
    """Initializer of a local worker process (spawn context).

    Ctrl-C is the sweep's to handle (it stops the workers), so workers ignore SIGINT; a watchdog
    thread ends the worker when the sweep process is gone.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    configure_threads(threads)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True,
                     name="isac-sim-parent-watch").start()


def run_task(task: dict) -> dict:
    """Run one sweep run; return ``{run_id, status, error, wall_s, worker}``.

    ``task``: ``run_id``, ``run_dir`` (absolute path), ``scenario`` (the scenario mapping),
    ``threads`` (compute threads of this process, or None), ``retry_failed`` (bool). A run that
    raises is recorded in its folder (error + traceback) and reported as ``failed``; only
    ``KeyboardInterrupt``/``SystemExit`` propagate.
    """
    with _run_lock:
        configure_threads(task.get("threads"))
        return _run(task)


def _run(task: dict) -> dict:
    # deferred: numpy, pandas (via the run-folder writer), loaded after the threads are pinned
    from .storage import read_error, run_status, write_failure  # noqa: PLC0415

    where = f"{socket.gethostname()}:{os.getpid()}"
    run_dir = Path(task["run_dir"])
    rec = dict(run_id=task["run_id"], status="ok", error=None, wall_s=None, worker=where,
               skipped=False)
    state = run_status(run_dir)
    if state == "ok" or (state == "failed" and not task.get("retry_failed")):
        rec.update(status=state, skipped=True,
                   error=read_error(run_dir).get("error") if state == "failed" else None)
        return rec
    t0 = time.perf_counter()
    try:
        from ..pipeline import run_scenario  # noqa: PLC0415  # deferred: the whole simulator
        from ..scenario import parse_scenario  # noqa: PLC0415  # deferred: numpy, pydantic

        scn = parse_scenario(task["scenario"], source=task["run_id"])
        run_scenario(scn, out=run_dir, progress=False, log=lambda *a, **k: None)
    except Exception as exc:  # noqa: BLE001 -- any failure of one run is recorded, not fatal
        wall = time.perf_counter() - t0
        msg = f"{type(exc).__name__}: {exc}".strip().splitlines()[0][:500]
        write_failure(run_dir, error=msg, traceback=traceback.format_exc(),
                      scenario=task["scenario"], wall_s=wall, where=where)
        rec.update(status="failed", error=msg, wall_s=wall)
        return rec
    rec["wall_s"] = time.perf_counter() - t0
    return rec


def probe(sweep_dir: str, token: str) -> dict:
    """Dask start-up check, run on every worker: can it see the sweep folder and run isac-sim?"""
    f = Path(sweep_dir) / ".dask-probe"
    try:
        seen = f.read_text().strip() == token
    except OSError:
        seen = False
    return dict(host=socket.gethostname(), pid=os.getpid(), sees_folder=seen,
                version=__version__, python=sys.version.split()[0])
