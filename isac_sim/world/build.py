"""Build a :class:`~isac_sim.world.model.World` from a scene config; check base stations in it."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..cache import entry
from ..geometry import InputError
from ..scenario import BaseStation, FileScene, ProceduralScene, SionnaScene
from .materials import known_materials
from .mesh import content_digest, load_mesh_scene, parse_check, radio_variant, surfaces_of
from .model import World
from .procedural import GENERATOR_VERSION, generate_layout, layout_surfaces, write_layout

MAX_OUTSIDE_M = 1000.0
"""How far outside the scene's bounds a base station may stand [m]."""


def world_key(cfg: ProceduralScene, seed: int) -> str:
    """Return the 16-hex cache key of a procedural world: its config, seed and generator version."""
    data = cfg.model_dump(mode="json")
    data["seed"] = int(seed)
    data["_generator"] = GENERATOR_VERSION
    blob = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _check_material_names(cfg: ProceduralScene) -> None:
    with radio_variant():  # the material table lives in Sionna, which imports Mitsuba
        known = set(known_materials())
    fields = [(f"scene.facade_materials[{i}]", m) for i, m in enumerate(cfg.facade_materials)]
    fields += [("scene.roof_material", cfg.roof_material),
               ("scene.ground_material", cfg.ground_material)]
    for field, m in fields:
        if m not in known:
            hint = " (write the plain name, without 'itu_')" if m.startswith("itu_") else ""
            raise InputError(field, f"unknown radio material {m!r}{hint}",
                             "use one of: " + ", ".join(sorted(known)))


def _procedural(cfg: ProceduralScene, seed: int, cache_dir: Path, log) -> World:
    _check_material_names(cfg)
    seed = cfg.seed if cfg.seed is not None else seed
    key = world_key(cfg, seed)
    layout = generate_layout(cfg, seed)
    meta = {"scene": cfg.model_dump(mode="json"), "seed": int(seed), "key": key}
    folder, _ = entry(cache_dir, "worlds", key, lambda tmp: write_layout(layout, tmp, meta=meta),
                      log=log)
    surfaces = tuple(replace(s, mesh_path=(folder / s.mesh_path).resolve())
                     for s, _ in layout_surfaces(layout))
    return World(name=f"procedural-{key}", kind="procedural",
                 xml_path=(folder / "scene.xml").resolve(), surfaces=surfaces,
                 bounds_xy=layout.bounds_xy.copy(), digest=key, buildings=layout.buildings,
                 streets=layout.streets)


def sionna_scene_names() -> dict[str, str]:
    """Return ``{name: xml path}`` of Sionna RT's bundled scenes (``sionna.rt.scene`` constants)."""
    with radio_variant():
        import sionna.rt.scene as sc  # noqa: PLC0415  # deferred: sionna

        return {k: v for k, v in vars(sc).items()
                if not k.startswith("_") and isinstance(v, str) and v.endswith(".xml")}


def _mesh_world(xml: Path, *, name: str, kind: str, field: str) -> World:
    ms = load_mesh_scene(xml, field=field)
    world = World(name=name, kind=kind, xml_path=xml.resolve(), surfaces=surfaces_of(ms, xml),
                  bounds_xy=ms.bounds[:, :2].copy(), digest=content_digest(xml))
    world._cache["mesh"] = ms
    return world


WorldBuilder = Callable[..., World]
#: World builders by scene kind (``scene.kind``): ``builder(scene_cfg, *, seed, cache_dir, log)``.
BUILDERS: dict[str, WorldBuilder] = {}


def register_builder(kind: str) -> Callable[[WorldBuilder], WorldBuilder]:
    """Return a decorator that registers a world builder for scenes of ``kind``."""
    def deco(fn: WorldBuilder) -> WorldBuilder:
        BUILDERS[kind] = fn
        return fn
    return deco


@register_builder("procedural")
def _build_procedural(cfg: ProceduralScene, *, seed: int, cache_dir: Path, log=None) -> World:
    """The seeded procedural city (``cfg.seed`` if set, else ``seed``), meshes cached."""
    return _procedural(cfg, seed, Path(cache_dir), log)


@register_builder("sionna")
def _build_sionna(cfg: SionnaScene, *, seed: int, cache_dir: Path, log=None) -> World:
    """A bundled Sionna RT scene by name."""
    scenes = sionna_scene_names()
    if cfg.name not in scenes:
        raise InputError("scene.name", f"unknown Sionna scene {cfg.name!r}",
                         "use one of: " + ", ".join(sorted(scenes)))
    return _mesh_world(Path(scenes[cfg.name]), name=cfg.name, kind="sionna", field="scene.name")


@register_builder("file")
def _build_file(cfg: FileScene, *, seed: int, cache_dir: Path, log=None) -> World:
    """A user's Mitsuba/Sionna XML."""
    p = Path(cfg.path).expanduser()
    if not p.is_file():
        raise InputError("scene.path", f"file not found: {p}", "check the path")
    parse_check(p, field="scene.path")
    return _mesh_world(p, name=p.stem, kind="file", field="scene.path")


def build_world(scene_cfg: ProceduralScene | SionnaScene | FileScene, *, seed: int,
                cache_dir: Path, log=None) -> World:
    """Return the :class:`World` of a scene config, built by the builder of its ``kind``
    (:data:`BUILDERS`).

    * procedural: generates the city (``scene_cfg.seed`` if set, else ``seed``) and writes its
      meshes and ``scene.xml`` once to the cache entry ``cache_dir/worlds/<16-hex key>/``
      (:func:`isac_sim.cache.entry`: checked on every use, remade when corrupt; ``log``
      gets that one line);
    * sionna: a bundled Sionna RT scene by name;
    * file: a user's Mitsuba/Sionna XML.

    Mesh scenes are loaded in Sionna RT here (which checks them) and kept for ray casting.
    Raises :class:`InputError` for unknown names, missing or unloadable files and unknown
    materials.
    """
    try:
        build = BUILDERS[scene_cfg.kind]
    except (AttributeError, KeyError):
        raise TypeError(f"unknown scene config {type(scene_cfg).__name__}") from None
    return build(scene_cfg, seed=seed, cache_dir=Path(cache_dir), log=log)


def check_base_stations(world: World, base_stations: Sequence[BaseStation]) -> None:
    """Raise InputError for the first base station inside a building or > 1 km outside the scene."""
    if not base_stations:
        return
    pos = np.array([b.position for b in base_stations], dtype=float)
    names = world.building_names_at(pos)
    lo, hi = world.bounds_xy
    outside = np.linalg.norm(np.maximum(lo - pos[:, :2], 0) + np.maximum(pos[:, :2] - hi, 0),
                             axis=1)
    for i, (bs, bname, out) in enumerate(zip(base_stations, names, outside)):
        field = f"radio.base_stations[{i}] ({bs.name})"
        x, y, z = bs.position
        if bname is not None:
            roof = float(world.top_z(pos[i:i + 1, :2])[0])
            raise InputError(field, f"position ({x:g}, {y:g}, {z:g}) is inside building {bname}",
                             f"move it outside or onto the roof top, e.g. raise z above "
                             f"{roof:.1f} m")
        if out > MAX_OUTSIDE_M:
            raise InputError(field, f"position ({x:g}, {y:g}, {z:g}) is {out:.0f} m outside the "
                             f"scene (x {lo[0]:.0f}..{hi[0]:.0f} m, y {lo[1]:.0f}..{hi[1]:.0f} m)",
                             f"move it within {MAX_OUTSIDE_M:.0f} m of the scene")
