"""One run of a scenario, end to end: context, stages, scores, run folder.

Read top to bottom, :func:`run_scenario` is the whole data flow of ``isac-sim run``; each stage
runs once and returns a typed result that the later ones read (docs/architecture.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from ..scenario import Scenario
from .camera import camera_stage
from .comms import comms_stage
from .context import RunContext, build_context, run_id
from .fusion import fusion_stage
from .radio import radio_stage
from .sensing import sensing_stage
from .scoring import Scores, score
from .vo import vo_stage
from .writer import write_run_folder


@dataclass
class RunResult:
    """Where a run's folder is, its metrics (``metrics.json``) and stage timings [s]."""

    run_dir: Path
    metrics: dict
    timings: dict = field(default_factory=dict)


def run_scenario(scn: Scenario, *, out: str | Path | None = None, progress: bool = True,
                 log=print) -> RunResult:
    """Run ``scn`` end to end and return where its run folder is and its metrics.

    With ``out`` the run folder is ``out`` itself, else ``output.dir/<name>/<run-id>``.
    Bad input raises :class:`~isac_sim.geometry.InputError` before anything is written.
    """
    t_start = time.perf_counter()
    run_dir = Path(out) if out else Path(scn.output.dir) / scn.name / run_id(scn)
    ctx = build_context(scn, progress=progress, log=log)
    log(f"{scn.name}: {len(ctx.gt)} poses, {ctx.gt.path_length_m():.0f} m; "
        f"{len(ctx.ue)} radio epochs x {len(scn.radio.base_stations)} base stations")

    radio = radio_stage(ctx)
    camera = camera_stage(ctx)
    vo = vo_stage(ctx, camera)
    fused = fusion_stage(ctx, radio, vo)
    comms = comms_stage(ctx, radio, fused)
    sensing = sensing_stage(ctx, radio)
    scores = score(ctx, radio, vo, fused, comms, sensing)
    _log_scores(ctx, scores)

    write_run_folder(run_dir, ctx, radio, scores, fused, camera, comms, sensing, t_start=t_start)
    return RunResult(run_dir=run_dir, metrics=scores.metrics, timings=ctx.timings)


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def _log_scores(ctx: RunContext, scores: Scores) -> None:
    m = scores.metrics
    if "vo" in m:
        s3 = m["vo_sim3"]["ate_rmse_m"]
        ctx.log(f"vo ({m['vo']['method']}): {m['vo']['num_epochs'] - 1} steps, ATE "
                f"{m['vo']['ate_rmse_m']:.2f} m metric, "
                f"{'-' if s3 is None else f'{s3:.2f}'} m after Sim(3)")
    if "fused" in m:
        f, g = m["fused"], m["gating"].get("all", {})
        ctx.log(f"fusion ({f['mode']}): ATE {f['ate_rmse_m']:.2f} m, p90 {f['p90_m']:.2f} m; "
                f"gate NLOS precision {_pct(g.get('precision'))}, recall "
                f"{_pct(g.get('recall'))} ({ctx.timings['fusion_s']:.1f} s)")
    if "comms" in m:
        c = m["comms"]
        ctx.log("comms: " + "; ".join(
            f"{name} {c[name]['mean_effective_se_bps_hz']:.2f} bit/s/Hz, outage "
            f"{_pct(c[name]['outage'])}, overhead {_pct(c[name]['training_overhead'])}"
            for name in c["strategies"]) + f" ({ctx.timings['comms_s']:.1f} s)")
    if "sensing" in m:
        s = m["sensing"]
        ctx.log(f"sensing ({s['mode']}, {len(s['radars'])} radars, {s['frames']} frames): "
                f"detection probability {_pct(s['detection_probability'])}, false-alarm rate "
                f"{s['false_alarm_rate']:.1e}, OSPA {s['ospa_mean_m']:.2f} m "
                f"({ctx.timings['sensing_s']:.1f} s)")
