"""Triangle meshes for the procedural world: closed prisms, and PLY files for Mitsuba and Sionna.

Vertices are duplicated per face so that every face carries its own (flat) normal and its own
texture coordinates in metres: on walls ``u`` runs along the facade (distance along the footprint
perimeter) and ``v`` up (z); on horizontal faces ``u = x``, ``v = y``. A camera can therefore
texture any surface at physical scale with one ``to_uv`` scale.

Because of the duplication, edges are not shared between faces in the index buffer; Sionna's
diffraction (wedge) search needs shared edges, so load with ``remove_duplicate_vertices=True``
when diffraction is on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class TriMesh:
    """A triangle mesh: ``positions``, ``normals (V, 3)``, ``uv (V, 2)`` [m]; ``faces (F, 3)``."""

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    faces: np.ndarray

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])


def merge_meshes(meshes: list[TriMesh]) -> TriMesh:
    """Return one mesh holding all of ``meshes`` (face indices re-based)."""
    offsets = np.cumsum([0] + [m.positions.shape[0] for m in meshes[:-1]])
    return TriMesh(np.concatenate([m.positions for m in meshes]),
                   np.concatenate([m.normals for m in meshes]),
                   np.concatenate([m.uv for m in meshes]),
                   np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]))


def prism_parts(footprint_xy: np.ndarray, z0: float, z1: float) -> dict[str, TriMesh]:
    """Return the ``walls``, ``top`` and ``bottom`` of a vertical prism over a convex footprint.

    ``footprint_xy (K, 2)`` counter-clockwise seen from above [m]; the prism spans ``z0..z1``.
    All normals point out of the prism, so walls + top + bottom form a closed, outward-oriented
    surface. The caps are fan-triangulated, which is exact for convex footprints.
    """
    p = np.asarray(footprint_xy, dtype=float)
    k = p.shape[0]
    q = np.roll(p, -1, axis=0)
    e = q - p
    elen = np.linalg.norm(e, axis=1)
    # u continues round the building, so a facade texture runs on across corners.
    u0 = np.concatenate([[0.0], np.cumsum(elen)[:-1]])
    out_n = np.stack([e[:, 1], -e[:, 0], np.zeros(k)], -1) / elen[:, None]  # right of a CCW edge

    zz0, zz1 = np.full(k, z0), np.full(k, z1)
    wall_pos = np.stack([np.column_stack([p, zz0]), np.column_stack([q, zz0]),
                         np.column_stack([q, zz1]), np.column_stack([p, zz1])], 1).reshape(-1, 3)
    wall_uv = np.stack([np.column_stack([u0, zz0]), np.column_stack([u0 + elen, zz0]),
                        np.column_stack([u0 + elen, zz1]), np.column_stack([u0, zz1])],
                       1).reshape(-1, 2)
    wall_nrm = np.repeat(out_n, 4, axis=0)
    b = 4 * np.arange(k)[:, None]
    wall_faces = np.concatenate([b + [0, 1, 2], b + [0, 2, 3]])

    fan = np.column_stack([np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)])
    top = TriMesh(np.column_stack([p, np.full(k, z1)]), np.tile([0.0, 0.0, 1.0], (k, 1)),
                  p.copy(), fan)
    bottom = TriMesh(np.column_stack([p, np.full(k, z0)]), np.tile([0.0, 0.0, -1.0], (k, 1)),
                     p.copy(), fan[:, ::-1].copy())
    return {"walls": TriMesh(wall_pos, wall_nrm, wall_uv, wall_faces), "top": top,
            "bottom": bottom}


def rectangle_mesh(lo_xy: np.ndarray, hi_xy: np.ndarray, z: float) -> TriMesh:
    """Return an upward-facing axis-aligned rectangle at height ``z`` [m] (``u = x``, ``v = y``)."""
    (x0, y0), (x1, y1) = lo_xy, hi_xy
    xy = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)
    return TriMesh(np.column_stack([xy, np.full(4, z)]), np.tile([0.0, 0.0, 1.0], (4, 1)), xy,
                   np.array([[0, 1, 2], [0, 2, 3]]))


_VERTEX_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"),
                          ("ny", "<f4"), ("nz", "<f4"), ("u", "<f4"), ("v", "<f4")])
_FACE_DTYPE = np.dtype([("n", "u1"), ("i", "<i4", (3,))])


def write_ply(path: str | Path, mesh: TriMesh) -> None:
    """Write ``mesh`` as a binary little-endian PLY with per-vertex normals and ``u``/``v``."""
    nv, nf = mesh.positions.shape[0], mesh.faces.shape[0]
    header = ("ply\nformat binary_little_endian 1.0\ncomment isac-sim procedural world\n"
              f"element vertex {nv}\n"
              + "".join(f"property float {n}\n" for n in _VERTEX_DTYPE.names)
              + f"element face {nf}\nproperty list uchar int vertex_indices\nend_header\n")
    v = np.empty(nv, _VERTEX_DTYPE)
    for col, (arr, j) in zip(_VERTEX_DTYPE.names,
                             [(mesh.positions, 0), (mesh.positions, 1), (mesh.positions, 2),
                              (mesh.normals, 0), (mesh.normals, 1), (mesh.normals, 2),
                              (mesh.uv, 0), (mesh.uv, 1)]):
        v[col] = arr[:, j]
    f = np.empty(nf, _FACE_DTYPE)
    f["n"] = 3
    f["i"] = mesh.faces
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def read_ply(path: str | Path) -> TriMesh:
    """Return the mesh in a PLY written by :func:`write_ply` (this module's layout only)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    nv = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    nf = int(next(h for h in header if h.startswith("element face")).split()[-1])
    v = np.frombuffer(data, _VERTEX_DTYPE, nv, end)
    f = np.frombuffer(data, _FACE_DTYPE, nf, end + nv * _VERTEX_DTYPE.itemsize)
    cols = lambda *names: np.column_stack([v[n] for n in names]).astype(float)  # noqa: E731
    return TriMesh(cols("x", "y", "z"), cols("nx", "ny", "nz"), cols("u", "v"),
                   f["i"].astype(np.int64))
