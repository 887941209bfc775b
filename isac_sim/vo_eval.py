"""``isac-sim vo eval``: the Table-2-style comparison of VO methods on sequence folders.

Arguments are added by :func:`add_eval_arguments` (called by :mod:`isac_sim.vo_cli` when it
builds the parser; this module imports the vo library, numpy and scipy, not torch or OpenCV,
at module level); :func:`cmd_eval` runs
:func:`vo.evaluate.evaluate_sequences` and writes into ``--out``:

- ``results.json``: per sequence and method the KITTI t_rel / r_rel, segment count, ATE after no
  / SE(3) / Sim(3) alignment, Sim(3) scale, run time; both combinations (``pooled`` segments and
  ``mean_of_sequences``); the error-vs-length and error-vs-speed curves;
- ``table.md``: the Table-2-style comparison (t_rel % / r_rel deg/100 m) and an ATE table;
- ``errors_vs_length.png``, ``errors_vs_speed.png`` (the paper's Figs. 6-7);
- ``<method>/<sequence>.txt``: each estimate in KITTI pose format (``isac-sim eval-traj`` reads it);
- with ``--also-lengths-m``: ``table_<a>-<b>m.md`` / ``results_<a>-<b>m.json`` / ``plots_<a>-<b>m/``, the same
  estimates scored with those segment lengths (rendered sequences are shorter than KITTI's).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from vo import VOInputError
from vo.data import find_sequences, read_kitti_poses, read_kitti_sequence
from vo.evaluate import MethodRun, evaluate_sequences, plot_errors, score_trajectory, summary, \
    table_markdown
from vo.kitti_metrics import KITTI_LENGTHS_M
from vo.learned import resolve_checkpoint

from .geometry.errors import InputError
from .geometry.trajfile import write_kitti_poses_file

ALL_METHODS = ("geometric_stereo", "geometric_mono", "deepvo", "clstm")


def add_eval_arguments(p) -> None:
    """Add ``vo eval``'s arguments to the argparse parser ``p``."""
    p.add_argument("--data", required=True, nargs="+",
                   help="KITTI sequence folders, or folders holding them (rendered held-out "
                        "sequences, or a KITTI dataset/sequences folder)")
    p.add_argument("--methods", nargs="+", choices=ALL_METHODS, default=list(ALL_METHODS),
                   help="methods to compare (default all four)")
    p.add_argument("--clstm", default=None, help="C-LSTM checkpoint (default: the shipped one)")
    p.add_argument("--deepvo", default=None, help="DeepVO checkpoint (default: the shipped one)")
    p.add_argument("--camera-height-m", type=float, default=None,
                   help="camera height above the road for geometric_mono [m] (default: the "
                        "rendered sequence's, else KITTI's 1.65)")
    p.add_argument("--lengths-m", type=float, nargs="+", default=None,
                   help="KITTI segment lengths [m] (default 100 200 ... 800)")
    p.add_argument("--also-lengths-m", type=float, nargs="+", default=None,
                   help="score the same estimates again with these segment lengths [m] too "
                        "(table_<min>-<max>m.md; for sequences shorter than KITTI's 800 m)")
    p.add_argument("--max-frames", type=int, default=None, help="use the first frames only")
    p.add_argument("--sequences", nargs="+", default=None,
                   help="only these sequence names (e.g. 03 04 05 06 07 10 for KITTI)")
    p.add_argument("--seed", type=int, default=0, help="RANSAC seed of the geometric methods")
    p.add_argument("--reuse", default=None, metavar="DIR",
                   help="an earlier --out folder: methods whose estimates of every sequence are "
                        "there are re-scored from DIR/<method>/<seq>.txt instead of re-run")
    p.add_argument("--out", default=None, help="output folder (default runs/vo_eval)")
    p.add_argument("--quiet", action="store_true")


def _json_safe(obj):
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        try:
            obj = obj.item()
        except (ValueError, AttributeError):
            pass
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


LEARNED = ("clstm", "deepvo")


def _checkpoint_sha256(method: str, checkpoints: dict[str, str]) -> str:
    """Return the sha256 of the checkpoint file a learned ``method`` would load now."""
    try:
        path = resolve_checkpoint(checkpoints.get(method) or method)
    except VOInputError as e:
        raise InputError(f"--{method}", e.problem, e.fix) from None
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _reused_runs(reuse, folders, methods, lengths, log, shas=None):
    """Return ``(runs, methods still to run)``: MethodRuns re-scored from an earlier output.
    A learned method is re-scored only if the earlier run used the same checkpoint file (its
    sha256 in results.json equals ``shas[method]``); otherwise it runs again."""
    if reuse is None:
        return [], methods
    d = Path(reuse)
    res_path = d / "results.json"
    if not res_path.exists():
        raise InputError("--reuse", f"{d} holds no results.json",
                         "pass an earlier `isac-sim vo eval --out` folder")
    old_all = json.loads(res_path.read_text())
    old = old_all["sequences"]
    runs, todo = [], []
    for m in methods:
        if m in LEARNED:
            then = (old_all.get("checkpoint_sha256") or {}).get(m)
            if then != (shas or {}).get(m):
                log(f"{m}: {d} was made with another checkpoint; running it again")
                todo.append(m)
                continue
        files = [d / m / f"{f.name}.txt" for f in folders]
        if not all(p.exists() and m in old.get(f.name, {}) for p, f in zip(files, folders)):
            todo.append(m)
            continue
        for p, f in zip(files, folders):
            est = read_kitti_poses(p)
            gt = read_kitti_sequence(f).T_world_cam
            if len(est) != len(gt):
                raise InputError(str(p), f"{len(est)} poses, the sequence has {len(gt)} frames",
                                 "reuse an evaluation of the same sequences and --max-frames")
            o = old[f.name][m]
            g = lambda k: math.nan if o.get(k) is None else float(o[k])  # noqa: E731
            runs.append(MethodRun(f.name, m, score_trajectory(gt, est, lengths=lengths),
                                  g("runtime_s"), g("frames_per_s"), g("availability"), est,
                                  g("nees_mean"), g("nees_median")))
        log(f"{m}: re-scored from {d}")
    return runs, todo


