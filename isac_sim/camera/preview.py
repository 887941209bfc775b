"""A short preview of a run's camera frames for its report: a strip (PNG) and a GIF.

``isac-sim run`` does not need every frame unless a VO stage asks for them, so the run's camera
stage (:mod:`isac_sim.pipeline.camera`) renders only the few camera epochs of
:func:`preview_indices` for the preview (cached like any sequence), or picks them from the whole
route when that is rendered or already in the frame cache.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

PREVIEW_FRAMES = 6


def preview_indices(n_epochs: int, n: int = PREVIEW_FRAMES) -> np.ndarray:
    """Return ``n`` camera-epoch indices spread evenly over ``n_epochs`` (fewer if short)."""
    n = min(n, n_epochs)
    return np.unique(np.round(np.linspace(0, n_epochs - 1, n)).astype(int))


def write_preview(seq, folder: Path, *, indices: np.ndarray | None = None,
                  stem: str = "camera_preview") -> dict:
    """Write ``folder/<stem>.png`` (the frames stacked, time stamps written on them) and
    ``folder/<stem>.gif`` of a :class:`~isac_sim.camera.render.FrameSequence`.

    Returns ``{"png": path, "gif": path, "frames": [...indices], "t_s": [...]}``.
    """
    import cv2  # noqa: PLC0415
    from PIL import Image  # noqa: PLC0415

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    idx = np.arange(len(seq)) if indices is None else np.asarray(indices, int)
    tiles = []
    for k in idx:
        img = seq.image(int(k))
        if seq.stereo:
            img = np.concatenate([img, seq.image(int(k), right=True)], axis=1)
        img = np.ascontiguousarray(img)
        label = f"t = {seq.t_s[k]:.1f} s"
        for colour, thick in (((0, 0, 0), 3), ((255, 255, 255), 1)):
            cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, thick,
                        cv2.LINE_AA)
        tiles.append(img)
    png, gif = folder / f"{stem}.png", folder / f"{stem}.gif"
    strip = np.concatenate([np.pad(t, ((0, 4), (0, 0), (0, 0)), constant_values=255)
                            for t in tiles], axis=0)
    cv2.imwrite(str(png), strip[..., ::-1])
    frames = [Image.fromarray(t) for t in tiles]
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=600, loop=0)
    return {"png": png, "gif": gif, "frames": [int(k) for k in idx],
            "t_s": [float(seq.t_s[k]) for k in idx]}
