"""Image preprocessing of the C-LSTM (Section 3.1 of the source paper), batched.

Steps, in the order they run (each switchable in :class:`PreprocessConfig`):

0. **Gaussian smoothing** at the camera resolution, by default (``smooth_before_resize``;
   otherwise it runs as step 3, at the network resolution);
1. **resize** to ``image_size = (H, W)``, both multiples of 64 (OpenCV, area interpolation when
   shrinking, so fine texture is averaged rather than aliased);
2. **bias-field correction**: the image is modelled as ``x = B * x0 + N`` with a smooth
   multiplicative field ``B``; ``"homomorphic"`` (the default, fast) estimates ``log B`` as a
   wide Gaussian low-pass of the log luminance and divides it out; ``"n4"`` estimates it with
   N4ITK (SimpleITK's ``N4BiasFieldCorrectionImageFilter``), as the paper does (slow: ~0.2 s a
   frame at 64x192 with three fitting levels of 50 iterations); ``"none"`` skips it;
3. **Gaussian smoothing** with a ``ksize x ksize`` (5 x 5) kernel of standard deviation
   ``sigma_px`` (here when ``smooth_before_resize`` is False);
4. **mean-RGB subtraction**: the per-channel mean of the *training set* (after steps 1-3, so it
   is the mean of what the network sees) is subtracted; it is stored in every checkpoint.

The paper lists the mean subtraction first; it is done last here because a multiplicative bias
field and a Gaussian blur are defined on non-negative intensities, and subtracting a constant
commutes with the blur anyway.

Shapes: input ``(N, H0, W0, 3)`` uint8 RGB; output ``(N, 3, H, W)`` float32 (channels first, the
way torch convolutions take it), intensities in [0, 1] before the mean subtraction.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

import numpy as np

from . import VOInputError

BiasField = Literal["none", "homomorphic", "n4"]


@dataclass(frozen=True)
class PreprocessConfig:
    """Which preprocessing steps run and their parameters (defaults: the C-LSTM's).

    ``image_size`` (H, W) [px], both multiples of 64 (the encoder halves the size six times).
    ``bias_field``: "homomorphic" | "n4" | "none". ``bias_sigma_frac``: the homomorphic
    low-pass's standard deviation as a fraction of the image height. ``n4_shrink`` /
    ``n4_iterations``: N4's shrink factor and iterations per fitting level. ``smooth`` /
    ``smooth_ksize`` / ``smooth_sigma_px``: the Gaussian smoothing; ``smooth_before_resize``:
    smooth at the camera's resolution (a denoiser of the rendered frames, as the paper applies
    it to camera images) rather than at the network's, where a 5x5 kernel would blur away the
    finest motion cues of a 64 x 192 input. ``subtract_mean``: subtract the training-set mean
    RGB.
    """

    image_size: tuple[int, int] = (64, 192)
    bias_field: BiasField = "homomorphic"
    bias_sigma_frac: float = 0.25
    n4_shrink: int = 2
    n4_iterations: tuple[int, ...] = (50, 50, 50)
    smooth: bool = True
    smooth_ksize: int = 5
    smooth_sigma_px: float = 1.0
    smooth_before_resize: bool = True
    subtract_mean: bool = True

    def __post_init__(self):
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        object.__setattr__(self, "n4_iterations", tuple(int(v) for v in self.n4_iterations))
        check_image_size(self.image_size)
        if self.bias_field not in ("none", "homomorphic", "n4"):
            raise VOInputError("preprocess.bias_field", f"unknown method {self.bias_field!r}",
                               "use one of none, homomorphic, n4")
        if self.smooth_ksize < 1 or self.smooth_ksize % 2 == 0:
            raise VOInputError("preprocess.smooth_ksize", f"{self.smooth_ksize} is not odd and positive",
                               "use an odd kernel size such as 5")
        if self.smooth_sigma_px <= 0 or self.bias_sigma_frac <= 0:
            raise VOInputError("preprocess", "smoothing widths must be positive",
                               "set smooth_sigma_px and bias_sigma_frac > 0")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PreprocessConfig":
        return cls(**d)


#: DeepVO's preprocessing, per its paper: resize and mean subtraction only.
DEEPVO_PREPROCESS = dict(bias_field="none", smooth=False)


def check_image_size(hw, *, field: str = "image_size") -> tuple[int, int]:
    """Return ``(H, W)`` as ints, or raise :class:`VOInputError` unless both are positive
    multiples of 64."""
    try:
        h, w = (int(v) for v in hw)
    except (TypeError, ValueError):
        raise VOInputError(field, f"{hw!r} is not a (height, width) pair",
                           "give two integers, e.g. 64 192") from None
    if h <= 0 or w <= 0 or h % 64 or w % 64:
        lo = (max(64, h // 64 * 64), max(64, w // 64 * 64))
        raise VOInputError(field, f"{h}x{w} is not a multiple of 64 in both height and width",
                           f"use e.g. {lo[0]}x{lo[1]} (the encoder halves the size six times)")
    return h, w


# ------------------------------------------------------------------------------------------ steps
def resize(images: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Return ``images (N, H0, W0, C)`` resized to ``image_size (H, W)`` (same dtype).

    Area interpolation when shrinking (anti-aliased), bilinear when enlarging.
    """
    import cv2  # noqa: PLC0415

    h, w = check_image_size(image_size)
    images = np.asarray(images)
    if images.shape[1:3] == (h, w):
        return images
    interp = cv2.INTER_AREA if images.shape[1] >= h and images.shape[2] >= w else cv2.INTER_LINEAR
    out = np.empty((images.shape[0], h, w) + images.shape[3:], dtype=images.dtype)
    for i, im in enumerate(images):
        r = cv2.resize(im, (w, h), interpolation=interp)
        out[i] = r.reshape(out.shape[1:])
    return out


