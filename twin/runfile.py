"""Run files (runs/**/*.yaml) -> a validated, frozen :class:`RunSpec`.

Every error is a :class:`RunFileError` naming the file, the field and what was expected. See
``runs/real/exp1.yaml`` for a commented example of every section.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any


from twin.photometric import METHODS
from twin.yamlio import read_yaml

SCENES = ("lab", "lab_people", "hall", "house", "analytic")
PLANTS = ("arm", "free")
OUTCOMES_PAPER = ("converged", "local_minimum", "violation", "diverged")


class RunFileError(ValueError):
    """A malformed run file; the message names the file and the field."""


class StartError(RuntimeError):
    """The run cannot start (unreachable or colliding start, bad scene...): a one-line reason."""


def _err(path, fld, msg, error=None):
    return (error or RunFileError)(f"{path}: field '{fld}': {msg}")


def _num(path, fld, v, *, positive=False, nonneg=False, integer=False, error=None):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(path, fld, f"expected {'an integer' if integer else 'a number'}, got {v!r}", error)
    if not math.isfinite(v):
        raise _err(path, fld, f"expected a finite number, got {v!r}", error)
    if integer and not float(v).is_integer():
        raise _err(path, fld, f"expected an integer, got {v!r}", error)
    if positive and not v > 0:
        raise _err(path, fld, f"expected a positive number, got {v!r}", error)
    if nonneg and v < 0:
        raise _err(path, fld, f"expected a non-negative number, got {v!r}", error)
    return int(v) if integer else float(v)


def _vec(path, fld, v, n, error=None):
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise _err(path, fld, f"expected a list of {n} numbers, got {v!r}", error)
    return tuple(_num(path, f"{fld}[{i}]", x, error=error) for i, x in enumerate(v))


def _keys(path, fld, d, required=(), optional=(), error=None):
    if not isinstance(d, dict):
        raise _err(path, fld, f"expected a mapping, got {type(d).__name__} {d!r:.60}", error)
    for k in required:
        if k not in d:
            raise _err(path, f"{fld}.{k}" if fld else k, "missing", error)
    for k in d:
        if k not in required and k not in optional:
            raise _err(path, f"{fld}.{k}" if fld else k, f"unknown field (allowed: {', '.join((*required, *optional))})", error)


def _choice(path, fld, v, choices, error=None):
    if v not in choices:
        raise _err(path, fld, f"expected one of {', '.join(map(str, choices))}, got {v!r}", error)
    return v


def parse_methods(path, doc, error=None) -> list:
    """The document's ``methods`` (a name or a non-empty list of METHODS; default all)."""
    methods = doc.get("methods", list(METHODS))
    if isinstance(methods, str):
        methods = [methods]
    if not isinstance(methods, list) or not methods:
        raise _err(path, "methods", f"expected a non-empty list of {', '.join(METHODS)}, got {methods!r}", error)
    for i, m in enumerate(methods):
        _choice(path, f"methods[{i}]", m, METHODS, error)
    return methods


@dataclass(frozen=True)
class Displacement:
    """Delta r: the start rig frame expressed in the desired rig frame (t in m, theta*u in deg):
    T_world_start = T_world_desired @ pose_from_tu(t_m, thetau_deg)."""

    t_m: tuple = (0.0, 0.0, 0.0)
    thetau_deg: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PlantSpec:
    kind: str = "arm"
    mode: str = "physics"  # arm: physics | kinematic
    desired_joints_deg: tuple | None = None  # arm: q*; default the 'ready' configuration
    desired_pose: Displacement | None = None  # free: T_world_desired as (t, theta*u)
    substeps: int = 8


@dataclass(frozen=True)
class SceneEvent:
    """A scene event on the run's timeline: ``lights`` off/on at an iteration."""

    iteration: int
    lights: str  # 'off' | 'on'


