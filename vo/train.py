"""Training of the learned VO models: the paper's recipe, resumable, seedable, CPU or CUDA.

Loss per step (Section 3.4 of the paper, DeepVO's form, plus an uncertainty term)::

    L = mean ||t_hat - t||^2 + kappa * mean ||r_hat - r||^2                    (pose, kappa = 100)
      + w_nll * mean 0.5 * ( e_i^2 * exp(-s_i) + s_i )                         (Gaussian NLL)

with ``e = y_hat - y`` the error of each of the 6 components and ``s`` the predicted log
variance (C-LSTM only). The NLL uses the *detached* error by default (``nll_detach``), so it
trains the variance head without pulling the pose away from the least-squares fit (the pose
term alone decides the pose; the uncertainty only learns how large its error is).

Optimiser: Adagrad, lr 1e-3 (the paper) or Adam. Sub-sequences of varying length
(``min_len..max_len`` pairs), left-right mirroring as augmentation (labels mirrored exactly).
Early stopping on the validation pose loss (``patience`` epochs). After training, the validation
split calibrates the covariance: DeepVO (no variance head) gets the per-component residual
variance, the C-LSTM a per-component scale ``mean(e^2 / sigma^2)`` of its predicted variances.

Checkpoints (``workdir/last.pt`` every epoch and every ``checkpoint_every_min`` minutes,
``workdir/best.pt`` at each new best) hold the model config, kind, image size, mean RGB,
preprocessing config, training config, git hash, optimiser and RNG states and the position in
the epoch; ``resume=True`` continues from ``last.pt`` exactly where it stopped. The exported
model (``out``) is the best checkpoint without the optimiser state.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Callable, Literal

import numpy as np
import torch
from tqdm import tqdm

from . import VOInputError
from .data import SequenceSet, hflip_labels
from .models import ModelConfig, build_model, count_parameters
from .preprocess import PreprocessConfig, Preprocessor

CHECKPOINT_FORMAT = "isac-sim-vo/1"
PathLike = str | os.PathLike


@dataclass(frozen=True)
class TrainConfig:
    """Training settings. ``optimizer`` "adagrad" (paper) | "adam"; ``lr``; ``weight_decay``;
    ``epochs`` at most (paper 200); ``patience`` epochs without a better validation loss before
    stopping; ``batch_size`` sub-sequences a batch of ``min_len..max_len`` pairs; ``kappa``
    rotation weight; ``nll_weight`` / ``nll_detach`` the uncertainty term; ``hflip`` mirror
    augmentation; ``strides`` frame strides drawn per batch
    (:meth:`SequenceSet.epoch_batches`; ``(1,)``: consecutive frames only, the paper);
    ``standardize`` the outputs by the training labels' mean and std
    (:meth:`~vo.models.VOModel.set_target_stats`); ``lr_schedule`` "constant" (the paper) or
    "cosine" (lr annealed per step to 0 over ``epochs``); ``grad_clip`` max gradient norm
    (0 = off); ``pairs_per_epoch`` (None = the training set's pairs); ``time_limit_min`` stop
    (and export) after this much training time; ``checkpoint_every_min``; ``seed``; ``threads``
    torch CPU threads; ``device`` "auto" | "cpu" | "cuda"."""

    optimizer: Literal["adagrad", "adam"] = "adagrad"
    lr: float = 1e-3
    weight_decay: float = 0.0
    epochs: int = 200
    patience: int = 8
    batch_size: int = 8
    min_len: int = 5
    max_len: int = 10
    kappa: float = 100.0
    nll_weight: float = 1.0
    nll_detach: bool = True
    hflip: bool = True
    strides: tuple[int, ...] = (1,)
    standardize: bool = True
    lr_schedule: Literal["constant", "cosine"] = "constant"
    grad_clip: float = 5.0
    pairs_per_epoch: int | None = None
    time_limit_min: float | None = None
    checkpoint_every_min: float = 5.0
    seed: int = 0
    threads: int = 2
    device: str = "auto"

    def __post_init__(self):
        object.__setattr__(self, "strides", tuple(int(v) for v in self.strides))
        if not self.strides or min(self.strides) < 1:
            raise VOInputError("train.strides", f"{list(self.strides)} are not frame strides",
                               "give positive integers, e.g. 1 1 2 3")
        if self.optimizer not in ("adagrad", "adam"):
            raise VOInputError("train.optimizer", f"unknown optimizer {self.optimizer!r}",
                               "use adagrad or adam")
        if not 1 <= self.min_len <= self.max_len:
            raise VOInputError("train.min_len", f"{self.min_len}..{self.max_len} is not a range",
                               "give 1 <= min_len <= max_len")
        if self.lr_schedule not in ("constant", "cosine"):
            raise VOInputError("train.lr_schedule", f"unknown schedule {self.lr_schedule!r}",
                               "use constant or cosine")
        if self.batch_size < 1 or self.lr <= 0:
            raise VOInputError("train", "batch_size and lr must be positive", "fix the values")


# -------------------------------------------------------------------------------------- loss
def pose_loss(pose: torch.Tensor, target: torch.Tensor, kappa: float) -> torch.Tensor:
    """Return ``mean ||t_hat - t||^2 + kappa mean ||r_hat - r||^2`` over ``(..., 6)`` tensors
    (squared norms summed over the 3 components, averaged over steps)."""
    d2 = (pose - target) ** 2
    return d2[..., :3].sum(-1).mean() + kappa * d2[..., 3:].sum(-1).mean()


def gaussian_nll(pose: torch.Tensor, log_var: torch.Tensor, target: torch.Tensor, *,
                 detach: bool = True) -> torch.Tensor:
    """Return the mean Gaussian negative log-likelihood ``0.5 (e^2 exp(-s) + s)`` (constant
    dropped) over all steps and components; ``detach``: no gradient to the pose through it."""
    e = (pose.detach() if detach else pose) - target
    return 0.5 * (e ** 2 * torch.exp(-log_var) + log_var).mean()


def label_stats(labels: list[np.ndarray], *, hflip: bool) -> tuple[np.ndarray, np.ndarray]:
    """Return the per-component mean and std (6,) of the training labels; with ``hflip`` over
    the labels and their mirror images (the distribution training sees: the mirrored components
    then have mean 0). Stds are floored at 1e-4 (a component that never varies)."""
    lab = np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1, 6) for v in labels])
    if hflip:
        lab = np.concatenate([lab, hflip_labels(lab)])
    return lab.mean(0), np.maximum(lab.std(0), 1e-4)


# ------------------------------------------------------------------------------- checkpoints
def git_hash() -> str | None:
    """Return the git commit of the source tree this module lives in (with "+dirty"), or None."""
    here = Path(__file__).resolve().parent
    try:
        h = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                           text=True, timeout=10)
        if h.returncode != 0:
            return None
        d = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                           capture_output=True, text=True, timeout=10)
        return h.stdout.strip() + ("+dirty" if d.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _to_builtin(x):
    """Make a checkpoint value loadable with ``torch.load(weights_only=True)``."""
    if isinstance(x, dict):
        return {k: _to_builtin(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_builtin(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def save_checkpoint(path: PathLike, payload: dict) -> None:
    """Write ``payload`` atomically (temp file + rename), so an interruption never leaves a
    half-written checkpoint."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, p)


def read_checkpoint(path: PathLike) -> dict:
    """Return a VO checkpoint's contents, or raise :class:`VOInputError` if it is not one."""
    p = Path(path)
    if not p.is_file():
        raise VOInputError(str(p), "no such checkpoint file", "train one with `isac-sim vo train`")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types for a bad file
        raise VOInputError(str(p), f"is not a readable torch checkpoint ({type(e).__name__})",
                           "pass a .pt file written by `isac-sim vo train`") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise VOInputError(str(p), "is not an isac-sim VO checkpoint",
                           "pass a .pt file written by `isac-sim vo train`")
    return ck


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise VOInputError("train.device", "CUDA was asked for but is not available",
                           "use --device cpu or auto")
    return torch.device(name)


def _optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    if cfg.optimizer == "adagrad":
        return torch.optim.Adagrad(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)


# -------------------------------------------------------------------------------- validation
@torch.no_grad()
def evaluate(model, data: SequenceSet, cfg: TrainConfig, device: torch.device) -> dict:
    """Return validation figures of ``model`` on ``data``: ``pose_loss``, ``nll`` (C-LSTM),
    ``rmse`` (6,) per component, ``residual_var`` (6,) and ``z2`` (6,) ``mean(e^2/sigma^2)``.

    Windows of ``max_len`` pairs tile each sequence, each starting from a zero LSTM state, as
    :class:`~vo.learned.LearnedVO` predicts.
    """
    model.eval()
    se = np.zeros(6)
    z2 = np.zeros(6)
    nll_sum = 0.0
    n = 0
    loss_sum = 0.0
    for i, s, L in data.tiled_windows(cfg.max_len):
        x, y = data.batch([(i, s)], L)
        x = torch.from_numpy(x).to(device)
        y = torch.from_numpy(y).to(device)
        pose, log_var, _ = model(x)
        e2 = ((pose - y) ** 2).reshape(-1, 6).double().cpu().numpy()
        se += e2.sum(0)
        loss_sum += float(pose_loss(pose, y, cfg.kappa)) * L
        if log_var is not None:
            z2 += (e2 / np.exp(log_var.reshape(-1, 6).double().cpu().numpy())).sum(0)
            nll_sum += float(gaussian_nll(pose, log_var, y)) * L * 6
        n += L
    out = {"pose_loss": loss_sum / n, "rmse": np.sqrt(se / n).tolist(),
           "residual_var": (se / n).tolist()}
    if model.config.uncertainty:
        out["nll"] = nll_sum / (n * 6)
        out["z2"] = (z2 / n).tolist()
    return out


# ---------------------------------------------------------------------------------- training
def _payload(model, opt, *, model_cfg: ModelConfig, prep_cfg: PreprocessConfig,
             train_cfg: TrainConfig, mean_rgb, state: dict, with_optimizer: bool = True) -> dict:
    p = {
        "format": CHECKPOINT_FORMAT,
        "kind": model_cfg.kind,
        "image_size": list(model_cfg.image_size),
        "model_config": _to_builtin(model_cfg.to_dict()),
        "preprocess": _to_builtin(prep_cfg.to_dict()),
        "train_config": _to_builtin(asdict(train_cfg)),
        "mean_rgb": _to_builtin(np.asarray(mean_rgb, dtype=np.float64)),
        "git_hash": git_hash(),
        "torch_version": str(torch.__version__),
        "num_parameters": count_parameters(model),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        **_to_builtin(state),
    }
    if with_optimizer:
        p["optimizer"] = opt.state_dict()
    return p


def _rng_state(rng: np.random.Generator) -> dict:
    return _to_builtin(rng.bit_generator.state)


def _set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state


@dataclass
class TrainState:
    """Progress of a training run; every checkpoint stores these entries at its top level.

    ``epoch`` epochs finished; ``step_in_epoch`` batches of the current epoch done;
    ``epoch_rng`` the numpy RNG state at the start of the current epoch (None between epochs:
    a resumed epoch replays its plan from it); ``best_val`` / ``best_epoch`` the best
    validation pose loss and its epoch (1-based; -1 none yet); ``bad_epochs`` epochs since;
    ``history`` one record per epoch; ``train_time_s`` [s] of training over all sessions;
    ``train_sequences`` / ``val_sequences`` names; ``init_from`` the fine-tuning source.
    """

    epoch: int = 0
    step_in_epoch: int = 0
    epoch_rng: dict | None = None
    best_val: float = math.inf
    best_epoch: int = -1
    bad_epochs: int = 0
    history: list = field(default_factory=list)
    train_time_s: float = 0.0
    train_sequences: list = field(default_factory=list)
    val_sequences: list = field(default_factory=list)
    init_from: dict | None = None

    def to_dict(self) -> dict:
        """Return the entries (shallow, in field order) as a checkpoint holds them."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def update_from(self, ck: dict) -> None:
        """Take the entries a checkpoint ``ck`` has (a resumed run)."""
        for f in fields(self):
            if f.name in ck:
                setattr(self, f.name, ck[f.name])


@dataclass
class _Run:
    """What one training session works with: configs, data, model, optimiser, RNG, paths."""

    model_cfg: ModelConfig
    prep_cfg: PreprocessConfig
    train_cfg: TrainConfig
    pre: Preprocessor
    tr: SequenceSet
    va: SequenceSet
    model: torch.nn.Module
    opt: torch.optim.Optimizer
    rng: np.random.Generator
    device: torch.device
    workdir: Path
    progress: bool
    log: Callable[[str], None]

    @property
    def last_path(self) -> Path:
        return self.workdir / "last.pt"

    @property
    def best_path(self) -> Path:
        return self.workdir / "best.pt"

    def payload(self, state: TrainState, with_optimizer: bool = True) -> dict:
        st = dict(state.to_dict(), rng=_rng_state(self.rng),
                  torch_rng=torch.get_rng_state().tolist())
        return _payload(self.model, self.opt, model_cfg=self.model_cfg, prep_cfg=self.prep_cfg,
                        train_cfg=self.train_cfg, mean_rgb=self.pre.mean_rgb, state=st,
                        with_optimizer=with_optimizer)


@dataclass
class _EpochOutcome:
    """How a pass over an epoch's batches ended: the smoothed training pose loss, pairs
    trained, duration [s]; ``time_limit``: the time limit was hit; ``finished``: every batch of
    the epoch is done (False only when the time limit struck mid-epoch)."""

    loss_avg: float | None
    pairs_done: int
    dt_s: float
    time_limit: bool
    finished: bool


def _resolve_configs(model_cfg, prep_cfg, train_cfg, workdir: Path, resume: bool, init):
    """Return ``(model_cfg, prep_cfg, train_cfg, ck, ck_init)``: the configs of the run after
    ``resume`` (from ``last.pt``) or ``init`` (the checkpoint's model and preprocessing), and
    the checkpoints read; raises :class:`VOInputError` for a mismatch."""
    last_path = workdir / "last.pt"
    ck = None
    if resume:
        if not last_path.exists():
            raise VOInputError(str(last_path), "no checkpoint to resume from",
                               "run without --resume first (same --workdir)")
        ck = read_checkpoint(last_path)
        if ck["kind"] != model_cfg.kind or tuple(ck["image_size"]) != tuple(model_cfg.image_size):
            raise VOInputError(str(last_path), f"holds a {ck['kind']} model at "
                               f"{ck['image_size'][0]}x{ck['image_size'][1]}, not the "
                               f"{model_cfg.kind} at {model_cfg.image_size[0]}x"
                               f"{model_cfg.image_size[1]} asked for",
                               "resume with the same --kind and --image-size, or a new --workdir")
        model_cfg = ModelConfig.from_dict(ck["model_config"])
        prep_cfg = PreprocessConfig.from_dict(ck["preprocess"])
        # the schedule and seed come from the checkpoint; limits given now apply to this run
        saved = TrainConfig(**ck["train_config"])
        train_cfg = replace(saved, epochs=train_cfg.epochs, time_limit_min=train_cfg.time_limit_min,
                            threads=train_cfg.threads, device=train_cfg.device)
    elif last_path.exists():
        raise VOInputError(str(last_path), "a training run already lives in this work folder",
                           "pass --resume to continue it, or choose another --workdir")
    ck_init = None
    if init is not None and ck is None:
        ck_init = read_checkpoint(init)
        if ck_init["kind"] != model_cfg.kind:
            raise VOInputError(str(init),
                               f"holds a {ck_init['kind']} model, not a {model_cfg.kind}",
                               f"start from a {model_cfg.kind} checkpoint or pass --kind "
                               f"{ck_init['kind']}")
        model_cfg = ModelConfig.from_dict(ck_init["model_config"])
        prep_cfg = PreprocessConfig.from_dict(ck_init["preprocess"])
    if tuple(prep_cfg.image_size) != tuple(model_cfg.image_size):
        raise VOInputError("image_size", f"preprocessing gives {prep_cfg.image_size}, the model "
                           f"takes {model_cfg.image_size}", "use one image size for both")
    return model_cfg, prep_cfg, train_cfg, ck, ck_init


def _set_up(train_folders, val_folders, model_cfg, prep_cfg, train_cfg, workdir, init, ck,
            ck_init, progress, log) -> tuple[_Run, TrainState]:
    """Seed torch and numpy, load and preprocess the data, build the model and optimiser and
    restore a resumed run's state; return the run and its state."""
    torch.set_num_threads(max(1, train_cfg.threads))
    device = _device(train_cfg.device)
    torch.manual_seed(train_cfg.seed)
    rng = np.random.default_rng(train_cfg.seed)

    pre = Preprocessor(prep_cfg)
    log(f"loading {len(train_folders)} training and {len(val_folders)} validation sequences")
    tr = SequenceSet.from_folders(train_folders, pre, progress=progress)
    if ck is not None or ck_init is not None:
        pre.mean_rgb = np.asarray((ck or ck_init)["mean_rgb"], dtype=np.float32)
    else:
        pre.fit_mean(tr.frames)
    va = SequenceSet.from_folders(val_folders, pre, progress=progress)
    log(f"training pairs {tr.num_pairs}, validation pairs {va.num_pairs}, "
        f"mean RGB {np.round(pre.mean_rgb, 4).tolist()}")

    model = build_model(model_cfg).to(device)
    if ck_init is not None:
        model.load_state_dict(ck_init["state_dict"])
        log(f"initialised from {init} (epoch {ck_init.get('best_epoch', '?')} of its run)")
    elif ck is None and train_cfg.standardize:
        mean, std = label_stats([tr.strided_labels(i, st) for st in train_cfg.strides
                                 for i in range(len(tr.labels))], hflip=train_cfg.hflip)
        model.set_target_stats(mean, std)
        log(f"output standardisation: mean {np.round(mean, 4).tolist()}, "
            f"std {np.round(std, 4).tolist()}")
    opt = _optimizer(model, train_cfg)
    state = TrainState(train_sequences=tr.names, val_sequences=va.names,
                       init_from=None if ck_init is None else {
                           "path": str(init), "git_hash": ck_init.get("git_hash"),
                           "train_time_s": ck_init.get("train_time_s"),
                           "train_config": ck_init.get("train_config")})
    run = _Run(model_cfg, prep_cfg, train_cfg, pre, tr, va, model, opt, rng, device,
               Path(workdir), progress, log)
    if ck is not None:
        model.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        state.update_from(ck)
        _set_rng_state(rng, ck["rng"])
        torch.set_rng_state(torch.tensor(ck["torch_rng"], dtype=torch.uint8))
        log(f"resumed from {run.last_path}: epoch {state.epoch}, step {state.step_in_epoch}")
    log(f"{model_cfg.kind}: {count_parameters(model):,} parameters, input "
        f"{model_cfg.image_size[0]}x{model_cfg.image_size[1]}, device {device}")
    return run, state


def _train_step(run: _Run, state: TrainState, items, L: int, flip, j: int, n_batches: int
                ) -> torch.Tensor:
    """One optimiser step on the batch ``items`` of ``L`` pairs; return its pose loss."""
    cfg = run.train_cfg
    x, y = run.tr.batch(items, L, flip=flip)
    x = torch.from_numpy(x).to(run.device)
    y = torch.from_numpy(y).to(run.device)
    pose, log_var, _ = run.model(x)
    loss_p = pose_loss(pose, y, cfg.kappa)
    loss = loss_p
    if log_var is not None and cfg.nll_weight > 0:
        loss = loss + cfg.nll_weight * gaussian_nll(pose, log_var, y, detach=cfg.nll_detach)
    if cfg.lr_schedule == "cosine":
        frac = min(1.0, (state.epoch + j / n_batches) / cfg.epochs)
        for g in run.opt.param_groups:
            g["lr"] = cfg.lr * 0.5 * (1.0 + math.cos(math.pi * frac))
    run.opt.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), cfg.grad_clip)
    run.opt.step()
    return loss_p


