"""Visual materials: the world's meshes with textured BSDFs, as a Mitsuba scene description.

The camera loads **the same mesh files** as the radio (the shapes of the world's XML); only the
BSDFs differ. Each surface gets a texture chosen from its kind (ground, roof, furniture) or, for
buildings, its radio material (``brick`` -> ``brick_windows``, ...; ``camera.textures``
overrides), and per building one of several seeded variants of it.

* Procedural worlds already carry UVs in metres (``isac_sim.world.ply``); their ground also gets
  the street layout (lane markings, crossings, pavements) from :func:`textures.ground_masks`.
* Mesh scenes (a bundled Sionna scene, a user's XML) have no usable UVs (Blender exports carry
  arbitrary or none). Their meshes are read from the same files and given box-projected UVs in
  metres (each face's UVs are its two coordinates across its dominant normal axis, walls
  ``(horizontal, z)``), so every surface is textured at physical scale.
"""

from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..geometry import InputError
from . import textures as tx
from .names import FALLBACK_TEXTURE, KIND_TEXTURES, MATERIAL_TEXTURES, TEXTURE_NAMES

VISUAL_VERSION = 1
"""Bump when the material assignment or BSDFs change: part of the frame cache key."""


@dataclass(frozen=True)
class VisualAssignment:
    """``surface name -> (texture name, variant)`` for every surface of a world."""

    textures: dict[str, tuple[str, int]]

    def digest(self) -> str:
        blob = json.dumps(sorted(self.textures.items())).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def _variant(seed: int, name: str, n: int) -> int:
    h = hashlib.sha256(f"{seed}:{name}".encode()).digest()
    return int.from_bytes(h[:4], "little") % max(n, 1)


def texture_for(surface, overrides: dict[str, str]) -> str:
    """Return the texture name of ``surface`` (a :class:`~isac_sim.world.model.Surface`)."""
    kind = surface.kind
    if kind in KIND_TEXTURES:
        return overrides.get(kind, KIND_TEXTURES[kind])
    mat = surface.radio_material
    if mat in overrides:
        return overrides[mat]
    return MATERIAL_TEXTURES.get(mat, FALLBACK_TEXTURE)


def assign(world, cam_cfg, *, seed: int) -> VisualAssignment:
    """Return the texture and variant of every surface of ``world``.

    Raises InputError when ``camera.textures`` names a key that is neither a radio material of
    this world nor a surface kind.
    """
    overrides = dict(cam_cfg.textures)
    known = world.radio_materials() | set(KIND_TEXTURES)
    for key in overrides:
        if key not in known:
            raise InputError(f"camera.textures.{key}", "is neither a radio material of this "
                             "world nor a surface kind", "use one of: " + ", ".join(sorted(known)))
    out = {}
    for s in world.surfaces:
        name = texture_for(s, overrides)
        out[s.name] = (name, _variant(seed, s.name, tx.VARIANTS.get(name, 1)))
    return VisualAssignment(out)


def visual_surfaces(world, assignment: VisualAssignment):
    """Return the world's surfaces with ``visual_material`` filled in (``name/variant``)."""
    return tuple(replace(s, visual_material=f"{assignment.textures[s.name][0]}/"
                         f"{assignment.textures[s.name][1]}") for s in world.surfaces)


# ----------------------------------------------------------------------------- BSDFs
def _bitmap(mi, rgb: np.ndarray, tile_m, *, wrap: str = "repeat", origin=(0.0, 0.0)):
    to_uv = (mi.ScalarTransform4f().scale([1.0 / tile_m[0], 1.0 / tile_m[1], 1.0])
             .translate([-origin[0], -origin[1], 0.0]))
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(rgb, np.float32)),
            "raw": True, "filter_type": "bilinear", "wrap_mode": wrap, "to_uv": to_uv}


