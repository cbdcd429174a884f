"""Scenes of the twin: builders in code, parameters in data (``twin/data/scenes/<name>.yaml``).

Scenes: ``lab`` (the real cell: the arm on a table in a 6 x 5 x 3 m lab with furniture, shelves,
posters), ``lab_people`` (lab + four person-sized occluders on scripted paths, real experiment 5),
``hall`` (real experiment 6: depth range ~1-20 m, metal and glass-like objects, ceiling lights
switched off and on at given iterations) and ``house`` (the paper's simulation protocol: several
rooms with furniture, decorations and lights; no robot).

World frame: z up, the floor at ``floor_z`` (0). Every surface is a static body whose visual is an
in-memory ``GEOM_MESH`` with explicit UVs in metres / ``tile_m`` (so textures tile at a chosen
physical scale, 1 texel ~ tile_m / 512) and whose collision shape is one ``GEOM_BOX`` per part
(for ``getClosestPoints`` safety checks and :meth:`Scene.clearance`). Textures come from
:mod:`twin.world.textures`, deterministic from the scene seed.

Lighting: TinyRenderer has one directional light plus an ambient term whose effect depends only
on surface normals, never on the viewpoint (see :mod:`twin.world.renderer`), so brightness stays
constant when the camera moves. "Ceiling lights off" in the hall therefore means lower ambient and
diffuse coefficients from the given iteration on (:meth:`Scene.light_at`). TinyRenderer's specular
term is view-independent too and global to a render call, and it has no transparency: the hall's
"specular" objects are metal textures with baked highlights and its "transparent" panels are
light, low-contrast glass textures in dark frames; specular stays 0.

YAML format ``twin-scene/1`` (units m and deg; see ``lab.yaml`` for a commented example); a file
may name a ``base`` scene whose parameters it extends (dicts merge, lists are replaced).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import zlib
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from twin.world.catalog import (SCENE_FORMAT, SCENE_NAMES, SceneError, yaw_pose,  # noqa: F401 - the scene files
                                base_pose_from_params, scene_params, scenes_dir)
from twin.world.meshes import (ALL_FACES, MeshVisual, box_mesh, mesh_of, register_mesh, register_texture,
                               visual_color)
from twin.world.settings import LightSettings
from twin.world.textures import TEXTURE_VERSION, texture_file

#: Texture variants per kind in a scene (bounds the number of distinct textures to generate; each
#: body also gets its own random UV offset, so bodies sharing a variant still look different).
TEXTURE_VARIANTS = 3
TEXTURE_VARIANTS_BY_KIND = {"poster": 6}
#: "Lights off" without an explicit ``light_schedule.off`` block: these factors on the scene light
#: (the hall's ratios: ambient 0.6 -> 0.3, diffuse 0.5 -> 0.15).
DEFAULT_OFF_FACTORS = {"ambient": 0.5, "diffuse": 0.3, "specular": 0.0}



# --------------------------------------------------------------------------------------------
# Meshes with explicit UVs
# --------------------------------------------------------------------------------------------

def add_textured_body(client_id: int, parts, texture_id: int | None, T_world_body, tile_m: float = 1.0,
                      uv_offset=(0.0, 0.0), max_cell_m: float = 2.0, rgba=(1.0, 1.0, 1.0, 1.0),
                      collision: bool = True) -> int:
    """A static body made of axis-aligned boxes (in the body frame) sharing one tiled texture.

    Args:
        parts: [(half_extents, center)] or [(half_extents, center, faces)] boxes in the body frame.
        texture_id: a ``p.loadTexture`` id or None (plain colour).
        T_world_body: 4x4 pose of the body frame.
        tile_m: metres per texture repeat.
        collision: one GEOM_BOX collision shape per part (for getClosestPoints).

    Returns:
        The body unique id.
    """
    vs, ids, uvs, ns = [], [], [], []
    off = 0
    for part in parts:
        he, ce = part[0], part[1]
        v, i, uv, n = box_mesh(he, ce, tile_m, uv_offset, max_cell_m, part[2] if len(part) > 2 else ALL_FACES)
        vs.append(v)
        ids.append(i + off)
        uvs.append(uv)
        ns.append(n)
        off += len(v)
    V, I, UV, N = np.concatenate(vs), np.concatenate(ids), np.concatenate(uvs), np.concatenate(ns)
    vis = p.createVisualShape(p.GEOM_MESH, vertices=V.tolist(), indices=I.tolist(), uvs=UV.tolist(),
                              normals=N.tolist(), rgbaColor=list(rgba), physicsClientId=client_id)
    col = -1
    if collision:
        if len(parts) == 1:
            he, ce = parts[0][:2]
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(map(float, he)),
                                         collisionFramePosition=list(map(float, ce)), physicsClientId=client_id)
        else:
            col = p.createCollisionShapeArray(
                [p.GEOM_BOX] * len(parts), halfExtents=[list(map(float, q[0])) for q in parts],
                collisionFramePositions=[list(map(float, q[1])) for q in parts], physicsClientId=client_id)
    T = np.asarray(T_world_body, dtype=float)
    quat = Rotation.from_matrix(T[:3, :3]).as_quat()
    body = p.createMultiBody(0.0, col, vis, basePosition=T[:3, 3].tolist(), baseOrientation=quat.tolist(),
                             physicsClientId=client_id)
    if texture_id is not None:
        p.changeVisualShape(body, -1, textureUniqueId=texture_id, physicsClientId=client_id)
    register_mesh(client_id, body, MeshVisual(V, I, UV, N, texture_id, tuple(map(float, rgba))))
    return body


# --------------------------------------------------------------------------------------------
# Furniture: parts in the object frame (origin at the centre of the footprint, on the floor;
# the "front" of shelves, chairs, sofas, beds faces local +y; yaw_deg turns it).
# --------------------------------------------------------------------------------------------


def _b(sx, sy, sz, cx, cy, cz, faces=None):
    if faces is None:
        return ((sx / 2.0, sy / 2.0, sz / 2.0), (cx, cy, cz))
    return ((sx / 2.0, sy / 2.0, sz / 2.0), (cx, cy, cz), faces)


def _furniture_groups(obj: dict) -> list:
    """[(suffix, default texture kind, parts)] of one object description."""
    t = obj.get("type", "box")
    sx, sy, sz = (float(v) for v in obj["size_m"])
    if t in ("box", "cabinet", "machine", "pillar", "crate", "panel", "lamp", "rug", "counter", "tv"):
        kind = {"machine": "metal", "pillar": "concrete", "lamp": "lamp", "rug": "fabric", "tv": "dark",
                "panel": "poster", "crate": "wood"}.get(t, "wood")
        return [("", kind, [_b(sx, sy, sz, 0, 0, sz / 2)])]
    if t in ("table", "desk", "workbench"):
        th, lg = 0.04, 0.05
        parts = [_b(sx, sy, th, 0, 0, sz - th / 2)]
        for ix in (-1, 1):
            for iy in (-1, 1):
                parts.append(_b(lg, lg, sz - th, ix * (sx / 2 - lg), iy * (sy / 2 - lg), (sz - th) / 2))
        return [("", "wood", parts)]
    if t in ("shelf", "rack"):
        th = 0.025 if t == "shelf" else 0.05
        n = int(obj.get("shelves", 4))
        parts = [_b(th, sy, sz, -sx / 2 + th / 2, 0, sz / 2), _b(th, sy, sz, sx / 2 - th / 2, 0, sz / 2)]
        if t == "shelf":
            parts.append(_b(sx, 0.015, sz, 0, -sy / 2 + 0.0075, sz / 2))
        levels = [0.05 + i * (sz - 0.05) / n for i in range(n + 1)]
        for z in levels:
            parts.append(_b(sx - 2 * th, sy, 0.025, 0, 0, min(z, sz - 0.0125)))
        groups = [("", "wood" if t == "shelf" else "metal", parts)]
        if obj.get("books", True):
            books = []
            gap = (sz - 0.05) / n
            for z in levels[:-1]:
                books.append(_b(sx - 2 * th - 0.04, sy * 0.75, gap * 0.7, 0, sy * 0.1, z + 0.0125 + gap * 0.35))
            groups.append(("_books", "books" if t == "shelf" else "wood", books))
        return groups
    if t == "chair":
        seat_h, th, lg = 0.45, 0.05, 0.04
        parts = [_b(sx, sy, th, 0, 0, seat_h - th / 2), _b(sx, 0.04, sz - seat_h, 0, -sy / 2 + 0.02, (sz + seat_h) / 2)]
        for ix in (-1, 1):
            for iy in (-1, 1):
                parts.append(_b(lg, lg, seat_h - th, ix * (sx / 2 - lg), iy * (sy / 2 - lg), (seat_h - th) / 2))
        return [("", "wood", parts)]
    if t == "sofa":
        base_h, back_d, arm_w = 0.42, 0.2, 0.18
        parts = [_b(sx, sy, base_h, 0, 0, base_h / 2), _b(sx, back_d, sz, 0, -sy / 2 + back_d / 2, sz / 2)]
        for ix in (-1, 1):
            parts.append(_b(arm_w, sy - back_d, 0.62, ix * (sx / 2 - arm_w / 2), back_d / 2, 0.31))
        return [("", "fabric", parts)]
    if t == "bed":
        frame_h = 0.3
        frame = [_b(sx, sy, frame_h, 0, 0, frame_h / 2), _b(sx, 0.06, sz, 0, sy / 2 - 0.03, sz / 2)]
        mattress = [_b(sx - 0.06, sy - 0.1, 0.22, 0, -0.02, frame_h + 0.11)]
        pillows = [_b(sx * 0.38, 0.4, 0.12, ix * sx * 0.22, sy / 2 - 0.3, frame_h + 0.28) for ix in (-1, 1)]
        return [("", "wood", frame), ("_mattress", "fabric", mattress), ("_pillows", "fabric", pillows)]
    if t == "plant":
        pot = min(0.35, sx)
        return [("", "dark", [_b(pot, pot, 0.35, 0, 0, 0.175)]),
                ("_foliage", "foliage", [_b(sx, sy, sz - 0.35, 0, 0, 0.35 + (sz - 0.35) / 2)])]
    if t == "glass_panel":
        fr = 0.05
        frame = [_b(sx, sy, fr, 0, 0, fr / 2), _b(sx, sy, fr, 0, 0, sz - fr / 2),
                 _b(fr, sy, sz, -sx / 2 + fr / 2, 0, sz / 2), _b(fr, sy, sz, sx / 2 - fr / 2, 0, sz / 2)]
        pane = [_b(sx - 2 * fr, sy * 0.4, sz - 2 * fr, 0, 0, sz / 2)]
        return [("", "dark", frame), ("_glass", "glass", pane)]
    if t == "tank":
        return [("", "metal", [_b(sx, sy, sz, 0, 0, sz / 2), _b(sx * 0.7, sy * 0.7, 0.1, 0, 0, sz + 0.05)])]
    if t == "person":
        legs_h, torso_h, head_h = 0.85, 0.6, 0.25
        body = [_b(0.24, 0.36, legs_h, 0, 0, legs_h / 2), _b(0.26, 0.46, torso_h, 0, 0, legs_h + torso_h / 2)]
        body += [_b(0.1, 0.09, 0.6, 0, iy * 0.28, legs_h + torso_h - 0.3) for iy in (-1, 1)]
        head = [_b(0.22, 0.18, head_h, 0, 0, legs_h + torso_h + 0.02 + head_h / 2)]
        return [("", "fabric", body), ("_head", "skin", head)]
    raise SceneError(f"object {obj.get('name')!r}: unknown type {t!r}")


# --------------------------------------------------------------------------------------------
# People on scripted paths
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PersonPath:
    """A polyline path walked at constant speed: closed loops repeat, open paths go back and forth.

    The pose at time t depends on t only (s = phase + speed * t along the path)."""

    points: tuple
    speed_mps: float
    phase_m: float = 0.0
    closed: bool = True

    def _geometry(self):
        P = np.asarray(self.points, dtype=float)
        if self.closed:
            P = np.vstack([P, P[:1]])
        seg = np.diff(P, axis=0)
        lens = np.linalg.norm(seg, axis=1)
        return P, seg, lens, np.concatenate([[0.0], np.cumsum(lens)])

    @property
    def length_m(self) -> float:
        return float(self._geometry()[3][-1])

    def pose_xy_yaw(self, t_s: float) -> tuple[float, float, float]:
        """(x, y, heading yaw in rad) at time t."""
        P, seg, lens, cum = self._geometry()
        L = cum[-1]
        s = self.phase_m + self.speed_mps * float(t_s)
        forward = True
        if self.closed:
            s = s % L
        else:
            s = s % (2 * L)
            if s > L:
                s, forward = 2 * L - s, False
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(lens) - 1))
        f = (s - cum[i]) / lens[i] if lens[i] > 0 else 0.0
        xy = P[i] + f * seg[i]
        d = seg[i] if forward else -seg[i]
        return float(xy[0]), float(xy[1]), float(math.atan2(d[1], d[0]))


# --------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------


@dataclass
class Scene:
    """A built scene in one PyBullet client (see the module docstring).

    Attributes:
        name, seed, overrides: what built it (``spec`` replays it in another client).
        params: the merged parameters.
        T_world_base: pose of the A0509 base (on the table/pedestal top), None without a robot.
        floor_z: floor height (m).
        table_top_z: top of the robot's table/pedestal, None if none.
        table_xy_box: ((xmin, ymin), (xmax, ymax)) of the table/pedestal top in the world, or None.
        cell_box: (min xyz, max xyz) world bounds the rig must stay in.
        free_box: (min xyz, max xyz) where free-flying rig poses may be sampled (house: the
            first room of ``free_boxes``).
        free_boxes: {room name: (min xyz, max xyz)}.
        obstacles: {name: body id} of every static or scripted body (table, walls, furniture, people).
        time_s: the scene time last set by :meth:`set_time`.
    """

    name: str
    seed: int
    overrides: dict
    params: dict
    client_id: int
    T_world_base: np.ndarray | None
    floor_z: float
    table_top_z: float | None
    table_xy_box: tuple | None
    cell_box: tuple
    free_box: tuple
    free_boxes: dict
    obstacles: dict
    people: dict = field(default_factory=dict)  # name -> (PersonPath, [body ids])
    time_s: float = 0.0
    base_light: LightSettings = field(default_factory=LightSettings)
    _probe: int | None = None

    @property
    def arm_finish(self) -> str:
        """The arm's paint finish in this scene (the scene field ``arm_finish``, 'white' by default)."""
        return str(self.params.get("arm_finish", "white"))

    @property
    def spec(self) -> tuple:
        """(name, seed, overrides): enough to rebuild the same scene in another client."""
        return (self.name, self.seed, copy.deepcopy(self.overrides))

    def set_time(self, t_s: float) -> None:
        """Move the scripted occluders to their poses at time ``t_s`` (a function of t only)."""
        self.time_s = float(t_s)
        for path, bodies in self.people.values():
            x, y, yaw = path.pose_xy_yaw(self.time_s)
            q = Rotation.from_euler("z", yaw).as_quat().tolist()
            for b in bodies:
                p.resetBasePositionAndOrientation(b, [x, y, self.floor_z], q, physicsClientId=self.client_id)

    def light_at(self, iteration: int) -> LightSettings:
        """The light at servo iteration ``iteration``: the scene light, or from the latest
        ``light_schedule.events`` entry at or before ``iteration`` with state 'off' on, the
        schedule's ``off`` coefficients (default: :data:`DEFAULT_OFF_FACTORS` times the scene's).
        In TinyRenderer "lights off" can only mean lower ambient/diffuse coefficients."""
        sch = self.params.get("light_schedule") or {}
        state = "on"
        for ev in sorted(sch.get("events", []), key=lambda e: e["iteration"]):
            if int(iteration) >= int(ev["iteration"]):
                state = ev["state"]
        state = {True: "on", False: "off"}.get(state, state)  # unquoted YAML on/off are booleans
        if state == "on":
            return self.base_light
        if state != "off":
            raise SceneError(f"scene {self.name}: light_schedule state must be 'on' or 'off', got {state!r}")
        off = sch.get("off", sch.get(False))
        d = self.base_light.to_dict()
        if off is None:  # no "off" block: the default dimming
            off = {k: d[k] * f for k, f in DEFAULT_OFF_FACTORS.items()}
        d.update({k: off[k] for k in ("ambient", "diffuse", "specular", "color", "direction") if k in off})
        return LightSettings.from_dict(d)

    def _probe_body(self) -> int:
        if self._probe is None:
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=1e-3, physicsClientId=self.client_id)
            self._probe = p.createMultiBody(0.0, col, -1, basePosition=[0, 0, -100], physicsClientId=self.client_id)
        return self._probe

    def clearance(self, p_world, max_distance: float = 20.0, exclude=()) -> float:
        """Distance (m) from a point to the nearest obstacle (negative inside one), up to
        ``max_distance`` (returned when nothing is nearer). Uses getClosestPoints with a 1 mm sphere."""
        probe = self._probe_body()
        cid = self.client_id
        p.resetBasePositionAndOrientation(probe, list(map(float, p_world)), [0, 0, 0, 1], physicsClientId=cid)
        best = float(max_distance)
        for name, body in self.obstacles.items():
            if name in exclude:
                continue
            pts = p.getClosestPoints(probe, body, distance=best, physicsClientId=cid)
            for pt in pts:
                best = min(best, pt[8] + 1e-3)
        # back out of every view: TinyRenderer draws collision-only bodies too
        p.resetBasePositionAndOrientation(probe, [0, 0, -100], [0, 0, 0, 1], physicsClientId=cid)
        return best

    def visual_meshes(self) -> list[dict]:
        """Every body's visual mesh as plain data, for 3D views (nothing refers to the client).

        Returns:
            One dict per body in creation order: ``name``; ``vertices`` (N, 3) and ``normals``
            (N, 3) float32 in the body frame; ``triangles`` (M, 3) uint32; ``rgb``: one sRGB colour
            (:func:`twin.world.meshes.visual_color`); ``T_world_body`` (4x4) now; ``person``: the
            person it belongs to (it moves with :meth:`set_time`), else None.
        """
        from twin.geometry import invert, pose_from_quat

        cid = self.client_id
        person_of = {b: name for name, (_, bodies) in self.people.items() for b in bodies}
        out = []
        for name, body in self.obstacles.items():
            mv = mesh_of(cid, body)
            if mv is None:
                continue
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
            inertial = p.getDynamicsInfo(body, -1, physicsClientId=cid)
            T = pose_from_quat(pos, orn) @ invert(pose_from_quat(inertial[3], inertial[4]))
            out.append({"name": name, "vertices": np.asarray(mv.vertices, np.float32),
                        "normals": np.asarray(mv.normals, np.float32),
                        "triangles": np.asarray(mv.indices, np.uint32).reshape(-1, 3),
                        "rgb": visual_color(cid, mv), "T_world_body": T, "person": person_of.get(body)})
        return out

    def describe(self) -> dict:
        """JSON-able description for run summaries."""
        def box(b):
            return None if b is None else [np.asarray(b[0]).tolist(), np.asarray(b[1]).tolist()]

        return {
            "name": self.name,
            "seed": self.seed,
            "overrides": self.overrides,
            "format": SCENE_FORMAT,
            "params_sha1": hashlib.sha1(json.dumps(self.params, sort_keys=True, default=str).encode()).hexdigest(),
            "texture_version": TEXTURE_VERSION,
            "texture_scale": float(self.params.get("texture_scale", 1.0)),
            "texture_detail": float(self.params.get("texture_detail", 0.0)),
            "room_scale": float(self.params.get("room_scale", 1.0)),
            "wall_panels": self.params.get("wall_panels"),
            "T_world_base": None if self.T_world_base is None else self.T_world_base.tolist(),
            "floor_z": self.floor_z,
            "table_top_z": self.table_top_z,
            "table_xy_box": box(self.table_xy_box),
            "cell_box": box(self.cell_box),
            "free_box": box(self.free_box),
            "free_boxes": {k: box(v) for k, v in self.free_boxes.items()},
            "obstacles": sorted(self.obstacles),
            "light": self.base_light.to_dict(),
            "light_schedule": self.params.get("light_schedule"),
            "people": {k: {"points": [list(q) for q in v[0].points], "speed_mps": v[0].speed_mps,
                           "phase_m": v[0].phase_m, "closed": v[0].closed} for k, v in self.people.items()},
        }


