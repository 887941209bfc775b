"""Tiny KITTI odometry folders made with OpenCV from a shifted random texture (VO-A's tests).

Frame k is a window of one smooth random texture; the window moves right by ``shift_px[k]``
pixels from frame k to k+1 and the camera pose moves forward by ``shift_px[k] * m_per_px`` and
turns by ``yaw_per_px * shift_px[k]``: the image motion is a known, learnable function of the
relative pose (not physical perspective: the training tests only need a learnable relation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_sequence(folder: Path, rng: np.random.Generator, *, n: int = 24, h: int = 64,
                   w: int = 128, m_per_px: float = 0.25, yaw_per_px: float = 0.01,
                   max_shift_px: int = 6) -> np.ndarray:
    """Write ``folder/{image_2/*.png, poses.txt, times.txt, calib.txt}``; return poses (n, 4, 4)."""
    import cv2
    from scipy.spatial.transform import Rotation

    folder = Path(folder)
    (folder / "image_2").mkdir(parents=True, exist_ok=True)
    shifts = rng.integers(1, max_shift_px + 1, size=n - 1)
    width = w + int(shifts.sum()) + 8
    tex = rng.normal(0, 1, (h + 8, width, 3)).astype(np.float32)
    tex = cv2.GaussianBlur(tex, (0, 0), 1.5)
    tex = np.clip(128 + 60 * tex / tex.std(), 0, 255).astype(np.uint8)
    x = np.concatenate([[0], np.cumsum(shifts)])
    T = np.zeros((n, 4, 4))
    T[0] = np.eye(4)
    for k in range(n - 1):
        d = np.eye(4)
        d[:3, :3] = Rotation.from_rotvec([0.0, yaw_per_px * shifts[k], 0.0]).as_matrix()
        d[2, 3] = m_per_px * shifts[k]
        T[k + 1] = T[k] @ d
    for k in range(n):
        im = tex[4:4 + h, x[k]:x[k] + w]
        cv2.imwrite(str(folder / "image_2" / f"{k:06d}.png"), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
    np.savetxt(folder / "poses.txt", T[:, :3, :].reshape(n, 12))
    np.savetxt(folder / "times.txt", np.arange(n) * 0.1)
    P = np.array([[100.0, 0, w / 2, 0], [0, 100.0, h / 2, 0], [0, 0, 1, 0]])
    (folder / "calib.txt").write_text("P2: " + " ".join(f"{v:g}" for v in P.ravel()) + "\n")
    return T
