"""A short preview of a run's camera frames for its report: a strip (PNG) and a GIF.

``isac-sim run`` does not need every frame unless a VO stage asks for them, so the preview
renders only a few camera epochs spread over the route (cached like any sequence); when the
whole sequence is already in the frame cache, its frames are used instead.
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


def preview_sequence(scn, world, gt, *, cache_dir: Path, progress: bool = False, log=None):
    """Return a :class:`~isac_sim.camera.render.FrameSequence` of a few camera epochs of
    ``scn`` spread over the route (rendered once, then cached); ``seq.info["preview_of"]``
    holds the number of camera epochs of the whole route."""
    from dataclasses import replace  # noqa: PLC0415

    from .render import camera_trajectory, render_scenario  # noqa: PLC0415

    t_s, _ = camera_trajectory(gt, scn.camera)
    idx = preview_indices(len(t_s))
    full = render_scenario(scn, cache_dir=cache_dir, world=world, gt=gt, only_cached=True)
    if full is not None:  # the whole route is rendered already (e.g. for VO): pick from it
        return replace(full, info=dict(full.info, preview_of=int(len(t_s)),
                                       preview_frames=[int(k) for k in idx]))
    seq = render_scenario(scn, cache_dir=cache_dir, frames=idx, progress=progress, log=log,
                          world=world, gt=gt)
    return replace(seq, info=dict(seq.info, preview_of=int(len(t_s)),
                                  preview_frames=[int(k) for k in idx],
                                  preview_subset=True))


def add_preview_to_run(run_dir: Path, scn, seq) -> dict:
    """Write the preview of ``seq`` into ``run_dir/plots/`` and append the camera section to
    ``run_dir/report.md`` (when there is one). Returns :func:`write_preview`'s dict."""
    run_dir = Path(run_dir)
    idx = None if seq.info.get("preview_subset") else seq.info.get("preview_frames")
    info = write_preview(seq, run_dir / "plots", indices=idx)
    rep = run_dir / "report.md"
    if rep.is_file():
        text = rep.read_text().rstrip("\n") + "\n\n" + report_section(scn, seq) + "\n"
        rep.write_text(text)
    return info


def report_section(scn, seq) -> str:
    """Return the Markdown ``## Camera`` section of the run report for preview ``seq``."""
    c = scn.camera
    info = dict(seq.info, key=seq.key, cache_hit=seq.cache_hit)
    info["num_epochs"] = info.get("preview_of", len(seq))
    info["frames"] = info.get("preview_frames", list(range(len(seq))))
    from .model import camera_from_config  # noqa: PLC0415

    cam = camera_from_config(c)
    rig = f"stereo, baseline {c.stereo_baseline_m:g} m" if c.stereo_baseline_m else "mono"
    return "\n".join([
        "## Camera", "",
        f"- {cam.width}x{cam.height} px, fx {cam.fx:.1f} px ({cam.fov_x_deg:.0f} deg "
        f"horizontal), {rig}, {c.rate_hz:g} Hz: {info['num_epochs']} frames along the route",
        f"- renderer: Mitsuba 3 `{c.integrator}`, {c.spp} spp, sky `{c.lighting.sky}`"
        f"{' with per-sequence lighting variation' if c.lighting.variation else ''}; preview "
        f"of {len(info['frames'])} frames ({'cache hit' if info['cache_hit'] else 'rendered'},"
        f" key `{info['key']}`)",
        "- `isac-sim render SCENARIO.yaml --out DIR` writes the whole sequence in KITTI "
        "odometry layout", "",
        "![camera preview](plots/camera_preview.png)", ""])
