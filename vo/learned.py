"""Inference with the learned VO models: ``load_model(...)`` -> :class:`LearnedVO`.

``load_model("default" | "clstm" | "deepvo" | path)``; ``"default"`` and ``"clstm"`` name the
shipped C-LSTM checkpoint (``vo/checkpoints/clstm.pt``), ``"deepvo"`` the shipped DeepVO.

``LearnedVO.predict(images (N, H, W, 3) uint8)`` returns ``T_rel (N-1, 4, 4)`` (camera frame at
the earlier frame, OpenCV axes) and ``cov (N-1, 6, 6)`` over ``[t_x, t_y, t_z, r_x, r_y, r_z]``
[m^2, rad^2]: diagonal, the C-LSTM's predicted variances scaled per component by the validation
calibration ``cov_scale``, or DeepVO's validation residual variance (constant).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from isac_sim.geometry.lie import vector_to_matrix

from . import VOInputError
from .preprocess import PreprocessConfig, Preprocessor

PathLike = str | os.PathLike
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
#: Smallest variance reported [m^2 or rad^2] (keeps every covariance positive definite).
VAR_FLOOR = 1e-10
SHIPPED = {"default": "clstm.pt", "clstm": "clstm.pt", "deepvo": "deepvo.pt"}


def resolve_checkpoint(path_or_name: PathLike) -> Path:
    """Return the checkpoint file of a shipped model name or a path."""
    s = str(path_or_name)
    if s in SHIPPED:
        p = CHECKPOINT_DIR / SHIPPED[s]
        if not p.exists():
            raise VOInputError(f"checkpoint {s!r}", f"the shipped model {p} is missing",
                               "reinstall isac-sim or train one with `isac-sim vo train`")
        return p
    p = Path(path_or_name)
    if not p.is_file():
        raise VOInputError("checkpoint", f"{p} is no file and not one of {sorted(SHIPPED)}",
                           "pass a .pt file from `isac-sim vo train` or a shipped model name")
    return p


class LearnedVO:
    """A loaded C-LSTM or DeepVO with its preprocessing. Attributes: ``config`` (ModelConfig),
    ``kind`` ("clstm" | "deepvo"), ``image_size`` (H, W), ``preprocess`` (PreprocessConfig),
    ``mean_rgb (3,)``, ``meta`` (the checkpoint's other entries: git hash, history ...),
    ``path``. ``window``: sub-sequence length [pairs] of inference (default: the training
    ``max_len``); the LSTM starts from a zero state each window, as in training."""

    def __init__(self, ck: dict, *, path: Path | None = None, device: str = "auto"):
        import torch  # noqa: PLC0415

        from .models import ModelConfig, build_model  # noqa: PLC0415 -- deferred: torch

        self.path = path
        self.config = ModelConfig.from_dict(ck["model_config"])
        self.kind = self.config.kind
        self.image_size = tuple(self.config.image_size)
        self.preprocess = PreprocessConfig.from_dict(ck["preprocess"])
        self.mean_rgb = np.asarray(ck["mean_rgb"], dtype=np.float32)
        self._pre = Preprocessor(self.preprocess, self.mean_rgb)
        dev = "cuda" if device == "auto" and torch.cuda.is_available() else device
        self.device = torch.device("cpu" if dev == "auto" else dev)
        self.model = build_model(self.config).to(self.device)
        self.model.load_state_dict(ck["state_dict"])
        self.model.eval()
        self.window = int(ck.get("train_config", {}).get("max_len", 10))
        self.residual_var = np.asarray(ck.get("residual_var", [1.0] * 6), dtype=np.float64)
        self.cov_scale = np.asarray(ck.get("cov_scale", [1.0] * 6), dtype=np.float64)
        self.meta = {k: v for k, v in ck.items() if k not in ("state_dict", "optimizer")}

    def __repr__(self) -> str:
        return (f"LearnedVO({self.kind}, {self.image_size[0]}x{self.image_size[1]}, "
                f"{self.path})")

    def predict_vectors(self, images: np.ndarray, *, batch: int = 32, progress: bool = False
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Return the relative-pose 6-vectors ``(N-1, 6)`` and their variances ``(N-1, 6)`` of
        frames ``images (N, H, W, 3)`` uint8 RGB."""
        import torch  # noqa: PLC0415
        from tqdm import tqdm  # noqa: PLC0415

        images = np.asarray(images)
        if images.ndim != 4 or images.shape[-1] != 3 or len(images) < 2:
            raise VOInputError("images", f"shape {images.shape} is not (N >= 2, H, W, 3)",
                               "pass at least two RGB frames as an (N, H, W, 3) uint8 array")
        n = len(images)
        feats = []
        m = self.model
        with torch.no_grad():
            # frames k .. k+batch give pairs k .. k+batch-1; consecutive chunks overlap by one
            starts = range(0, n - 1, batch)
            for s in tqdm(starts, desc=f"{self.kind} encoder", disable=not progress, unit="chunk"):
                x = self._pre(images[s:min(n, s + batch + 1)])
                x = torch.from_numpy(np.ascontiguousarray(x)).to(self.device)
                feats.append(m.encode_pairs(x[None])[0])
            f = torch.cat(feats)  # (N-1, D)
            w = max(1, self.window)
            n_win = -(-len(f) // w)
            pad = n_win * w - len(f)
            fp = torch.cat([f, f[-1:].expand(pad, -1)]) if pad else f
            # all windows in one batch: each starts from a zero state
            pose, log_var, _ = m.run_sequence(fp.reshape(n_win, w, -1))
            pose = pose.reshape(-1, 6)[:len(f)].double().cpu().numpy()
            if log_var is not None:
                var = np.exp(log_var.reshape(-1, 6)[:len(f)].double().cpu().numpy()) * self.cov_scale
            else:
                var = np.broadcast_to(self.residual_var, pose.shape).copy()
        # a component that never moved in validation has zero residual: keep cov invertible
        return pose, np.maximum(var, VAR_FLOOR)

    def predict(self, images: np.ndarray, *, batch: int = 32, progress: bool = False
                ) -> tuple[np.ndarray, np.ndarray]:
        """Return ``T_rel (N-1, 4, 4)`` and ``cov (N-1, 6, 6)`` of frames ``(N, H, W, 3)`` uint8."""
        v, var = self.predict_vectors(images, batch=batch, progress=progress)
        cov = np.zeros((len(v), 6, 6))
        idx = np.arange(6)
        cov[:, idx, idx] = var
        return vector_to_matrix(v), cov


def load_model(path_or_name: PathLike = "default", *, kind: str | None = None,
               image_size: tuple[int, int] | None = None, device: str = "auto") -> LearnedVO:
    """Return the :class:`LearnedVO` of a checkpoint path or shipped name.

    ``kind`` / ``image_size``: what the caller expects; a checkpoint of another model type or
    input size raises :class:`~vo.VOInputError` (e.g. asking for ``method="deepvo"`` with a
    C-LSTM checkpoint).
    """
    from .train import read_checkpoint  # noqa: PLC0415 -- deferred: torch

    p = resolve_checkpoint(path_or_name)
    ck = read_checkpoint(p)
    if kind is not None and ck["kind"] != kind:
        raise VOInputError(str(p), f"holds a {ck['kind']} model, not a {kind}",
                           f"pass a {kind} checkpoint (e.g. checkpoint '{kind}') or method "
                           f"'{ck['kind']}'")
    if image_size is not None and tuple(ck["image_size"]) != tuple(int(v) for v in image_size):
        h, w = ck["image_size"]
        raise VOInputError(str(p), f"was trained on {h}x{w} inputs, not "
                           f"{image_size[0]}x{image_size[1]}",
                           f"use image size {h}x{w} or a checkpoint trained at that size")
    return LearnedVO(ck, path=p, device=device)
