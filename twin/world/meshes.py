"""Meshes of the world's visual shapes: the textured boxes the scenes are made of, Wavefront OBJ
files (the arm), and the registry through which renderers other than PyBullet's own find them.

PyBullet cannot hand back the vertices of an in-memory ``GEOM_MESH`` visual nor the file behind a
texture id, so the scene builder registers them here when it creates them (per client, forgotten
at :func:`twin.world.client.disconnect`). URDF visuals (the arm) are read back from PyBullet's
``getVisualShapeData`` and their mesh files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

# (name, normal axis, sign, u axis, v axis) for the six faces of a box.
_BOX_FACES = (("+x", 0, 1, 1, 2), ("-x", 0, -1, 1, 2), ("+y", 1, 1, 0, 2), ("-y", 1, -1, 0, 2),
              ("+z", 2, 1, 0, 1), ("-z", 2, -1, 0, 1))
ALL_FACES = tuple(f[0] for f in _BOX_FACES)


def box_mesh(half_extents, center=(0.0, 0.0, 0.0), tile_m: float = 1.0, uv_offset=(0.0, 0.0),
             max_cell_m: float = 2.0, faces=ALL_FACES):
    """An axis-aligned box as a triangle mesh with outward normals and UVs in metres / tile_m.

    Each face is subdivided into cells of at most ``max_cell_m``. UVs are >= 0 (TinyRenderer wraps
    with ``modf``, which misbehaves below 0) and continue across a face's cells. ``faces`` selects
    the faces to emit ('+x', '-x', '+y', '-y', '+z', '-z'): faces that can never be seen (the
    outside of the room shell) cost TinyRenderer vertex work on every render call.

    Returns:
        (vertices (N, 3), indices (M,), uvs (N, 2), normals (N, 3)) numpy arrays.
    """
    h = np.asarray(half_extents, dtype=float)
    c = np.asarray(center, dtype=float)
    verts, uvs, norms, idx = [], [], [], []
    for fname, axis, sign, ua, va in _BOX_FACES:
        if fname not in faces:
            continue
        nu = max(1, int(math.ceil(2 * h[ua] / max_cell_m)))
        nv = max(1, int(math.ceil(2 * h[va] / max_cell_m)))
        su = np.linspace(-h[ua], h[ua], nu + 1)
        sv = np.linspace(-h[va], h[va], nv + 1)
        U, V = np.meshgrid(su, sv, indexing="ij")
        P = np.zeros(U.shape + (3,))
        P[..., axis] = sign * h[axis]
        P[..., ua] = U
        P[..., va] = V
        base = sum(len(v) for v in verts)
        verts.append((P + c).reshape(-1, 3))
        uvs.append(np.stack([(U + h[ua] + uv_offset[0]) / tile_m, (V + h[va] + uv_offset[1]) / tile_m], -1).reshape(-1, 2))
        n = np.zeros(3)
        n[axis] = sign
        norms.append(np.tile(n, (U.size, 1)))
        # e_u x e_v points along +axis for (x: y,z), (z: x,y) and along -axis for (y: x,z).
        flip = (sign > 0) != (axis != 1)
        for i in range(nu):
            for j in range(nv):
                a, b = base + i * (nv + 1) + j, base + (i + 1) * (nv + 1) + j
                quad = (a, b, b + 1, a, b + 1, a + 1)
                if flip:
                    quad = (a, b + 1, b, a, a + 1, b + 1)
                idx.extend(quad)
    return np.concatenate(verts), np.asarray(idx, dtype=int), np.concatenate(uvs), np.concatenate(norms)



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


def mean_rgb(path) -> tuple[int, int, int]:
    """The mean colour (sRGB 0-255) of a texture file, for views that draw a body in one colour.
    Read once per file."""
    return _mean_rgb(str(Path(path).resolve()))


@lru_cache(maxsize=256)
def _mean_rgb(path: str) -> tuple[int, int, int]:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read texture {path}")
    b, g, r = img.reshape(-1, 3).mean(axis=0)
    return int(round(r)), int(round(g)), int(round(b))


def visual_color(client_id: int, visual: MeshVisual) -> tuple[int, int, int]:
    """One sRGB colour for a mesh visual: its texture's mean times its rgba (the rgba alone
    without a texture or when the texture file is unknown)."""
    rgb = np.asarray(visual.rgba[:3], float) * 255.0
    path = None if visual.texture_id is None else texture_path(client_id, visual.texture_id)
    if path is not None:
        rgb = rgb * np.asarray(mean_rgb(path), float) / 255.0
    return tuple(int(v) for v in np.clip(np.round(rgb), 0, 255))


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
