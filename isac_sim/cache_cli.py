"""``isac-sim cache info|clean``: what the cache holds per kind, and removing entries.

The cache folder is ``--cache-dir``, else the scenario's (``output.cache_dir``, else
``output.dir/.cache``). Exit codes: 0 done, 2 bad input (no cache folder given, an unknown kind,
a negative age). Argument parsing and printing only: the work is in :mod:`isac_sim.cache`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .cache import KINDS, cache_info, clean
from .geometry import InputError

_ALIASES = {"world": "worlds", "trace": "traces", "frame": "frames"}
DAY_S = 86400.0


def _kind(s: str) -> str:
    k = _ALIASES.get(s, s)
    if k not in KINDS:
        raise argparse.ArgumentTypeError(f"unknown kind {s!r}: use one of {', '.join(KINDS)}")
    return k


def _days(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number of days") from None
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"{s}: give 0 or more days")
    return v


def _cache_dir(args) -> Path:
    if args.cache_dir is not None:
        return Path(args.cache_dir)
    if args.scenario is None:
        raise InputError("--cache-dir", "no cache folder given",
                         "pass a scenario (its output.cache_dir) or --cache-dir DIR")
    from .scenario import load_scenario  # noqa: PLC0415  # deferred: pydantic, only with a scenario

    return load_scenario(args.scenario, args.set).output.cache_path


def _size(n: int) -> str:
    for unit, f in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= f:
            return f"{n / f:.1f} {unit}"
    return f"{n} B"


def _cmd_info(args) -> int:
    cache = _cache_dir(args)
    rows = cache_info(cache, check=args.check) if cache.is_dir() else []
    if args.json:
        print(json.dumps({"cache_dir": str(cache), "kinds": {r.kind: {
            "entries": r.entries, "bytes": r.bytes, "invalid": r.invalid, "tmp": r.tmp,
            "stale_tmp": r.stale} for r in rows}}, indent=1, sort_keys=True))
        return 0
    if not rows:
        print(f"{cache}: no cache there yet")
        return 0
    print(f"cache {cache}" + (" (every file checked)" if args.check else ""))
    print(f"  {'kind':<8}{'entries':>8}{'size':>11}{'invalid':>9}  temporary")
    for r in rows:
        tmp = f"{r.tmp}" + (f" ({r.stale} stale)" if r.stale else "")
        print(f"  {r.kind:<8}{r.entries:>8}{_size(r.bytes):>11}{r.invalid:>9}  {tmp}")
    print(f"  {'total':<8}{sum(r.entries for r in rows):>8}"
          f"{_size(sum(r.bytes for r in rows)):>11}{sum(r.invalid for r in rows):>9}"
          f"  {sum(r.tmp for r in rows)}")
    return 0


def _cmd_clean(args) -> int:
    cache = _cache_dir(args)
    kinds = tuple(dict.fromkeys(args.kind)) if args.kind else None
    if not cache.is_dir():
        print(f"{cache}: no cache there, nothing to remove")
        return 0
    older = None if args.older_than is None else args.older_than * DAY_S
    res = clean(cache, kinds=kinds, older_than_s=older, dry_run=args.dry_run)
    n = sum(v[0] for v in res.values())
    size = sum(v[1] for v in res.values())
    parts = ", ".join(f"{k} {v[0]}" for k, v in res.items() if v[0])
    verb = "would remove" if args.dry_run else "removed"
    print(f"{cache}: {verb} {n} entr{'y' if n == 1 else 'ies'} ({_size(size)})"
          + (f": {parts}" if parts else ""))
    return 0


def register(sub) -> None:
    """Add the ``cache`` subcommand (``info``, ``clean``) to the CLI's subparsers."""
    c = sub.add_parser("cache", help="show or clean the cache of worlds, traces, frames and VO")
    cs = c.add_subparsers(dest="cache_cmd", required=True, parser_class=type(c))

    def common(p):
        p.add_argument("scenario", nargs="?", help="a scenario whose cache folder to use")
        p.add_argument("--cache-dir", help="the cache folder (wins over the scenario's)")
        p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                       help="dotted override of the scenario (repeatable)")

    i = cs.add_parser("info", help="entries and size per kind")
    common(i)
    i.add_argument("--check", action="store_true",
                   help="also hash every file against its manifest (slower)")
    i.add_argument("--json", action="store_true")
    i.set_defaults(fn=_cmd_info)

    k = cs.add_parser("clean", help="remove entries (all, or by kind and age) and the "
                      "temporary folders of killed runs")
    common(k)
    k.add_argument("--kind", action="append", type=_kind, default=[],
                   help=f"only this kind ({', '.join(KINDS)}; repeatable)")
    k.add_argument("--older-than", type=_days, metavar="DAYS",
                   help="only entries not used for more than DAYS days")
    k.add_argument("--dry-run", action="store_true", help="only say what would be removed")
    k.set_defaults(fn=_cmd_clean)


add_parser = register
