"""``isac-sim sweep`` and ``isac-sim report``: argument parsing only, the work is in the library."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..geometry import InputError
from .grid import plan_runs
from .schema import load_sweep


def _positive(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v}: give 1 or more")
    return v


def _cmd_sweep(args) -> int:
    from .runner import run_sweep  # noqa: PLC0415  # deferred: pandas, scipy

    if args.dry_run:
        return _dry_run(args)
    quiet = args.quiet
    res = run_sweep(args.sweep, out=args.out, workers=args.workers, dask=args.dask,
                    resume=args.resume, retry_failed=args.retry_failed,
                    threads_per_worker=args.threads_per_worker,
                    max_runs_per_worker=args.max_runs_per_worker,
                    memory_limit=args.memory_limit, overrides=args.set or None,
                    report=not args.no_report, progress=not quiet,
                    log=(lambda *a, **k: None) if quiet else print)
    print(f"sweep folder: {res.dir} ({res.counts.get('ok', 0)} ok, {res.failed} failed)")
    return 1 if res.failed else 0


def _dry_run(args) -> int:
    from .runner import default_out  # noqa: PLC0415  # deferred: pandas, scipy

    sw = load_sweep(args.sweep, args.set or None)
    out = Path(args.out) if args.out else default_out(sw)
    runs = plan_runs(sw, out)
    print(f"{args.sweep}: ok ({sw.name}: {sw.num_points} grid points x {len(sw.seeds)} seeds "
          f"= {len(runs)} runs, into {out})")
    seen = set()
    for r in runs:
        if r.point in seen:
            continue
        seen.add(r.point)
        print(f"  point {r.point}: " + (", ".join(f"{k}={json.dumps(v)}" for k, v in
                                                 r.labels.items()) or "(base scenario)"))
    return 0


def _cmd_report(args) -> int:
    from ..metrics import format_metrics_table  # deferred: scipy (CLI start-up)

    d = Path(args.dir)
    if (d / "manifest.json").is_file():
        from .aggregate import write_report  # noqa: PLC0415  # deferred: pandas, scipy

        rep = write_report(d)
        if args.print:
            print(rep.read_text())
        else:
            print(f"report: {rep}")
        return 0
    if (d / "metrics.json").is_file():
        m = json.loads((d / "metrics.json").read_text())
        def scored(v) -> bool:  # an estimator block, not e.g. the nested gating statistics
            return isinstance(v, dict) and any(isinstance(x, (int, float)) and not
                                               isinstance(x, bool) for x in v.values())

        print(format_metrics_table({k: v for k, v in m.items() if scored(v)}))
        return 0
    if (d / "error.json").is_file():
        err = json.loads((d / "error.json").read_text())
        raise InputError(str(d), f"this run failed: {err.get('error')}",
                         f"see {d / 'traceback.txt'}")
    raise InputError(str(d), "neither a sweep folder (manifest.json) nor a run folder "
                     "(metrics.json)", "give the --out folder of isac-sim sweep or isac-sim run")


def register(sub) -> None:
    """Add the ``sweep`` and ``report`` subcommands to the ``isac-sim`` parser."""
    s = sub.add_parser("sweep", help="Monte Carlo sweep: grid of scenario overrides x seeds")
    s.add_argument("sweep", help="sweep YAML (see scenes/sweeps/)")
    s.add_argument("--out", help="the sweep folder (default <output.dir>/sweeps/<name>)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_positive, help="local worker processes (default: cores)")
    g.add_argument("--dask", metavar="ADDRESS|local",
                   help="run on a Dask cluster: tcp://HOST:8786, or 'local' for a LocalCluster")
    s.add_argument("--dask-workers", type=_positive, dest="dask_workers",
                   help="with --dask local: number of worker processes (default: cores)")
    s.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out: finished runs are skipped")
    s.add_argument("--retry-failed", action="store_true", help="with --resume: re-run failed runs")
    s.add_argument("--threads-per-worker", type=_positive,
                   help="compute threads per worker (Dr.Jit, BLAS, torch); default cores/workers")
    s.add_argument("--max-runs-per-worker", type=_positive,
                   help="local workers: restart a worker process after this many runs (memory)")
    s.add_argument("--memory-limit", help="--dask local: memory limit per worker, e.g. 4GB")
    s.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override of the base scenario for every run (repeatable)")
    s.add_argument("--dry-run", action="store_true", help="validate and list the grid, run nothing")
    s.add_argument("--no-report", action="store_true", help="skip report.md and plots at the end")
    s.add_argument("--quiet", action="store_true", help="no progress bar or log lines")
    s.set_defaults(fn=_cmd_sweep_entry)

    r = sub.add_parser("report", help="tables and plots of a sweep folder (or a run's metrics)")
    r.add_argument("dir", help="a sweep folder (isac-sim sweep --out) or a run folder")
    r.add_argument("--print", action="store_true", help="print report.md")
    r.set_defaults(fn=_cmd_report)


def _cmd_sweep_entry(args) -> int:
    if args.dask_workers is not None:
        if args.dask != "local":
            raise InputError("--dask-workers", "only with --dask local",
                             "drop it, or use --dask local")
        args.workers = args.dask_workers
    return _cmd_sweep(args)
