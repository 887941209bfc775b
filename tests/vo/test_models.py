"""vo.models: G-CA against a hand-written numpy version, shapes, forward/backward, configs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from vo import VOInputError
from vo.models import (GCA, EncoderConfig, ModelConfig, build_model, count_parameters,
                       default_config, eca_kernel_size, paper_config)

torch.set_num_threads(2)


def _tiny(kind="clstm", size=(64, 128)):
    return ModelConfig(kind=kind, image_size=size,
                       encoder=EncoderConfig(width=0.125, gca_after=("conv4_1", "conv6")
                                             if kind == "clstm" else ()),
                       lstm_hidden=(32, 24), fc=(16,) if kind == "clstm" else (),
                       uncertainty=kind == "clstm")


def test_eca_kernel_size_follows_eca_net():
    # ECA-Net: k = |log2(C)/2 + 1/2|_odd -> 3 for 64 channels, 5 for 256, 5 for 512
    assert [eca_kernel_size(c) for c in (16, 64, 256, 512)] == [3, 3, 5, 5]


def test_gca_attention_rows_sum_to_one_and_shape():
    torch.manual_seed(0)
    g = GCA(32)
    f = torch.randn(3, 32, 4, 6)
    a = g.attention(f)
    assert a.shape == (3, 32, 32)
    torch.testing.assert_close(a.sum(-1), torch.ones(3, 32))
    assert (a > 0).all()
    assert g(f).shape == f.shape


def test_gca_equals_numpy_reference():
    torch.manual_seed(1)
    b = 16
    g = GCA(b, eca_kernel=3)
    with torch.no_grad():
        g.gamma.fill_(0.7)
        g.log_tau.fill_(-0.5)
    f = torch.randn(2, b, 3, 5)
    out = g(f).detach().numpy()

    F = f.numpy().astype(np.float64)
    wq = g.q.weight.detach().numpy().ravel().astype(np.float64)
    wk = g.k.weight.detach().numpy().ravel().astype(np.float64)
    sig = lambda x: 1 / (1 + np.exp(-x))  # noqa: E731

    def conv1d_same(y, w):  # cross-correlation with zero padding, as torch Conv1d
        yp = np.pad(y, 1)
        return np.array([(yp[i:i + 3] * w).sum() for i in range(len(y))])

    lin = [(m.weight.detach().numpy().astype(np.float64), m.bias.detach().numpy().astype(np.float64))
           for m in g.mlp if isinstance(m, torch.nn.Linear)]

    def mlp(v):
        h = np.maximum(lin[0][0] @ v + lin[0][1], 0)
        return lin[1][0] @ h + lin[1][1]

    tau = np.exp(-0.5)
    for n in range(2):
        y = F[n].mean(axis=(1, 2))
        q, k = sig(conv1d_same(y, wq)), sig(conv1d_same(y, wk))
        logits = np.outer(k, q) / tau  # K^T Q, b x b
        A = np.exp(logits - logits.max(1, keepdims=True))
        A /= A.sum(1, keepdims=True)
        V = F[n].reshape(b, -1)
        X = F[n] + 0.7 * (A @ V).reshape(F[n].shape)
        G = sig(mlp(X.max(axis=(1, 2))) + mlp(X.mean(axis=(1, 2))))
        np.testing.assert_allclose(out[n], X * G[:, None, None], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("kind", ["clstm", "deepvo"])
def test_forward_backward_tiny_batch(kind):
    torch.manual_seed(2)
    cfg = _tiny(kind)
    m = build_model(cfg)
    x = torch.randn(2, 5, 3, 64, 128)
    y = torch.randn(2, 4, 6) * 0.1
    pose, log_var, state = m(x)
    assert pose.shape == (2, 4, 6)
    assert (log_var is not None) == (kind == "clstm")
    if log_var is not None:
        assert log_var.shape == (2, 4, 6)
    loss = ((pose - y) ** 2).mean() + (0 if log_var is None else log_var.mean())
    loss.backward()
    grads = {n: p.grad for n, p in m.named_parameters()}
    assert all(gr is not None and torch.isfinite(gr).all() for gr in grads.values())
    # the head starts at zero, so only the head gets gradient on the first step; after one
    # optimiser step the gradient reaches the first conv layer
    opt = torch.optim.SGD(m.parameters(), lr=0.1)
    opt.step()
    opt.zero_grad()
    pose, log_var, _ = m(x)
    ((pose - y) ** 2).mean().backward()
    assert m.encoder.layers["conv1"][0].weight.grad.abs().sum() > 0
    assert len(state) == len(cfg.lstm_hidden)


def test_encoder_output_size_and_gca_placement():
    for size in [(64, 128), (128, 192)]:
        m = build_model(_tiny("clstm", size))
        with torch.no_grad():
            f = m.encoder(torch.zeros(1, 6, *size))
        assert f.shape[1] == m.encoder.out_dim == m.encoder.out_shape[0] * (size[0] // 64) * (size[1] // 64)
    m = build_model(_tiny("clstm"))
    names = [n for n, layer in m.encoder.layers.items() if any(isinstance(x, GCA) for x in layer)]
    assert names == ["conv4_1", "conv6"]
    d = build_model(_tiny("deepvo"))
    assert not any(isinstance(x, GCA) for x in d.modules())


def test_sequence_in_chunks_equals_one_pass():
    torch.manual_seed(3)
    m = build_model(_tiny("clstm")).eval()
    feat = torch.randn(1, 9, m.encoder.out_dim)
    with torch.no_grad():
        p_all, lv_all, _ = m.run_sequence(feat)
        p1, lv1, st = m.run_sequence(feat[:, :4])
        p2, lv2, _ = m.run_sequence(feat[:, 4:], st)
    torch.testing.assert_close(torch.cat([p1, p2], 1), p_all)
    torch.testing.assert_close(torch.cat([lv1, lv2], 1), lv_all)


def test_configs():
    assert paper_config("deepvo").encoder.channels() == [64, 128, 256, 256, 512, 512, 512, 512, 1024]
    assert paper_config("clstm").lstm_hidden == (225, 200, 225, 200)
    assert paper_config("deepvo").lstm_hidden == (1000, 1000)
    c = default_config("clstm")
    assert ModelConfig.from_dict(c.to_dict()) == c
    assert c.encoder.channels() == [16, 32, 64, 64, 128, 128, 128, 128, 256]
    with pytest.raises(VOInputError, match="multiple of 64"):
        ModelConfig(image_size=(96, 192))
    with pytest.raises(VOInputError, match="gca_after"):
        ModelConfig(encoder=EncoderConfig(gca_after=("conv9",)))
    with pytest.raises(VOInputError, match="kind"):
        default_config("orbslam")
    m = build_model(_tiny("clstm"))
    with pytest.raises(VOInputError, match="differs"):
        m(torch.zeros(1, 2, 3, 64, 192))


def test_default_parameter_counts():
    # compact defaults: quarter-width FlowNetS + 2 x 256 LSTM (~2.5 M parameters at 64 x 192)
    n_c = count_parameters(build_model(default_config("clstm")))
    n_d = count_parameters(build_model(default_config("deepvo")))
    assert 2.0e6 < n_d < n_c < 3.0e6


def test_detached_variance_head_leaves_the_pose_features_alone():
    torch.manual_seed(4)
    m = build_model(_tiny("clstm"))
    with torch.no_grad():  # make every layer pass gradient
        m.head.weight.normal_(0, 0.1)
        m.var_head.weight.normal_(0, 0.1)
    x = torch.randn(2, 4, 3, 64, 128)
    _, log_var, _ = m(x)
    log_var.sum().backward()
    assert m.var_head.weight.grad.abs().sum() > 0
    assert all(p.grad is None or p.grad.abs().sum() == 0
               for n, p in m.named_parameters() if not n.startswith("var_head"))
    shared = build_model(replace(_tiny("clstm"), var_head="shared"))
    assert shared.var_head is None and shared.head.out_features == 12
    # checkpoints from before the option load as "shared"
    d = _tiny("clstm").to_dict()
    d.pop("var_head")
    assert ModelConfig.from_dict(d).var_head == "shared"


def test_output_standardisation_starts_at_the_label_mean_and_variance():
    torch.manual_seed(3)
    m = build_model(_tiny()).eval()
    mean = np.array([0.01, -0.002, 0.7, 0.0, 0.003, 0.0])
    std = np.array([0.02, 0.004, 0.2, 0.001, 0.02, 0.002])
    m.set_target_stats(mean, std)
    pose, lv, _ = m(torch.randn(2, 4, 3, 64, 128))
    # zero-initialised head: the untrained model is the mean predictor with the labels' variance
    torch.testing.assert_close(pose, torch.tensor(mean, dtype=torch.float32).expand(2, 3, 6))
    torch.testing.assert_close(lv, torch.tensor(np.log(std ** 2), dtype=torch.float32).expand(2, 3, 6))
    # each output moves on its label's scale: d pose / d head bias = std
    m.head.bias.grad = None
    pose, _, _ = m(torch.randn(1, 2, 3, 64, 128))
    pose[..., 2].sum().backward()
    assert float(m.head.bias.grad[2]) == pytest.approx(std[2] * 1, rel=1e-5)


def test_checkpoint_without_target_buffers_loads_as_identity():
    torch.manual_seed(4)
    m = build_model(_tiny())
    sd = {k: v for k, v in m.state_dict().items() if not k.startswith("target_")}
    m2 = build_model(_tiny())
    m2.set_target_stats(np.ones(6), 2 * np.ones(6))
    m2.load_state_dict(sd)  # strict: the missing buffers default to mean 0, std 1
    torch.testing.assert_close(m2.target_mean, torch.zeros(6))
    torch.testing.assert_close(m2.target_std, torch.ones(6))