def gaussian_kernel_1d(ksize: int, sigma_px: float) -> np.ndarray:
    """Return the normalised 1-D Gaussian kernel ``(ksize,)`` of std ``sigma_px`` [px] (sums to 1)."""
    x = np.arange(ksize, dtype=np.float64) - (ksize - 1) / 2.0
    k = np.exp(-0.5 * (x / sigma_px) ** 2)
    return k / k.sum()


def gaussian_kernel_2d(ksize: int, sigma_px: float) -> np.ndarray:
    """Return the separable 2-D Gaussian kernel ``(ksize, ksize)`` (outer product; sums to 1)."""
    k = gaussian_kernel_1d(ksize, sigma_px)
    return np.outer(k, k)


def _separable_blur(x: np.ndarray, k1d: np.ndarray) -> np.ndarray:
    """Return ``x (..., H, W)`` filtered with the 1-D kernel along H then W, the whole batch at
    once (scipy ``correlate1d``; ``mirror`` borders = OpenCV's ``BORDER_REFLECT_101``)."""
    from scipy.ndimage import correlate1d  # noqa: PLC0415

    k = np.asarray(k1d, dtype=np.float32)
    y = correlate1d(np.asarray(x, dtype=np.float32), k, axis=-2, mode="mirror")
    return correlate1d(y, k, axis=-1, mode="mirror")


def gaussian_smooth(x: np.ndarray, ksize: int = 5, sigma_px: float = 1.0) -> np.ndarray:
    """Return float images ``(N, C, H, W)`` smoothed by the ``ksize x ksize`` Gaussian (reflect
    borders, as OpenCV's default ``BORDER_REFLECT_101``)."""
    return _separable_blur(x, gaussian_kernel_1d(ksize, sigma_px))


def smooth_and_resize(images: np.ndarray, image_size: tuple[int, int], ksize: int = 5,
                      sigma_px: float = 1.0, *, scale: float = 255.0) -> np.ndarray:
    """Return ``images (N, H0, W0, 3)`` / ``scale``, Gaussian-smoothed at their own resolution
    and then area-resized to ``image_size``, as float32 ``(N, 3, H, W)``.

    Frame by frame with OpenCV (its SIMD blur is ~10x faster than a generic separable filter
    at camera resolution, and no full-resolution float copy of the batch is made); the kernel
    is :func:`gaussian_kernel_2d` (OpenCV builds the same one for an explicit sigma).
    """
    import cv2  # noqa: PLC0415

    h, w = check_image_size(image_size)
    out = np.empty((len(images), 3, h, w), dtype=np.float32)
    k = gaussian_kernel_1d(ksize, sigma_px).astype(np.float32)
    for i, im in enumerate(images):
        f = np.asarray(im, dtype=np.float32) * np.float32(1.0 / scale)
        f = cv2.sepFilter2D(f, -1, k, k, borderType=cv2.BORDER_REFLECT_101)
        if f.shape[:2] != (h, w):
            shrink = f.shape[0] >= h and f.shape[1] >= w
            f = cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        out[i] = f.transpose(2, 0, 1)
    return out


def homomorphic_bias(x: np.ndarray, sigma_frac: float = 0.25, eps: float = 1e-3) -> np.ndarray:
    """Return the estimated multiplicative bias field ``B (N, 1, H, W)`` of images ``x (N, 3, H, W)``
    in [0, 1]: ``exp`` of a Gaussian low-pass (std ``sigma_frac * H`` px) of the log luminance,
    scaled to geometric mean 1 per image (so the correction keeps the overall brightness)."""
    h = x.shape[-2]
    sigma = max(sigma_frac * h, 0.5)
    r = int(np.ceil(3 * sigma))
    import cv2  # noqa: PLC0415

    log_lum = np.log(np.asarray(x, dtype=np.float32).mean(axis=1, keepdims=True) + eps)
    k = gaussian_kernel_1d(2 * r + 1, sigma).astype(np.float32)
    low = np.empty_like(log_lum)
    for i in range(len(low)):  # OpenCV's SIMD filter, frame by frame (the kernel is wide)
        low[i, 0] = cv2.sepFilter2D(log_lum[i, 0], -1, k, k, borderType=cv2.BORDER_REFLECT_101)
    low -= low.mean(axis=(2, 3), keepdims=True)
    return np.exp(low)


