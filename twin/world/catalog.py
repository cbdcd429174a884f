"""The scene files (``twin/data/scenes/<name>.yaml``, format ``twin-scene/1``): where they are,
their names, reading and merging them -- plain data, no PyBullet, so that run files can be checked
against the scenes without opening a world.

A scene file may name a ``base`` scene whose parameters it extends (dicts merge, lists are
replaced); see ``lab.yaml`` for a commented example of every field (units m and deg).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from twin.validate import (FieldError, InputError, boolean, choice, keys, located, mapping, number, sequence, show,
                           text, vector)
from twin.yamlio import read_yaml

SCENE_FORMAT = "twin-scene/1"
#: The scenes shipped with the twin (every ``twin/data/scenes/<name>.yaml``).
SCENE_NAMES = ("lab", "lab_people", "hall", "house")
#: The numpy box room of :mod:`twin.analytic`: a scene name of run files, not a scene file.
ANALYTIC = "analytic"


class SceneError(InputError):
    """A scene file is malformed; the message names the file and the field."""


def scenes_dir() -> Path:
    """The package's scene parameter files."""
    return Path(__file__).resolve().parent.parent / "data" / "scenes"


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


def _deep_merge(a: dict, b: dict) -> dict:
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


_FILES: dict = {}


def _read_scene_file(path: Path) -> dict:
    """The parsed scene file (a fresh copy), read again only when its size or mtime changed: run
    files with ``scene.params`` and their priors check the scene many times."""
    try:
        st = path.stat()
        stamp = (st.st_mtime_ns, st.st_size)
    except OSError:
        stamp = None
    hit = _FILES.get(path)
    if stamp is None or hit is None or hit[0] != stamp:
        hit = (stamp, read_yaml(path, "scene file", SceneError))
        if stamp is not None:
            _FILES[path] = hit
    return copy.deepcopy(hit[1])


def _scene_doc(name: str, chain: tuple = ()) -> tuple[dict, Path]:
    """The scene file's document merged over its ``base`` chain, and the file."""
    known = sorted(q.stem for q in scenes_dir().glob("*.yaml"))
    if not isinstance(name, str) or name not in known:
        raise SceneError(f"unknown scene {show(name)} (known: {', '.join(known)})")
    path = scenes_dir() / f"{name}.yaml"
    doc = _read_scene_file(path)
    if doc.get("format") != SCENE_FORMAT:
        raise SceneError(f"{path}: field 'format': expected {SCENE_FORMAT!r}, got {show(doc.get('format'))}")
    base = doc.pop("base", None)
    if base is not None:
        known = sorted(q.stem for q in scenes_dir().glob("*.yaml"))
        if not isinstance(base, str) or base not in known:
            raise SceneError(f"{path}: field 'base': expected the name of a scene file ({', '.join(known)}), "
                             f"got {show(base)}")
        if base in chain + (name,):
            raise SceneError(f"{path}: field 'base': {show(base)} is already in its chain of bases {list(chain + (name,))}")
        doc = _deep_merge(_scene_doc(base, chain + (name,))[0], doc)
    return doc, path


def scene_files(name: str) -> list[Path]:
    """The files scene ``name`` is read from: its scene file, then its chain of ``base`` files
    (SceneError as :func:`scene_params` for an unknown or malformed scene)."""
    _scene_doc(name)
    files = []
    while name is not None:
        files.append(scenes_dir() / f"{name}.yaml")
        name = _read_scene_file(files[-1]).get("base")
    return files


def scene_params(name: str, **overrides) -> dict:
    """The merged, validated parameters of scene ``name``: its YAML (over its ``base`` scene's, if
    any), then ``overrides`` deep-merged on top (dicts merge, other values replace).

    Raises:
        SceneError: naming the scene file, the field and what was expected (for the merged
        parameters: a field the overrides set is named the same way).
    """
    doc, path = _scene_doc(name)
    doc = _deep_merge(doc, overrides) if overrides else doc
    try:
        validate_scene(doc)
    except FieldError as exc:
        where = f"{path}" + (" (with the run's overrides)" if overrides else "")
        raise located(SceneError, where, exc.field, exc.detail) from None
    doc["name"] = name
    return expand_room(doc)