def _run_epoch(run: _Run, state: TrainState, t_run0: float, time0: float) -> _EpochOutcome:
    """Train over the current epoch's batches (from ``state.step_in_epoch`` on).

    The epoch's batches come from the RNG state at its start, so a resumed epoch replays the
    same plan and skips the steps already done. ``last.pt`` is written every
    ``checkpoint_every_min``; on Ctrl-C it is written and ``KeyboardInterrupt`` re-raised.
    """
    cfg = run.train_cfg
    if state.epoch_rng is None:
        state.epoch_rng = _rng_state(run.rng)
    _set_rng_state(run.rng, state.epoch_rng)
    plan = run.tr.epoch_batches(run.rng, batch_size=cfg.batch_size, min_len=cfg.min_len,
                                max_len=cfg.max_len, num_pairs=cfg.pairs_per_epoch,
                                strides=cfg.strides)
    flips = [run.rng.random(len(items)) < (0.5 if cfg.hflip else 0.0) for items, _ in plan]
    run.model.train()
    t_ep = time.monotonic()
    t_ck = time.monotonic()
    pairs_done = 0
    loss_avg = None
    time_limit = False
    bar = tqdm(range(state.step_in_epoch, len(plan)), desc=f"epoch {state.epoch + 1}",
               disable=not run.progress, unit="batch", initial=state.step_in_epoch,
               total=len(plan))
    interrupted = False
    try:
        for j in bar:
            items, L = plan[j]
            loss_p = _train_step(run, state, items, L, flips[j], j, len(plan))
            state.step_in_epoch = j + 1
            pairs_done += len(items) * L
            lp = float(loss_p.detach())
            loss_avg = lp if loss_avg is None else 0.95 * loss_avg + 0.05 * lp
            bar.set_postfix(pose_loss=f"{loss_avg:.4f}")
            now = time.monotonic()
            if now - t_ck > 60 * cfg.checkpoint_every_min:
                state.train_time_s = time0 + now - t_run0
                save_checkpoint(run.last_path, run.payload(state))
                t_ck = now
            if (cfg.time_limit_min is not None
                    and time0 + now - t_run0 > 60 * cfg.time_limit_min):
                time_limit = True
                break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    state.train_time_s = time0 + time.monotonic() - t_run0
    if interrupted:
        save_checkpoint(run.last_path, run.payload(state))
        run.log(f"interrupted: saved {run.last_path} (epoch {state.epoch}, step "
                f"{state.step_in_epoch}); continue with --resume")
        raise KeyboardInterrupt
    finished = not (time_limit and state.step_in_epoch < len(plan))
    if not finished:
        save_checkpoint(run.last_path, run.payload(state))
        run.log(f"time limit reached in epoch {state.epoch + 1}")
    return _EpochOutcome(loss_avg, pairs_done, time.monotonic() - t_ep, time_limit, finished)


