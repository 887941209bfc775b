"""Procedural, seeded textures at physical scale: facades with windows, asphalt, paving, roofs.

Every texture is a periodic tile (it repeats seamlessly) with a known size in metres, so a
surface whose UVs are in metres is textured at physical scale by a ``to_uv`` scale of
``1 / tile_m``. Arrays are linear-RGB albedos ``(rows, cols, 3)`` float32 in [0, 1]; **row 0 is
v = 0** (the bottom of a facade, z = 0), column 0 is u = 0.

The street layout of a procedural world (kerbs, lane markings, zebra crossings, stop lines) is
not periodic: :func:`ground_masks` rasterises it into two masks over the whole ground plane.

Everything random comes from the ``np.random.Generator`` passed in, drawn in a fixed order, so a
seed gives the same texture bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .names import TEXTURE_NAMES

TEXTURE_VERSION = 1
"""Bump when any texture changes for a given seed: it is part of the frame cache key."""

PX_PER_M = 50.0
"""Resolution of the facade and ground tiles [px/m] (2 cm a pixel)."""
MASK_RES_M = 0.1
"""Resolution of the procedural street-layout masks [m/px]."""
MAX_MASK_PX = 24_000_000
"""Largest street-layout mask [px]; a bigger ground plane gets a coarser mask."""


@dataclass(frozen=True, eq=False)
class Texture:
    """A periodic tile: ``rgb (rows, cols, 3)`` linear albedo, ``tile_m (2,)`` its size (u, v)
    [m]; ``specular`` > 0 asks for a glossy coating of that reflectance (glass)."""

    name: str
    rgb: np.ndarray
    tile_m: tuple[float, float]
    specular: float = 0.0


# ----------------------------------------------------------------------------- helpers
def periodic_noise(rng: np.random.Generator, rows: int, cols: int, scale_px: float,
                   *, aniso: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Return ``(rows, cols)`` zero-mean unit-std noise, periodic, band-limited to features of
    about ``scale_px`` pixels (Gaussian spectrum); ``aniso`` stretches it along (v, u)."""
    white = rng.standard_normal((rows, cols))
    fy = np.fft.fftfreq(rows)[:, None] * aniso[0]
    fx = np.fft.rfftfreq(cols)[None, :] * aniso[1]
    spec = np.exp(-2.0 * (np.pi * scale_px) ** 2 * (fx ** 2 + fy ** 2))
    out = np.fft.irfft2(np.fft.rfft2(white) * spec, s=(rows, cols))
    sd = out.std()
    return out / sd if sd > 0 else out


def _fractal(rng: np.random.Generator, rows: int, cols: int, scales_px, weights) -> np.ndarray:
    out = np.zeros((rows, cols))
    for s, w in zip(scales_px, weights):
        out += w * periodic_noise(rng, rows, cols, s)
    return out / np.sqrt(np.sum(np.square(weights)))


def _px(m: float) -> int:
    return max(1, int(round(m * PX_PER_M)))


def _tint(base, rng: np.random.Generator, spread: float) -> np.ndarray:
    """Return ``base`` (3,) scaled by a random brightness and slight hue change."""
    b = np.asarray(base, float)
    return np.clip(b * rng.uniform(1 - spread, 1 + spread) * rng.uniform(1 - spread / 3,
                                                                        1 + spread / 3, 3), 0, 1)


def _fill(img: np.ndarray, r0: int, r1: int, c0: int, c1: int, rgb) -> None:
    img[max(r0, 0):max(r1, 0), max(c0, 0):max(c1, 0)] = rgb


