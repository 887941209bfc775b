"""The learned VO models (torch): the paper's C-LSTM and the DeepVO baseline.

Both take a sequence of ``T + 1`` preprocessed frames, stack consecutive frames along channels
(``(B, T, 6, H, W)``), encode each pair with a FlowNetS-style conv encoder, run a stacked LSTM over
the ``T`` pair features and regress per step the relative pose 6-vector
``[t_x, t_y, t_z, r_x, r_y, r_z]`` [m, rad] (rotation vector, camera frame at the earlier frame).

- :class:`CLSTM` (Sections 3.2-3.4 of the source paper): encoder + **G-CA** global channel
  attention blocks + stacked LSTM (layer sizes configurable; the paper's 225/200/225/200) +
  fully connected layers (160, 90) with batch norm and dropout + a head that gives the pose *and*
  a log-variance per component (so each step has a covariance).
- :class:`DeepVO` (Wang et al., ICRA 2017): FlowNetS encoder + 2-layer LSTM (1000 units in the
  paper) + linear pose head; no attention, no uncertainty head.

Channel widths scale with ``width`` (1.0 = FlowNetS: 64 ... 1024 channels). Defaults are compact
(quarter width, 64 x 192 input) so that they train on a 2-core CPU; :func:`paper_config` gives the
full sizes. Pre-trained FlowNet weights cannot be downloaded here: everything trains from scratch.
See docs/vo_models.md for the choices where the paper is ambiguous.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from . import VOInputError
from .preprocess import check_image_size

Kind = Literal["clstm", "deepvo"]

#: FlowNetS encoder (name, kernel, stride, out channels at width 1).
FLOWNETS_LAYERS: tuple[tuple[str, int, int, int], ...] = (
    ("conv1", 7, 2, 64), ("conv2", 5, 2, 128), ("conv3", 5, 2, 256), ("conv3_1", 3, 1, 256),
    ("conv4", 3, 2, 512), ("conv4_1", 3, 1, 512), ("conv5", 3, 2, 512), ("conv5_1", 3, 1, 512),
    ("conv6", 3, 2, 1024),
)
LAYER_NAMES = tuple(n for n, *_ in FLOWNETS_LAYERS)


@dataclass(frozen=True)
class EncoderConfig:
    """FlowNetS-style encoder. ``width`` scales every layer's channels (1.0 = FlowNetS);
    ``batch_norm`` after each conv (as DeepVO's implementation); ``dropout`` on the flattened
    output; ``gca_after``: names of the layers followed by a G-CA block (empty: none);
    ``eca_kernel``: the G-CA's 1-D conv kernel size (odd; 0 = ECA-Net's adaptive size);
    ``gate_reduction``: the channel gate's MLP reduction ratio."""

    width: float = 0.25
    batch_norm: bool = True
    dropout: float = 0.2
    gca_after: tuple[str, ...] = ()
    eca_kernel: int = 0
    gate_reduction: int = 8

    def channels(self) -> list[int]:
        return [max(8, int(round(c * self.width))) for *_, c in FLOWNETS_LAYERS]


@dataclass(frozen=True)
class ModelConfig:
    """A learned VO model. ``kind`` "clstm" | "deepvo"; ``image_size`` (H, W) [px], multiples of
    64; ``lstm_hidden``: hidden units of each stacked LSTM layer; ``lstm_dropout`` between LSTM
    layers; ``fc``: fully connected layers after the LSTM (batch norm + ReLU + dropout each);
    ``fc_dropout``; ``uncertainty``: the head also gives a log-variance per pose component;
    ``var_head``: "detached" (a separate linear layer on the *detached* features, so the
    variance term never reshapes the pose features) or "shared" (one 12-output layer)."""

    kind: Kind = "clstm"
    image_size: tuple[int, int] = (64, 192)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    lstm_hidden: tuple[int, ...] = (256, 256)
    lstm_dropout: float = 0.2
    fc: tuple[int, ...] = ()
    fc_dropout: float = 0.2
    uncertainty: bool = True
    var_head: Literal["detached", "shared"] = "detached"

    def __post_init__(self):
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        object.__setattr__(self, "lstm_hidden", tuple(int(v) for v in self.lstm_hidden))
        object.__setattr__(self, "fc", tuple(int(v) for v in self.fc))
        if isinstance(self.encoder, dict):
            enc = dict(self.encoder)
            enc["gca_after"] = tuple(enc.get("gca_after", ()))
            object.__setattr__(self, "encoder", EncoderConfig(**enc))
        check_image_size(self.image_size, field="model.image_size")
        if self.kind not in ("clstm", "deepvo"):
            raise VOInputError("model.kind", f"unknown kind {self.kind!r}", "use clstm or deepvo")
        bad = [n for n in self.encoder.gca_after if n not in LAYER_NAMES]
        if bad:
            raise VOInputError("model.encoder.gca_after", f"unknown layers {bad}",
                               f"choose from {', '.join(LAYER_NAMES)}")
        if not self.lstm_hidden:
            raise VOInputError("model.lstm_hidden", "no LSTM layer", "give at least one size")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        d = dict(d)
        d.setdefault("var_head", "shared")  # checkpoints written before the option existed
        return cls(**d)