def _end_epoch(run: _Run, state: TrainState, ep: _EpochOutcome) -> bool:
    """Validate, record the epoch, checkpoint (``best.pt`` if it improved, ``last.pt``) and
    write ``history.json``; return True when early stopping says to stop."""
    val = evaluate(run.model, run.va, run.train_cfg, run.device)
    rec = {"epoch": state.epoch + 1, "train_pose_loss": ep.loss_avg,
           "train_pairs_per_s": ep.pairs_done / max(ep.dt_s, 1e-9), "val": val,
           "time_s": state.train_time_s}
    state.history.append(rec)
    state.epoch += 1
    state.step_in_epoch = 0
    state.epoch_rng = None
    improved = val["pose_loss"] < state.best_val
    if improved:
        state.best_val = val["pose_loss"]
        state.best_epoch = state.epoch
        state.bad_epochs = 0
    else:
        state.bad_epochs += 1
    run.log(f"epoch {state.epoch}: train {ep.loss_avg:.4f}, val {val['pose_loss']:.4f} "
            f"(rmse t {np.round(val['rmse'][:3], 4).tolist()} m, r "
            f"{np.round(np.degrees(val['rmse'][3:]), 3).tolist()} deg)"
            f"{' *' if improved else ''}, {rec['train_pairs_per_s']:.0f} pairs/s")
    if improved:
        save_checkpoint(run.best_path, run.payload(state))
    save_checkpoint(run.last_path, run.payload(state))
    (run.workdir / "history.json").write_text(json.dumps(state.history, indent=1))
    return state.bad_epochs >= run.train_cfg.patience


