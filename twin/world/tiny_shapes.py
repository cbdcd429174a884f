"""Triangle meshes of PyBullet's primitive visual shapes as TinyRenderer draws them, for renderers
other than PyBullet's own (read in bullet3's ``TinyRendererVisualShapeConverter``, ``btShapeHull``,
``HullLibrary`` and ``ShapeData.h``):

* box: the textured unit cube of ``ShapeData.h`` (24 vertices, face normals, UVs of a cube-map
  cross) scaled by the half extents;
* sphere: the convex hull of the sphere's support points in btShapeHull's 42 directions (an
  icosphere of 80 triangles);
* cylinder, capsule: two rings of 32 points at +-length/2 (a capsule adds its two poles), a convex
  hull shape with a 1 mm margin, tessellated as the sphere is: the hull of its support points in
  the same 42 directions (coarse: TinyRenderer's capsule has no round caps);
* convex shapes get smooth normals ``normalize(position)`` and UVs ``(atan2(n_x, n_z) / 2 pi + 1/2,
  n_y / 2 + 1/2)``;
* plane: one 256 m square quad at z = 0 (TinyRenderer ignores the plane's normal and offset), UVs
  0-128, with TinyRenderer's 1024 x 1024 two-by-two checker texture (1 m squares);
* binary STL files: one triangle per facet with the facet normal, UV 1/2 (other STL files are not
  drawn, as by TinyRenderer).

Every mesh is unindexed: (vertices (3M, 3), normals (3M, 3), uvs (3M, 2)) float64, in the shape's
frame, counter-clockwise seen from outside.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

#: btShapeHull's sample directions (NUM_UNITSPHERE_POINTS = 42), in its order.
UNIT_SPHERE_POINTS = np.array([
    (0.000000, -0.000000, -1.000000), (0.723608, -0.525725, -0.447219), (-0.276388, -0.850649, -0.447219),
    (-0.894426, -0.000000, -0.447216), (-0.276388, 0.850649, -0.447220), (0.723608, 0.525725, -0.447219),
    (0.276388, -0.850649, 0.447220), (-0.723608, -0.525725, 0.447219), (-0.723608, 0.525725, 0.447219),
    (0.276388, 0.850649, 0.447219), (0.894426, 0.000000, 0.447216), (-0.000000, 0.000000, 1.000000),
    (0.425323, -0.309011, -0.850654), (-0.162456, -0.499995, -0.850654), (0.262869, -0.809012, -0.525738),
    (0.425323, 0.309011, -0.850654), (0.850648, -0.000000, -0.525736), (-0.525730, -0.000000, -0.850652),
    (-0.688190, -0.499997, -0.525736), (-0.162456, 0.499995, -0.850654), (-0.688190, 0.499997, -0.525736),
    (0.262869, 0.809012, -0.525738), (0.951058, 0.309013, 0.000000), (0.951058, -0.309013, 0.000000),
    (0.587786, -0.809017, 0.000000), (0.000000, -1.000000, 0.000000), (-0.587786, -0.809017, 0.000000),
    (-0.951058, -0.309013, -0.000000), (-0.951058, 0.309013, -0.000000), (-0.587786, 0.809017, -0.000000),
    (-0.000000, 1.000000, -0.000000), (0.587786, 0.809017, -0.000000), (0.688190, -0.499997, 0.525736),
    (-0.262869, -0.809012, 0.525738), (-0.850648, 0.000000, 0.525736), (-0.262869, 0.809012, 0.525738),
    (0.688190, 0.499997, 0.525736), (0.525730, 0.000000, 0.850652), (0.162456, -0.499995, 0.850654),
    (-0.425323, -0.309011, 0.850654), (-0.425323, 0.309011, 0.850654), (0.162456, 0.499995, 0.850654),
])

#: ShapeData.h's cube_vertices_textured: position (+-1), normal, uv per vertex.
_CUBE = np.array([
    (-1, -1, 1, 0, 0, 1, 0.75, 0.25), (1, -1, 1, 0, 0, 1, 1, 0.25), (1, 1, 1, 0, 0, 1, 1, 0),
    (-1, 1, 1, 0, 0, 1, 0.75, 0),
    (-1, -1, -1, 0, 0, -1, 0.5, 0.25), (1, -1, -1, 0, 0, -1, 0.25, 0.25), (1, 1, -1, 0, 0, -1, 0.25, 0),
    (-1, 1, -1, 0, 0, -1, 0.5, 0),
    (-1, -1, -1, -1, 0, 0, 0.5, 0), (-1, 1, -1, -1, 0, 0, 0.75, 0), (-1, 1, 1, -1, 0, 0, 0.75, 0.25),
    (-1, -1, 1, -1, 0, 0, 0.5, 0.25),
    (1, -1, -1, 1, 0, 0, 0.25, 0.5), (1, 1, -1, 1, 0, 0, 0.25, 0.25), (1, 1, 1, 1, 0, 0, 0, 0.25),
    (1, -1, 1, 1, 0, 0, 0, 0.5),
    (-1, -1, -1, 0, -1, 0, 0.25, 0.5), (-1, -1, 1, 0, -1, 0, 0.25, 0.25), (1, -1, 1, 0, -1, 0, 0.5, 0.25),
    (1, -1, -1, 0, -1, 0, 0.5, 0.5),
    (-1, 1, -1, 0, 1, 0, 0, 0), (-1, 1, 1, 0, 1, 0, 0, 0.25), (1, 1, 1, 0, 1, 0, 0.25, 0.25),
    (1, 1, -1, 0, 1, 0, 0.25, 0),
], dtype=float)
_CUBE_INDICES = np.array([0, 1, 2, 0, 2, 3, 6, 5, 4, 7, 6, 4, 10, 9, 8, 11, 10, 8, 12, 13, 14, 12, 14, 15,
                          18, 17, 16, 19, 18, 16, 20, 21, 22, 20, 22, 23])

_RING_STEPS = 32        # TinyRenderer's cylinder / capsule rings
HULL_MARGIN_M = 0.001   # the convex hull shape's collision margin (m): PyBullet keeps 1 mm around a hull
_NORMAL_EPSILON = 0.001  # HullLibrary's duplicate-vertex tolerance, relative to the extent per axis

#: The plane's half size (m) and UV range; its checker texture size and colour.
PLANE_HALF_M = 128.0
CHECKER_SIZE = 1024
CHECKER_RGB = (173, 199, 255)


def _frozen(*arrays):
    for a in arrays:
        a.setflags(write=False)
    return arrays


def box(half_extents):
    """TinyRenderer's box of half extents (3,)."""
    h = np.asarray(half_extents, float)
    c = _CUBE[_CUBE_INDICES]
    return _frozen(c[:, :3] * h, c[:, 3:6].copy(), c[:, 6:8].copy())


