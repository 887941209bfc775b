"""Aggregates of a sweep over its seeds (``isac-sim report SWEEP_DIR``).

Per grid point and metric: the number of finished seeds ``n``, the mean, the median and the
90th percentile with confidence intervals, and the standard deviation. Written as
``aggregate.parquet``/``.csv`` (long format: one row per grid point and metric), ``report.md``
(one Markdown table per metric, failed runs, figures), line plots of a metric against one axis
with one line per value of another (``plots/line_*.png``) and, per estimator, the CDF of the
per-epoch position errors of every grid point pooled over its seeds (``plots/cdf_*.png``, data
in ``errors.parquet``; unaligned errors, from the run folders' trajectory files).

Intervals respect the metric's support (:func:`metric_support`, from its name):

- **positive** metrics (errors and their percentiles ``*_m``, ATE, ``*_pct``, ``*_deg*``, NEES,
  NIS, durations, counts): a mean's interval is computed on the log scale, the modified Cox
  interval for the mean of a lognormal,
  ``exp(ybar + s^2/2 +- t_{n-1} sqrt(s^2/n + s^4/(2(n-1))))`` with ``y = log x`` (positive,
  right-skewed like the data, close to nominal coverage from 2 seeds on: a Student-t interval
  of a 4-seed p90 once went from -7 m to 209 m); with a zero among the values (log undefined)
  or a sample mean outside that interval (the lognormal model does not fit, e.g. one diverged
  seed) the percentile bootstrap of the mean is used instead (within the values' range, so
  positive; it is too narrow for very few seeds: with 2 it is their range);
- **shares** in [0, 1] (``*availability``, ``*share``, ``*_rate``, ``*_inside95``,
  ``*precision``, ``*recall``): the Student-t interval of the mean intersected with [0, 1]
  (which keeps its coverage);
- anything else (**real**): the Student-t interval of the mean.

A metric whose values leave its support (a negative "positive" one) is treated as real. The
median and the 90th percentile get percentile-bootstrap intervals (``scipy.stats.bootstrap``,
seeded per grid point and metric so reports are reproducible), which lie within the values'
range and so respect any support. The method used for each mean is the ``mean_ci`` column.
"""

from __future__ import annotations

import fnmatch
import math
import re
import warnings
from pathlib import Path

import numpy as np

from ..geometry import InputError, read_trajectory
from ..metrics import position_errors
from .schema import SweepConfig
from .storage import read_manifest, runs_dir, write_text_atomic
from .summary import EXEC_PREFIX, metric_columns, write_summary

STATS = ("mean", "median", "p90")
DEFAULT_PLOT_METRICS = ("*.ate_rmse_m", "*.p90_m")
#: Aggregated when the sweep file names no metrics: the metrics.json contract
#: (docs/architecture.md; ``metrics: ["*"]`` takes every numeric column).
DEFAULT_METRICS = ("*.ate_rmse_m", "*.p50_m", "*.p90_m", "*.p95_m", "*.max_m", "*.crlb_rmse_m",
                   "*.t_rel_pct", "*.r_rel_deg_per_100m", "*.availability")