def train(train_folders: list[PathLike], val_folders: list[PathLike], *,
          model_cfg: ModelConfig, prep_cfg: PreprocessConfig, train_cfg: TrainConfig,
          workdir: PathLike, out: PathLike | None = None, resume: bool = False,
          init: PathLike | None = None, progress: bool = True,
          log: Callable[[str], None] = print) -> dict:
    """Train a model and return a summary dict (best epoch, validation figures, pairs/s).

    ``train_folders`` / ``val_folders``: KITTI sequence folders with poses. ``workdir`` holds
    ``last.pt`` / ``best.pt`` and ``history.json``; ``out`` receives the exported best model.
    ``resume``: continue from ``workdir/last.pt`` (its configs are used; a different model kind
    or image size than the checkpoint's raises :class:`VOInputError`). ``init``: start a new
    run from the weights of this checkpoint (fine-tuning with a fresh optimiser and schedule;
    the checkpoint's model and preprocessing configs, mean RGB and output standardisation are
    kept, since its weights expect them); with ``resume`` it is ignored (the run continues
    from its own ``last.pt``, which already started from those weights).
    """
    workdir = Path(workdir)
    model_cfg, prep_cfg, train_cfg, ck, ck_init = _resolve_configs(
        model_cfg, prep_cfg, train_cfg, workdir, resume, init)
    if not train_folders:
        raise VOInputError("train data", "no training sequences", "pass --data DIR")
    if not val_folders:
        raise VOInputError("validation data", "no validation sequences",
                           "pass --val DIR (sequences of other world seeds)")
    run, state = _set_up(train_folders, val_folders, model_cfg, prep_cfg, train_cfg, workdir,
                         init, ck, ck_init, progress, log)

    t_run0 = time.monotonic()
    time0 = state.train_time_s
    stop_reason = "epochs"
    while state.epoch < train_cfg.epochs:
        ep = _run_epoch(run, state, t_run0, time0)
        if not ep.finished:
            stop_reason = "time limit"
            break
        if _end_epoch(run, state, ep):
            stop_reason = "early stopping"
            break
        if ep.time_limit:
            stop_reason = "time limit"
            break
    log(f"stopped ({stop_reason}) after {state.epoch} epochs, best epoch {state.best_epoch} "
        f"(val pose loss {state.best_val:.4f})")
    summary = {"stop_reason": stop_reason, "epochs": state.epoch,
               "best_epoch": state.best_epoch, "best_val_pose_loss": state.best_val,
               "train_time_s": state.train_time_s, "num_parameters": count_parameters(run.model)}
    if out is not None:
        if not run.best_path.exists():
            raise VOInputError(str(run.best_path), "no finished epoch to export",
                               "train at least one whole epoch (raise --time-limit-min)")
        summary.update(export(run.best_path, out, run.va, train_cfg, run.device))
        log(f"exported {out}")
    return summary


def export(best_path: PathLike, out: PathLike, val: SequenceSet, train_cfg: TrainConfig,
           device: torch.device) -> dict:
    """Write the best checkpoint to ``out`` without optimiser state, with the covariance
    calibration from the validation split; return the calibration figures."""
    ck = read_checkpoint(best_path)
    cfg = ModelConfig.from_dict(ck["model_config"])
    model = build_model(cfg).to(device)
    model.load_state_dict(ck["state_dict"])
    v = evaluate(model, val, train_cfg, device)
    ck.pop("optimizer", None)
    for k in ("rng", "torch_rng", "epoch_rng"):
        ck.pop(k, None)
    ck["val"] = _to_builtin(v)
    ck["residual_var"] = v["residual_var"]
    ck["cov_scale"] = v.get("z2", [1.0] * 6)
    save_checkpoint(out, ck)
    return {"val": v, "size_bytes": Path(out).stat().st_size}