def _unit(d):
    """btVector3::normalize (multiplication by the reciprocal length)."""
    d = np.asarray(d, float)
    n = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    return d * (1.0 / n)[:, None]


def _cleanup(points):
    """HullLibrary::CleanupVertices: points within _NORMAL_EPSILON of the extent on every axis are
    one (the one farther from the centre of the bounding box is kept)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    ext = hi - lo
    if np.any(ext < 1e-6):
        raise ValueError("degenerate shape")  # cannot happen for the shapes built here
    recip = 1.0 / ext
    centre = (ext * 0.5 + lo) * recip
    kept = []
    for q in points * recip:
        for j, v in enumerate(kept):
            if np.all(np.abs(v - q) < _NORMAL_EPSILON):
                if np.sum((q - centre) ** 2) > np.sum((v - centre) ** 2):
                    kept[j] = q
                break
        else:
            kept.append(q)
    return np.asarray(kept) * ext


def _hull_mesh(support_points):
    """btShapeHull of support points: their convex hull, triangles counter-clockwise from
    outside, with TinyRenderer's smooth normals and spherical UVs."""
    from scipy.spatial import ConvexHull

    P = _cleanup(support_points)
    hull = ConvexHull(P)
    tris = hull.simplices.copy()
    a, b, c = P[tris[:, 0]], P[tris[:, 1]], P[tris[:, 2]]
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) > 0
    tris[~outward] = tris[~outward][:, [0, 2, 1]]
    V = P[tris.ravel()]
    N = _unit(V)
    uv = np.stack([np.arctan2(N[:, 0], N[:, 2]) / (2 * np.pi) + 0.5, N[:, 1] * 0.5 + 0.5], axis=1)
    return _frozen(V, N, uv)


