"""The public stress suite: every scenario of scenes/stress/ (and scenes/default.yaml) with one
set of estimator defaults, scored against the issue-15 acceptance rules.

    .venv/bin/python benchmarks/stress.py [--only NAME ...] [--out DIR] [--reuse]

Each scenario runs as ``isac-sim run SCENARIO --out DIR/<stem>`` in a child process (one at a
time: ray tracing uses both cores); ``--reuse`` re-scores run folders already in ``DIR``. The
table (Markdown + JSON: ``benchmarks/results/stress.{md,json}``) has per scenario the radio /
VO / fused / smoothed p50 and p90, radio availability, the position NEES and the NIS against
their expected values, re-initialisations per km, the gate's NLOS precision / recall, the
radio integrity figures (misleading-information rate, HPL p50, availability under the alert
limit and at epochs with two or more LOS links) and the acceptance checks:

- fusion never worse than its best input, on the same epochs: fused p90 <= 1.05 x VO-only p90
  over all radio epochs; at the epochs where radio-only has a fix, fused p90 <= 1.05 x
  radio-only p90; smoothed p90 <= fused p90;
- position NEES mean within 3x of its expected value (both ways); re-initialisations <= 2/km;
- radio-only: misleading-information rate <= 1 %; at epochs where every detected link is LOS,
  p90 <= 3 x the PEB's p90 there; availability >= 95 % at epochs with two or more LOS links.

A failed check is reported, never hidden: the suite's exit code is 1 when any check fails.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = [ROOT / "scenes/default.yaml"] + sorted((ROOT / "scenes/stress").glob("*.yaml"))
RESULTS = ROOT / "benchmarks/results"
FACTOR = 1.05       # fused vs its best input
NEES_FACTOR = 3.0
RESETS_PER_KM = 2.0
MI_RATE = 0.01
LOS_PEB_FACTOR = 3.0
AVAIL_2LOS = 0.95


def _get(d: dict, *keys):
    for k in keys:
        if not isinstance(d, dict) or d.get(k) is None:
            return None
        d = d[k]
    return d


def _cond_p90(m: dict, cond: str, est: str):
    return _get(m, "conditions", cond, est, "p90_m")


def checks(m: dict) -> dict[str, bool | None]:
    """Return the acceptance checks of one run's metrics (None: not applicable)."""
    out: dict[str, bool | None] = {}
    f_all, v_all = _cond_p90(m, "all", "fused"), _cond_p90(m, "all", "vo")
    out["fused<=vo"] = None if f_all is None or v_all is None else f_all <= FACTOR * v_all
    f_fix, r_fix = _cond_p90(m, "radio_fix", "fused"), _cond_p90(m, "radio_fix", "radio")
    out["fused<=radio@fix"] = None if f_fix is None or r_fix is None else f_fix <= FACTOR * r_fix
    s, f = _get(m, "smoothed", "p90_m"), _get(m, "fused", "p90_m")
    out["smoothed<=fused"] = None if s is None or f is None else s <= f
    nm, ne = _get(m, "fused", "nees_pos_mean"), _get(m, "fused", "nees_pos_expected")
    out["nees<=3x"] = None if nm is None or not ne else ne / NEES_FACTOR <= nm <= NEES_FACTOR * ne
    resets, km = _get(m, "fused", "resets"), (_get(m, "fused", "path_length_m") or 0) / 1000
    out["resets<=2/km"] = None if resets is None or km <= 0 else resets <= RESETS_PER_KM * max(km, 1e-9)
    mi = _get(m, "radio", "mi_rate")
    out["mi<=1%"] = None if mi is None else mi <= MI_RATE
    lp, lpeb = _get(m, "radio", "los_only_p90_m"), _get(m, "radio", "los_only_peb_p90_m")
    out["los p90<=3xPEB"] = None if lp is None or lpeb is None else lp <= LOS_PEB_FACTOR * lpeb
    a2 = _get(m, "radio", "availability_2los")
    out["avail@2LOS>=95%"] = None if a2 is None else a2 >= AVAIL_2LOS
    return out


def row(name: str, m: dict, wall_s: float | None) -> dict:
    """One table row: the figures and the checks of a run's ``metrics.json``."""
    km = (_get(m, "fused", "path_length_m") or _get(m, "radio", "path_length_m") or 0) / 1000
    resets = _get(m, "fused", "resets")
    r = dict(scenario=name, path_km=km, wall_s=wall_s)
    for est in ("radio", "vo", "fused", "smoothed"):
        r[f"{est}_p50_m"] = _get(m, est, "p50_m")
        r[f"{est}_p90_m"] = _get(m, est, "p90_m")
    for cond in ("all", "radio_fix"):
        for est in ("radio", "vo", "fused", "smoothed"):
            r[f"{cond}_{est}_p90_m"] = _cond_p90(m, cond, est)
    r.update(radio_availability=_get(m, "radio", "availability"),
             nees_pos_mean=_get(m, "fused", "nees_pos_mean"),
             nees_pos_expected=_get(m, "fused", "nees_pos_expected"),
             nees_pos_mean_lo=_get(m, "fused", "nees_pos_mean_lo"),
             nees_pos_mean_hi=_get(m, "fused", "nees_pos_mean_hi"),
             nis_mean=_get(m, "fused", "nis_mean"), nis_expected=_get(m, "fused", "nis_expected"),
             resets=resets, resets_per_km=None if resets is None or km <= 0 else resets / km,
             gate_precision=_get(m, "fused", "gate_precision"),
             gate_recall=_get(m, "fused", "gate_recall"),
             mi_rate=_get(m, "radio", "mi_rate"), hpl_p50_m=_get(m, "radio", "hpl_p50_m"),
             availability_al=_get(m, "radio", "availability_al"),
             availability_2los=_get(m, "radio", "availability_2los"),
             los_only_p90_m=_get(m, "radio", "los_only_p90_m"),
             los_only_peb_p90_m=_get(m, "radio", "los_only_peb_p90_m"))
    r["checks"] = checks(m)
    r["pass"] = all(v is not False for v in r["checks"].values())
    return r