def n4_bias(x: np.ndarray, *, shrink: int = 2, iterations: tuple[int, ...] = (50, 50, 50),
            eps: float = 1e-3) -> np.ndarray:
    """Return the N4ITK bias field ``B (N, 1, H, W)`` of images ``x (N, 3, H, W)`` in [0, 1],
    estimated on the luminance (SimpleITK ``N4BiasFieldCorrectionImageFilter``), geometric mean 1."""
    import SimpleITK as sitk  # noqa: PLC0415

    n, _, h, w = x.shape
    out = np.empty((n, 1, h, w), dtype=np.float32)
    for i in range(n):
        lum = x[i].mean(axis=0).astype(np.float32) + eps
        img = sitk.GetImageFromArray(lum)
        small = sitk.Shrink(img, [shrink, shrink]) if shrink > 1 else img
        f = sitk.N4BiasFieldCorrectionImageFilter()
        f.SetMaximumNumberOfIterations(list(iterations))
        f.Execute(small)
        log_b = sitk.GetArrayFromImage(f.GetLogBiasFieldAsImage(img)).astype(np.float32)
        out[i, 0] = np.exp(log_b - log_b.mean())
    return out


@dataclass
class Preprocessor:
    """Callable preprocessing: ``Preprocessor(cfg, mean_rgb)(images uint8 (N, H0, W0, 3))`` returns
    float32 ``(N, 3, H, W)``. ``mean_rgb (3,)`` in [0, 1] units; None until :meth:`fit_mean`."""

    config: PreprocessConfig = field(default_factory=PreprocessConfig)
    mean_rgb: np.ndarray | None = None

    def prepare(self, images: np.ndarray) -> np.ndarray:
        """Return steps 1-3 (resize, bias field, smoothing) of ``images (N, H0, W0, 3)`` uint8 as
        float32 ``(N, 3, H, W)`` in [0, ~1] (no mean subtraction)."""
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise VOInputError("images", f"shape {images.shape} is not (N, H, W, 3)",
                               "pass RGB frames as an (N, H, W, 3) uint8 array")
        cfg = self.config
        scale = np.float32(255.0 if images.dtype == np.uint8 else 1.0)
        if cfg.smooth and cfg.smooth_before_resize:
            x = smooth_and_resize(images, cfg.image_size, cfg.smooth_ksize, cfg.smooth_sigma_px,
                                  scale=float(scale))
        else:
            x = resize(images, cfg.image_size)
            x = np.ascontiguousarray(x.transpose(0, 3, 1, 2), dtype=np.float32) / scale
        if cfg.bias_field == "homomorphic":
            x = x / homomorphic_bias(x, cfg.bias_sigma_frac)
        elif cfg.bias_field == "n4":
            x = x / n4_bias(x, shrink=cfg.n4_shrink, iterations=cfg.n4_iterations)
        if cfg.smooth and not cfg.smooth_before_resize:
            x = gaussian_smooth(x, cfg.smooth_ksize, cfg.smooth_sigma_px)
        return x

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """Return step 4: ``x (N, 3, H, W)`` minus the training mean RGB (if configured)."""
        if not self.config.subtract_mean:
            return x
        if self.mean_rgb is None:
            raise VOInputError("mean_rgb", "the training-set mean RGB is not known yet",
                               "call fit_mean on the training frames, or load it from a checkpoint")
        return x - np.asarray(self.mean_rgb, dtype=np.float32).reshape(1, 3, 1, 1)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        return self.normalize(self.prepare(images))

    def fit_mean(self, prepared: list[np.ndarray] | np.ndarray) -> np.ndarray:
        """Set and return the per-channel mean ``(3,)`` of prepared frames (a list of
        ``(N_i, 3, H, W)`` arrays or one array), every pixel of every frame weighted equally."""
        arrs = [prepared] if isinstance(prepared, np.ndarray) else list(prepared)
        s = np.zeros(3, dtype=np.float64)
        n = 0
        for a in arrs:
            s += a.astype(np.float64).sum(axis=(0, 2, 3))
            n += a.shape[0] * a.shape[2] * a.shape[3]
        self.mean_rgb = (s / max(n, 1)).astype(np.float32)
        return self.mean_rgb