def expand_room(p: dict) -> dict:
    """Scene parameters with ``room_scale`` and ``wall_panels`` turned into plain geometry (a copy).

    ``room_scale`` s (default 1, the scene file's room): the shell's horizontal extent scales by s
    about its centre, so the scene's depth range grows or shrinks. An object whose footprint lies
    within :data:`WALL_ANCHOR_M` of a wall keeps its distance to that wall (it moves with it, in x
    and y separately); other objects and the wall items' positions along their walls scale about
    the centre; the robot mount, the free boxes, the people and the lights stay; a cell box is
    clipped to the new shell (5 cm inside).

    ``wall_panels`` {count, contrast, size_m, seed} (default none): large low-frequency structures,
    ``count`` flat panels on the shell walls (wall chosen with probability proportional to its
    length, sides uniform in ``size_m``, position uniform on the wall, from
    ``numpy.random.Generator(PCG64(seed))``), each the wall texture brightened or darkened by
    ``contrast`` (gain 1 +- contrast, the sign drawn), 2 mm deep and behind every other wall item.
    """
    p = copy.deepcopy(p)
    s = float(p.get("room_scale", 1.0))
    sh = p["shell"]
    lo, hi = np.asarray(sh["min_m"], float), np.asarray(sh["max_m"], float)
    if s != 1.0:
        c = 0.5 * (lo + hi)
        lo2, hi2 = lo.copy(), hi.copy()
        lo2[:2], hi2[:2] = c[:2] + s * (lo[:2] - c[:2]), c[:2] + s * (hi[:2] - c[:2])
        for o in p.get("objects", []) or []:
            sx, sy = float(o["size_m"][0]), float(o["size_m"][1])
            yaw = np.radians(float(o.get("yaw_deg", 0.0)))
            half = (abs(np.cos(yaw)) * sx / 2 + abs(np.sin(yaw)) * sy / 2,
                    abs(np.sin(yaw)) * sx / 2 + abs(np.cos(yaw)) * sy / 2)
            pos = [float(v) for v in o["position_m"]]
            for k in (0, 1):
                if pos[k] - half[k] - lo[k] < WALL_ANCHOR_M:
                    pos[k] += lo2[k] - lo[k]
                elif hi[k] - pos[k] - half[k] < WALL_ANCHOR_M:
                    pos[k] += hi2[k] - hi[k]
                else:
                    pos[k] = c[k] + s * (pos[k] - c[k])
            o["position_m"] = pos
        for it in p.get("wall_items", []) or []:
            k = 0 if it["wall"] in ("north", "south") else 1
            along, z = (float(v) for v in it["at_m"])
            it["at_m"] = [float(c[k] + s * (along - c[k])), z]
        sh["min_m"], sh["max_m"] = lo2.tolist(), hi2.tolist()
        if p.get("cell_box"):
            cb = p["cell_box"]
            cb["min_m"] = np.maximum(np.asarray(cb["min_m"], float), lo2 + 0.05).tolist()
            cb["max_m"] = np.minimum(np.asarray(cb["max_m"], float), hi2 - 0.05).tolist()
        lo, hi = lo2, hi2
    wp = p.get("wall_panels") or {}
    n = int(wp.get("count", 0))
    if n:
        rng = np.random.Generator(np.random.PCG64(int(wp.get("seed", 0))))
        a, b = (float(v) for v in wp.get("size_m", PANEL_SIZE_M))
        contrast = float(wp.get("contrast", 0.3))
        lengths = {"north": hi[0] - lo[0], "south": hi[0] - lo[0], "east": hi[1] - lo[1], "west": hi[1] - lo[1]}
        walls = list(lengths)
        prob = np.array([lengths[w] for w in walls]) / sum(lengths.values())
        height = hi[2] - lo[2]
        panels = []
        for i in range(n):
            wall = walls[int(rng.choice(len(walls), p=prob))]
            k = 0 if wall in ("north", "south") else 1
            w = min(float(rng.uniform(a, b)), lengths[wall] - 0.2)
            h = min(float(rng.uniform(a, b)), height - 0.2)
            along = float(rng.uniform(lo[k] + w / 2 + 0.1, hi[k] - w / 2 - 0.1))
            z = float(rng.uniform(lo[2] + h / 2 + 0.1, hi[2] - h / 2 - 0.1))
            gain = 1.0 + contrast * float(rng.choice([-1.0, 1.0]))
            walls_tex = dict(sh["textures"]["walls"])
            panels.append({"name": f"wall_panel_{i + 1}", "wall": wall, "at_m": [along, z], "size_m": [w, h],
                           "depth_m": 0.002, "texture": dict(walls_tex, tile_m=max(w, h), gain=gain)})
        p["wall_items"] = panels + list(p.get("wall_items", []) or [])
    return p


