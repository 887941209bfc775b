"""The world: scene geometry shared by the radio ray tracer, the renderer and the trajectories.

``build_world(scene_cfg, seed=..., cache_dir=...)`` returns a :class:`World` for a procedural
city, a bundled Sionna RT scene or a user's Mitsuba/Sionna XML; ``check_base_stations`` rejects
base stations inside buildings or far outside the scene. Importing this package is cheap:
Mitsuba and Sionna load only when a mesh scene is built or queried.
"""

from .build import build_world, check_base_stations, sionna_scene_names, world_key
from .model import Building, StreetGraph, Surface, World

__all__ = ["Building", "StreetGraph", "Surface", "World", "build_world", "check_base_stations",
           "sionna_scene_names", "world_key"]