class _Builder:
    def __init__(self, client_id: int, seed: int, params: dict):
        self.cid = client_id
        self.seed = int(seed)
        self.params = params
        self.textures: dict = {}
        self.obstacles: dict = {}
        #: every tile_m is multiplied by this (the texture's lowest frequency is one cycle per tile)
        self.texture_scale = float(params.get("texture_scale", 1.0))
        if not (math.isfinite(self.texture_scale) and self.texture_scale > 0):
            raise SceneError(f"scene {params.get('name')}: field 'texture_scale': expected a positive number, "
                             f"got {params.get('texture_scale')!r}")
        #: surface detail of every texture (twin.world.textures: 0 today's spectra, 1 version 1's)
        self.texture_detail = float(params.get("texture_detail", 0.0))

    def _h(self, *parts) -> int:
        return zlib.crc32("/".join(str(x) for x in (self.seed, *parts)).encode()) & 0x7FFFFFFF

    def texture(self, spec: dict, owner: str):
        kind = spec["kind"]
        nvar = TEXTURE_VARIANTS_BY_KIND.get(kind, TEXTURE_VARIANTS)
        variant = spec.get("variant", zlib.crc32(owner.encode()) % nvar)
        size = int(spec.get("size", 512))
        blur = spec.get("blur_px")
        gain = float(spec.get("gain", 1.0))
        key = (kind, variant, size, blur, gain)
        if key not in self.textures:
            path = texture_file(self._h("tex", kind, variant), kind, size, blur, self.texture_detail, gain)
            self.textures[key] = p.loadTexture(str(path), physicsClientId=self.cid)
            register_texture(self.cid, self.textures[key], path)
        return self.textures[key], float(spec.get("tile_m", 1.0)) * self.texture_scale

    def body(self, name: str, parts, tex_spec: dict, T_world_body, obstacle: bool = True) -> int:
        if name in self.obstacles:
            raise SceneError(f"scene {self.params['name']}: duplicate body name {name!r}")
        tid, tile = self.texture(tex_spec, name)
        rng = np.random.default_rng(self._h("uv", name))
        off = tuple(rng.uniform(0.0, tile, 2))
        b = add_textured_body(self.cid, parts, tid, T_world_body, tile, off,
                              max_cell_m=float(self.params.get("max_cell_m", 2.0)))
        if obstacle:
            self.obstacles[name] = b
        return b

    # -- elements -----------------------------------------------------------------------------

    def shell(self):
        sh = self.params["shell"]
        lo, hi = np.asarray(sh["min_m"], float), np.asarray(sh["max_m"], float)
        t = float(sh.get("wall_thickness_m", 0.2))
        tex = sh["textures"]
        c = (lo + hi) / 2
        ext = hi - lo
        I = np.eye(4)
        # Only the inward faces are visible (meshes); the collision boxes are whole slabs.
        self.body("floor", [_b(ext[0] + 2 * t, ext[1] + 2 * t, t, c[0], c[1], lo[2] - t / 2, ("+z",))], tex["floor"], I)
        self.body("ceiling", [_b(ext[0] + 2 * t, ext[1] + 2 * t, t, c[0], c[1], hi[2] + t / 2, ("-z",))],
                  tex["ceiling"], I)
        walls = tex["walls"]
        self.body("wall_west", [_b(t, ext[1], ext[2], lo[0] - t / 2, c[1], c[2], ("+x",))], walls, I)
        self.body("wall_east", [_b(t, ext[1], ext[2], hi[0] + t / 2, c[1], c[2], ("-x",))], walls, I)
        self.body("wall_south", [_b(ext[0] + 2 * t, t, ext[2], c[0], lo[1] - t / 2, c[2], ("+y",))], walls, I)
        self.body("wall_north", [_b(ext[0] + 2 * t, t, ext[2], c[0], hi[1] + t / 2, c[2], ("-y",))], walls, I)

    def shell_bounds(self):
        sh = self.params["shell"]
        return np.asarray(sh["min_m"], float), np.asarray(sh["max_m"], float)

    def inner_wall(self, w: dict, lo, hi):
        axis = w["axis"]
        at = float(w["at_m"])
        a0, a1 = (float(v) for v in w["span_m"])
        th = float(w.get("thickness_m", 0.12))
        height = float(w.get("height_m", hi[2] - lo[2]))
        z0 = lo[2]
        openings = sorted(w.get("openings", []), key=lambda o: o["center_m"])
        segs, cur = [], a0
        parts = []
        for o in openings:
            oc, ow, oh = float(o["center_m"]), float(o.get("width_m", 0.9)), float(o.get("height_m", 2.1))
            segs.append((cur, oc - ow / 2))
            parts.append(("lintel", oc - ow / 2, oc + ow / 2, z0 + oh, z0 + height))
            cur = oc + ow / 2
        segs.append((cur, a1))
        boxes = []
        for s0, s1 in segs:
            if s1 - s0 > 1e-6:
                boxes.append((s0, s1, z0, z0 + height))
        for _, s0, s1, zz0, zz1 in parts:
            if zz1 - zz0 > 1e-6:
                boxes.append((s0, s1, zz0, zz1))
        out = []
        for s0, s1, zz0, zz1 in boxes:
            L, cs, cz = s1 - s0, (s0 + s1) / 2, (zz0 + zz1) / 2
            if axis == "x":
                out.append(_b(L, th, zz1 - zz0, cs, at, cz))
            else:
                out.append(_b(th, L, zz1 - zz0, at, cs, cz))
        self.body(w["name"], out, w.get("texture", self.params["shell"]["textures"]["walls"]), np.eye(4))

    def wall_item(self, it: dict, lo, hi):
        wall = it["wall"]
        along, zc = (float(v) for v in it["at_m"])
        w, h = (float(v) for v in it["size_m"])
        d = float(it.get("depth_m", 0.02))
        gap = 0.005
        if wall in ("north", "south"):
            y = hi[1] - d / 2 - gap if wall == "north" else lo[1] + d / 2 + gap
            part = _b(w, d, h, along, y, zc)
        elif wall in ("east", "west"):
            x = hi[0] - d / 2 - gap if wall == "east" else lo[0] + d / 2 + gap
            part = _b(d, w, h, x, along, zc)
        else:
            raise SceneError(f"wall item {it.get('name')!r}: wall must be north/south/east/west, got {wall!r}")
        tex = it.get("texture", {"kind": "poster", "tile_m": max(w, h)})
        if "tile_m" not in tex:
            tex = dict(tex, tile_m=max(w, h))
        self.body(it["name"], [part], tex, np.eye(4))

    def obj(self, o: dict, floor_z: float):
        pos = list(o["position_m"])
        z = float(pos[2]) if len(pos) > 2 else floor_z
        T = yaw_pose([pos[0], pos[1], z], o.get("yaw_deg", 0.0))
        tex_over = o.get("texture") or {}
        tex_by_group = o.get("textures") or {}
        bodies = []
        for suffix, kind, parts in _furniture_groups(o):
            spec = {"kind": kind, "tile_m": 1.0}
            if suffix == "":
                spec.update(tex_over)
            spec.update(tex_by_group.get(suffix.lstrip("_"), {}))
            bodies.append(self.body(o["name"] + suffix, parts, spec, T))
        return bodies


