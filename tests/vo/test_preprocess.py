"""vo.preprocess: each step against a closed form or an independent implementation (OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from vo import VOInputError
from vo.preprocess import (PreprocessConfig, Preprocessor, check_image_size, gaussian_kernel_1d,
                           gaussian_kernel_2d, gaussian_smooth, homomorphic_bias, n4_bias, resize)

torch.set_num_threads(2)


def test_gaussian_kernel_sums_to_one_and_matches_opencv():
    for ksize, sigma in [(5, 1.0), (5, 0.8), (7, 2.0)]:
        k2 = gaussian_kernel_2d(ksize, sigma)
        assert k2.shape == (ksize, ksize)
        assert k2.sum() == pytest.approx(1.0, abs=1e-12)
        g = cv2.getGaussianKernel(ksize, sigma, cv2.CV_64F)
        np.testing.assert_allclose(k2, g @ g.T, atol=1e-12)


def test_gaussian_kernel_sigma():
    # the truncated 5-tap kernel's std, by the closed form sum x^2 e^(-x^2/2s^2) / sum e^(..)
    x = np.arange(-2, 3, dtype=float)
    w = np.exp(-x ** 2 / 2)
    expect = np.sqrt((x ** 2 * w).sum() / w.sum())
    k = gaussian_kernel_1d(5, 1.0)
    assert np.sqrt((x ** 2 * k).sum()) == pytest.approx(expect, rel=1e-12)
    # an untruncated kernel has the std it was asked for
    xl = np.arange(-30, 31, dtype=float)
    kl = gaussian_kernel_1d(61, 3.0)
    assert np.sqrt((xl ** 2 * kl).sum()) == pytest.approx(3.0, rel=1e-9)
    assert (xl * kl).sum() == pytest.approx(0.0, abs=1e-12)


def test_gaussian_smooth_equals_opencv_blur():
    rng = np.random.default_rng(0)
    img = rng.random((2, 3, 64, 96)).astype(np.float32)
    out = gaussian_smooth(img, 5, 1.0)
    for n in range(2):
        for c in range(3):
            ref = cv2.GaussianBlur(img[n, c], (5, 5), 1.0, borderType=cv2.BORDER_REFLECT_101)
            np.testing.assert_allclose(out[n, c], ref, atol=2e-6)
    const = np.full((1, 3, 64, 64), 0.3, np.float32)
    np.testing.assert_allclose(gaussian_smooth(const), const, atol=1e-6)


def test_image_size_must_be_multiples_of_64():
    assert check_image_size((64, 192)) == (64, 192)
    for bad in [(60, 192), (64, 200), (0, 64), (-64, 64)]:
        with pytest.raises(VOInputError, match="multiple of 64"):
            check_image_size(bad)
    with pytest.raises(VOInputError, match="multiple of 64"):
        PreprocessConfig(image_size=(100, 300))


def test_resize_shape_and_block_means():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, size=(3, 128, 384, 3)).astype(np.float32)
    out = resize(img, (64, 192))
    assert out.shape == (3, 64, 192, 3)
    # area interpolation by an integer factor 2 is the mean of each 2x2 block
    blocks = img.reshape(3, 64, 2, 192, 2, 3).mean(axis=(2, 4))
    np.testing.assert_allclose(out, blocks, rtol=1e-5, atol=1e-3)
    # any size goes to multiples of 64
    odd = rng.integers(0, 256, size=(2, 191, 641, 3)).astype(np.uint8)
    assert resize(odd, (128, 384)).shape == (2, 128, 384, 3)


def test_mean_subtraction_is_the_training_mean():
    rng = np.random.default_rng(2)
    frames = rng.integers(0, 256, size=(5, 64, 128, 3)).astype(np.uint8)
    pre = Preprocessor(PreprocessConfig(image_size=(64, 128), bias_field="none", smooth=False))
    prep = pre.prepare(frames)
    np.testing.assert_allclose(prep, frames.transpose(0, 3, 1, 2) / 255.0, atol=1e-6)
    m = pre.fit_mean([prep[:2], prep[2:]])
    np.testing.assert_allclose(m, frames.reshape(-1, 3).mean(0) / 255.0, rtol=1e-5)
    out = pre(frames)
    np.testing.assert_allclose(out.mean(axis=(0, 2, 3)), 0.0, atol=1e-5)
    with pytest.raises(VOInputError, match="mean RGB"):
        Preprocessor(pre.config)(frames)


def _bias_ramp(h, w, a=1.2):
    """A smooth multiplicative field exp(a (x/w - 1/2)) with geometric mean 1."""
    x = (np.arange(w) + 0.5) / w - 0.5
    return np.exp(a * x)[None, None, None, :].repeat(h, axis=2).astype(np.float32)


def test_homomorphic_bias_of_constant_image_is_one_and_removes_a_ramp():
    const = np.full((2, 3, 64, 128), 0.4, np.float32)
    np.testing.assert_allclose(homomorphic_bias(const), 1.0, atol=1e-5)
    # a fine texture (blurred away by the wide low-pass) under a smooth bias field
    rng = np.random.default_rng(3)
    tex = 0.4 + 0.1 * np.sign(rng.standard_normal((1, 1, 64, 128))).astype(np.float32)
    img = np.repeat(tex, 3, axis=1) * _bias_ramp(64, 128)
    corrected = img / homomorphic_bias(img, 0.25)
    col_means_before = img[0, 0].mean(axis=0)
    col_means_after = corrected[0, 0].mean(axis=0)
    cv = lambda v: v.std() / v.mean()  # noqa: E731
    assert cv(col_means_after) < 0.35 * cv(col_means_before)


def test_n4_recovers_a_smooth_bias_field():
    # N4's textbook case: a two-class image (a disc on a background) times a smooth field
    h = w = 128
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.where((xx - w / 2) ** 2 + (yy - h / 2) ** 2 < (h / 4) ** 2, 0.6, 0.3)
    field = _bias_ramp(h, w, 1.0)
    img = (base[None, None] * field).astype(np.float32).repeat(3, axis=1)
    b = n4_bias(img, shrink=2, iterations=(50, 50, 50))
    assert b.shape == (1, 1, h, w)
    # the recovered field is the true one up to N4's free scale (geometric mean 1 for both)
    np.testing.assert_allclose(np.log(b), np.log(field), atol=0.1)  # B-spline edges
    assert np.corrcoef(np.log(b).ravel(), np.log(field).ravel())[0, 1] > 0.99
    corrected = img / b
    lo = base == 0.3
    cv = lambda v: v.std() / v.mean()  # noqa: E731
    assert cv(corrected[0, 0][lo]) < 0.1 * cv(img[0, 0][lo])


def test_preprocessor_batch_equals_frame_by_frame():
    rng = np.random.default_rng(4)
    frames = rng.integers(0, 256, size=(4, 96, 320, 3)).astype(np.uint8)
    pre = Preprocessor(PreprocessConfig(image_size=(64, 192)))
    batch = pre.prepare(frames)
    assert batch.shape == (4, 3, 64, 192) and batch.dtype == np.float32
    single = np.concatenate([pre.prepare(frames[i:i + 1]) for i in range(4)])
    np.testing.assert_allclose(batch, single, atol=1e-6)
    with pytest.raises(VOInputError, match="N, H, W, 3"):
        pre.prepare(frames[..., 0])


def test_config_round_trip_and_bad_values():
    cfg = PreprocessConfig(image_size=(128, 384), bias_field="n4", n4_iterations=(5,))
    assert PreprocessConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(VOInputError, match="bias_field"):
        PreprocessConfig(bias_field="clahe")
    with pytest.raises(VOInputError, match="odd"):
        PreprocessConfig(smooth_ksize=4)


def test_pipeline_order_matches_opencv_steps():
    rng = np.random.default_rng(5)
    frames = rng.integers(0, 256, size=(2, 128, 384, 3)).astype(np.uint8)
    f = frames.astype(np.float32) / 255.0

    def blur(im):
        return cv2.GaussianBlur(im, (5, 5), 1.0, borderType=cv2.BORDER_REFLECT_101)

    def area(im):
        return cv2.resize(im, (192, 64), interpolation=cv2.INTER_AREA)

    # smoothing at camera resolution works on floats; resizing first works on the uint8 frames
    for before, ref in [(True, lambda k: area(blur(f[k]))),
                        (False, lambda k: blur(area(frames[k]).astype(np.float32) / 255.0))]:
        pre = Preprocessor(PreprocessConfig(image_size=(64, 192), bias_field="none",
                                            smooth_before_resize=before))
        out = pre.prepare(frames)
        expect = np.stack([ref(k) for k in range(2)]).transpose(0, 3, 1, 2)
        np.testing.assert_allclose(out, expect, atol=1e-5)