# ------------------------------------------------------------------------------ statistics
def t_interval(x: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Return the Student-t confidence interval of the mean of ``x`` (NaN for fewer than 2)."""
    from scipy import stats  # noqa: PLC0415

    x = np.asarray(x, float)
    n = len(x)
    if n < 2:
        return math.nan, math.nan
    m = float(np.mean(x))
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * np.std(x, ddof=1) / math.sqrt(n))
    return m - half, m + half


#: Name patterns (shell style, on the full column name) of metrics in [0, 1], checked first.
UNIT_PATTERNS = ("*availability", "*share", "*_rate", "*inside95", "*precision", "*recall")
#: Name patterns of positive metrics (errors, their percentiles, NEES/NIS, durations, counts).
POSITIVE_PATTERNS = ("*_m", "*_m2", "*_pct", "*_deg", "*_deg_per_100m", "*_rad", "*_s",
                     "*nees*", "*nis*", "*epochs", "*num_*", "*n_segments", "*resets",
                     "*failed_steps", "*measurements", "*.tp", "*.fp", "*.tn", "*.fn")


def metric_support(name: str) -> str:
    """Return the support of metric ``name``: ``"unit"`` ([0, 1]), ``"positive"`` ([0, inf))
    or ``"real"`` (see :data:`UNIT_PATTERNS`, :data:`POSITIVE_PATTERNS`)."""
    if any(fnmatch.fnmatchcase(name, p) for p in UNIT_PATTERNS):
        return "unit"
    if any(fnmatch.fnmatchcase(name, p) for p in POSITIVE_PATTERNS):
        return "positive"
    return "real"


def log_mean_interval(x: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Return the modified Cox interval of the mean of positive ``x`` under a lognormal model:
    ``exp(ybar + s^2/2 -+ t_{n-1} sqrt(s^2/n + s^4/(2 (n-1))))``, ``y = log x`` (NaN for
    fewer than 2 values or a value <= 0).

    Olsson (2005), J. Stat. Educ. 13(1): "Confidence intervals for the mean of a log-normal
    distribution"; close to nominal coverage already for small ``n``.
    """
    from scipy import stats  # noqa: PLC0415

    x = np.asarray(x, float)
    n = len(x)
    if n < 2 or not np.all(x > 0):
        return math.nan, math.nan
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    y = np.log(x)
    ybar, s2 = float(np.mean(y)), float(np.var(y, ddof=1))
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * math.sqrt(s2 / n +
                                                                        s2 * s2 / (2 * (n - 1)))
    c = ybar + s2 / 2
    # beyond exp's range (two seeds decades apart) the upper end is unbounded
    return math.exp(c - half), math.exp(c + half) if c + half < 709.0 else math.inf


def mean_interval(x: np.ndarray, support: str, confidence: float, n_resamples: int,
                  rng: np.random.Generator) -> tuple[float, float, str]:
    """Return ``(lo, hi, method)``: the confidence interval of the mean of ``x`` that respects
    ``support`` (see the module docstring) and the name of the method used (``t``,
    ``t, clipped to [0, 1]``, ``log-t (Cox)``, ``bootstrap``); NaN for fewer than 2 values.

    ``rng`` is drawn from only by the bootstrap fallback of a positive metric.
    """
    x = np.asarray(x, float)
    if len(x) >= 2 and np.all(x == x[0]):
        m = float(np.mean(x))
        return m, m, "none (all values equal)"
    if support == "positive" and np.all(x >= 0):
        lo, hi = log_mean_interval(x, confidence)
        m = float(np.mean(x))
        if math.isfinite(lo) and lo <= m <= hi:
            return lo, hi, "log-t (Cox)"
        if len(x) >= 2:   # a zero among them, or a sample the lognormal model does not fit
            lo, hi = bootstrap_interval(x, np.mean, confidence, n_resamples, rng)
            return lo, hi, "bootstrap"
    lo, hi = t_interval(x, confidence)
    if support == "unit" and np.all((x >= 0) & (x <= 1)) and len(x) >= 2:
        return max(lo, 0.0), min(hi, 1.0), "t, clipped to [0, 1]"
    return lo, hi, "t"


def _p90(x, axis=-1):
    return np.percentile(x, 90.0, axis=axis)


def bootstrap_interval(x: np.ndarray, statistic, confidence: float, n_resamples: int,
                       rng: np.random.Generator) -> tuple[float, float]:
    """Return the percentile-bootstrap interval of ``statistic(x)`` (NaN for fewer than 2)."""
    from scipy import stats  # noqa: PLC0415

    x = np.asarray(x, float)
    if len(x) < 2:
        return math.nan, math.nan
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = stats.bootstrap((x,), statistic, n_resamples=n_resamples, vectorized=True,
                              confidence_level=confidence, method="percentile", rng=rng)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def select_metrics(columns: list[str], patterns: list[str]) -> list[str]:
    """Return the columns matching the shell patterns, in pattern order (all when none given)."""
    if not patterns:
        return list(columns)
    out: list[str] = []
    for p in patterns:  # the order the user listed them
        out += [c for c in columns if fnmatch.fnmatchcase(c, p) and c not in out]
    return out


def aggregate(summary, axis_keys: list[str], metrics: list[str], *, confidence: float = 0.95,
              n_resamples: int = 2000):
    """Return the long table of per-grid-point statistics over the seeds of finished runs.

    Columns: ``point``, the axis keys, ``metric``, ``n`` (seeds with a finite value),
    ``n_failed`` (runs of the point that failed), ``mean``, ``mean_lo``, ``mean_hi``, ``median``,
    ``median_lo``, ``median_hi``, ``p90``, ``p90_lo``, ``p90_hi``, ``std``, ``mean_ci`` (the
    method of the mean's interval, :func:`mean_interval`; None below 2 seeds). Intervals respect
    each metric's :func:`metric_support`.
    """
    import pandas as pd  # noqa: PLC0415

    rows = []
    supports = {m: metric_support(m) for m in metrics}
    for point, g in summary.groupby("point", sort=True):
        ok = g[g["status"] == "ok"]
        first = g.iloc[0]
        for j, m in enumerate(metrics):
            x = ok[m].to_numpy(float) if m in ok else np.array([])
            x = x[np.isfinite(x)]
            rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(int(point), j)))
            row = dict(point=int(point), **{k: first[k] for k in axis_keys}, metric=m,
                       n=len(x), n_failed=int((g["status"] == "failed").sum()))
            if len(x):
                # the mean's bootstrap fallback has its own stream: the median's and the p90's
                # draws do not depend on the mean's method
                mean_rng = np.random.default_rng(np.random.SeedSequence(
                    0, spawn_key=(int(point), j, 1)))
                lo, hi, how = mean_interval(x, supports[m], confidence, n_resamples, mean_rng)
                mlo, mhi = bootstrap_interval(x, np.median, confidence, n_resamples, rng)
                plo, phi = bootstrap_interval(x, _p90, confidence, n_resamples, rng)
                row.update(mean=float(np.mean(x)), mean_lo=lo, mean_hi=hi,
                           median=float(np.median(x)), median_lo=mlo, median_hi=mhi,
                           p90=float(np.percentile(x, 90.0)), p90_lo=plo, p90_hi=phi,
                           std=float(np.std(x, ddof=1)) if len(x) > 1 else math.nan,
                           mean_ci=how if len(x) > 1 else None)
            rows.append(row)
    cols = ["point", *axis_keys, "metric", "n", "n_failed", "mean", "mean_lo", "mean_hi",
            "median", "median_lo", "median_hi", "p90", "p90_lo", "p90_hi", "std", "mean_ci"]
    return pd.DataFrame(rows, columns=cols)