def _albedo_bsdf(mi, tex: tx.Texture) -> dict:
    refl = _bitmap(mi, tex.rgb, tex.tile_m)
    if tex.specular > 0:
        inner = {"type": "plastic", "diffuse_reflectance": refl,
                 "specular_reflectance": {"type": "rgb", "value": [tex.specular] * 3},
                 "nonlinear": True}
    else:
        inner = {"type": "diffuse", "reflectance": refl}
    return {"type": "twosided", "bsdf": inner}


def _ground_bsdf(mi, world, seed: int, variant: int) -> dict:
    """Asphalt roads, paved pavements and white paint, blended by the street-layout masks."""
    road = _albedo_bsdf(mi, tx.make_texture("asphalt", seed, variant))
    pave = _albedo_bsdf(mi, tx.make_texture("pavement", seed, variant))
    m = tx.ground_masks(world.streets, world.bounds_xy)
    size, org = m.size_m, m.origin_xy
    paint = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance":
                                          {"type": "rgb", "value": [0.75, 0.75, 0.72]}}}

    def mask(a):
        b = _bitmap(mi, a[..., None], size, wrap="clamp", origin=org)
        return b

    base = {"type": "blendbsdf", "weight": mask(m.pavement), "bsdf_0": road, "bsdf_1": pave}
    return {"type": "blendbsdf", "weight": mask(m.marking), "bsdf_0": base, "bsdf_1": paint}


def bsdfs(mi, world, assignment: VisualAssignment, *, seed: int) -> dict[str, dict]:
    """Return ``{bsdf id: Mitsuba dict}`` for every (texture, variant) the assignment uses."""
    out: dict[str, dict] = {}
    for s in world.surfaces:
        name, var = assignment.textures[s.name]
        key = f"vis_{name}_{var}"
        if s.kind == "ground" and name == "asphalt" and world.streets is not None:
            key = f"vis_streets_{var}"
            if key not in out:
                out[key] = _ground_bsdf(mi, world, seed, var)
            continue
        if key not in out:
            out[key] = _albedo_bsdf(mi, tx.make_texture(name, seed, var))
    return out


def bsdf_id(surface, world, assignment: VisualAssignment) -> str:
    name, var = assignment.textures[surface.name]
    if surface.kind == "ground" and name == "asphalt" and world.streets is not None:
        return f"vis_streets_{var}"
    return f"vis_{name}_{var}"


