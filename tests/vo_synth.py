"""A ray-cast textured street canyon with known camera poses: independent truth for the VO tests.

Not a mock of the renderer: every pixel is the exact intersection of its ray with a textured
road plane and two textured walls, so feature tracks obey true perspective geometry, and the
camera poses are known exactly. The world frame is the camera's at frame 0 (x right, y down,
z forward); the road is the plane ``y = height_m``, the walls are ``x = +-half_width_m``.
Textures are mip-mapped (trilinear) so far surfaces do not alias.
"""

from __future__ import annotations

import numpy as np


def make_texture(rng: np.random.Generator, size: int = 1024) -> list[np.ndarray]:
    """Return a mip pyramid (float32 images, level 0 first) of multi-scale random texture."""
    import cv2

    tex = np.zeros((size, size), np.float32)
    for sigma, w in ((1.0, 0.6), (3.0, 1.0), (9.0, 1.2), (27.0, 0.8)):
        n = rng.normal(0, 1, (size, size)).astype(np.float32)
        k = int(6 * sigma) | 1
        # wrap padding keeps the tile seamless
        pad = k
        n = np.pad(n, pad, mode="wrap")
        n = cv2.GaussianBlur(n, (k, k), sigma)[pad:-pad, pad:-pad]
        tex += w * n / n.std()
    tex = 128 + 40 * tex / tex.std()
    levels = [np.clip(tex, 0, 255)]
    while levels[-1].shape[0] > 8:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _sample(levels, u_tex, v_tex, lod):
    """Trilinear sample of the pyramid at texel coords of level 0 (wrapping) and level of detail."""
    import cv2

    lod = np.clip(lod, 0, len(levels) - 1.001)
    l0 = np.floor(lod).astype(int)
    frac = (lod - l0).astype(np.float32)
    out = np.zeros(u_tex.shape, np.float32)
    for lev in np.unique(l0):
        m = l0 == lev
        vals = []
        for L in (lev, lev + 1):
            img = levels[L]
            s = 2.0 ** L
            mx = (u_tex[m] / s).astype(np.float32)
            my = (v_tex[m] / s).astype(np.float32)
            # remap wants maps under 32767 rows: lay the samples out 1024 a row
            k = len(mx)
            pad = (-k) % 1024
            mx = np.pad(mx, (0, pad)).reshape(-1, 1024)
            my = np.pad(my, (0, pad)).reshape(-1, 1024)
            vals.append(cv2.remap(img, mx, my, cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_WRAP).ravel()[:k])
        out[m] = (1 - frac[m]) * vals[0] + frac[m] * vals[1]
    return out


class StreetWorld:
    """Road + two walls; :meth:`render` gives the RGB image seen from a camera pose."""

    def __init__(self, rng: np.random.Generator, *, height_m: float = 1.65,
                 half_width_m: float = 7.0, wall_height_m: float = 12.0,
                 texel_m: float = 0.02):
        self.height_m = height_m
        self.half_width_m = half_width_m
        self.wall_height_m = wall_height_m
        self.texel_m = texel_m
        self.tex = [make_texture(rng) for _ in range(3)]

    def render(self, T_world_cam: np.ndarray, K: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
        """Return the ``(H, W, 3)`` uint8 image of camera pose ``T_world_cam`` with intrinsics ``K``."""
        with np.errstate(divide="ignore", invalid="ignore"):  # rays missing a plane: inf t
            return self._render(T_world_cam, K, size_hw)

    def _render(self, T_world_cam, K, size_hw):
        H, W = size_hw
        u, v = np.meshgrid(np.arange(W) + 0.0, np.arange(H) + 0.0)
        rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(K).T
        f = K[0, 0]
        pix_angle = np.linalg.norm(rays, axis=1)  # ray length per unit z
        d = rays @ T_world_cam[:3, :3].T
        c = T_world_cam[:3, 3]
        t_g = np.where(d[:, 1] > 1e-9, (self.height_m - c[1]) / d[:, 1], np.inf)
        t_r = np.where(d[:, 0] > 1e-9, (self.half_width_m - c[0]) / d[:, 0], np.inf)
        t_l = np.where(d[:, 0] < -1e-9, (-self.half_width_m - c[0]) / d[:, 0], np.inf)
        y_r = c[1] + t_r * d[:, 1]
        y_l = c[1] + t_l * d[:, 1]
        top = self.height_m - self.wall_height_m
        t_r = np.where((y_r > top) & (y_r < self.height_m), t_r, np.inf)
        t_l = np.where((y_l > top) & (y_l < self.height_m), t_l, np.inf)
        T = np.stack([t_g, t_r, t_l], 1)
        which = np.argmin(T, 1)
        t = T[np.arange(len(T)), which]
        hit = np.isfinite(t)
        P = c + t[:, None] * d
        img = np.full(len(P), 200.0, np.float32)           # sky
        normals = np.array([[0, 1.0, 0], [1.0, 0, 0], [1.0, 0, 0]])
        shade = (1.0, 0.8, 0.65)
        for s in range(3):
            m = hit & (which == s)
            if not m.any():
                continue
            if s == 0:
                a, b = P[m, 0], P[m, 2]
            else:
                a, b = P[m, 2] + 37.0 * s, P[m, 1]
            cos_inc = np.abs(d[m] @ normals[s]) / np.linalg.norm(d[m], axis=1)
            foot_m = t[m] * pix_angle[m] / f / np.maximum(cos_inc, 0.05)
            lod = np.log2(np.maximum(foot_m / self.texel_m, 1.0))
            img[m] = shade[s] * _sample(self.tex[s], a / self.texel_m, b / self.texel_m, lod)
        g = np.clip(img, 0, 255).reshape(H, W)
        return np.repeat(g[:, :, None], 3, axis=2).astype(np.uint8)


def default_K(size_hw=(192, 640), hfov_deg: float = 90.0) -> np.ndarray:
    """Pinhole intrinsics [px] with the principal point at the image centre."""
    H, W = size_hw
    f = 0.5 * W / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[f, 0, W / 2.0], [0, f, H / 2.0], [0, 0, 1.0]])


def drive_poses(n: int, *, step_m: float = 1.0, yaw_rate_rad: float = 0.0,
                lateral_m: float = 0.0) -> np.ndarray:
    """Return ``(n, 4, 4)`` T_world_cam of a drive along +z (yaw about the camera's -y, up axis)."""
    T = np.tile(np.eye(4), (n, 1, 1))
    pos = np.zeros(3)
    pos[0] = lateral_m
    yaw = 0.0
    for k in range(n):
        c, s = np.cos(yaw), np.sin(yaw)
        # rotation about -y (up): turning left for positive yaw
        T[k, :3, :3] = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
        T[k, :3, 3] = pos
        fwd = T[k, :3, 2]
        pos = pos + step_m * fwd
        yaw += yaw_rate_rad
    return T


def render_sequence(world: StreetWorld, T_world_cam: np.ndarray, K: np.ndarray,
                    size_hw=(192, 640), baseline_m: float | None = None):
    """Return ``(left (N, H, W, 3), right or None)`` images along the poses."""
    left = np.stack([world.render(T, K, size_hw) for T in T_world_cam])
    if baseline_m is None:
        return left, None
    off = np.eye(4)
    off[0, 3] = baseline_m
    right = np.stack([world.render(T @ off, K, size_hw) for T in T_world_cam])
    return left, right
