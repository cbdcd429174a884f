"""The free rig's own body against a scene: the rig origin, the ONE X2's body and its two lens
bumps, as PyBullet collision bodies in the scene's client (built once per cell).

Geometry (:func:`camera_parts`, in the rig = flange frame):
    * ``rig_origin``: the rig (flange) origin, a 1 mm probe sphere (as :meth:`Scene.clearance`);
    * ``camera_body``: the URDF's ``camera_body`` collision box (113 x 13 x 46 mm) at its pose in
      the flange frame (``camera_mount_joint`` then ``camera_body_joint``);
    * ``lens_c1``, ``lens_c2``: each lens bump as one cylinder about the lens's optical axis, from
      the back of the URDF's lens visuals to the lens centre, of their largest radius (11.5 mm),
      at the lens pose of the calibration (``T_flange_lens``).

:class:`RigCollision` places them at a rig pose and asks PyBullet for the closest points to every
obstacle whose AABB comes within the query distance of theirs (getOverlappingObjects, then
getClosestPoints: exact for these primitives, to ~0.05 mm, tests/test_rig_body.py).
The bodies have no visual shape, but TinyRenderer draws collision-only bodies too: between
queries they wait far below the scene (:data:`PARK_Z_M`).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from twin.geometry import make_pose

#: The parts, in the order :meth:`RigCollision.distances` reports them.
RIG_PARTS = ("rig_origin", "camera_body", "lens_c1", "lens_c2")
#: Radius of the probe sphere at the rig origin (m); its distances are reported from the centre.
PROBE_RADIUS_M = 1e-3
#: Where the bodies wait between queries (m, world z): far below every scene.
PARK_Z_M = -100.0


@dataclass(frozen=True)
class RigPart:
    """One convex part of the rig: ``kind`` 'sphere' (size (r,)), 'box' (half extents) or
    'cylinder' (radius, length; axis z of the part frame), at ``T_rig_part``."""

    name: str
    kind: str
    size: tuple
    T_rig_part: np.ndarray

    def vertices(self) -> np.ndarray:
        """(8, 3) corners of the part's box (a cylinder's bounding box; a sphere's centre, 1 row),
        in the rig frame: the part lies inside their convex hull."""
        if self.kind == "sphere":
            return self.T_rig_part[:3, 3][None, :].copy()
        h = np.asarray(self.size if self.kind == "box" else (self.size[0], self.size[0], 0.5 * self.size[1]), float)
        c = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * h
        return c @ self.T_rig_part[:3, :3].T + self.T_rig_part[:3, 3]


def _origin(el) -> np.ndarray:
    o = el.find("origin")
    xyz = [0.0] * 3 if o is None else [float(v) for v in o.get("xyz", "0 0 0").split()]
    rpy = [0.0] * 3 if o is None else [float(v) for v in o.get("rpy", "0 0 0").split()]
    return make_pose(Rotation.from_euler("xyz", rpy), xyz)


def camera_parts(T_flange_lens, urdf_path=None) -> list[RigPart]:
    """The rig's parts (module docstring) from the URDF (default: the shipped A0509 + ONE X2) and
    the calibration's lens poses ``T_flange_lens`` (c1, c2)."""
    from twin.world.robot import URDF_RELATIVE, robots_dir

    path = Path(urdf_path) if urdf_path is not None else robots_dir() / URDF_RELATIVE
    root = ET.parse(path).getroot()
    joints = {j.find("child").get("link"): (j.find("parent").get("link"), _origin(j)) for j in root.iter("joint")}
    links = {ln.get("name"): ln for ln in root.iter("link")}

    def T_flange(link: str) -> np.ndarray:
        T = np.eye(4)
        while link != "link_6":
            if link not in joints:
                raise ValueError(f"{path}: link {link!r} is not fixed below link_6")
            link, T_parent_child = joints[link]
            T = T_parent_child @ T
        return T

    body = links["camera_body"].find("collision")
    box = body.find("geometry/box")
    if box is None:
        raise ValueError(f"{path}: camera_body: expected one collision box")
    parts = [RigPart("rig_origin", "sphere", (PROBE_RADIUS_M,), np.eye(4)),
             RigPart("camera_body", "box", tuple(0.5 * float(v) for v in box.get("size").split()),
                     T_flange("camera_body") @ _origin(body))]
    for i, name in enumerate(("lens_c1", "lens_c2")):
        r, z_back = 0.0, 0.0
        for vis in links[name].findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None or not mesh.get("filename", "").endswith("cylinder12.obj"):
                raise ValueError(f"{path}: {name}: expected visuals of the unit cylinder meshes/cylinder12.obj")
            sx, _, sz = (float(v) for v in mesh.get("scale").split())      # radius 1, height 1, centred
            z = float(_origin(vis)[2, 3])
            r, z_back = max(r, sx), min(z_back, z - 0.5 * sz)
        parts.append(RigPart(name, "cylinder", (r, -z_back),
                             np.asarray(T_flange_lens[i], float) @ make_pose(np.eye(3), [0.0, 0.0, 0.5 * z_back])))
    return parts