# ----------------------------------------------------------------------------- meshes
def box_uv_mesh(mi, name: str, positions: np.ndarray, faces: np.ndarray, bsdf):
    """Return a Mitsuba mesh of ``positions (V, 3)``/``faces (F, 3)`` with per-face vertices and
    box-projected UVs in metres (walls: u horizontal along the face, v = z)."""
    import drjit as dr  # noqa: PLC0415

    tri = positions[faces]                       # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ax = np.argmax(np.abs(n), axis=1)            # dominant normal axis per face
    p = tri.reshape(-1, 3)
    axf = np.repeat(ax, 3)
    u = np.where(axf == 0, p[:, 1], p[:, 0])     # x-facing walls: u = y; else u = x
    v = np.where(axf == 2, p[:, 1], p[:, 2])     # floors/roofs: v = y; walls: v = z
    nf = len(faces)
    props = mi.Properties()
    props["bsdf"] = bsdf
    props["face_normals"] = True
    mesh = mi.Mesh(name, 3 * nf, nf, props=props, has_vertex_normals=False,
                   has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(mi.Point3f(*(p[:, k].astype(np.float32)
                                                       for k in range(3))))
    params["vertex_texcoords"] = dr.ravel(mi.Point2f(u.astype(np.float32), v.astype(np.float32)))
    params["faces"] = dr.ravel(mi.Vector3u(*(np.arange(3 * nf, dtype=np.uint32)[k::3]
                                            for k in range(3))))
    params.update()
    return mesh


def _strip_xml(xml_path: Path) -> str:
    """Return the scene XML with its BSDFs, emitters, sensors and integrators removed and every
    file name made absolute (so the copy loads from anywhere)."""
    root = ET.parse(xml_path).getroot()
    base = Path(xml_path).resolve().parent
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag in ("bsdf", "emitter", "sensor", "integrator") or (
                    child.tag == "ref" and child.get("name", "bsdf") == "bsdf"):
                parent.remove(child)
    for s in root.iter("string"):
        if s.get("name") == "filename":
            p = Path(s.get("value"))
            if not p.is_absolute():
                s.set("value", str((base / p).resolve()))
    return ET.tostring(root, encoding="unicode")


def mesh_shapes(mi, world, assignment: VisualAssignment, bsdf_objs: dict) -> dict:
    """Return ``{shape id: mi.Mesh}`` of a mesh scene's shapes with box-projected UVs."""
    xml = _strip_xml(world.xml_path)
    scene = mi.load_string(xml)
    by_name = {s.name: s for s in world.surfaces}
    out = {}
    for i, shape in enumerate(scene.shapes()):
        sid = shape.id()
        name = sid[5:] if sid.startswith("mesh-") else sid
        surf = by_name.get(name)
        if surf is None or not shape.is_mesh():
            continue
        params = mi.traverse(shape)
        pos = np.array(params["vertex_positions"], float).reshape(-1, 3)
        faces = np.array(params["faces"], np.int64).reshape(-1, 3)
        bsdf = bsdf_objs[bsdf_id(surf, world, assignment)]
        out[f"s{i:04d}"] = box_uv_mesh(mi, sid, pos, faces, bsdf)
    return out


BACKDROP_SIZE_M = 20_000.0
BACKDROP_DROP_M = 0.05


def backdrop(mi, world, *, seed: int) -> dict:
    """Return a camera-only open field (grass) under and around the world, ``BACKDROP_DROP_M``
    below its lowest point, so the horizon beyond the world's ground is land, not the black
    lower half of the sky. Radio never sees it; it lies outside (below) the radio world."""
    z = 0.0 if world.kind == "procedural" else float(world._mesh().bounds[0, 2])
    c = np.asarray(world.bounds_xy, float).mean(axis=0)
    tex = tx.make_texture("grass", seed, 0)
    bsdf = _albedo_bsdf(mi, tex)
    # rectangle: [-1, 1]^2 in x-y, normal +z, UVs [0, 1]^2 -> metres via to_uv
    bsdf["bsdf"]["reflectance"]["to_uv"] = mi.ScalarTransform4f().scale(
        [BACKDROP_SIZE_M / tex.tile_m[0], BACKDROP_SIZE_M / tex.tile_m[1], 1.0])
    return {"type": "rectangle", "bsdf": bsdf,
            "to_world": mi.ScalarTransform4f().translate([c[0], c[1], z - BACKDROP_DROP_M])
            .scale([BACKDROP_SIZE_M / 2, BACKDROP_SIZE_M / 2, 1.0])}


def scene_shapes(mi, world, assignment: VisualAssignment, *, seed: int) -> dict:
    """Return the Mitsuba dict entries (BSDFs and shapes) of the textured world, plus the
    camera-only :func:`backdrop`."""
    entries: dict = {"backdrop": backdrop(mi, world, seed=seed)}
    defs = bsdfs(mi, world, assignment, seed=seed)
    if world.kind == "procedural":
        entries.update(defs)
        for i, s in enumerate(world.surfaces):
            entries[f"s{i:04d}"] = {"type": "ply", "filename": str(s.mesh_path),
                                    "bsdf": {"type": "ref", "id": bsdf_id(s, world, assignment)}}
        return entries
    objs = {k: mi.load_dict(v) for k, v in defs.items()}
    entries.update(mesh_shapes(mi, world, assignment, objs))
    return entries


def known_texture(name: str) -> bool:
    return name in TEXTURE_NAMES
