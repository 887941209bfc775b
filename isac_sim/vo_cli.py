"""The ``isac-sim vo`` command group: ``dataset`` (render training sequences), ``train`` (train a
C-LSTM or DeepVO) and ``eval`` (Table-2-style comparison; handler in :mod:`isac_sim.vo_eval`).

Only argument parsing here; the work happens in :mod:`isac_sim.vo_data` and :mod:`vo.train`.
:class:`vo.VOInputError` is an :class:`~isac_sim.geometry.errors.InputError`, which the CLI
prints as one line (exit 2).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from vo.data import find_sequences
from vo.preprocess import DEEPVO_PREPROCESS, PreprocessConfig

from .cache import user_cache_dir
from .geometry.errors import InputError
from .vo_eval import add_eval_arguments, cmd_eval


# ----------------------------------------------------------------------------------- dataset
def _cmd_dataset(args) -> int:
    # deferred: pandas, sionna, mitsuba (vo_data runs the pipeline; the CLI starts without them)
    from .vo_data import DatasetSpec, default_dataset_dir, render_dataset  # noqa: PLC0415

    spec = DatasetSpec(base_scenario=args.scenario, sequences=args.sequences, seed=args.seed,
                       frames=args.frames, speed_mps=tuple(args.speed_mps),
                       width=args.width, height=args.height, spp=args.spp,
                       integrator=args.integrator)
    where = Path(args.out) if args.out else default_dataset_dir(spec)
    if not args.quiet:
        print(f"dataset folder: {where}")
    out = render_dataset(spec, where, progress=not args.quiet, overwrite=args.overwrite,
                         log=(lambda *a, **k: None) if args.quiet else print,
                         workers=args.workers)
    print(f"{len(out)} sequences in {where}")
    return 0


# ------------------------------------------------------------------------------------- train
def default_workdir(kind: str) -> Path:
    """Return the default training work folder, ``<user cache>/vo-train/<kind>``
    (``${XDG_CACHE_HOME:-~/.cache}/isac-sim``): checkpoints survive a fresh checkout."""
    return user_cache_dir() / "vo-train" / kind


def _sequence_folders(paths: list[str], field: str) -> list[Path]:
    out = []
    for path in paths:
        p = Path(path)
        if not p.exists():
            raise InputError(field, f"{p} does not exist",
                             "render sequences with `isac-sim vo dataset --out DIR`")
        out += find_sequences(p)
    return out


def _cmd_train(args) -> int:
    from vo.models import default_config  # noqa: PLC0415 -- deferred: torch
    from vo.train import TrainConfig, train  # noqa: PLC0415 -- deferred: torch

    size = tuple(args.image_size)
    mc = default_config(args.kind, size)
    enc = mc.encoder
    if args.width is not None:
        enc = replace(enc, width=args.width)
    if args.gca_after is not None:
        enc = replace(enc, gca_after=tuple(a for a in args.gca_after if a != "none"))
    mc = replace(mc, encoder=enc)
    if args.lstm_hidden is not None:
        mc = replace(mc, lstm_hidden=tuple(args.lstm_hidden))
    if args.fc is not None:
        mc = replace(mc, fc=tuple(v for v in args.fc if v > 0))
    pre = dict(image_size=size)
    if args.kind == "deepvo":
        pre.update(DEEPVO_PREPROCESS)
    if args.bias_field is not None:
        pre["bias_field"] = args.bias_field
    if args.no_smooth:
        pre["smooth"] = False
    pc = PreprocessConfig(**pre)
    tc = TrainConfig(optimizer=args.optimizer, lr=args.lr, epochs=args.epochs,
                     patience=args.patience, batch_size=args.batch_size, min_len=args.min_len,
                     max_len=args.max_len, kappa=args.kappa, nll_weight=args.nll_weight,
                     hflip=not args.no_hflip, strides=tuple(args.strides),
                     standardize=not args.no_standardize,
                     lr_schedule=args.lr_schedule, pairs_per_epoch=args.pairs_per_epoch,
                     time_limit_min=args.time_limit_min, seed=args.seed, threads=args.threads,
                     device=args.device)
    tr = _sequence_folders(args.data, "--data")
    va = _sequence_folders(args.val, "--val")
    overlap = {p.resolve() for p in tr} & {p.resolve() for p in va}
    if overlap:
        raise InputError("--val", f"{len(overlap)} validation sequences are also training ones",
                         "validate on sequences of other world seeds")
    workdir = Path(args.workdir) if args.workdir else default_workdir(args.kind)
    if not args.quiet:
        print(f"work folder: {workdir}")
    s = train(tr, va, model_cfg=mc, prep_cfg=pc, train_cfg=tc, workdir=workdir, out=args.out,
              resume=args.resume, init=args.init, progress=not args.quiet,
              log=(lambda *a, **k: None) if args.quiet else print)
    (workdir / "summary.json").write_text(json.dumps(s, indent=1))
    print(f"{args.kind}: best epoch {s['best_epoch']} of {s['epochs']}, validation pose loss "
          f"{s['best_val_pose_loss']:.4f}, {s['train_time_s'] / 60:.1f} min"
          + (f"; model {args.out}" if args.out else ""))
    return 0


# -------------------------------------------------------------------------------------- eval
def _cmd_eval(args) -> int:
    return cmd_eval(args)


def register(sub) -> None:
    """Add the ``vo`` command group to the top-level subparsers ``sub``."""
    vo = sub.add_parser("vo", help="visual odometry: make training data, train, evaluate")
    vsub = vo.add_subparsers(dest="vo_cmd", required=True, parser_class=type(vo))

    d = vsub.add_parser("dataset", help="render training sequences (KITTI layout) from "
                        "seeded worlds, routes, lighting and speeds")
    d.add_argument("--out", default=None,
                   help="dataset folder, one sub-folder per sequence (default: a folder named "
                        "after the options under ${XDG_CACHE_HOME:-~/.cache}/isac-sim/"
                        "vo-datasets/, printed at the start)")
    d.add_argument("--workers", type=int, default=1,
                   help="sequences rendered in parallel processes (default 1)")
    d.add_argument("--sequences", type=int, default=10, help="number of sequences")
    d.add_argument("--seed", type=int, default=0,
                   help="sequence i uses world/route/lighting seed SEED + i")
    d.add_argument("--frames", type=int, default=300, help="frames per sequence")
    d.add_argument("--speed-mps", type=float, nargs=2, default=(5.0, 12.0), metavar=("LO", "HI"),
                   help="cruise speed drawn uniformly from this range [m/s]")
    d.add_argument("--scenario", default=None,
                   help="base scenario YAML (default: scenes/default.yaml's scene and camera)")
    d.add_argument("--width", type=int, default=None, help="image width [px] (default: scenario's)")
    d.add_argument("--height", type=int, default=None, help="image height [px]")
    d.add_argument("--spp", type=int, default=None, help="samples per pixel")
    d.add_argument("--integrator", choices=["direct", "path", "albedo"], default=None)
    d.add_argument("--overwrite", action="store_true", help="re-render sequences already there")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(fn=_cmd_dataset)

    t = vsub.add_parser("train", help="train a C-LSTM or DeepVO on rendered (or KITTI) sequences")
    t.add_argument("--kind", choices=["clstm", "deepvo"], default="clstm")
    t.add_argument("--data", required=True, nargs="+", metavar="DIR",
                   help="training sequences (dataset folders or single sequence folders)")
    t.add_argument("--val", required=True, nargs="+", metavar="DIR",
                   help="validation sequences (of other world seeds)")
    t.add_argument("--out", default=None, help="exported model .pt (best epoch, no optimiser state)")
    t.add_argument("--workdir", default=None,
                   help="checkpoints last.pt/best.pt + history (default "
                        "${XDG_CACHE_HOME:-~/.cache}/isac-sim/vo-train/KIND)")
    t.add_argument("--resume", action="store_true", help="continue from WORKDIR/last.pt")
    t.add_argument("--image-size", type=int, nargs=2, default=(64, 192), metavar=("H", "W"),
                   help="network input size, multiples of 64")
    t.add_argument("--width", type=float, default=None,
                   help="encoder channel multiplier (1 = FlowNetS; default 0.25)")
    t.add_argument("--gca-after", nargs="+", default=None, metavar="LAYER",
                   help="encoder layers followed by G-CA (C-LSTM default conv4_1 conv6; 'none')")
    t.add_argument("--lstm-hidden", type=int, nargs="+", default=None, metavar="N",
                   help="hidden units of each stacked LSTM layer (default 256 256)")
    t.add_argument("--fc", type=int, nargs="+", default=None, metavar="N",
                   help="fully connected layers after the LSTM (C-LSTM default 160 90; 0 = none)")
    t.add_argument("--bias-field", choices=["none", "homomorphic", "n4"], default=None,
                   help="bias-field correction (C-LSTM default homomorphic, DeepVO none)")
    t.add_argument("--no-smooth", action="store_true", help="skip the 5x5 Gaussian smoothing")
    t.add_argument("--optimizer", choices=["adagrad", "adam"], default="adagrad")
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--epochs", type=int, default=200)
    t.add_argument("--patience", type=int, default=8, help="early-stopping patience [epochs]")
    t.add_argument("--batch-size", type=int, default=8)
    t.add_argument("--min-len", type=int, default=5, help="shortest sub-sequence [pairs]")
    t.add_argument("--max-len", type=int, default=10, help="longest sub-sequence [pairs]")
    t.add_argument("--kappa", type=float, default=100.0, help="rotation weight of the loss")
    t.add_argument("--nll-weight", type=float, default=1.0, help="weight of the Gaussian NLL term")
    t.add_argument("--no-hflip", action="store_true", help="no left-right mirror augmentation")
    t.add_argument("--strides", type=int, nargs="+", default=[1], metavar="S",
                   help="frame strides drawn per batch (e.g. 1 1 2 3: half the batches of "
                        "consecutive frames, the rest at 2x and 3x the speed; default 1)")
    t.add_argument("--init", default=None, metavar="CKPT",
                   help="start from this checkpoint's weights (fine-tune; its model and "
                        "preprocessing configs are used)")
    t.add_argument("--no-standardize", action="store_true",
                   help="do not standardise the outputs by the training labels' mean and std")
    t.add_argument("--lr-schedule", choices=["constant", "cosine"], default="constant",
                   help="constant lr (the paper) or cosine annealing to 0 over --epochs")
    t.add_argument("--pairs-per-epoch", type=int, default=None)
    t.add_argument("--time-limit-min", type=float, default=None,
                   help="stop after this much training time and export the best epoch")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    t.add_argument("--device", default="auto", help="auto | cpu | cuda")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(fn=_cmd_train)

    e = vsub.add_parser("eval", help="compare VO methods on held-out sequences (KITTI t_rel/r_rel)")
    add_eval_arguments(e)
    e.set_defaults(fn=_cmd_eval)
