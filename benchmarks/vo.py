"""VO benchmark: inference frames/s of each method on CPU, training pairs/s, parameters, peak memory.

    .venv/bin/python benchmarks/vo.py [--data SEQ_FOLDER] [--frames 41] [--threads 2]

Each measurement runs in its own child process (``--one NAME``), so its peak resident memory
(``ru_maxrss``) is that method's alone (interpreter, libraries and frames included; the
``baseline`` child, which only imports numpy/OpenCV/torch and loads the frames, is reported
for comparison). Frames: the rendered sequence ``--data`` if given (a KITTI folder with
``image_3/``), else a ray-cast synthetic street (tests/vo_synth.py) at 640 x 192, the default
camera size. The learned models use the shipped checkpoints when present, else freshly
initialised ones of the default configuration (same speed; noted in the output).

Training: ``steps`` Adagrad steps of A's loss (``vo.train.pose_loss`` + Gaussian NLL) on
batches of 8 sub-sequences x 10 pairs at the model input size, timed after 2 warm-up steps.
Rates are given per wall-clock second and per CPU-second of the process (all its threads): on a
shared machine the second is the steadier figure. Writes ``benchmarks/results/vo.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

METHODS = ("geometric_mono", "geometric_stereo", "deepvo", "clstm")


def _frames(data: str | None, n: int):
    if data:
        from vo.api import read_kitti_input
        inp = read_kitti_input(data, stereo=True, max_frames=n)
        return inp.left, inp.right, inp.K, inp.baseline_m, inp.camera_height_m or 1.6, data
    from tests.vo_synth import StreetWorld, default_K, drive_poses, render_sequence
    K = default_K()
    T = drive_poses(n, step_m=1.0, yaw_rate_rad=np.radians(0.3))
    left, right = render_sequence(StreetWorld(np.random.default_rng(0)), T, K, baseline_m=0.54)
    return left, right, K, 0.54, 1.65, "synthetic ray-cast street 640x192"


def _learned(kind: str):
    """Return (LearnedVO, shipped?) of the shipped checkpoint, or a fresh default model."""
    from vo.learned import CHECKPOINT_DIR, LearnedVO, load_model
    if (CHECKPOINT_DIR / f"{kind}.pt").exists():
        return load_model(kind, kind=kind), True
    import torch

    from vo.models import build_model, default_config
    from vo.preprocess import DEEPVO_PREPROCESS, PreprocessConfig
    mc = default_config(kind)
    pre = dict(image_size=mc.image_size)
    if kind == "deepvo":
        pre.update(DEEPVO_PREPROCESS)
    torch.manual_seed(0)
    m = build_model(mc)
    ck = {"model_config": mc.to_dict(), "preprocess": PreprocessConfig(**pre).to_dict(),
          "mean_rgb": [0.4, 0.4, 0.4], "state_dict": m.state_dict(), "kind": kind}
    return LearnedVO(ck, device="cpu"), False


def one(name: str, args) -> dict:
    import cv2
    import torch

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    left, right, K, b, h, src = _frames(args.data, args.frames)
    out = {"name": name, "frames": int(len(left)), "size": [int(left.shape[1]), int(left.shape[2])],
           "source": src}
    if name == "baseline":
        pass
    elif name in ("geometric_mono", "geometric_stereo"):
        from vo.api import estimate
        estimate(left[:3], method=name, K=K, right=right[:3], baseline_m=b, camera_height_m=h)
        t0, c0 = time.perf_counter(), time.process_time()
        r = estimate(left, method=name, K=K, right=right, baseline_m=b, camera_height_m=h)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        out.update(seconds=dt, cpu_s=dc, frames_per_s=(len(left) - 1) / dt,
                   frames_per_cpu_s=(len(left) - 1) / dc, valid=float(r.valid.mean()),
                   parameters=0)
    elif name in ("clstm", "deepvo"):
        from vo.models import count_parameters
        model, shipped = _learned(name)
        model.predict(left[:4])
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(args.repeats):        # one pass takes well under a second
            model.predict(left)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        nf = args.repeats * (len(left) - 1)
        out.update(seconds=dt, cpu_s=dc, frames_per_s=nf / dt, frames_per_cpu_s=nf / dc,
                   repeats=args.repeats, shipped_checkpoint=shipped,
                   parameters=count_parameters(model.model),
                   input_size=list(model.image_size))
    elif name.startswith("train_"):
        kind = name[len("train_"):]
        from vo.models import count_parameters
        from vo.train import gaussian_nll, pose_loss
        model, shipped = _learned(kind)
        net = model.model
        net.train()
        x_all = model._pre(left[:11])                       # (11, 3, h, w) float
        x = torch.from_numpy(np.ascontiguousarray(x_all)).float()[None].repeat(8, 1, 1, 1, 1)
        y = torch.zeros(8, 10, 6)
        opt = torch.optim.Adagrad(net.parameters(), lr=1e-3)
        times, cpu = [], []
        for i in range(args.steps + 2):
            t0, c0 = time.perf_counter(), time.process_time()
            pose, log_var, _ = net(x)
            loss = pose_loss(pose, y, 100.0)
            if log_var is not None:
                loss = loss + gaussian_nll(pose, log_var, y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if i >= 2:
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
        dt, dc = float(np.sum(times)), float(np.sum(cpu))
        out.update(seconds=dt, cpu_s=dc, pairs_per_s=8 * 10 * len(times) / dt,
                   pairs_per_cpu_s=8 * 10 * len(times) / dc, steps=len(times),
                   batch="8 x 10 pairs", parameters=count_parameters(net),
                   input_size=list(model.image_size))
    else:
        raise SystemExit(f"unknown benchmark {name}")
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a rendered stereo KITTI sequence folder")
    ap.add_argument("--frames", type=int, default=41)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5, help="timed training steps")
    ap.add_argument("--repeats", type=int, default=10, help="timed inference passes (learned)")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args)))
        return
    results = []
    names = ["baseline", *METHODS, "train_deepvo", "train_clstm"]
    for n in names:
        cmd = [sys.executable, __file__, "--one", n, "--frames", str(args.frames), "--threads",
               str(args.threads), "--steps", str(args.steps), "--repeats", str(args.repeats)] + (["--data", args.data] if args.data else [])
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if p.returncode != 0:
            raise SystemExit(f"{n} failed:\n{p.stderr[-2000:]}")
        r = json.loads(p.stdout.strip().splitlines()[-1])
        results.append(r)
        rate = (f"{r['frames_per_s']:.1f} frames/s ({r['frames_per_cpu_s']:.1f} per CPU-s)"
                if "frames_per_s" in r else
                f"{r['pairs_per_s']:.1f} pairs/s ({r['pairs_per_cpu_s']:.1f} per CPU-s)"
                if "pairs_per_s" in r else "")
        print(f"{n:18s} {rate:>34s}  params {r.get('parameters', 0):>10,}  "
              f"peak RSS {r['peak_rss_mb']:.0f} MB")
    info = {"machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores, no GPU",
            "python": platform.python_version(), "threads": args.threads,
            "date": time.strftime("%Y-%m-%d"), "results": results}
    out = ROOT / "benchmarks" / "results" / "vo.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(info, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