@dataclass(frozen=True)
class RunSpec:
    experiment: str
    displacement: Displacement
    title: str = ""
    scene: str = "lab"
    scene_seed: int = 0
    plant: PlantSpec = PlantSpec()
    methods: tuple = METHODS
    width: int = 160
    calib: str | None = None
    feature: dict = field(default_factory=dict)  # -> FeatureConfig
    control: dict = field(default_factory=dict)  # -> ControlConfig
    loop: dict = field(default_factory=dict)  # -> LoopConfig
    render: dict = field(default_factory=dict)  # -> RenderSettings overrides
    safety: dict = field(default_factory=dict)  # -> SafetyConfig overrides
    events: tuple = ()
    sensor: dict = field(default_factory=dict)  # -> twin.realism.SensorConfig.from_dict (default ideal)
    seed: int = 0
    paper: dict = field(default_factory=dict)  # method -> {outcome, final_error, note}
    source: str = ""

    def with_overrides(self, **kw) -> "RunSpec":
        return replace(self, **{k: v for k, v in kw.items() if v is not None})


def _dataclass_kwargs(path, fld, d, cls):
    """Check a mapping against a config dataclass's fields (names only; the class validates)."""
    if d is None:
        return {}
    names = [f.name for f in fields(cls)]
    _keys(path, fld, d, (), names)
    out = {}
    for k, v in d.items():
        default = getattr(cls(), k) if _has_default(cls) else None
        if isinstance(default, bool):
            if not isinstance(v, bool):
                raise _err(path, f"{fld}.{k}", f"expected true or false, got {v!r}")
            out[k] = v
        elif isinstance(default, (int, float)) and not isinstance(default, bool):
            out[k] = _num(path, f"{fld}.{k}", v, integer=isinstance(default, int))
        elif isinstance(default, tuple):
            out[k] = _vec(path, f"{fld}.{k}", v, len(default))
        else:
            out[k] = v
    try:
        cls(**out)
    except (TypeError, ValueError) as exc:
        raise _err(path, fld, str(exc)) from None
    return out


def _has_default(cls):
    try:
        cls()
        return True
    except TypeError:
        return False


