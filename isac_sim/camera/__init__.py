"""The camera twin: textured frames of the radio's world, rendered with Mitsuba 3.

``render_sequence(world, gt, cfg, ...)`` (and, for a whole scenario,
:func:`isac_sim.pipeline.camera.render_scenario`) return a
:class:`~isac_sim.camera.render.FrameSequence` (a KITTI odometry folder in the frame cache);
``export_sequence(seq.folder, out)`` copies it; ``read_sequence(folder)`` reads one back.
Importing this package is cheap: Mitsuba loads only when a frame is rendered.
"""

from __future__ import annotations

_EXPORTS = {
    "FrameRenderer": "render", "FrameSequence": "render", "render_sequence": "render",
    "camera_trajectory": "render", "resolve_lighting": "lighting",
    "PinholeCamera": "model", "camera_from_config": "model", "mount_transform": "model",
    "export_sequence": "kitti", "read_sequence": "kitti", "read_calib": "kitti",
    "write_preview": "preview",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        import importlib  # noqa: PLC0415

        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