# ----------------------------------------------------------------------------- windows
def _window(rng, h: int, w: int, frame_rgb, glass_rgb) -> np.ndarray:
    """Return one framed window ``(h, w, 3)``: frame, glazing bars, glass with a sky
    reflection gradient, sometimes blinds or curtains (row 0 = bottom)."""
    win = np.empty((h, w, 3))
    win[:] = frame_rgb
    f = max(2, int(round(0.06 * PX_PER_M)))
    gh, gw = h - 2 * f, w - 2 * f
    grad = np.linspace(0.7, 1.3, gh)[:, None, None]  # brighter towards the top
    glass = np.asarray(glass_rgb) * grad * rng.uniform(0.6, 1.4)
    glass = glass + 0.04 * rng.standard_normal((1, gw, 1)) * np.linspace(0, 1, gh)[:, None, None]
    win[f:f + gh, f:f + gw] = np.clip(glass, 0, 1)
    style = rng.random()
    if style < 0.3:  # blinds down part of the way
        drop = int(gh * rng.uniform(0.2, 0.7))
        slats = 0.55 + 0.1 * ((np.arange(drop) // 3) % 2)
        win[f + gh - drop:f + gh, f:f + gw] = (slats[:, None, None] * np.array([0.8, 0.78, 0.72])
                                               * rng.uniform(0.7, 1.0))
    elif style < 0.5:  # curtains at the sides
        cw = int(gw * rng.uniform(0.15, 0.3))
        col = _tint(rng.choice([[0.6, 0.2, 0.15], [0.7, 0.68, 0.6], [0.2, 0.3, 0.5]]), rng, 0.2)
        folds = 0.8 + 0.2 * np.sin(np.arange(cw) * 1.3)[None, :, None]
        win[f:f + gh, f:f + cw] = col * folds
        win[f:f + gh, f + gw - cw:f + gw] = col * folds[:, ::-1]
    # glazing bars: a vertical one, and a transom at 2/3 height
    b = max(1, f // 2)
    win[f:f + gh, w // 2 - b // 2 - 1:w // 2 + b // 2 + 1] = frame_rgb
    t = f + int(gh * 0.68)
    win[t:t + b + 1, f:f + gw] = frame_rgb
    return win


def _facade_with_windows(rng, wall: np.ndarray, *, pitch_m: float, floor_m: float, n_cols: int,
                         n_floors: int, win_w_m: float, win_h_m: float, sill_m: float,
                         frame_rgb, glass_rgb, sill_rgb=None) -> np.ndarray:
    """Paint ``n_cols x n_floors`` windows onto ``wall`` (rows = floors * floor_m)."""
    img = wall.copy()
    pp, fp = _px(pitch_m), _px(floor_m)
    ww, wh, sp = _px(win_w_m), _px(win_h_m), _px(sill_m)
    for j in range(n_floors):
        for i in range(n_cols):
            r0 = j * fp + sp
            c0 = i * pp + (pp - ww) // 2
            img[r0:r0 + wh, c0:c0 + ww] = _window(rng, wh, ww, frame_rgb, glass_rgb)
            if sill_rgb is not None:
                s = max(2, _px(0.06))
                img[r0 - s:r0, c0 - s:c0 + ww + s] = sill_rgb
                img[r0 - s - 1:r0 - s, c0 - s:c0 + ww + s] *= 0.5  # its shadow line
    return img


# ----------------------------------------------------------------------------- facades
def brick_windows(rng: np.random.Generator) -> Texture:
    """Red/brown brick (running bond, per-brick tone) with windows on a floor grid."""
    pitch, floor = rng.uniform(2.8, 3.8), rng.uniform(2.9, 3.4)
    ncol, nfl = 4, 2
    rows, cols = nfl * _px(floor), ncol * _px(pitch)
    base = _tint(rng.choice([[0.45, 0.17, 0.11], [0.52, 0.30, 0.20], [0.36, 0.20, 0.16],
                             [0.60, 0.45, 0.32]]), rng, 0.15)
    course = 0.075
    n_courses = max(1, int(round(rows / _px(course))))
    ch = rows / n_courses  # exact: the tile repeats in whole courses
    brick_px = cols / max(1, int(round(cols / _px(0.225))))
    r = np.arange(rows)[:, None]
    c = np.arange(cols)[None, :]
    k = np.floor(r / ch).astype(int)
    shift = (k % 2) * 0.5 * brick_px
    b = np.floor((c + shift) / brick_px).astype(int) % int(round(cols / brick_px))
    nb = int(round(cols / brick_px))
    tone = rng.uniform(0.88, 1.12, (n_courses, nb))
    img = base[None, None, :] * tone[k % n_courses, b][..., None]
    img *= (1 + 0.04 * periodic_noise(rng, rows, cols, 2.0))[..., None]
    mortar = ((r % ch) < 1.0) | (((c + shift) % brick_px) < 1.0)
    mcol = _tint([0.55, 0.53, 0.5], rng, 0.1)
    img = np.where(np.broadcast_to(mortar, (rows, cols))[..., None], 0.5 * (img + mcol), img)
    img *= (1 + 0.12 * periodic_noise(rng, rows, cols, 40.0))[..., None]  # weathering
    frame = rng.choice([[0.8, 0.8, 0.78], [0.12, 0.12, 0.12], [0.35, 0.22, 0.12]])
    img = _facade_with_windows(rng, img, pitch_m=pitch, floor_m=floor, n_cols=ncol,
                               n_floors=nfl, win_w_m=rng.uniform(1.1, 1.6),
                               win_h_m=rng.uniform(1.4, 1.8), sill_m=0.9, frame_rgb=frame,
                               glass_rgb=[0.10, 0.13, 0.16], sill_rgb=[0.6, 0.58, 0.55])
    return Texture("brick_windows", np.clip(img, 0, 1).astype(np.float32),
                   (cols / PX_PER_M, rows / PX_PER_M))


def concrete_windows(rng: np.random.Generator) -> Texture:
    """Concrete panels (joints, stains) with ribbon windows and mullions."""
    floor = rng.uniform(3.2, 3.8)
    panel = rng.uniform(1.2, 1.8)
    npan = 8
    rows, cols = 2 * _px(floor), npan * _px(panel)
    base = _tint([0.45, 0.44, 0.41], rng, 0.15)
    img = np.broadcast_to(base, (rows, cols, 3)).copy()
    img *= (1 + 0.06 * periodic_noise(rng, rows, cols, 1.5))[..., None]
    img *= (1 + 0.15 * periodic_noise(rng, rows, cols, 60.0, aniso=(0.3, 1.0)))[..., None]
    pp, fp = _px(panel), _px(floor)
    tone = rng.uniform(0.85, 1.15, (2, npan))
    for j in range(2):
        for i in range(npan):
            img[j * fp:(j + 1) * fp, i * pp:(i + 1) * pp] *= tone[j, i]
    img[:, ::pp] *= 0.55  # vertical joints
    img[::fp, :] *= 0.55
    glass = np.array([0.08, 0.10, 0.12])
    for j in range(2):
        r0, r1 = j * fp + _px(0.9), j * fp + _px(0.9) + _px(rng.uniform(1.3, 1.7))
        skip = rng.random(npan) < 0.15
        for i in range(npan):
            if skip[i]:
                continue
            c0, c1 = i * pp + _px(0.08), (i + 1) * pp - _px(0.08)
            img[r0:r1, c0:c1] = _window(rng, r1 - r0, c1 - c0, [0.25, 0.25, 0.27], glass)
    return Texture("concrete_windows", np.clip(img, 0, 1).astype(np.float32),
                   (cols / PX_PER_M, rows / PX_PER_M))


def plaster_windows(rng: np.random.Generator) -> Texture:
    """Light plaster facade with framed windows, shutters now and then, and a cornice per
    floor."""
    pitch, floor = rng.uniform(2.6, 3.4), rng.uniform(3.0, 3.6)
    ncol, nfl = 4, 2
    rows, cols = nfl * _px(floor), ncol * _px(pitch)
    base = _tint(rng.choice([[0.75, 0.70, 0.58], [0.70, 0.55, 0.42], [0.62, 0.66, 0.64],
                             [0.78, 0.76, 0.72]]), rng, 0.1)
    img = np.broadcast_to(base, (rows, cols, 3)).copy()
    img *= (1 + 0.05 * periodic_noise(rng, rows, cols, 3.0))[..., None]
    img *= (1 + 0.10 * periodic_noise(rng, rows, cols, 50.0))[..., None]
    fp = _px(floor)
    for j in range(nfl):  # cornice: a light band with a shadow underneath
        r = j * fp
        img[r:r + _px(0.15)] = base * 1.15
        img[r + _px(0.15):r + _px(0.18)] = base * 0.6
    img = _facade_with_windows(rng, img, pitch_m=pitch, floor_m=floor, n_cols=ncol,
                               n_floors=nfl, win_w_m=rng.uniform(1.0, 1.3),
                               win_h_m=rng.uniform(1.5, 1.9), sill_m=0.95,
                               frame_rgb=[0.85, 0.85, 0.83], glass_rgb=[0.09, 0.11, 0.14],
                               sill_rgb=base * 1.1)
    return Texture("plaster_windows", np.clip(img, 0, 1).astype(np.float32),
                   (cols / PX_PER_M, rows / PX_PER_M))


def glass_curtain(rng: np.random.Generator) -> Texture:
    """Glass curtain wall: panes of varying tint and reflectance, mullions, spandrel bands."""
    floor = rng.uniform(3.4, 4.0)
    pane = rng.uniform(1.3, 1.8)
    npan, nfl = 6, 2
    rows, cols = nfl * _px(floor), npan * _px(pane)
    tint = _tint(rng.choice([[0.10, 0.16, 0.20], [0.12, 0.14, 0.12], [0.16, 0.14, 0.10],
                             [0.08, 0.09, 0.12]]), rng, 0.15)
    img = np.empty((rows, cols, 3))
    pp, fp = _px(pane), _px(floor)
    sp = _px(rng.uniform(0.6, 1.0))
    for j in range(nfl):
        for i in range(npan):
            g = tint * rng.uniform(0.6, 1.6)
            grad = np.linspace(rng.uniform(0.7, 1.0), rng.uniform(1.0, 1.4), fp)[:, None, None]
            img[j * fp:(j + 1) * fp, i * pp:(i + 1) * pp] = g * grad
            img[j * fp:j * fp + sp, i * pp:(i + 1) * pp] = tint * 0.5 + 0.05  # spandrel
    m = max(2, _px(0.05))
    mull = _tint([0.30, 0.31, 0.33], rng, 0.2)
    for i in range(npan):
        img[:, i * pp:i * pp + m] = mull
    for j in range(nfl):
        img[j * fp:j * fp + m] = mull
        img[j * fp + sp:j * fp + sp + m] = mull
    img *= (1 + 0.03 * periodic_noise(rng, rows, cols, 2.0))[..., None]
    return Texture("glass_curtain", np.clip(img, 0, 1).astype(np.float32),
                   (cols / PX_PER_M, rows / PX_PER_M), specular=0.25)


# ----------------------------------------------------------------------------- others
def asphalt(rng: np.random.Generator) -> Texture:
    """Asphalt: aggregate speckle, darker patches, a few tar-sealed cracks (6 m tile)."""
    n = _px(6.0)
    g = 0.10 + 0.012 * _fractal(rng, n, n, [1.5, 4.0], [1.0, 0.8])
    g *= 1 + 0.2 * periodic_noise(rng, n, n, 60.0)
    stones = periodic_noise(rng, n, n, 0.8) > 2.3
    g = np.where(stones, g * 1.8, g)
    # cracks: random walks of dark tar
    for _ in range(int(rng.integers(2, 5))):
        r, c = rng.uniform(0, n, 2)
        ang = rng.uniform(0, 2 * np.pi)
        for _ in range(int(rng.integers(80, 250))):
            ang += rng.normal(0, 0.25)
            r, c = (r + np.sin(ang)) % n, (c + np.cos(ang)) % n
            g[int(r), int(c)] *= 0.45
    rgb = g[..., None] * np.array([1.0, 1.0, 1.04])
    return Texture("asphalt", np.clip(rgb, 0, 1).astype(np.float32), (6.0, 6.0))


def pavement(rng: np.random.Generator) -> Texture:
    """Concrete paving slabs (0.5 m x 0.5 m, per-slab tone, dark joints), 4 m tile."""
    n = _px(4.0)
    s = _px(0.5)
    r = np.arange(n)[:, None]
    c = np.arange(n)[None, :]
    tone = rng.uniform(0.9, 1.1, (n // s + 1, n // s + 1))
    g = 0.27 * tone[r // s, c // s] * (1 + 0.04 * periodic_noise(rng, n, n, 2.0))
    g *= 1 + 0.1 * periodic_noise(rng, n, n, 40.0)
    joint = ((r % s) < 1) | ((c % s) < 1)
    g = np.where(joint, 0.6 * g, g)
    rgb = g[..., None] * np.array([1.0, 0.98, 0.94])
    return Texture("pavement", np.clip(rgb, 0, 1).astype(np.float32), (4.0, 4.0))


def roof_gravel(rng: np.random.Generator) -> Texture:
    """Gravel roof with tar seams every ~1 m (5 m tile)."""
    n = _px(5.0)
    g = 0.25 + 0.05 * _fractal(rng, n, n, [0.7, 2.0, 20.0], [1.0, 0.7, 0.5])
    g[:, ::_px(1.0)] *= 0.4
    rgb = g[..., None] * _tint([1.0, 0.97, 0.92], rng, 0.05)
    return Texture("roof_gravel", np.clip(rgb, 0, 1).astype(np.float32), (5.0, 5.0))


def metal(rng: np.random.Generator) -> Texture:
    """Brushed grey metal with rust spots (1 m tile)."""
    n = _px(1.0)
    g = 0.35 * (1 + 0.15 * periodic_noise(rng, n, n, 1.5, aniso=(0.1, 1.0)))
    rgb = g[..., None] * np.array([1.0, 1.0, 1.03])
    rust = periodic_noise(rng, n, n, 4.0) > 1.8
    rgb[rust] = [0.30, 0.15, 0.08]
    return Texture("metal", np.clip(rgb, 0, 1).astype(np.float32), (1.0, 1.0))


def wood(rng: np.random.Generator) -> Texture:
    """Wooden planks 15 cm wide with grain (3 m tile)."""
    n = _px(3.0)
    w = _px(0.15)
    r = np.arange(n)[:, None]
    base = _tint([0.42, 0.27, 0.15], rng, 0.1)
    tone = rng.uniform(0.8, 1.2, n // w + 1)[r // w]
    grain = 1 + 0.12 * periodic_noise(rng, n, n, 2.0, aniso=(1.0, 0.05))
    g = tone * grain
    g = np.where((r % w) < 1, 0.4, g)
    return Texture("wood", np.clip(g[..., None] * base, 0, 1).astype(np.float32), (3.0, 3.0))


def grass(rng: np.random.Generator) -> Texture:
    """Mown grass (2 m tile)."""
    n = _px(2.0)
    g = 1 + 0.25 * _fractal(rng, n, n, [0.7, 3.0, 25.0], [1.0, 0.8, 0.5])
    rgb = g[..., None] * np.array([0.10, 0.20, 0.05])
    return Texture("grass", np.clip(rgb, 0, 1).astype(np.float32), (2.0, 2.0))


GENERATORS = {"brick_windows": brick_windows, "concrete_windows": concrete_windows,
              "plaster_windows": plaster_windows, "glass_curtain": glass_curtain,
              "metal": metal, "wood": wood, "roof_gravel": roof_gravel, "asphalt": asphalt,
              "pavement": pavement, "grass": grass}
assert set(GENERATORS) == set(TEXTURE_NAMES)

VARIANTS = {"brick_windows": 4, "concrete_windows": 3, "plaster_windows": 4, "glass_curtain": 3}
"""Facade textures come in several seeded variants, one picked per building."""


PREFILTER_PX = 0.8
"""Std of the Gaussian every tile is blurred with [px]. Mitsuba's bitmaps have no mip-maps,
so detail finer than a few texels would alias into flickering noise (and fake corners) at a
distance; this keeps the tiles band-limited."""


def _blur(rgb: np.ndarray, sigma_px: float) -> np.ndarray:
    """Return the periodic tile ``rgb (rows, cols, 3)`` blurred by a Gaussian (FFT, wraps)."""
    rows, cols = rgb.shape[:2]
    fy = np.fft.fftfreq(rows)[:, None]
    fx = np.fft.rfftfreq(cols)[None, :]
    g = np.exp(-2.0 * (np.pi * sigma_px) ** 2 * (fx ** 2 + fy ** 2))
    out = np.fft.irfft2(np.fft.rfft2(rgb, axes=(0, 1)) * g[..., None], s=(rows, cols), axes=(0, 1))
    return np.clip(out, 0, 1).astype(np.float32)


def make_texture(name: str, seed: int, variant: int = 0) -> Texture:
    """Return texture ``name``'s tile for ``seed`` and ``variant`` (deterministic)."""
    idx = sorted(GENERATORS).index(name)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(idx, variant)))
    t = GENERATORS[name](rng)
    return Texture(t.name, _blur(t.rgb, PREFILTER_PX), t.tile_m, t.specular)


# ----------------------------------------------------------------------------- streets
@dataclass(frozen=True, eq=False)
class GroundMasks:
    """Street layout over the ground plane. ``pavement``/``marking (rows, cols)`` float32 in
    [0, 1]; row 0 is ``y = origin_xy[1]``, column 0 is ``x = origin_xy[0]``; ``size_m`` (x, y)."""

    pavement: np.ndarray
    marking: np.ndarray
    origin_xy: tuple[float, float]
    size_m: tuple[float, float]


def ground_masks(streets, bounds_xy: np.ndarray, *, res_m: float = MASK_RES_M) -> GroundMasks:
    """Rasterise ``streets`` (a :class:`~isac_sim.world.model.StreetGraph`) over the ground.

    Outside the road surface is pavement. On each street: a dashed centre line (3 m dash, 6 m
    gap, 15 cm), solid edge lines 0.4 m inside the kerbs, a zebra crossing before each
    intersection and a stop line on the incoming lane; all in white road paint.
    """
    lo, hi = np.asarray(bounds_xy, float)
    size = hi - lo
    res = max(res_m, float(np.sqrt(size[0] * size[1] / MAX_MASK_PX)))
    nc, nr = int(np.ceil(size[0] / res)), int(np.ceil(size[1] / res))
    on_road = np.zeros((nr, nc), bool)
    mark = np.zeros((nr, nc), bool)
    w = streets.width_m
    h = 0.5 * w
    for ia, ib in streets.edges:
        a, b = streets.nodes_xy[ia], streets.nodes_xy[ib]
        L = float(np.linalg.norm(b - a))
        d = (b - a) / L
        right = np.array([d[1], -d[0]])
        corners = np.array([a - d * h - right * h, a - d * h + right * h,
                            b + d * h - right * h, b + d * h + right * h])
        c0, r0 = np.floor((corners.min(0) - lo) / res).astype(int)
        c1, r1 = np.ceil((corners.max(0) - lo) / res).astype(int)
        c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, nc), min(r1, nr)
        if c1 <= c0 or r1 <= r0:
            continue
        xs = lo[0] + (np.arange(c0, c1) + 0.5) * res
        ys = lo[1] + (np.arange(r0, r1) + 0.5) * res
        X, Y = np.meshgrid(xs, ys)
        rx, ry = X - a[0], Y - a[1]
        along = rx * d[0] + ry * d[1]
        lat = rx * right[0] + ry * right[1]  # positive: right of a -> b
        road = (along >= -h) & (along <= L + h) & (np.abs(lat) <= h)
        on_road[r0:r1, c0:c1] |= road
        mid = (along >= h) & (along <= L - h)  # between the intersections
        m = mid & (np.abs(lat) <= 0.075) & ((along - h) % 9.0 < 3.0)
        m |= mid & (np.abs(np.abs(lat) - (h - 0.4)) <= 0.06)
        for end in (h + 0.5, L - h - 3.5):  # zebra crossings, 3 m deep
            m |= ((along >= end) & (along <= end + 3.0) & (np.abs(lat) <= h - 0.7)
                  & ((lat + h) % 1.0 < 0.5))
        # stop lines on the lane arriving at each intersection (right-hand traffic)
        m |= (along >= L - h - 4.5) & (along <= L - h - 4.2) & (lat > 0.2) & (lat < h - 0.7)
        m |= (along >= h + 4.2) & (along <= h + 4.5) & (lat < -0.2) & (lat > -(h - 0.7))
        mark[r0:r1, c0:c1] |= m
    pave = ~on_road
    mark &= on_road
    return GroundMasks(pave.astype(np.float32), mark.astype(np.float32),
                       (float(lo[0]), float(lo[1])), (nc * res, nr * res))