def _f(v, fmt="{:.2f}") -> str:
    return "–" if v is None else fmt.format(v)


def markdown(rows: list[dict]) -> str:
    """The suite's tables in Markdown: figures, then checks."""
    lines = ["| scenario | km | radio p50 / p90 [m] | VO p50 / p90 [m] | fused p50 / p90 [m] | "
             "smoothed p50 / p90 [m] | radio avail. | NEES pos (exp.) | NIS (exp.) | resets/km | "
             "gate prec. / rec. | MI rate | HPL p50 [m] | avail. AL | avail. ≥2 LOS |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {_f(r['path_km'])} | {_f(r['radio_p50_m'])} / {_f(r['radio_p90_m'])} "
            f"| {_f(r['vo_p50_m'])} / {_f(r['vo_p90_m'])} | {_f(r['fused_p50_m'])} / {_f(r['fused_p90_m'])} "
            f"| {_f(r['smoothed_p50_m'])} / {_f(r['smoothed_p90_m'])} | {_f(r['radio_availability'], '{:.0%}')} "
            f"| {_f(r['nees_pos_mean'], '{:.2f}')} ({_f(r['nees_pos_expected'], '{:.2f}')}) "
            f"| {_f(r['nis_mean'])} ({_f(r['nis_expected'])}) | {_f(r['resets_per_km'], '{:.1f}')} "
            f"| {_f(r['gate_precision'], '{:.0%}')} / {_f(r['gate_recall'], '{:.0%}')} "
            f"| {_f(r['mi_rate'], '{:.2%}')} | {_f(r['hpl_p50_m'])} | {_f(r['availability_al'], '{:.0%}')} "
            f"| {_f(r['availability_2los'], '{:.0%}')} |")
    names = list(rows[0]["checks"]) if rows else []
    lines += ["", "| scenario | fused p90 all: fused / VO [m] | at radio fixes: fused / radio [m] | "
              + " | ".join(names) + " |", "|---|---:|---:|" + "---|" * len(names)]
    for r in rows:
        c = r["checks"]
        lines.append(f"| {r['scenario']} | {_f(r['all_fused_p90_m'])} / {_f(r['all_vo_p90_m'])} | "
                     f"{_f(r['radio_fix_fused_p90_m'], '{:.3f}')} / {_f(r['radio_fix_radio_p90_m'], '{:.3f}')} | "
                     + " | ".join({True: "pass", False: "**FAIL**", None: "n/a"}[c[n]] for n in names)
                     + " |")
    return "\n".join(lines) + "\n"


def run_one(path: Path, out: Path, reuse: bool) -> tuple[dict, float | None]:
    folder = out / path.stem
    if not (reuse and (folder / "metrics.json").exists()):
        t0 = time.perf_counter()
        cmd = [str(ROOT / ".venv/bin/isac-sim"), "run", str(path), "--out", str(folder)]
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                           env=dict(os.environ, PYTHONUNBUFFERED="1"))
        wall = time.perf_counter() - t0
        (out / f"{path.stem}.log").write_text(p.stdout + p.stderr)
        if p.returncode != 0:
            raise SystemExit(f"{path.name}: isac-sim run exited {p.returncode}:\n"
                             f"{(p.stdout + p.stderr)[-2000:]}")
    else:
        wall = None
    return json.loads((folder / "metrics.json").read_text()), wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="scenario file stems to run (default: all)")
    ap.add_argument("--out", type=Path, default=Path(os.environ.get(
        "XDG_CACHE_HOME", Path.home() / ".cache")) / "isac-sim/stress-runs")
    ap.add_argument("--reuse", action="store_true", help="re-score run folders already in --out")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    todo = [p for p in SCENARIOS if not args.only or p.stem in args.only]
    rows = []
    t0 = time.perf_counter()
    for p in todo:
        m, wall = run_one(p, args.out, args.reuse)
        name = p.stem if p.parent.name == "stress" else f"default ({p.stem})"
        rows.append(row(name, m, wall))
        r = rows[-1]
        print(f"{name:24s} {'pass' if r['pass'] else 'FAIL'}  fused p90 {_f(r['fused_p90_m'])} m, "
              f"VO {_f(r['vo_p90_m'])} m, radio {_f(r['radio_p90_m'])} m"
              + (f"  ({wall:.0f} s)" if wall is not None else ""), flush=True)
    total = time.perf_counter() - t0
    md = markdown(rows)
    print("\n" + md)
    failed = [r["scenario"] for r in rows if not r["pass"]]
    print(f"{len(rows)} scenarios, {len(failed)} failing{': ' + ', '.join(failed) if failed else ''}; "
          f"{total:.0f} s")
    RESULTS.mkdir(parents=True, exist_ok=True)
    if not args.only:
        (RESULTS / "stress.md").write_text(md)
    (RESULTS / ("stress.json" if not args.only else "stress_partial.json")).write_text(json.dumps(
        dict(date=time.strftime("%Y-%m-%d %H:%M"), machine=f"{platform.node()} ({os.cpu_count()} cores)",
             total_s=total, rows=rows), indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