@lru_cache(maxsize=256)
def sphere(radius: float):
    """TinyRenderer's sphere: the hull of radius * the 42 unit directions."""
    return _hull_mesh(float(radius) * _unit(UNIT_SPHERE_POINTS))


@lru_cache(maxsize=256)
def cylinder(radius: float, length: float, capsule: bool = False):
    """TinyRenderer's cylinder (or capsule) along z, centred at the origin."""
    r, h = float(radius), float(length)
    pts = []
    for i in range(_RING_STEPS):
        ang = 2.0 * np.pi * (i / _RING_STEPS)
        x, y = r * np.sin(ang), r * np.cos(ang)
        pts += [(x, y, h / 2.0), (x, y, -h / 2.0)]
    if capsule:
        pts += [(0.0, 0.0, h / 2.0 + r), (0.0, 0.0, -h / 2.0 - r)]
    pts = np.asarray(pts)
    d = UNIT_SPHERE_POINTS
    dots = pts[:, 0][:, None] * d[:, 0] + pts[:, 1][:, None] * d[:, 1] + pts[:, 2][:, None] * d[:, 2]
    support = pts[np.argmax(dots, axis=0)] + HULL_MARGIN_M * _unit(d)  # first maximum, as btVector3::maxDot
    return _hull_mesh(support)


def capsule(radius: float, length: float):
    """TinyRenderer's capsule along z (length between the ring centres)."""
    return cylinder(radius, length, capsule=True)


@lru_cache(maxsize=1)
def plane():
    """TinyRenderer's plane quad (z = 0, normal +z)."""
    s = PLANE_HALF_M
    quad = np.array([(s, -s), (s, s), (-s, s), (-s, -s)])
    uvq = np.array([(s, s), (0.0, s), (0.0, 0.0), (s, 0.0)])
    idx = [0, 1, 2, 0, 2, 3]
    V = np.c_[quad[idx], np.zeros(6)]
    N = np.tile([0.0, 0.0, 1.0], (6, 1))
    return _frozen(V, N, uvq[idx].copy())


@lru_cache(maxsize=1)
def checker_texture() -> np.ndarray:
    """The plane's texture as TinyRenderer holds it before its vertical flip: (1024, 1024, 3) RGB
    uint8, row j = texel row j; white except the quadrants where (column < 512) == (row < 512)."""
    n = CHECKER_SIZE
    a = np.arange(n) < n // 2
    img = np.full((n, n, 3), 255, np.uint8)
    img[a[:, None] == a[None, :]] = CHECKER_RGB
    img.setflags(write=False)
    return img


def load_stl(path):
    """A binary STL file as TinyRenderer reads it, or None (not a binary STL: TinyRenderer draws
    nothing)."""
    return _load_stl(str(Path(path).resolve()))


@lru_cache(maxsize=64)
def _load_stl(path: str):
    data = Path(path).read_bytes()
    if len(data) < 84:
        return None
    n = int(np.frombuffer(data, "<i4", 1, 80)[0])
    if n <= 0 or len(data) != 84 + 50 * n:
        return None
    rec = np.frombuffer(data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), n, 84)
    V = rec["v"].reshape(-1, 3).astype(float)
    N = np.repeat(rec["n"].astype(float), 3, axis=0)
    UV = np.full((3 * n, 2), 0.5)
    return _frozen(V, N, UV)