# ------------------------------------------------------------------------------ errors
def run_errors(run_dir: Path) -> dict[str, np.ndarray]:
    """Return ``{estimator: (t_s, error_m)}`` of a finished run, from its trajectory files.

    Every ``<estimator>.tum`` next to ``ground_truth.tum`` counts; errors are unaligned
    position errors at the estimate's epochs (ground truth interpolated), as in metrics.json.
    """
    gt_path = run_dir / "ground_truth.tum"
    if not gt_path.is_file():
        return {}
    gt = read_trajectory(gt_path)
    out = {}
    for p in sorted(run_dir.glob("*.tum")):
        if p.stem == "ground_truth":
            continue
        try:
            est = read_trajectory(p)
            out[p.stem] = (est.t_s[est.valid], position_errors(gt, est))
        except (InputError, ValueError):
            continue  # an estimate outside ground truth's time span has no defined error
    return out


def errors_table(sweep_dir: Path, summary):
    """Return the per-epoch errors of every finished run: ``point, seed, run_id, estimator,
    t_s, error_m``."""
    import pandas as pd  # noqa: PLC0415

    frames = []
    rd = runs_dir(sweep_dir)
    for _, r in summary[summary["status"] == "ok"].iterrows():
        for est, (t, e) in run_errors(rd / r["run_id"]).items():
            frames.append(pd.DataFrame(dict(point=int(r["point"]), seed=int(r["seed"]),
                                            run_id=r["run_id"], estimator=est, t_s=t,
                                            error_m=e)))
    if not frames:
        return pd.DataFrame(columns=["point", "seed", "run_id", "estimator", "t_s", "error_m"])
    return pd.concat(frames, ignore_index=True)


