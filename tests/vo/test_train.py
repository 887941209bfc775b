"""vo.train / vo.learned: losses, training lowers the loss, resume round trip, checkpoint errors."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.vo_kitti_fixture import write_sequence
from vo import VOInputError
from vo.data import SequenceSet, read_kitti_sequence
from vo.learned import CHECKPOINT_DIR, load_model
from vo.models import EncoderConfig, ModelConfig, build_model
from vo.preprocess import PreprocessConfig, Preprocessor
from vo.train import TrainConfig, gaussian_nll, pose_loss, read_checkpoint, train

torch.set_num_threads(2)

SIZE = (64, 128)


def _cfg(kind="clstm"):
    return ModelConfig(kind=kind, image_size=SIZE,
                       encoder=EncoderConfig(width=0.125, dropout=0.0,
                                             gca_after=("conv4_1", "conv6") if kind == "clstm" else ()),
                       lstm_hidden=(32,), lstm_dropout=0.0, fc=(16,) if kind == "clstm" else (),
                       fc_dropout=0.0, uncertainty=kind == "clstm")


PREP = PreprocessConfig(image_size=SIZE)
TRAIN = TrainConfig(optimizer="adam", lr=2e-3, epochs=2, batch_size=4, min_len=3, max_len=5,
                    checkpoint_every_min=1e9, threads=2)


@pytest.fixture(scope="module")
def seqs(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    rng = np.random.default_rng(0)
    for i in range(3):
        write_sequence(root / f"{i:02d}", rng, n=26)
    return root


def test_losses_closed_form():
    pose = torch.tensor([[[1.0, 2.0, 3.0, 0.1, 0.2, 0.3]]])
    tgt = torch.zeros(1, 1, 6)
    assert float(pose_loss(pose, tgt, 100.0)) == pytest.approx(14.0 + 100 * 0.14)
    lv = torch.full((1, 1, 6), np.log(4.0))
    expect = 0.5 * np.mean(pose.numpy() ** 2 / 4.0 + np.log(4.0))
    assert float(gaussian_nll(pose, lv, tgt)) == pytest.approx(expect, rel=1e-6)
    # detached: no gradient reaches the pose through the NLL
    p = pose.clone().requires_grad_(True)
    lvg = lv.clone().requires_grad_(True)
    gaussian_nll(p, lvg, tgt, detach=True).backward()
    assert p.grad is None and lvg.grad is not None
    gaussian_nll(p, lvg, tgt, detach=False).backward()
    assert p.grad is not None


def test_a_few_steps_lower_the_loss(seqs):
    torch.manual_seed(0)
    pre = Preprocessor(PREP)
    ds = SequenceSet.from_folders([seqs / "00"], pre)
    pre.fit_mean(ds.frames)
    m = build_model(_cfg()).train()
    opt = torch.optim.Adam(m.parameters(), lr=2e-3)
    items = [(0, 0), (0, 5), (0, 10), (0, 15)]
    x, y = (torch.from_numpy(a) for a in ds.batch(items, 5))
    losses = []
    for _ in range(25):
        pose, log_var, _ = m(x)
        loss = pose_loss(pose, y, 100.0) + gaussian_nll(pose, log_var, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(pose_loss(pose, y, 100.0).detach()))
    assert losses[-1] < 0.3 * losses[0]


def _weights(path):
    return read_checkpoint(path)["state_dict"]


def test_train_export_predict_and_resume_round_trip(seqs, tmp_path):
    tr, va = [seqs / "00", seqs / "01"], [seqs / "02"]
    # straight through: 2 epochs
    s = train(tr, va, model_cfg=_cfg(), prep_cfg=PREP, train_cfg=TRAIN, workdir=tmp_path / "a",
              out=tmp_path / "a.pt", progress=False, log=lambda *a: None)
    assert s["epochs"] == 2
    hist = read_checkpoint(tmp_path / "a" / "last.pt")["history"]
    assert len(hist) == 2 and hist[-1]["val"]["pose_loss"] < 1e9
    # interrupted after the first batch (time limit 0), then resumed to 2 epochs
    s1 = train(tr, va, model_cfg=_cfg(), prep_cfg=PREP, train_cfg=replace(TRAIN, time_limit_min=0.0),
               workdir=tmp_path / "b", progress=False, log=lambda *a: None)
    assert s1["stop_reason"] == "time limit"
    ck = read_checkpoint(tmp_path / "b" / "last.pt")
    assert ck["epoch"] == 0 and ck["step_in_epoch"] == 1 and "optimizer" in ck
    assert ck["kind"] == "clstm" and ck["image_size"] == list(SIZE)
    assert len(ck["mean_rgb"]) == 3 and ck["preprocess"]["bias_field"] == "homomorphic"
    assert "git_hash" in ck and ck["model_config"]["encoder"]["width"] == 0.125
    train(tr, va, model_cfg=_cfg(), prep_cfg=PREP, train_cfg=TRAIN, workdir=tmp_path / "b",
          out=tmp_path / "b.pt", resume=True, progress=False, log=lambda *a: None)
    wa, wb = _weights(tmp_path / "a" / "last.pt"), _weights(tmp_path / "b" / "last.pt")
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-6)

    # the exported model predicts with the interface's shapes; no optimiser state in it
    model = load_model(tmp_path / "a.pt", kind="clstm", image_size=SIZE)
    assert "optimizer" not in read_checkpoint(tmp_path / "a.pt")
    seq = read_kitti_sequence(seqs / "02")
    imgs = seq.load_images()
    T_rel, cov = model.predict(imgs, batch=7)
    assert T_rel.shape == (25, 4, 4) and cov.shape == (25, 6, 6)
    np.testing.assert_allclose(T_rel[:, 3], [[0, 0, 0, 1]] * 25)
    np.testing.assert_allclose(np.linalg.det(T_rel[:, :3, :3]), 1.0, atol=1e-9)
    assert (np.linalg.eigvalsh(cov) > 0).all()
    # chunked encoding gives the same answer as one chunk
    T2, _ = model.predict(imgs, batch=64)
    np.testing.assert_allclose(T_rel, T2, atol=1e-5)

    # resuming with another model type or size, or a fresh run in a used folder, is refused
    with pytest.raises(VOInputError, match="deepvo"):
        train(tr, va, model_cfg=_cfg("deepvo"), prep_cfg=PREP, train_cfg=TRAIN,
              workdir=tmp_path / "b", resume=True, progress=False, log=lambda *a: None)
    with pytest.raises(VOInputError, match="already"):
        train(tr, va, model_cfg=_cfg(), prep_cfg=PREP, train_cfg=TRAIN, workdir=tmp_path / "b",
              progress=False, log=lambda *a: None)
    with pytest.raises(VOInputError, match="no checkpoint to resume"):
        train(tr, va, model_cfg=_cfg(), prep_cfg=PREP, train_cfg=TRAIN, workdir=tmp_path / "c",
              resume=True, progress=False, log=lambda *a: None)
    # loading with the wrong expectations
    with pytest.raises(VOInputError, match="holds a clstm model, not a deepvo"):
        load_model(tmp_path / "a.pt", kind="deepvo")
    with pytest.raises(VOInputError, match="trained on 64x128 inputs, not 64x192"):
        load_model(tmp_path / "a.pt", image_size=(64, 192))


def test_deepvo_trains_and_gets_residual_covariance(seqs, tmp_path):
    s = train([seqs / "00"], [seqs / "02"], model_cfg=_cfg("deepvo"),
              prep_cfg=replace(PREP, bias_field="none", smooth=False),
              train_cfg=replace(TRAIN, epochs=1), workdir=tmp_path / "d", out=tmp_path / "d.pt",
              progress=False, log=lambda *a: None)
    m = load_model(tmp_path / "d.pt", kind="deepvo")
    _, cov = m.predict(read_kitti_sequence(seqs / "02").load_images())
    # DeepVO has no variance head: its covariance is the validation residual variance
    np.testing.assert_allclose(np.diagonal(cov[0]), np.maximum(s["val"]["residual_var"], 1e-10))


def test_bad_checkpoints(tmp_path):
    with pytest.raises(VOInputError, match="no file"):
        load_model(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"\x00not a checkpoint")
    with pytest.raises(VOInputError, match="not a readable"):
        load_model(tmp_path / "junk.pt")
    torch.save({"state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(VOInputError, match="not an isac-sim VO checkpoint"):
        load_model(tmp_path / "other.pt")


def test_cli_train_and_bad_input(seqs, tmp_path, capsys):
    from isac_sim.cli import main

    rc = main(["vo", "train", "--kind", "deepvo", "--data", str(seqs / "00"), "--val",
               str(seqs / "02"), "--image-size", "64", "128", "--width", "0.125",
               "--lstm-hidden", "16", "--epochs", "1", "--batch-size", "2", "--min-len", "2",
               "--max-len", "3", "--workdir", str(tmp_path / "w"), "--out", str(tmp_path / "m.pt"),
               "--quiet"])
    assert rc == 0
    assert load_model(tmp_path / "m.pt").kind == "deepvo"
    rc = main(["vo", "train", "--data", str(seqs / "00"), "--val", str(seqs / "02"),
               "--image-size", "100", "128", "--workdir", str(tmp_path / "w2"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "multiple of 64" in err[0]
    rc = main(["vo", "train", "--data", str(seqs / "00"), "--val", str(seqs / "00"),
               "--workdir", str(tmp_path / "w3"), "--quiet"])
    assert rc == 2 and "also training" in capsys.readouterr().err


@pytest.mark.skipif(not (CHECKPOINT_DIR / "clstm.pt").exists(), reason="shipped models not trained yet")
@pytest.mark.parametrize("name", ["clstm", "deepvo"])
def test_shipped_checkpoints(name):
    p = CHECKPOINT_DIR / f"{name}.pt"
    assert p.stat().st_size <= 20 * 2 ** 20
    m = load_model(name)
    assert m.kind == name and m.image_size == (64, 192)
    imgs = np.random.default_rng(0).integers(0, 256, size=(3, 192, 640, 3)).astype(np.uint8)
    T, cov = m.predict(imgs)
    assert T.shape == (2, 4, 4) and np.isfinite(T).all() and (np.linalg.eigvalsh(cov) > 0).all()
    assert Path(m.path).name == f"{name}.pt"


def test_label_stats_with_and_without_mirroring():
    from vo.data import hflip_labels
    from vo.train import label_stats

    rng = np.random.default_rng(5)
    lab = [rng.normal([0.1, 0.0, 0.7, 0.0, 0.02, 0.01], 0.1, size=(50, 6)),
           rng.normal(0.3, 0.2, size=(30, 6))]
    allv = np.concatenate(lab)
    m, s = label_stats(lab, hflip=False)
    np.testing.assert_allclose(m, allv.mean(0))
    np.testing.assert_allclose(s, allv.std(0))
    m, s = label_stats(lab, hflip=True)
    both = np.concatenate([allv, hflip_labels(allv)])
    np.testing.assert_allclose(m, both.mean(0))
    np.testing.assert_allclose(m[[0, 4, 5]], 0.0, atol=1e-12)  # mirrored components: mean 0
    np.testing.assert_allclose(s, both.std(0))
    _, s = label_stats([np.zeros((4, 6))], hflip=False)
    assert (s == 1e-4).all()


def test_cosine_schedule_anneals_to_zero(seqs, tmp_path):
    tc = replace(TRAIN, lr_schedule="cosine", epochs=2)
    train([seqs / "00"], [seqs / "02"], model_cfg=_cfg("deepvo"), prep_cfg=PREP, train_cfg=tc,
          workdir=tmp_path / "c", progress=False, log=lambda *a: None)
    ck = read_checkpoint(tmp_path / "c" / "last.pt")
    lr_end = ck["optimizer"]["param_groups"][0]["lr"]
    # the last of n steps of epoch 2 of 2 sets lr = lr0 (1 + cos(pi (1 + (n-1)/n) / 2)) / 2:
    # at least 3/4 of the way (n >= 2), so below lr0 (1 + cos(3 pi / 4)) / 2 = 0.146 lr0, not 0
    assert 0 < lr_end < 0.5 * (1 + np.cos(0.75 * np.pi)) * TRAIN.lr + 1e-12
    with pytest.raises(VOInputError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")
    # standardisation took the training labels' stats
    sd = ck["state_dict"]
    pre = Preprocessor(PREP)
    ds = SequenceSet.from_folders([seqs / "00"], pre)
    from vo.train import label_stats
    mean, std = label_stats(ds.labels, hflip=True)
    np.testing.assert_allclose(sd["target_mean"].numpy(), mean, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(sd["target_std"].numpy(), std, rtol=1e-5)