def default_config(kind: Kind, image_size: tuple[int, int] = (64, 192)) -> ModelConfig:
    """Return the compact (CPU-trainable) configuration of ``kind``."""
    if kind == "clstm":
        return ModelConfig(kind="clstm", image_size=image_size,
                           encoder=EncoderConfig(width=0.25, gca_after=("conv4_1", "conv6")),
                           lstm_hidden=(256, 256), fc=(160, 90), uncertainty=True)
    if kind == "deepvo":
        return ModelConfig(kind="deepvo", image_size=image_size,
                           encoder=EncoderConfig(width=0.25, gca_after=()),
                           lstm_hidden=(256, 256), fc=(), uncertainty=False)
    raise VOInputError("model.kind", f"unknown kind {kind!r}", "use clstm or deepvo")


def paper_config(kind: Kind, image_size: tuple[int, int] = (384, 1280)) -> ModelConfig:
    """Return the full-size configuration of ``kind`` as the papers describe it (needs a GPU):
    FlowNetS widths; C-LSTM with LSTM 225/200/225/200 and FC 160/90; DeepVO with 2 x 1000."""
    if kind == "clstm":
        return ModelConfig(kind="clstm", image_size=image_size,
                           encoder=EncoderConfig(width=1.0, gca_after=("conv4_1", "conv6")),
                           lstm_hidden=(225, 200, 225, 200), fc=(160, 90), uncertainty=True)
    return ModelConfig(kind="deepvo", image_size=image_size, encoder=EncoderConfig(width=1.0),
                       lstm_hidden=(1000, 1000), fc=(), uncertainty=False)


# --------------------------------------------------------------------------------------- G-CA
def eca_kernel_size(channels: int, gamma: float = 2.0, b: float = 1.0) -> int:
    """Return ECA-Net's adaptive 1-D kernel size ``|log2(C)/gamma + b/gamma|_odd``."""
    t = int(abs((np.log2(channels) + b) / gamma))
    return t if t % 2 else t + 1


