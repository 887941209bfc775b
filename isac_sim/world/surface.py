"""A scene's surfaces as Sionna names them: the piece the world model and the mesh loader share.

Kept apart from :mod:`.model` (which answers geometric questions through :mod:`.mesh` for mesh
scenes) so that :mod:`.mesh` can build surfaces without importing the model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

SurfaceKind = Literal["building", "roof", "ground", "furniture", "other"]


@dataclass(frozen=True)
class Surface:
    """One shape of the scene, as Sionna names it (the XML shape id without ``mesh-``)."""

    name: str
    mesh_path: Path | None
    kind: SurfaceKind
    radio_material: str
    """Plain ITU name (``concrete``, ``glass``, ...), else the radio material's own name."""
    visual_material: str | None = None
    """Filled by the camera stage (texture / BSDF for rendering)."""
