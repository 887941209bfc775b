"""Names of the procedural textures and the default visual material of each radio material.

Pure constants (no numpy, no Mitsuba), so the scenario schema can validate texture names fast.
"""

from __future__ import annotations

TEXTURE_NAMES: dict[str, str] = {
    "brick_windows": "red/brown brick in running bond, windows on a floor grid",
    "concrete_windows": "concrete panels with joints and ribbon windows",
    "plaster_windows": "light plaster facade with framed windows and cornices",
    "glass_curtain": "glass curtain wall: tinted panes of varying reflectance behind mullions",
    "metal": "brushed grey metal (lamp posts, street furniture)",
    "wood": "wooden planks",
    "roof_gravel": "gravel roof with tar seams",
    "asphalt": "asphalt with aggregate, patches and cracks; on procedural ground also lane "
               "markings, zebra crossings and paved pavements",
    "pavement": "concrete paving slabs",
    "grass": "mown grass",
}
"""Texture name -> what it shows. Every one is generated procedurally from a seed."""

MATERIAL_TEXTURES: dict[str, str] = {
    "brick": "brick_windows",
    "concrete": "concrete_windows",
    "glass": "glass_curtain",
    "marble": "plaster_windows",
    "plasterboard": "plaster_windows",
    "ceiling_board": "plaster_windows",
    "metal": "metal",
    "wood": "wood",
    "plywood": "wood",
    "chipboard": "wood",
    "floorboard": "wood",
    "asphalt_concrete": "asphalt",
}
"""Default texture of a building surface, by its radio material (ITU name)."""

KIND_TEXTURES: dict[str, str] = {"ground": "asphalt", "roof": "roof_gravel", "furniture": "metal"}
"""Default texture of the non-building surface kinds (take precedence over the material)."""

FALLBACK_TEXTURE = "plaster_windows"
"""Buildings whose radio material has no entry above (custom or unknown materials)."""