class GCA(nn.Module):
    """Global channel attention (G-CA, Section 3.2 of the source paper) on ``F (B, b, h, w)``.

    1. ``y = GAP(F)`` ``(B, b)``; ``Q = sigmoid(conv1d_q(y))`` and ``K = sigmoid(conv1d_k(y))``,
       each ``1 x b`` (ECA-style 1-D convolutions across channels, kernel ``k``);
    2. ``A = softmax(K^T Q)`` ``(B, b, b)``, softmax over the last axis (rows sum to 1), with a
       learnable temperature ``tau`` (init 1: the paper's plain softmax);
    3. the values ``V = F`` flattened to ``b x hw`` are mixed: ``A V``, reshaped to ``b x h x w``
       and added to ``F`` with a learnable weight ``gamma`` (init 0, so the block starts as the
       identity; as in DANet's channel attention, which G-CA follows);
    4. a CBAM channel gate ``G = sigmoid(MLP(MaxPool(X)) + MLP(AvgPool(X)))`` ``(B, b)``, with one
       shared MLP, weights the channels of the result.

    ``forward`` returns the output ``(B, b, h, w)``; ``attention(F)`` returns ``A``.
    """

    def __init__(self, channels: int, *, eca_kernel: int = 0, gate_reduction: int = 8):
        super().__init__()
        k = eca_kernel or eca_kernel_size(channels)
        if k % 2 == 0:
            raise VOInputError("model.encoder.eca_kernel", f"{k} is even", "use an odd kernel size")
        self.q = nn.Conv1d(1, 1, k, padding=k // 2, bias=False)
        self.k = nn.Conv1d(1, 1, k, padding=k // 2, bias=False)
        self.log_tau = nn.Parameter(torch.zeros(()))
        self.gamma = nn.Parameter(torch.zeros(()))
        hidden = max(4, channels // gate_reduction)
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(inplace=True),
                                 nn.Linear(hidden, channels))

    def attention(self, f: torch.Tensor) -> torch.Tensor:
        """Return the channel-attention map ``A (B, b, b)`` of ``f (B, b, h, w)``; rows sum to 1."""
        y = f.mean(dim=(2, 3)).unsqueeze(1)  # (B, 1, b)
        q = torch.sigmoid(self.q(y))  # (B, 1, b)
        k = torch.sigmoid(self.k(y))
        logits = k.transpose(1, 2) @ q  # (B, b, 1) @ (B, 1, b) -> (B, b, b)
        return torch.softmax(logits / torch.exp(self.log_tau), dim=-1)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        bsz, c, h, w = f.shape
        a = self.attention(f)
        mixed = (a @ f.reshape(bsz, c, h * w)).reshape(bsz, c, h, w)
        x = f + self.gamma * mixed
        g = torch.sigmoid(self.mlp(x.amax(dim=(2, 3))) + self.mlp(x.mean(dim=(2, 3))))
        return x * g[:, :, None, None]


# ------------------------------------------------------------------------------------ encoder
class Encoder(nn.Module):
    """FlowNetS-style conv encoder on stacked frame pairs ``(N, 6, H, W)`` -> ``(N, D)`` features,
    with optional G-CA blocks after named layers. ``out_dim`` is D."""

    def __init__(self, cfg: EncoderConfig, image_size: tuple[int, int]):
        super().__init__()
        chans = cfg.channels()
        layers = []
        cin = 6
        for (name, k, s, _), cout in zip(FLOWNETS_LAYERS, chans):
            block = [nn.Conv2d(cin, cout, k, stride=s, padding=(k - 1) // 2, bias=not cfg.batch_norm)]
            if cfg.batch_norm:
                block.append(nn.BatchNorm2d(cout))
            block.append(nn.LeakyReLU(0.1, inplace=True))
            if name in cfg.gca_after:
                block.append(GCA(cout, eca_kernel=cfg.eca_kernel, gate_reduction=cfg.gate_reduction))
            layers.append((name, nn.Sequential(*block)))
            cin = cout
        self.layers = nn.ModuleDict(layers)
        self.dropout = nn.Dropout(cfg.dropout)
        h, w = image_size
        self.out_shape = (chans[-1], h // 64, w // 64)
        self.out_dim = int(np.prod(self.out_shape))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers.values():
            x = layer(x)
        return self.dropout(x.flatten(1))


# -------------------------------------------------------------------------------------- models
class VOModel(nn.Module):
    """Encoder + stacked LSTM + (FC layers) + head; the common body of C-LSTM and DeepVO.

    ``forward(frames (B, T+1, 3, H, W), state=None)`` returns ``(pose (B, T, 6), log_var (B, T, 6)
    or None, state)``; ``state`` (the LSTM states, a list per layer) carries a long sequence over
    chunks.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.config = cfg
        self.encoder = Encoder(cfg.encoder, cfg.image_size)
        lstms = []
        d = self.encoder.out_dim
        for hdim in cfg.lstm_hidden:
            lstms.append(nn.LSTM(d, hdim, batch_first=True))
            d = hdim
        self.lstms = nn.ModuleList(lstms)
        self.lstm_dropout = nn.Dropout(cfg.lstm_dropout)
        fcs = []
        for hdim in cfg.fc:
            fcs += [nn.Linear(d, hdim), nn.BatchNorm1d(hdim), nn.ReLU(inplace=True),
                    nn.Dropout(cfg.fc_dropout)]
            d = hdim
        self.fc = nn.Sequential(*fcs)
        shared = cfg.uncertainty and cfg.var_head == "shared"
        self.head = nn.Linear(d, 12 if shared else 6)
        self.var_head = nn.Linear(d, 6) if cfg.uncertainty and not shared else None
        # Output standardisation: pose = target_mean + target_std * head(h), log-variance
        # = var_head(h) + 2 log target_std. Identity (0, 1) until set_target_stats is called,
        # so checkpoints written before these buffers existed load unchanged.
        self.register_buffer("target_mean", torch.zeros(6))
        self.register_buffer("target_std", torch.ones(6))
        # Start the pose at 0 and the log-variance near a sane value (std ~ 0.05 m / 0.005 rad).
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        if cfg.uncertainty:
            lin, off = (self.head, 6) if shared else (self.var_head, 0)
            with torch.no_grad():
                lin.weight.zero_()
                lin.bias[off:off + 3] = float(np.log(0.05 ** 2))
                lin.bias[off + 3:off + 6] = float(np.log(0.005 ** 2))

    @property
    def kind(self) -> str:
        return self.config.kind

    @torch.no_grad()
    def set_target_stats(self, mean, std) -> None:
        """Standardise the outputs by the training labels' per-component ``mean`` and ``std``
        (6,): the untrained model then predicts the mean pose with a log-variance equal to the
        labels' variance (the mean predictor, calibrated), and each output moves on the scale of
        its label instead of having to learn a 0.7 m forward bias through lr-sized steps."""
        self.target_mean.copy_(torch.as_tensor(np.asarray(mean, dtype=np.float32)))
        self.target_std.copy_(torch.as_tensor(np.asarray(std, dtype=np.float32)))
        if self.config.uncertainty:
            lin, off = (self.head, 6) if self.var_head is None else (self.var_head, 0)
            lin.bias[off:off + 6] = 0.0

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Checkpoints written before output standardisation have no target buffers: identity.
        for name, value in (("target_mean", 0.0), ("target_std", 1.0)):
            state_dict.setdefault(prefix + name, torch.full((6,), value))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def encode_pairs(self, frames: torch.Tensor) -> torch.Tensor:
        """Return pair features ``(B, T, D)`` of ``frames (B, T+1, 3, H, W)``."""
        b, t1, c, h, w = frames.shape
        if (h, w) != tuple(self.config.image_size):
            raise VOInputError("frames", f"size {h}x{w} differs from the model's "
                               f"{self.config.image_size[0]}x{self.config.image_size[1]}",
                               "preprocess with the model's image_size")
        pairs = torch.cat([frames[:, :-1], frames[:, 1:]], dim=2)  # (B, T, 6, H, W)
        feat = self.encoder(pairs.reshape(b * (t1 - 1), 2 * c, h, w))
        return feat.reshape(b, t1 - 1, -1)

    def run_sequence(self, feat: torch.Tensor, state=None):
        """Return ``(pose (B, T, 6), log_var or None, state)`` from pair features ``(B, T, D)``."""
        state = list(state) if state is not None else [None] * len(self.lstms)
        x = feat
        for i, lstm in enumerate(self.lstms):
            x, state[i] = lstm(x, state[i])
            x = self.lstm_dropout(x)
        b, t, d = x.shape
        h = self.fc(x.reshape(b * t, d))
        y = self.head(h).reshape(b, t, -1)
        pose = self.target_mean + self.target_std * y[..., :6]
        if not self.config.uncertainty:
            return pose, None, state
        lv = y[..., 6:] if self.var_head is None else self.var_head(h.detach()).reshape(b, t, 6)
        lv = lv + 2.0 * torch.log(self.target_std)
        return pose, lv.clamp(-20.0, 10.0), state

    def forward(self, frames: torch.Tensor, state=None):
        return self.run_sequence(self.encode_pairs(frames), state)


class CLSTM(VOModel):
    """The paper's C-LSTM (see the module docstring)."""


class DeepVO(VOModel):
    """The DeepVO baseline (see the module docstring)."""


def build_model(cfg: ModelConfig) -> VOModel:
    """Return a freshly initialised model of ``cfg.kind``."""
    return (CLSTM if cfg.kind == "clstm" else DeepVO)(cfg)


def count_parameters(model: nn.Module) -> int:
    """Return the number of trainable parameters."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))