def parse_run(doc: Any, path="<run>") -> RunSpec:
    """Validate a run document (already YAML-loaded)."""
    from twin.control import ControlConfig
    from twin.photometric import FeatureConfig
    from twin.servo import LoopConfig

    _keys(path, "", doc, ("experiment", "displacement"),
          ("title", "scene", "plant", "methods", "camera", "feature", "control", "loop", "render", "safety",
           "events", "sensor", "seed", "paper"))
    exp = doc["experiment"]
    if not isinstance(exp, str) or not exp or "/" in exp:
        raise _err(path, "experiment", f"expected a non-empty name without '/', got {exp!r}")

    def disp(fld, d):
        _keys(path, fld, d, ("t_m", "thetau_deg"))
        return Displacement(_vec(path, f"{fld}.t_m", d["t_m"], 3), _vec(path, f"{fld}.thetau_deg", d["thetau_deg"], 3))

    displacement = disp("displacement", doc["displacement"])
    scene = doc.get("scene", {"name": "lab"})
    _keys(path, "scene", scene, ("name",), ("seed",))
    scene_name = _choice(path, "scene.name", scene["name"], SCENES)
    scene_seed = _num(path, "scene.seed", scene.get("seed", 0), integer=True, nonneg=True)

    pl = doc.get("plant", {"kind": "arm"})
    _keys(path, "plant", pl, ("kind",), ("mode", "desired_joints_deg", "desired_pose", "substeps"))
    kind = _choice(path, "plant.kind", pl["kind"], PLANTS)
    mode = _choice(path, "plant.mode", pl.get("mode", "physics"), ("physics", "kinematic"))
    qd = pl.get("desired_joints_deg")
    if qd is not None:
        if kind != "arm":
            raise _err(path, "plant.desired_joints_deg", "only for plant.kind 'arm'")
        qd = _vec(path, "plant.desired_joints_deg", qd, 6)
    dp = pl.get("desired_pose")
    if dp is not None:
        if kind != "free":
            raise _err(path, "plant.desired_pose", "only for plant.kind 'free' (the arm uses desired_joints_deg)")
        dp = disp("plant.desired_pose", dp)
    elif kind == "free":
        raise _err(path, "plant.desired_pose", "missing (a free-flying plant needs the desired rig pose in the world)")
    substeps = _num(path, "plant.substeps", pl.get("substeps", 8), integer=True, positive=True)
    if scene_name == "analytic" and kind != "free":
        raise _err(path, "plant.kind", "the 'analytic' scene has no robot: expected 'free'")

    methods = parse_methods(path, doc)

    cam = doc.get("camera", {})
    _keys(path, "camera", cam, (), ("width", "calib"))
    width = _num(path, "camera.width", cam.get("width", 160), integer=True, positive=True)
    calib = cam.get("calib")
    if calib is not None and not isinstance(calib, str):
        raise _err(path, "camera.calib", f"expected a file path, got {calib!r}")

    events = []
    for i, ev in enumerate(doc.get("events", []) or []):
        _keys(path, f"events[{i}]", ev, ("iteration", "lights"))
        events.append(SceneEvent(_num(path, f"events[{i}].iteration", ev["iteration"], integer=True, nonneg=True),
                                 _choice(path, f"events[{i}].lights", ev["lights"], ("off", "on"))))

    paper = doc.get("paper", {}) or {}
    _keys(path, "paper", paper, (), METHODS)
    for m, p in paper.items():
        _keys(path, f"paper.{m}", p, ("outcome",), ("final_error", "note"))
        _choice(path, f"paper.{m}.outcome", p["outcome"], OUTCOMES_PAPER)
        if "final_error" in p:
            _keys(path, f"paper.{m}.final_error", p["final_error"], ("t_mm", "r_deg"))
            _vec(path, f"paper.{m}.final_error.t_mm", p["final_error"]["t_mm"], 3)
            _vec(path, f"paper.{m}.final_error.r_deg", p["final_error"]["r_deg"], 3)

    sensor = doc.get("sensor", {}) or {}
    try:
        from twin.realism import SensorConfig

        SensorConfig.from_dict(sensor)
    except ValueError as exc:
        raise _err(path, "sensor", str(exc)) from None

    render = doc.get("render", {}) or {}
    _keys(path, "render", render, (), ("light_direction", "light_color", "ambient", "diffuse", "specular", "shadow",
                                       "near_m", "far_m", "render_fov_deg", "face_scale", "renderer",
                                       "history_guard"))
    safety = doc.get("safety", {}) or {}
    if not isinstance(safety, dict):
        raise _err(path, "safety", "expected a mapping")

    return RunSpec(
        experiment=exp,
        title=str(doc.get("title", "")),
        displacement=displacement,
        scene=scene_name,
        scene_seed=scene_seed,
        plant=PlantSpec(kind=kind, mode=mode, desired_joints_deg=qd, desired_pose=dp, substeps=substeps),
        methods=tuple(methods),
        width=width,
        calib=calib,
        feature=_dataclass_kwargs(path, "feature", doc.get("feature"), FeatureConfig),
        control=_dataclass_kwargs(path, "control", doc.get("control"), ControlConfig),
        loop=_dataclass_kwargs(path, "loop", doc.get("loop"), LoopConfig),
        render=dict(render),
        safety=dict(safety),
        events=tuple(events),
        sensor=dict(sensor),
        seed=_num(path, "seed", doc.get("seed", 0), integer=True, nonneg=True),
        paper=paper,
        source=str(path),
    )


def load_run(path) -> RunSpec:
    """Read and validate a run file."""
    path = Path(path)
    return parse_run(read_yaml(path, "run file", RunFileError), path)


def runs_dir() -> Path:
    """``$TWIN_RUNS_DIR`` or the repository's ``runs/``."""
    import os

    env = os.environ.get("TWIN_RUNS_DIR")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "runs"
