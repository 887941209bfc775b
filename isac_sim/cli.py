"""The ``isac-sim`` command line: parses arguments and calls library functions, nothing more.

Exit codes: 0 success, 2 bad input (one line naming the field and the fix), 1 anything else.
"""

from __future__ import annotations

import argparse
import json
import sys

from .cache_cli import register as register_cache
from .geometry import EnvironmentProblem, InputError
from .radio.measurement_model import check_measurement_model
from .render_cli import register as register_render
from .scenario import load_scenario
from .sweep.cli import register as register_sweep
from .vo_cli import register as register_vo


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own exit code is 2 already; keep it to one line
        self.exit(2, f"{self.prog}: error: {message}\n")


def _cmd_validate(args) -> int:
    scn = load_scenario(args.scenario, args.set)
    check_measurement_model(scn.radio.measurement.model)  # the name against the registry
    if scn.trajectory.kind == "file":  # its poses against the scene (no tracing)
        from .pipeline.context import body_cam_of  # deferred: scipy, the world's modules
        from .trajectory import check_trajectory  # deferred: the world's modules

        check_trajectory(scn, body_cam_of(scn))
    print(f"{args.scenario}: ok ({scn.name}, seed {scn.seed}, {len(scn.radio.base_stations)} "
          f"base stations, {scn.radio.frequency_hz / 1e9:g} GHz)")
    return 0


def _cmd_run(args) -> int:
    from .pipeline import run_scenario  # deferred: the stages and fusion's scipy.stats (~0.5 s)

    scn = load_scenario(args.scenario, args.set)
    res = run_scenario(scn, out=args.out, progress=not args.quiet,
                       log=(lambda *a, **k: None) if args.quiet else print)
    m = res.metrics["radio"]

    def f(x, fmt):
        return "n/a" if x is None else format(x, fmt)

    print(f"radio-only: ATE {f(m['ate_rmse_m'], '.3f')} m, p90 {f(m['p90_m'], '.3f')} m, "
          f"PEB {f(m['crlb_rmse_m'], '.3f')} m, availability {f(m['availability'], '.1%')}")
    print(f"run folder: {res.run_dir}")
    return 0


def _cmd_peb_map(args) -> int:
    from .pipeline.pebmap import peb_map  # deferred: the stages and fusion's scipy.stats (~0.5 s)

    scn = load_scenario(args.scenario, args.set)
    peb_map(scn, out=args.out, spacing_m=args.spacing_m, height_m=args.height_m,
            progress=not args.quiet, log=(lambda *a, **k: None) if args.quiet else print)
    return 0


def _cmd_eval_traj(args) -> int:
    from .metrics import eval_traj, format_metrics_table  # deferred: scipy (CLI start-up)

    m = eval_traj(args.gt, args.est, align=args.align, rate_hz=args.rate_hz)
    if args.json:
        print(json.dumps(m, indent=2, sort_keys=True))
    else:
        print(format_metrics_table({"estimate": m}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="isac-sim", description="ISAC localization co-simulation (radio + camera)")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    v = sub.add_parser("validate", help="check a scenario against the schema (fast)")
    v.add_argument("scenario")
    v.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE")
    v.set_defaults(fn=_cmd_validate)

    r = sub.add_parser("run", help="run a scenario end to end into a run folder")
    r.add_argument("scenario")
    r.add_argument("--out", help="the run folder itself (default output.dir/<name>/<run-id>)")
    r.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="dotted override, e.g. radio.frequency_hz=1.4e11 (repeatable)")
    r.add_argument("--quiet", action="store_true", help="no progress bars or log lines")
    r.set_defaults(fn=_cmd_run)

    e = sub.add_parser("eval-traj", help="score a trajectory file against ground truth")
    e.add_argument("gt")
    e.add_argument("est")
    e.add_argument("--align", choices=["none", "se3", "sim3", "scale"], default="none")
    e.add_argument("--rate-hz", type=float, default=10.0, help="pose rate of KITTI files")
    e.add_argument("--json", action="store_true")
    e.set_defaults(fn=_cmd_eval_traj)

    pm = sub.add_parser("peb-map", help="position error bound over the streets (heat map, "
                        "table, summary) for the scenario's base stations")
    pm.add_argument("scenario")
    pm.add_argument("--out", required=True, help="output folder")
    pm.add_argument("--spacing-m", type=float, default=4.0, help="grid spacing [m]")
    pm.add_argument("--height-m", type=float, default=None,
                    help="UE antenna height above ground [m] (default: the trajectory's)")
    pm.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE")
    pm.add_argument("--quiet", action="store_true")
    pm.set_defaults(fn=_cmd_peb_map)

    register_render(sub)  # isac-sim render
    register_vo(sub)      # isac-sim vo dataset | train | eval
    register_sweep(sub)   # isac-sim sweep | report
    register_cache(sub)   # isac-sim cache info | clean
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except EnvironmentProblem as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