def run_eval(data: list[str], *, methods: list[str], out: str | Path,
             checkpoints: dict[str, str] | None = None, camera_height_m: float | None = None,
             lengths_m=None, also_lengths_m=None, max_frames: int | None = None,
             sequences: list[str] | None = None, reuse: str | Path | None = None,
             seed: int = 0, progress: bool = False, log=print) -> dict:
    """Evaluate ``methods`` on the sequence folders under ``data``; write the outputs into ``out``.

    Returns the summary dict also written to ``results.json``. Raises :class:`InputError`
    (through the CLI) for folders without sequences or ground truth.
    """
    folders = []
    for d in data:
        if not Path(d).exists():
            raise InputError("--data", f"{d} does not exist",
                             "render held-out sequences with `isac-sim vo dataset` or pass a "
                             "KITTI sequences folder")
        folders += find_sequences(d)
    if sequences:
        folders = [f for f in folders if f.name in set(sequences)]
        if not folders:
            raise InputError("--sequences", f"none of {sequences} is under {data}",
                             "check the sequence names")
    lengths = tuple(lengths_m) if lengths_m else KITTI_LENGTHS_M
    shas = {m: _checkpoint_sha256(m, checkpoints or {}) for m in methods if m in LEARNED}
    reused, todo = _reused_runs(reuse, folders, list(methods), lengths, log, shas)
    runs = evaluate_sequences(folders, todo, checkpoints=checkpoints,
                              camera_height_m=camera_height_m, lengths=lengths,
                              max_frames=max_frames, progress=progress, log=log,
                              seed=seed) if todo else []
    order = {m: i for i, m in enumerate(methods)}
    runs = sorted(reused + runs, key=lambda r: (r.sequence, order[r.method]))
    summ = summary(runs)
    summ["methods"] = list(methods)
    summ["lengths_m"] = list(lengths)
    summ["data"] = [str(f) for f in folders]
    summ["checkpoints"] = dict(checkpoints or {})
    summ["checkpoint_sha256"] = shas
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for r in runs:
        if r.est_T is not None:
            d = out / r.method
            d.mkdir(exist_ok=True)
            write_kitti_poses_file(d / f"{r.sequence}.txt", np.linalg.inv(r.est_T[0]) @ r.est_T)
    (out / "results.json").write_text(json.dumps(_json_safe(summ), indent=1) + "\n")
    table = table_markdown(summ, list(methods))
    (out / "table.md").write_text(table)
    plot_errors(summ, out)
    if also_lengths_m:
        alt = tuple(also_lengths_m)
        inputs = {f.name: f for f in folders}
        for r in runs:
            gt = read_kitti_sequence(inputs[r.sequence]).T_world_cam[:len(r.est_T)]
            r.score = score_trajectory(gt, r.est_T, lengths=alt)
        s2 = summary(runs)
        s2["lengths_m"] = list(alt)
        tag = f"{alt[0]:g}-{alt[-1]:g}m"
        (out / f"results_{tag}.json").write_text(json.dumps(_json_safe(s2), indent=1) + "\n")
        (out / f"table_{tag}.md").write_text(table_markdown(s2, list(methods)))
        plot_errors(s2, out / f"plots_{tag}")
        summ["also"] = {"lengths_m": list(alt), "combined": s2["combined"]}
    return summ


def cmd_eval(args) -> int:
    """The ``isac-sim vo eval`` handler: parse-free, calls :func:`run_eval` and prints the table."""
    ck = {k: v for k, v in (("clstm", args.clstm), ("deepvo", args.deepvo)) if v}
    log = (lambda *a, **k: None) if args.quiet else print
    out = Path(args.out) if args.out else Path("runs") / "vo_eval"
    summ = run_eval(args.data, methods=args.methods, out=out, checkpoints=ck,
                    camera_height_m=args.camera_height_m, lengths_m=args.lengths_m,
                    also_lengths_m=args.also_lengths_m,
                    max_frames=args.max_frames, sequences=args.sequences, seed=args.seed,
                    reuse=args.reuse,
                    progress=not args.quiet, log=log)
    print(table_markdown(summ, list(args.methods)))
    print(f"results: {out / 'results.json'}")
    return 0