def check_overrides(name: str, overrides: dict) -> None:
    """Validate a run's overrides of scene ``name`` (a run file's ``scene.params``): FieldError
    naming the field (relative to the scene file) when the merged parameters are not a scene."""
    d = mapping(overrides, "")
    for k in d:
        if k in FIXED_KEYS:
            raise FieldError(k, f"a scene field other than {', '.join(FIXED_KEYS)} (they say what the scene is)")
    doc, _ = _scene_doc(name)
    validate_scene(_deep_merge(doc, d))


def yaw_pose(position, yaw_deg: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", float(yaw_deg), degrees=True).as_matrix()
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def base_pose_from_params(params: dict) -> np.ndarray | None:
    """T_world_base of the robot mount described by ``params['robot_mount']`` (None if absent)."""
    m = params.get("robot_mount")
    if not m:
        return None
    sx, sy, sz = m["size_m"]
    x, y = m["position_m"][:2]
    T_mount = yaw_pose([x, y, params.get("floor_z", 0.0)], m.get("yaw_deg", 0.0))
    dx, dy = m.get("base_offset_m", [0.0, 0.0])
    return T_mount @ yaw_pose([dx, dy, sz], m.get("base_yaw_deg", 0.0))




# --------------------------------------------------------------------------------------------
# Validation of the merged parameters
# --------------------------------------------------------------------------------------------

#: Object types the scene builder knows (twin.world.scenes._furniture_groups).
OBJECT_TYPES = ("box", "cabinet", "machine", "pillar", "crate", "panel", "lamp", "rug", "counter", "tv", "table",
                "desk", "workbench", "shelf", "rack", "chair", "sofa", "bed", "plant", "glass_panel", "tank")
MOUNT_TYPES = ("table", "pedestal", "desk", "workbench", "box")
WALLS = ("north", "south", "east", "west")
TOP_KEYS = ("format", "name", "description", "base", "floor_z", "max_cell_m", "texture_scale", "texture_detail", "shell",
            "robot_mount", "light", "light_schedule", "cell_box", "free_boxes", "wall_items", "inner_walls", "objects",
            "people", "people_phase_seed", "room_scale", "wall_panels", "arm_finish")
#: The arm's paint finishes, the scene field ``arm_finish`` (robots/a0509/README.md "Colours"):
#: 'white' is the URDF as written; for another finish F every material M of the URDF that has a
#: material M_F takes M_F's colour (:func:`twin.world.robot.urdf_with_finish`).
ARM_FINISHES = ("white", "blue")
#: Scene fields a run file's ``scene.params`` may not set (what the scene is, not how it looks).
FIXED_KEYS = ("format", "name", "base", "description")
MAX_ITEMS = 500
#: Scene coordinates stay within this distance of the origin (m).
EXTENT_M = 1000.0
#: ``room_scale``: the shell's horizontal size relative to the scene file's.
ROOM_SCALE_RANGE = (0.8, 4.0)
#: An object whose footprint comes within this distance (m) of a shell wall stands against it:
#: a ``room_scale`` moves it with that wall (others move with the room, about its centre).
WALL_ANCHOR_M = 0.75
#: ``wall_panels``: at most this many; their side lengths (m) by default.
MAX_PANELS = 50
PANEL_SIZE_M = (1.0, 2.5)
#: A texture's ``gain`` (brightness factor) range.
TEXTURE_GAIN_RANGE = (0.1, 3.0)


def _coords(v, fld, n):
    return vector(v, fld, n, lo=-EXTENT_M, hi=EXTENT_M, unit="m")


def _sizes(v, fld, n):
    return vector(v, fld, n, lo=0.0, lo_open=True, hi=EXTENT_M, unit="m")


def _texture(t, fld, need_kind=False):
    from twin.world.textures import KINDS

    keys(t, fld, ("kind",) if need_kind else (), ("tile_m", "variant", "size", "blur_px", "gain")
         + (() if need_kind else ("kind",)))
    if "kind" in t:
        choice(t["kind"], f"{fld}.kind", tuple(KINDS))
    if "tile_m" in t:
        number(t["tile_m"], f"{fld}.tile_m", lo=0.0, lo_open=True, hi=100.0, unit="m")
    if "variant" in t:
        number(t["variant"], f"{fld}.variant", lo=0, hi=100, integer=True)
    if "size" in t:
        number(t["size"], f"{fld}.size", lo=8, hi=2048, integer=True, unit="texels")
    if t.get("blur_px") is not None:
        number(t["blur_px"], f"{fld}.blur_px", lo=0.0, hi=64.0, unit="texels")
    if "gain" in t:
        number(t["gain"], f"{fld}.gain", lo=TEXTURE_GAIN_RANGE[0], hi=TEXTURE_GAIN_RANGE[1],
               unit="times the texture's brightness")


def _box(b, fld, named=False):
    keys(b, fld, ("min_m", "max_m") + (("name",) if named else ()), ())
    lo, hi = _coords(b["min_m"], f"{fld}.min_m", 3), _coords(b["max_m"], f"{fld}.max_m", 3)
    if any(a >= c for a, c in zip(lo, hi)):
        raise FieldError(f"{fld}.max_m", f"above min_m {list(lo)} on every axis", list(hi))
    if named:
        text(b["name"], f"{fld}.name", max_len=64, allow_empty=False)


def _names(items, fld, seen: set):
    for i, it in enumerate(items):
        name = text(it.get("name"), f"{fld}[{i}].name", max_len=64, allow_empty=False)
        if name in seen:
            raise FieldError(f"{fld}[{i}].name", "a name no other body of the scene has", name)
        seen.add(name)


def validate_scene(p: dict) -> None:
    """Check merged scene parameters (raises FieldError naming the field)."""
    keys(p, "", ("format", "shell", "free_boxes"), [k for k in TOP_KEYS if k not in ("format", "shell", "free_boxes")])
    choice(p["format"], "format", (SCENE_FORMAT,))
    text(p.get("description", ""), "description", max_len=300)
    number(p.get("floor_z", 0.0), "floor_z", lo=-100.0, hi=100.0, unit="m")
    number(p.get("max_cell_m", 2.0), "max_cell_m", lo=0.05, hi=100.0, unit="m")
    number(p.get("texture_scale", 1.0), "texture_scale", lo=0.0, lo_open=True, hi=100.0)
    number(p.get("texture_detail", 0.0), "texture_detail", lo=0.0, hi=1.0,
           unit="0: today's surface spectra, 1: texture version 1's")
    if p.get("people_phase_seed") is not None:
        number(p["people_phase_seed"], "people_phase_seed", lo=0, hi=2**63 - 1, integer=True)
    scale = number(p.get("room_scale", 1.0), "room_scale", lo=ROOM_SCALE_RANGE[0], hi=ROOM_SCALE_RANGE[1],
                   unit="times the shell's horizontal size")
    if scale != 1.0 and p.get("inner_walls"):
        raise FieldError("room_scale", "1 for a scene with inner_walls (their openings would not scale)", scale)
    if p.get("wall_panels") is not None:
        wp = keys(p["wall_panels"], "wall_panels", (), ("count", "contrast", "size_m", "seed"))
        number(wp.get("count", 0), "wall_panels.count", lo=0, hi=MAX_PANELS, integer=True)
        number(wp.get("contrast", 0.3), "wall_panels.contrast", lo=0.0, hi=0.9, unit="relative brightness")
        a, b = vector(wp.get("size_m", list(PANEL_SIZE_M)), "wall_panels.size_m", 2, lo=0.1, hi=20.0, unit="m")
        if b < a:
            raise FieldError("wall_panels.size_m", "[smallest, largest] with smallest <= largest", [a, b])
        number(wp.get("seed", 0), "wall_panels.seed", lo=0, hi=2**63 - 1, integer=True)
    choice(p.get("arm_finish", "white"), "arm_finish", ARM_FINISHES)
    sh = keys(p["shell"], "shell", ("min_m", "max_m", "textures"), ("wall_thickness_m",))
    _box({"min_m": sh["min_m"], "max_m": sh["max_m"]}, "shell")
    number(sh.get("wall_thickness_m", 0.2), "shell.wall_thickness_m", lo=0.0, lo_open=True, hi=10.0, unit="m")
    tx = keys(sh["textures"], "shell.textures", ("floor", "ceiling", "walls"))
    for k, t in tx.items():
        _texture(t, f"shell.textures.{k}", need_kind=True)
    seen = {"floor", "ceiling", "wall_west", "wall_east", "wall_south", "wall_north"}
    m = p.get("robot_mount")
    if m is not None:
        keys(m, "robot_mount", ("size_m", "position_m"), ("name", "type", "yaw_deg", "base_offset_m", "base_yaw_deg",
                                                          "texture", "textures"))
        _sizes(m["size_m"], "robot_mount.size_m", 3)
        _coords(m["position_m"], "robot_mount.position_m", 2)
        choice(m.get("type", "table"), "robot_mount.type", MOUNT_TYPES)
        _names([{"name": m.get("name", "table")}], "robot_mount", seen)
        for k in ("yaw_deg", "base_yaw_deg"):
            number(m.get(k, 0.0), f"robot_mount.{k}", lo=-360.0, hi=360.0, unit="deg")
        vector(m.get("base_offset_m", [0.0, 0.0]), "robot_mount.base_offset_m", 2, lo=-10.0, hi=10.0, unit="m")
        _texture(m.get("texture") or {}, "robot_mount.texture")
    if p.get("light") is not None:
        from twin.world.settings import LightSettings

        lt = mapping(p["light"], "light")
        try:
            LightSettings(**keys(lt, "light", (), tuple(f for f in LightSettings.__dataclass_fields__)))
        except FieldError as exc:
            raise FieldError(f"light.{exc.field}", exc.expected, exc.value) from None
    sch = p.get("light_schedule")
    if sch is not None:
        if not isinstance(sch, dict):
            raise FieldError("light_schedule", "a mapping {off: {...}, events: [...]}", sch)
        for k in sch:
            if k not in ("off", False, "events"):
                raise FieldError(f"light_schedule.{show(k, 30)}", "one of the fields off, events (unknown field)")
        off = sch.get("off", sch.get(False))
        if off is not None:
            keys(off, "light_schedule.off", (), ("ambient", "diffuse", "specular", "color", "direction"))
            for k in ("ambient", "diffuse", "specular"):
                if k in off:
                    number(off[k], f"light_schedule.off.{k}", lo=0.0, hi=10.0)
            for k in ("color", "direction"):
                if k in off:
                    vector(off[k], f"light_schedule.off.{k}", 3, lo=-1e6, hi=1e6)
        for i, ev in enumerate(sequence(sch.get("events"), "light_schedule.events", max_len=10_000)):
            keys(ev, f"light_schedule.events[{i}]", ("iteration", "state"))
            number(ev["iteration"], f"light_schedule.events[{i}].iteration", lo=0, hi=10**6, integer=True)
            choice(ev["state"], f"light_schedule.events[{i}].state", ("on", "off", True, False))
    if p.get("cell_box") is not None:
        _box(p["cell_box"], "cell_box")
    fb = sequence(p["free_boxes"], "free_boxes", min_len=1, max_len=MAX_ITEMS)
    for i, b in enumerate(fb):
        _box(b, f"free_boxes[{i}]", named=True)
    items = sequence(p.get("wall_items"), "wall_items", max_len=MAX_ITEMS)
    for i, it in enumerate(items):
        f = f"wall_items[{i}]"
        keys(it, f, ("name", "wall", "at_m", "size_m"), ("depth_m", "texture"))
        choice(it["wall"], f"{f}.wall", WALLS)
        _coords(it["at_m"], f"{f}.at_m", 2)
        _sizes(it["size_m"], f"{f}.size_m", 2)
        number(it.get("depth_m", 0.02), f"{f}.depth_m", lo=0.0, lo_open=True, hi=2.0, unit="m")
        if "texture" in it:
            _texture(it["texture"], f"{f}.texture", need_kind=True)
    _names(items, "wall_items", seen)
    walls = sequence(p.get("inner_walls"), "inner_walls", max_len=MAX_ITEMS)
    for i, w in enumerate(walls):
        f = f"inner_walls[{i}]"
        keys(w, f, ("name", "axis", "at_m", "span_m"), ("thickness_m", "height_m", "openings", "texture"))
        choice(w["axis"], f"{f}.axis", ("x", "y"))
        number(w["at_m"], f"{f}.at_m", lo=-EXTENT_M, hi=EXTENT_M, unit="m")
        a, b = _coords(w["span_m"], f"{f}.span_m", 2)
        if b <= a:
            raise FieldError(f"{f}.span_m", "[start, end] with start < end", [a, b])
        number(w.get("thickness_m", 0.12), f"{f}.thickness_m", lo=0.0, lo_open=True, hi=5.0, unit="m")
        if "height_m" in w:
            number(w["height_m"], f"{f}.height_m", lo=0.0, lo_open=True, hi=EXTENT_M, unit="m")
        for j, o in enumerate(sequence(w.get("openings"), f"{f}.openings", max_len=100)):
            keys(o, f"{f}.openings[{j}]", ("center_m",), ("width_m", "height_m"))
            number(o["center_m"], f"{f}.openings[{j}].center_m", lo=-EXTENT_M, hi=EXTENT_M, unit="m")
            for k in ("width_m", "height_m"):
                if k in o:
                    number(o[k], f"{f}.openings[{j}].{k}", lo=0.0, lo_open=True, hi=100.0, unit="m")
        if "texture" in w:
            _texture(w["texture"], f"{f}.texture", need_kind=True)
    _names(walls, "inner_walls", seen)
    objs = sequence(p.get("objects"), "objects", max_len=MAX_ITEMS)
    for i, o in enumerate(objs):
        f = f"objects[{i}]"
        keys(o, f, ("name", "size_m", "position_m"), ("type", "yaw_deg", "shelves", "books", "texture", "textures"))
        choice(o.get("type", "box"), f"{f}.type", OBJECT_TYPES)
        _sizes(o["size_m"], f"{f}.size_m", 3)
        pos = o["position_m"]
        _coords(pos, f"{f}.position_m", 3 if isinstance(pos, (list, tuple)) and len(pos) == 3 else 2)
        number(o.get("yaw_deg", 0.0), f"{f}.yaw_deg", lo=-360.0, hi=360.0, unit="deg")
        number(o.get("shelves", 4), f"{f}.shelves", lo=1, hi=50, integer=True)
        boolean(o.get("books", True), f"{f}.books")
        _texture(o.get("texture") or {}, f"{f}.texture")
        for g, t in mapping(o.get("textures"), f"{f}.textures").items():
            _texture(t, f"{f}.textures.{g}")
    _names(objs, "objects", seen)
    people = sequence(p.get("people"), "people", max_len=100)
    for i, per in enumerate(people):
        f = f"people[{i}]"
        keys(per, f, ("name", "path_m"), ("closed", "speed_mps", "phase_m", "texture"))
        text(per["name"], f"{f}.name", max_len=59, allow_empty=False)
        path = sequence(per["path_m"], f"{f}.path_m", min_len=2, max_len=1000)
        pts = [_coords(q, f"{f}.path_m[{j}]", 2) for j, q in enumerate(path)]
        if all(q == pts[0] for q in pts):
            raise FieldError(f"{f}.path_m", "at least two different points", per["path_m"])
        boolean(per.get("closed", True), f"{f}.closed")
        number(per.get("speed_mps", 0.6), f"{f}.speed_mps", lo=0.0, hi=10.0, unit="m/s")
        number(per.get("phase_m", 0.0), f"{f}.phase_m", lo=-1e6, hi=1e6, unit="m")
        _texture(per.get("texture") or {}, f"{f}.texture")
    for i, per in enumerate(people):
        for suffix in ("", "_head"):
            _names([{"name": per["name"] + suffix}], f"people[{i}]", seen)
