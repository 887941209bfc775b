"""``run_sweep``: plan, check, run and summarise a sweep (what ``isac-sim sweep`` calls)."""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm

from ..geometry import InputError
from ..pipeline.writer import provenance
from ..progress import bars_wanted
from .aggregate import write_report
from .executors import DaskExecutor, LocalExecutor
from .grid import RunSpec, plan_runs
from .schema import Sweep, load_sweep
from .storage import (MANIFEST, MANIFEST_FORMAT, clean_temporaries, read_manifest, run_status,
                      runs_dir, sweep_lock, write_manifest, write_text_atomic)
from .summary import write_summary


@dataclass
class SweepResult:
    """Where a sweep went and how its runs ended (``counts``: status -> number of runs)."""

    dir: Path
    summary: object  # pandas.DataFrame
    counts: dict = field(default_factory=dict)
    elapsed_s: float = 0.0
    executed: int = 0

    @property
    def failed(self) -> int:
        return self.counts.get("failed", 0)


def default_out(sweep: Sweep) -> Path:
    """``<base output.dir>/sweeps/<sweep name>``."""
    out = sweep.base.get("output") or {}
    return Path(out.get("dir", "runs")) / "sweeps" / sweep.name


def _manifest(sweep: Sweep, runs: list[RunSpec], executor: str, old: dict | None) -> dict:
    now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return dict(
        format=MANIFEST_FORMAT, name=sweep.name,
        source=str(sweep.path) if sweep.path else sweep.source,
        created=(old or {}).get("created", now), updated=now, executor=executor,
        axis_keys=sweep.axis_keys,
        axes=[dict(keys=list(a.keys), labels=list(dict.fromkeys(
            tuple(r.labels[k] for k in a.keys) for r in runs))) for a in sweep.axes],
        seeds=list(sweep.seeds), num_points=sweep.num_points,
        cache_dir=runs[0].scenario["output"]["cache_dir"] if runs else None,
        config=sweep.config.model_dump(mode="json"), base=sweep.base,
        runs=[dict(run_id=r.run_id, point=r.point, seed=r.seed, labels=r.labels,
                   digest=r.digest) for r in runs],
        provenance=provenance())


def _check_out(out: Path, sweep: Sweep, resume: bool) -> dict | None:
    if not out.exists():
        return None
    if (out / MANIFEST).is_file():
        old = read_manifest(out)
        if not resume:
            done = sum(run_status(runs_dir(out) / r["run_id"]) != "pending" for r in old["runs"])
            raise InputError("--out", f"{out} already holds sweep {old.get('name')!r} "
                             f"({done} of {len(old['runs'])} runs done)",
                             "pass --resume to continue it, or choose another --out")
        return old
    if out.is_dir() and any(p.name != ".sweep.lock" for p in out.iterdir()):
        raise InputError("--out", f"{out} exists and is not a sweep folder",
                         "choose a new or empty folder")
    return None


def make_executor(*, workers: int | None, dask: str | None, out: Path,
                  threads: int | None = None, max_runs_per_worker: int | None = None,
                  memory_limit: str | None = None):
    """Return the executor asked for: Dask when ``dask`` is given, else local processes."""
    if dask is not None and workers is not None and dask != "local":
        raise InputError("--workers", "given together with --dask ADDRESS",
                         "the cluster's workers do the work: drop --workers, or use --dask local")
    if threads is not None and threads < 1:
        raise InputError("--threads-per-worker", f"{threads}", "give 1 or more")
    if dask is not None:
        return DaskExecutor(dask, out, workers=workers, threads=threads,
                            memory_limit=memory_limit)
    return LocalExecutor(workers if workers is not None else max(1, os.cpu_count() or 1),
                         threads=threads, max_runs_per_worker=max_runs_per_worker)