def _box_param(d, field_name, scene) -> tuple:
    try:
        return (np.asarray(d["min_m"], float), np.asarray(d["max_m"], float))
    except (KeyError, TypeError):
        raise SceneError(f"scene {scene}: field {field_name!r} needs min_m and max_m") from None


def people_phases(params: dict) -> list[float]:
    """Each person's phase (m along its path at t = 0): the file's ``phase_m``, or, with a
    ``people_phase_seed``, drawn uniformly over one cycle of the path (a closed loop's length, twice
    an open path's) from ``numpy.random.Generator(PCG64(seed))``, in the order of the file."""
    people = params.get("people", []) or []
    seed = params.get("people_phase_seed")
    if seed is None:
        return [float(per.get("phase_m", 0.0)) for per in people]
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    out = []
    for per in people:
        closed = bool(per.get("closed", True))
        cycle = PersonPath(tuple(tuple(map(float, q)) for q in per["path_m"]), 1.0, 0.0, closed).length_m
        out.append(float(rng.uniform(0.0, cycle if closed else 2.0 * cycle)))
    return out


def build_scene(client_id: int, name: str, seed: int = 0, **overrides) -> Scene:
    """Build scene ``name`` in ``client_id`` (headless-safe: DIRECT clients work).

    Args:
        client_id: PyBullet client.
        name: 'lab', 'lab_people', 'hall' or 'house' (any ``twin/data/scenes/<name>.yaml``).
        seed: texture seed (textures, UV offsets); geometry comes from the parameters.
        overrides: deep-merged over the YAML parameters, e.g. ``people=[]`` or
            ``light={'ambient': 0.5}``. Must be plain data (they are sent to render workers).

    Returns:
        The :class:`Scene`, with the occluders at time 0.
    """
    params = scene_params(name, **overrides)
    bld = _Builder(int(client_id), int(seed), params)
    floor_z = float(params.get("floor_z", 0.0))
    lo, hi = bld.shell_bounds()
    for w in params.get("inner_walls", []) or []:
        bld.inner_wall(w, lo, hi)
    for it in params.get("wall_items", []) or []:
        bld.wall_item(it, lo, hi)
    for o in params.get("objects", []) or []:
        bld.obj(o, floor_z)

    T_world_base = base_pose_from_params(params)
    table_top_z = table_xy = None
    m = params.get("robot_mount")
    if m:
        sx, sy, sz = (float(v) for v in m["size_m"])
        mount = dict(m, name=m.get("name", "table"), type=m.get("type", "table"))
        if mount["type"] == "pedestal":
            mount["type"] = "box"
            mount.setdefault("texture", {"kind": "metal", "tile_m": 1.0})
        bld.obj(mount, floor_z)
        table_top_z = floor_z + sz
        T_m = yaw_pose([m["position_m"][0], m["position_m"][1], 0.0], m.get("yaw_deg", 0.0))
        corners = np.array([[ix * sx / 2, iy * sy / 2, 0, 1] for ix in (-1, 1) for iy in (-1, 1)]) @ T_m.T
        table_xy = ((float(corners[:, 0].min()), float(corners[:, 1].min())),
                    (float(corners[:, 0].max()), float(corners[:, 1].max())))

    people = {}
    phases = people_phases(params)
    for per, phase in zip(params.get("people", []) or [], phases):
        obj = {"name": per["name"], "type": "person", "size_m": [0.5, 0.3, 1.75], "position_m": [0, 0],
               "texture": per.get("texture", {})}
        bodies = bld.obj(obj, floor_z)
        path = PersonPath(tuple(tuple(map(float, q)) for q in per["path_m"]), float(per.get("speed_mps", 0.6)),
                          phase, bool(per.get("closed", True)))
        people[per["name"]] = (path, bodies)

    # The shell last: TinyRenderer draws bodies in creation order and tests depth before shading,
    # so drawing near surfaces first spares shading the walls behind them.
    bld.shell()

    cell = _box_param(params["cell_box"], "cell_box", name) if params.get("cell_box") else (lo.copy(), hi.copy())
    fb = params.get("free_boxes") or []
    if not fb:
        raise SceneError(f"scene {name}: field 'free_boxes' must list at least one box")
    free_boxes = {b["name"]: _box_param(b, f"free_boxes.{b.get('name')}", name) for b in fb}
    light = LightSettings(**(params.get("light") or {}))
    sc = Scene(name=name, seed=int(seed), overrides=copy.deepcopy(overrides), params=params, client_id=int(client_id),
               T_world_base=T_world_base, floor_z=floor_z, table_top_z=table_top_z, table_xy_box=table_xy,
               cell_box=cell, free_box=next(iter(free_boxes.values())), free_boxes=free_boxes,
               obstacles=bld.obstacles, people=people, base_light=light)
    sc.set_time(0.0)
    return sc
