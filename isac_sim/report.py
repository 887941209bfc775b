"""Plots and ``report.md`` of one run (side effects only; the numbers come from metrics)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLORS = {"radio": "tab:red", "vo": "tab:blue", "fused": "tab:green"}


def _plt():
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def plot_map(path: Path, *, world, gt, estimates: dict, meas=None) -> None:
    """City plan with buildings, base stations, ground truth and estimates."""
    plt = _plt()
    from matplotlib.patches import Polygon  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(9, 7))
    for poly in world.plan_polygons():
        ax.add_patch(Polygon(poly, closed=True, fc="0.85", ec="0.55", lw=0.5))
    ax.plot(gt.pos_m[:, 0], gt.pos_m[:, 1], "k-", lw=1.5, label="ground truth")
    ax.plot(gt.pos_m[0, 0], gt.pos_m[0, 1], "ko", ms=5)
    for name, est in estimates.items():
        v = est.valid
        ax.plot(est.pos_m[v, 0], est.pos_m[v, 1], ".", ms=3, color=COLORS.get(name),
                label=f"{name} estimate")
    if meas is not None:
        ax.plot(meas.bs_pos_m[:, 0], meas.bs_pos_m[:, 1], "^", color="tab:purple", ms=10,
                label="base stations")
        for n, p, R in zip(meas.bs_names, meas.bs_pos_m, meas.bs_rot):
            ax.annotate(n, p[:2], textcoords="offset points", xytext=(6, 6), fontsize=8)
            ax.arrow(p[0], p[1], 12 * R[0, 0], 12 * R[1, 0], color="tab:purple", width=0.6)
    b = world.bounds_xy
    ax.set_xlim(b[0, 0], b[1, 0])
    ax.set_ylim(b[0, 1], b[1, 1])
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Trajectories over the city plan")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_error_cdf(path: Path, errors: dict[str, np.ndarray], peb: np.ndarray | None = None):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, e in errors.items():
        e = np.sort(e[np.isfinite(e)])
        if len(e):
            ax.plot(e, np.arange(1, len(e) + 1) / len(e), color=COLORS.get(name), label=name)
    if peb is not None:
        p = np.sort(peb[np.isfinite(peb)])
        if len(p):
            ax.plot(p, np.arange(1, len(p) + 1) / len(p), "k--", lw=1, label="PEB (CRLB)")
    ax.set_xscale("log")
    ax.set_xlabel("position error [m]")
    ax.set_ylabel("CDF")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_error_time(path: Path, t_s, errors: dict[str, np.ndarray], peb=None, los_share=None):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for name, e in errors.items():
        ax.semilogy(t_s, e, ".", ms=3, color=COLORS.get(name), label=f"{name} error")
    if peb is not None:
        ax.semilogy(t_s, peb, "k-", lw=0.8, label="PEB (CRLB)")
    if los_share is not None:
        ax2 = ax.twinx()
        ax2.step(t_s, los_share, "-", color="0.6", lw=0.8, where="mid")
        ax2.set_ylabel("share of links in LOS", color="0.4")
        ax2.set_ylim(-0.05, 1.05)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error [m]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(d: Path, *, scn, world, gt, estimates, meas, fixes, peb, metrics, trace_stats):
    """Write ``plots/*.png`` and ``report.md`` into run folder ``d``."""
    from .metrics import format_metrics_table, position_errors  # noqa: PLC0415

    plots = d / "plots"
    plots.mkdir(exist_ok=True)
    errors = {}
    t_s = None
    for name, est in estimates.items():
        errors[name] = position_errors(gt, est, keep_missing=True)
        t_s = est.t_s
    los_share = np.where(meas.valid.any(1), meas.los.sum(1) / np.maximum(meas.valid.sum(1), 1),
                         np.nan)
    plot_map(plots / "map.png", world=world, gt=gt, estimates=estimates, meas=meas)
    plot_error_cdf(plots / "error_cdf.png", errors, peb)
    plot_error_time(plots / "error_vs_time.png", t_s, errors, peb, los_share)

    r = scn.radio
    v = meas.valid
    nlos = v & ~meas.los
    rej = fixes.rejected
    lines = [
        f"# Run report: {scn.name} (seed {scn.seed})", "",
        f"- scene: `{scn.scene.kind}`, trajectory: `{scn.trajectory.kind}`, "
        f"{gt.path_length_m():.0f} m in {gt.t_s[-1] - gt.t_s[0]:.1f} s",
        f"- radio: {r.frequency_hz / 1e9:g} GHz, {r.bandwidth_hz / 1e6:g} MHz, "
        f"{r.num_subcarriers} subcarriers, {len(r.base_stations)} base stations "
        f"({', '.join(f'{b.name} {b.array.rows}x{b.array.cols}' for b in r.base_stations)}), "
        f"max depth {r.max_depth}, measurement model `{r.measurement.model}` using "
        f"{', '.join(r.measurement.use)}",
        f"- links: {v.sum()} of {v.size} with a detected path; {meas.los[v].mean():.0%} LOS "
        f"first paths" if v.any() else "- links: none detected",
        f"- NLOS rejection by the positioning: {rej[nlos].sum()} of {nlos.sum()} NLOS links "
        f"rejected, {rej[v & meas.los].sum()} LOS links rejected wrongly",
        f"- ray tracing: {'cache hit' if trace_stats.get('cache_hit') else 'traced'} "
        f"(key `{trace_stats.get('key')}`)", "",
        "## Metrics", "", format_metrics_table(metrics), "",
        "`crlb_rmse_m` is the RMS position error bound (PEB) over epochs with a fix: the best "
        "any unbiased estimator could do with the same measurements.", "",
        "## Plots", "",
        "![map](plots/map.png)", "", "![error CDF](plots/error_cdf.png)", "",
        "![error vs time](plots/error_vs_time.png)", "",
    ]
    (d / "report.md").write_text("\n".join(lines))