def run_sweep(sweep: Sweep | str | Path, *, out: str | Path | None = None,
              workers: int | None = None, dask: str | None = None, resume: bool = False,
              retry_failed: bool = False, threads_per_worker: int | None = None,
              max_runs_per_worker: int | None = None, memory_limit: str | None = None,
              overrides: list[str] | None = None, report: bool = True, progress: bool = True,
              log=print) -> SweepResult:
    """Run every (grid point, seed) of ``sweep`` into ``out`` and return the summary.

    Everything that can be checked is checked before the first run: the sweep file, every grid
    point against the Scenario schema, the output folder (``resume`` continues a sweep there;
    finished runs are skipped, failed ones too unless ``retry_failed``) and the executor (Dask
    scheduler reachable, workers seeing the folder). A run that raises is recorded as failed
    and the sweep goes on. On Ctrl-C the workers stop, finished runs stay and the summary is
    written; ``resume`` continues.
    """
    t_start = time.perf_counter()
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep, overrides)
    elif overrides:
        raise InputError("overrides", "given with an already loaded sweep",
                         "pass them to load_sweep")
    out = Path(out) if out is not None else default_out(sweep)
    runs = plan_runs(sweep, out)
    old = _check_out(out, sweep, resume)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    with sweep_lock(out):
        try:
            executor = make_executor(workers=workers, dask=dask, out=out,
                                     threads=threads_per_worker,
                                     max_runs_per_worker=max_runs_per_worker,
                                     memory_limit=memory_limit)
        except BaseException:
            if created:  # bad executor input: leave no trace of a sweep that never started
                shutil.rmtree(out, ignore_errors=True)
            raise
        try:
            return _run(sweep, runs, out, old, executor, retry_failed, report, progress, log,
                        t_start)
        finally:
            executor.close()


def _run(sweep, runs, out, old, executor, retry_failed, report, progress, log, t_start):
    if sweep.path is not None:
        write_text_atomic(out / "sweep.yaml", sweep.path.read_text())
    write_manifest(out, _manifest(sweep, runs, executor.describe(), old))
    clean_temporaries(out)
    rd = runs_dir(out).resolve()
    rd.mkdir(parents=True, exist_ok=True)
    state = {r.run_id: run_status(rd / r.run_id) for r in runs}
    todo = [r for r in runs
            if state[r.run_id] == "pending" or (retry_failed and state[r.run_id] == "failed")]
    counts = Counter(s for rid, s in state.items()
                     if not (s == "pending" or (retry_failed and s == "failed")))
    log(f"sweep {sweep.name}: {len(runs)} runs ({sweep.num_points} grid points x "
        f"{len(sweep.seeds)} seeds) in {out}; {len(runs) - len(todo)} already done, "
        f"{len(todo)} to run on {executor.describe()}")
    tasks = [dict(run_id=r.run_id, run_dir=str(rd / r.run_id), scenario=r.scenario,
                  threads=executor.threads, retry_failed=retry_failed) for r in todo]
    bar = tqdm(total=len(runs), initial=len(runs) - len(todo), desc=f"sweep {sweep.name}",
               unit="run", dynamic_ncols=True,
               disable=not bars_wanted(progress))  # off a terminal the log lines say it
    executed = 0
    try:
        for _task, rec in executor.map_unordered(tasks):
            counts[rec["status"]] += 1
            executed += 1
            bar.update(1)
            if counts["failed"]:
                bar.set_postfix(failed=counts["failed"], refresh=False)
            if rec["status"] == "failed" and not progress:
                log(f"run {rec['run_id']} failed: {rec['error']}")
    except KeyboardInterrupt:
        bar.close()
        executor.abort()
        write_summary(out)
        finished = sum(run_status(rd / r.run_id) != "pending" for r in runs)
        # always said (also with --quiet): it is the one line that tells how to go on
        print(f"interrupted: {finished} of {len(runs)} runs are finished and kept in {out}; "
              f"continue with: isac-sim sweep {sweep.path or '<sweep.yaml>'} --out {out} "
              "--resume", file=sys.stderr, flush=True)
        raise
    bar.close()
    clean_temporaries(out)
    df = write_summary(out)
    counts = Counter(df["status"])
    elapsed = time.perf_counter() - t_start
    log(f"sweep {sweep.name}: {counts.get('ok', 0)} ok, {counts.get('failed', 0)} failed "
        f"of {len(runs)} runs ({executed} run now, {elapsed:.0f} s); summary: "
        f"{out / 'summary.parquet'}")
    for _, row in df[df["status"] == "failed"].head(10).iterrows():
        log(f"  failed {row['run_id']} ({', '.join(f'{k}={row[k]}' for k in sweep.axis_keys)}"
            f"{', ' if sweep.axis_keys else ''}seed {row['seed']}): {row['error']} "
            f"-> {rd / row['run_id'] / 'traceback.txt'}")
    if report:
        rep = write_report(out)
        log(f"report: {rep}")
    return SweepResult(dir=out, summary=df, counts=dict(counts), elapsed_s=elapsed,
                       executed=executed)