def box_room_clearance(parts, T_world_rig, lo, hi) -> float:
    """Distance (m) from the rig's parts at ``T_world_rig`` to the walls of the box room [lo, hi]
    (negative outside), from their vertices: exact for the boxes, for the cylinders their
    bounding boxes' (a convex part is nearest to a plane at a vertex)."""
    T = np.asarray(T_world_rig, float)
    best = math.inf
    for part in parts:
        v = part.vertices() @ T[:3, :3].T + T[:3, 3]
        best = min(best, float(np.min(np.minimum(v - np.asarray(lo, float), np.asarray(hi, float) - v))))
    return best                                   # (the probe sphere: its centre's distance)


class RigCollision:
    """The rig's parts as collision bodies in a scene's PyBullet client, for distance queries
    against the scene's obstacles (scripted occluders where :meth:`Scene.set_time` put them).

    Args:
        scene: a :class:`twin.world.scenes.Scene`.
        parts: :func:`camera_parts`.
        query_distance_m: distances beyond are reported as inf.
    """

    def __init__(self, scene, parts, query_distance_m: float = 0.3):
        import pybullet as p

        self._p, self.scene, self.parts = p, scene, list(parts)
        self.query_distance_m = float(query_distance_m)
        cid = scene.client_id
        self._bodies = []
        for part in self.parts:
            if part.kind == "sphere":
                col = p.createCollisionShape(p.GEOM_SPHERE, radius=part.size[0], physicsClientId=cid)
            elif part.kind == "box":
                col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(part.size), physicsClientId=cid)
            else:
                col = p.createCollisionShape(p.GEOM_CYLINDER, radius=part.size[0], height=part.size[1],
                                             physicsClientId=cid)
            self._bodies.append(p.createMultiBody(0.0, col, -1, basePosition=[0.0, 0.0, PARK_Z_M],
                                                  physicsClientId=cid))
        self._name_of = {b: n for n, b in scene.obstacles.items()}
        self._R_rig_part = Rotation.from_matrix(np.stack([pt.T_rig_part[:3, :3] for pt in self.parts]))
        self._t_rig_part = np.stack([pt.T_rig_part[:3, 3] for pt in self.parts])

    def _place(self, T_world_rig) -> None:
        p, cid = self._p, self.scene.client_id
        T = np.asarray(T_world_rig, float)
        quats = (Rotation.from_matrix(T[:3, :3]) * self._R_rig_part).as_quat().tolist()
        pos = (self._t_rig_part @ T[:3, :3].T + T[:3, 3]).tolist()
        for body, x, q in zip(self._bodies, pos, quats):
            p.resetBasePositionAndOrientation(body, x, q, physicsClientId=cid)

    def distances(self, T_world_rig, max_distance: float | None = None) -> list[tuple[str, float, str | None]]:
        """[(part, distance to the nearest obstacle (m, negative inside), that obstacle)] at the
        rig pose, in :data:`RIG_PARTS` order; (part, inf, None) when nothing is within
        ``max_distance`` (default: the query distance)."""
        p, cid = self._p, self.scene.client_id
        qd = self.query_distance_m if max_distance is None else float(max_distance)
        self._place(T_world_rig)
        out = []
        for part, body in zip(self.parts, self._bodies):
            lo, hi = p.getAABB(body, physicsClientId=cid)
            near = p.getOverlappingObjects([x - qd for x in lo], [x + qd for x in hi], physicsClientId=cid) or ()
            best, obj = math.inf, None
            for b in sorted({o[0] for o in near if o[0] in self._name_of}):
                for pt in p.getClosestPoints(body, b, distance=qd, physicsClientId=cid):
                    d = pt[8] + (PROBE_RADIUS_M if part.name == "rig_origin" else 0.0)
                    if d < best:
                        best, obj = d, self._name_of[b]
            out.append((part.name, best, obj))
        self._park()
        return out

    def _park(self) -> None:
        """Back out of every view: TinyRenderer draws collision-only bodies too."""
        p, cid = self._p, self.scene.client_id
        for body in self._bodies:
            p.resetBasePositionAndOrientation(body, [0.0, 0.0, PARK_Z_M], [0.0, 0.0, 0.0, 1.0], physicsClientId=cid)

    def closest(self, T_world_rig) -> tuple[float, str | None, str | None]:
        """(distance (m), part, obstacle) of the rig's part nearest to an obstacle; (inf, None,
        None) beyond the query distance."""
        part, d, obj = min(self.distances(T_world_rig), key=lambda x: x[1])
        return (d, part, obj) if obj is not None else (math.inf, None, None)

    def clearance(self, T_world_rig, max_distance: float = 20.0) -> float:
        """Distance (m) from the whole rig (every part) to the nearest obstacle, up to ``max_distance``."""
        return min(min(d for _, d, _ in self.distances(T_world_rig, max_distance)), float(max_distance))

    def close(self) -> None:
        """Remove the bodies from the client (a closed scene's client removes them itself)."""
        p = self._p
        for b in self._bodies:
            try:
                p.removeBody(b, physicsClientId=self.scene.client_id)
            except p.error:
                pass
        self._bodies = []
