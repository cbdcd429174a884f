"""What the world's visual shapes are made of, for renderers other than PyBullet's own.

PyBullet cannot hand back the vertices of an in-memory ``GEOM_MESH`` visual nor the file behind a
texture id, so the scene builder registers them here when it creates them (per client, forgotten
at :func:`twin.world.client.disconnect`). URDF visuals (the arm) are read back from PyBullet's
``getVisualShapeData`` and their mesh files.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class MeshVisual:
    """An in-memory mesh visual in its body frame: vertices (N, 3), triangle indices (M,), UVs
    (N, 2), normals (N, 3), the PyBullet texture id (or None) and the colour."""

    vertices: np.ndarray
    indices: np.ndarray
    uvs: np.ndarray
    normals: np.ndarray
    texture_id: int | None
    rgba: tuple


_MESHES: dict[tuple[int, int], MeshVisual] = {}
_TEXTURES: dict[tuple[int, int], Path] = {}


def register_mesh(client_id: int, body: int, visual: MeshVisual) -> None:
    _MESHES[(int(client_id), int(body))] = visual


def register_texture(client_id: int, texture_id: int, path) -> None:
    _TEXTURES[(int(client_id), int(texture_id))] = Path(path)


def mesh_of(client_id: int, body: int) -> MeshVisual | None:
    return _MESHES.get((int(client_id), int(body)))


def texture_path(client_id: int, texture_id: int) -> Path | None:
    return _TEXTURES.get((int(client_id), int(texture_id)))


def forget(client_id: int) -> None:
    """Drop what was registered for a client (it is being closed)."""
    for d in (_MESHES, _TEXTURES):
        for k in [k for k in d if k[0] == int(client_id)]:
            del d[k]


def load_obj(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles of a Wavefront OBJ file as unindexed (vertices (3M, 3), normals (3M, 3), uvs
    (3M, 2)), read-only; polygons are fanned; missing normals are the face normal, missing UVs 0.
    Parsed once per file (the arm uses one mesh for 28 visuals)."""
    return _load_obj(str(Path(path).resolve()))


@lru_cache(maxsize=64)
def _load_obj(path: str):
    v, vn, vt = [], [], []
    out_v, out_n, out_t = [], [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vn":
            vn.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            vt.append([float(x) for x in parts[1:3]])
        elif parts[0] == "f":
            corners = []
            for c in parts[1:]:
                ids = (c.split("/") + ["", ""])[:3]
                corners.append(tuple(int(i) - 1 if i else None for i in ids))
            for k in range(1, len(corners) - 1):
                tri = (corners[0], corners[k], corners[k + 1])
                P = np.array([v[c[0]] for c in tri])
                fn = np.cross(P[1] - P[0], P[2] - P[0])
                fn = fn / (np.linalg.norm(fn) or 1.0)
                for c in tri:
                    out_v.append(v[c[0]])
                    out_t.append(vt[c[1]] if c[1] is not None else [0.0, 0.0])
                    out_n.append(vn[c[2]] if c[2] is not None else fn)
    arrays = tuple(np.asarray(a, float) for a in (out_v, out_n, out_t))
    for a in arrays:
        a.setflags(write=False)
    return arrays