# ------------------------------------------------------------------------------ plots
def _plt():
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", str(s)).strip("_")[:120]


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return "-" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def _numeric(values) -> bool:
    return all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
               for v in values)


def plot_lines(agg, *, metric: str, x: str, hue: str | None, stat: str, groups: list[list[str]],
               folder: Path, confidence: float, logx: bool | None, max_plots: int) -> list[Path]:
    """Line plots of ``stat`` of ``metric`` against axis ``x``, one line per ``hue`` value, error
    bars the confidence interval; one figure per combination of the other axes."""
    plt = _plt()
    a = agg[agg["metric"] == metric]
    if a.empty:
        return []
    tied = [g for g in groups if x in g or (hue is not None and hue in g)]
    others = [k for g in groups if g not in tied for k in g]
    paths: list[Path] = []
    facets = a.groupby(others, sort=False, dropna=False) if others else [((), a)]
    for fkey, f in facets:
        if len(paths) >= max_plots:
            break
        fkey = fkey if isinstance(fkey, tuple) else (fkey,)
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        xs_all = list(dict.fromkeys(f[x]))
        num = _numeric(xs_all)
        pos = {v: i for i, v in enumerate(xs_all)}
        lines = f.groupby(hue, sort=False, dropna=False) if hue else [(None, f)]
        ys, his = [], []
        for hval, h in lines:
            h = h.sort_values(x) if num else h
            xs = h[x].to_numpy(float) if num else np.array([pos[v] for v in h[x]], float)
            y = h[stat].to_numpy(float)
            lo, hi = h[f"{stat}_lo"].to_numpy(float), h[f"{stat}_hi"].to_numpy(float)
            err = np.vstack([np.where(np.isfinite(lo), y - lo, 0), np.where(np.isfinite(hi),
                             hi - y, 0)])
            ax.errorbar(xs, y, yerr=np.maximum(err, 0), marker="o", capsize=3,
                        label=None if hue is None else f"{hue} = {_fmt(hval)}")
            ys.append(y)
            his.append(hi)
        if not num:
            ax.set_xticks(range(len(xs_all)), [_fmt(v) for v in xs_all])
        elif logx or (logx is None and min(xs_all) > 0 and max(xs_all) / min(xs_all) > 20):
            ax.set_xscale("log")
        y_all = np.concatenate(ys)
        y_all = y_all[np.isfinite(y_all)]
        if metric_support(metric) == "positive" and len(y_all) and y_all.min() > 0:
            # positive metrics on a log axis; intervals of a few seeds can span decades: the
            # axis keeps to a factor 100 around the values and cuts longer bars
            ax.set_yscale("log")
            hi_all = np.concatenate(his)
            hi_all = hi_all[np.isfinite(hi_all)]
            top = max(hi_all.max(), y_all.max()) if hi_all.size else y_all.max()
            ax.set_ylim(max(ax.get_ylim()[0], y_all.min() / 100.0),
                        min(top * 1.2, y_all.max() * 100.0))
        ax.set_xlabel(x)
        ax.set_ylabel(f"{stat} of {metric}")
        title = f"{stat} over seeds, {int(round(confidence * 100))} % CI"
        if others:
            title += "\n" + ", ".join(f"{k}={_fmt(v)}" for k, v in zip(others, fkey))
        ax.set_title(title, fontsize=9)
        ax.grid(True, alpha=0.3)
        if hue is not None:
            ax.legend(fontsize=8)
        fig.tight_layout()
        name = f"line_{_slug(metric)}_vs_{_slug(x)}" + (f"_by_{_slug(hue)}" if hue else "")
        if others:
            name += "_" + "_".join(f"{_slug(k)}={_slug(_fmt(v))}" for k, v in zip(others, fkey))
        p = folder / f"{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def plot_cdfs(errors, summary, axis_keys: list[str], folder: Path, max_plots: int,
              per_figure: int = 10) -> list[Path]:
    """Per estimator, the CDF of the per-epoch position errors of each grid point (pooled over
    its seeds), ``per_figure`` grid points a figure."""
    plt = _plt()
    paths: list[Path] = []
    if errors.empty:
        return paths
    labels = summary.drop_duplicates("point").set_index("point")
    for est, e in errors.groupby("estimator", sort=True):
        points = sorted(e["point"].unique())
        for c in range(0, len(points), per_figure):
            if len(paths) >= max_plots:
                return paths
            chunk = points[c:c + per_figure]
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            for pt in chunk:
                v = np.sort(e.loc[e["point"] == pt, "error_m"].to_numpy(float))
                v = v[np.isfinite(v)]
                if not len(v):
                    continue
                lab = ", ".join(f"{k}={_fmt(labels.loc[pt, k])}" for k in axis_keys) or "all"
                ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=lab)
            ax.set_xscale("log")
            ax.set_xlabel(f"{est} position error [m] (unaligned, all epochs of all seeds)")
            ax.set_ylabel("CDF")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
            fig.tight_layout()
            suffix = f"_{c // per_figure + 1}" if len(points) > per_figure else ""
            p = folder / f"cdf_{_slug(est)}{suffix}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths.append(p)
    return paths


