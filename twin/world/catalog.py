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

from twin.validate import InputError, show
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


def scene_params(name: str, **overrides) -> dict:
    """The merged parameters of scene ``name``: its YAML (over its ``base`` scene's, if any), then
    ``overrides`` deep-merged on top (dicts merge, other values replace)."""
    known = sorted(q.stem for q in scenes_dir().glob("*.yaml"))
    if name not in known:
        raise SceneError(f"unknown scene {show(name)} (known: {', '.join(known)})")
    path = scenes_dir() / f"{name}.yaml"
    doc = read_yaml(path, "scene file", SceneError)
    if not isinstance(doc, dict) or doc.get("format") != SCENE_FORMAT:
        raise SceneError(f"{path}: field 'format': expected {SCENE_FORMAT!r}")
    base = doc.pop("base", None)
    if base:
        doc = _deep_merge(scene_params(base), doc)
    doc["name"] = name
    return _deep_merge(doc, overrides) if overrides else doc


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