# ------------------------------------------------------------------------------ report
def _ci(v, lo, hi) -> str:
    if not math.isfinite(v):
        return "-"
    if math.isfinite(lo) and hi == math.inf:
        return f"{_fmt(v)} [{_fmt(lo)}, inf]"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return _fmt(v)
    return f"{_fmt(v)} [{_fmt(lo)}, {_fmt(hi)}]"


def markdown_tables(agg, axis_keys: list[str], confidence: float) -> str:
    """Return one Markdown table per metric: a row per grid point, stats with their CIs."""
    pct = f"{confidence * 100:g} %"
    out = []
    for m, a in agg.groupby("metric", sort=False):
        out.append(f"### {m}\n")
        how = list(dict.fromkeys(v for v in a.get("mean_ci", []) if isinstance(v, str)))
        if how:
            out.append(f"Interval of the mean: {'; '.join(how)}.\n")
        head = [*axis_keys, "n", f"mean [{pct} CI]", f"median [{pct} CI]", f"p90 [{pct} CI]"]
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + "---|" * len(axis_keys) + "---:|" * 4)
        for _, r in a.iterrows():
            cells = [_fmt(r[k]) for k in axis_keys]
            n = f"{int(r['n'])}" + (f" ({int(r['n_failed'])} failed)" if r["n_failed"] else "")
            cells += [n] + [_ci(float(r[s]), float(r[f"{s}_lo"]), float(r[f"{s}_hi"]))
                            for s in STATS]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def write_report(sweep_dir: str | Path) -> Path:
    """Rebuild the summary from the run folders and write the aggregates, plots and report.md
    of a sweep folder; return the path of report.md."""
    sweep_dir = Path(sweep_dir)
    man = read_manifest(sweep_dir)
    cfg = SweepConfig.model_validate(man["config"])
    rep = cfg.report
    axis_keys = list(man["axis_keys"])
    groups = [list(a["keys"]) for a in man["axes"]]
    summary = write_summary(sweep_dir)
    metrics = select_metrics(metric_columns(summary, axis_keys),
                             list(cfg.metrics) or list(DEFAULT_METRICS))
    if cfg.metrics and not metrics:
        raise InputError("metrics", f"no summary column matches {list(cfg.metrics)}",
                         "use names like radio.ate_rmse_m; see summary.csv for the columns")
    agg = aggregate(summary, axis_keys, metrics, confidence=rep.confidence,
                    n_resamples=rep.bootstrap_resamples)
    for name, write in (("aggregate.parquet", lambda p: agg.to_parquet(p, index=False)),
                        ("aggregate.csv", lambda p: agg.to_csv(p, index=False))):
        tmp = sweep_dir / f".{name}.tmp"
        write(tmp)
        tmp.replace(sweep_dir / name)
    plots = sweep_dir / "plots"
    plots.mkdir(exist_ok=True)
    for old in plots.glob("*.png"):
        old.unlink()
    figs: list[Path] = []
    specs = [(p.metric, p.x, p.hue, p.stat, p.logx) for p in rep.plots]
    if not specs and axis_keys:
        hue = groups[1][0] if len(groups) > 1 else None
        for m in select_metrics(metrics, list(DEFAULT_PLOT_METRICS)) or metrics[:2]:
            specs.append((m, groups[0][0], hue, "mean", None))
    for m, x, hue, stat, logx in specs:
        if m not in metrics:
            raise InputError("report.plots", f"metric {m!r} is not among the aggregated ones",
                             "use one of: " + ", ".join(metrics))
        figs += plot_lines(agg, metric=m, x=x, hue=hue, stat=stat, groups=groups, folder=plots,
                           confidence=rep.confidence, logx=logx,
                           max_plots=max(0, rep.max_plots - len(figs)))
    if rep.cdf:
        errs = errors_table(sweep_dir, summary)
        errs.to_parquet(sweep_dir / "errors.parquet", index=False)
        figs += plot_cdfs(errs, summary, axis_keys, plots, max(0, rep.max_plots - len(figs)))

    counts = summary["status"].value_counts().to_dict()
    wall = summary.get(EXEC_PREFIX + "wall_s")
    lines = [f"# Sweep `{man['name']}`", "",
             f"{len(summary)} runs: {man['num_points']} grid points x {len(man['seeds'])} seeds "
             f"({', '.join(f'{v} {k}' for k, v in sorted(counts.items()))}). "
             f"Executor: {man.get('executor')}. Updated {man.get('updated')}.", ""]
    if axis_keys:
        def values(a):
            return ", ".join(" / ".join(_fmt(v) for v in lab) for lab in a["labels"])

        lines.append("Axes: " + "; ".join(" + ".join(g) + ": " + values(a)
                                          for g, a in zip(groups, man["axes"])) + ".")
    lines.append(f"Seeds: {', '.join(map(str, man['seeds']))}.")
    if wall is not None and wall.notna().any():
        lines.append(f"Run wall time: median {wall.median():.1f} s, total {wall.sum():.0f} s.")
    lines += ["", f"Statistics over the seeds of each grid point (finished runs only), with "
              f"{rep.confidence * 100:g} % confidence intervals that respect each metric's "
              "range. Mean of a positive metric (errors, ATE, percentiles, NEES): an interval on "
              "the log scale (the modified Cox interval for the mean of a lognormal: positive "
              "and skewed like the data), or the percentile bootstrap of the mean where a value "
              "is zero or the lognormal model does not fit; mean of a share in [0, 1] "
              "(availability, shares, rates): the Student-t interval cut to [0, 1]; any other "
              "mean: the Student-t interval. Median and 90th percentile: percentile-bootstrap "
              f"intervals ({rep.bootstrap_resamples} resamples, seeded), within the values' "
              "range. Few seeds give wide intervals: with 2 seeds a factor of ten apart, the "
              "mean's 95 % interval spans many decades (one degree of freedom), while the "
              "bootstrap ones are just the two values' range (too narrow). Fewer than 2 seeds "
              "give no interval.", "",
              "## Metrics", "", markdown_tables(agg, axis_keys, rep.confidence)]
    failed = summary[summary["status"] == "failed"]
    if len(failed):
        lines += ["## Failed runs", "", "| run | " + " | ".join(axis_keys + ["seed"]) +
                  " | error |", "|---|" + "---|" * (len(axis_keys) + 2)]
        for _, r in failed.iterrows():
            err = str(r["error"]).replace("|", "\\|")
            lines.append(f"| [{r['run_id']}](runs/{r['run_id']}/traceback.txt) | " +
                         " | ".join(_fmt(r[k]) for k in axis_keys + ["seed"]) + f" | {err} |")
        lines.append("")
    pending = int((summary["status"] == "pending").sum())
    if pending:
        lines += [f"{pending} runs have not run yet: continue with `isac-sim sweep "
                  f"{man.get('source')} --out {sweep_dir} --resume`.", ""]
    if figs:
        lines += ["## Figures", ""] + [f"![{p.stem}](plots/{p.name})" for p in figs] + [""]
    out = sweep_dir / "report.md"
    write_text_atomic(out, "\n".join(lines) + "\n")
    return out
