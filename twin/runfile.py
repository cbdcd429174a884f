"""Run files (``runs/**/*.yaml``) -> a validated, frozen :class:`RunSpec` that holds the configuration
objects themselves (FeatureConfig, ControlConfig, LoopConfig, RenderSettings, SafetyConfig,
SensorConfig...), each checked once, here, by :func:`twin.validate.from_mapping`.

Every error is a :class:`RunFileError` naming the file, the field and what was expected. See
``runs/real/exp1.yaml`` for a commented example and the README for every field with its unit and
default.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twin.control import ControlConfig
from twin.photometric import METHODS, FeatureConfig
from twin.realism import SensorConfig
from twin.resources import locate, shipped_dir
from twin.safety import SafetyConfig
from twin.servo import MAX_ITERATIONS, LoopConfig
from twin.uncertainty import Unknowns, parse_unknowns
from twin.validate import (FieldError, InputError, choice, from_mapping, join, keys, located, mapping,
                           number, sequence, Switch, switch, text, vector)
from twin.world.catalog import ANALYTIC, SCENE_NAMES, check_overrides
from twin.world.settings import LightOverrides, RenderSettings
from twin.yamlio import read_yaml

#: Scene names a run file may use: the shipped scene files and the analytic room.
SCENES = SCENE_NAMES + (ANALYTIC,)
PLANTS = ("arm", "free")
ARM_MODES = ("physics", "kinematic")
#: How the plant takes each image's twist (twin.plants): streamed as a velocity, or a step move.
PLANT_COMMANDS = ("velocity", "step")
OUTCOMES_PAPER = ("converged", "local_minimum", "violation", "diverged")
#: Run-file sections and their order (the canonical document of :meth:`RunSpec.to_doc`).
SECTIONS = ("experiment", "title", "scene", "plant", "displacement", "methods", "method_options", "camera", "feature",
            "control", "loop", "render", "safety", "sensor", "events", "seed", "paper", "cell", "uncertain")
#: Keys of the render section: the renderer settings, then the scene light overrides.
RENDER_KEYS = tuple(f.name for f in dataclasses.fields(RenderSettings) if f.name != "light") + tuple(
    LightOverrides.FILE_KEYS)
#: Experiment names become directory names.
EXPERIMENT_FORBID = "/\\"
MAX_EVENTS = 1000
WIDTH_RANGE = (8, 3700)   # the top: twin.world.renderer.WIDTH_MAX_PX, the widest lens atlas cv2.remap addresses


class RunFileError(InputError):
    """A malformed run file; the message names the file and the field."""


class StartError(InputError):
    """The run cannot start (unreachable or colliding start, bad scene...): a one-line reason."""


# ---------------------------------------------------------------------------------- the parts
@dataclass(frozen=True)
class Displacement:
    """Delta r: the start rig frame expressed in the desired rig frame (t in m, theta*u in deg):
    ``T_world_start = T_world_desired @ pose_from_tu(t_m, thetau_deg)``. Also used for a pose in
    the world (``plant.desired_pose``)."""

    t_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thetau_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    REQUIRED = ("t_m", "thetau_deg")

    def __post_init__(self):
        object.__setattr__(self, "t_m", vector(self.t_m, "t_m", 3, lo=-50.0, hi=50.0, unit="m"))
        object.__setattr__(self, "thetau_deg", vector(self.thetau_deg, "thetau_deg", 3, lo=-360.0, hi=360.0,
                                                      unit="deg"))

    def to_doc(self) -> dict:
        return {"t_m": list(self.t_m), "thetau_deg": list(self.thetau_deg)}


@dataclass(frozen=True)
class SceneSpec:
    """The scene: its name, texture seed, parameters over the scene file's, and the light fields the
    render section sets over it.

    Attributes:
        params: scene-file fields deep-merged over the scene's (``texture_scale``,
            ``texture_detail``, ``people_phase_seed``, ``objects``...; see ``twin/data/scenes/lab.yaml``),
            plain data, checked as the merged scene file; not with the analytic scene.
    """

    name: str = "lab"
    seed: int = 0
    light: LightOverrides = LightOverrides()
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        choice(self.name, "name", SCENES)
        object.__setattr__(self, "seed", number(self.seed, "seed", lo=0, hi=2**31 - 1, integer=True))
        params = mapping(self.params, "params")
        if params:
            if self.name == ANALYTIC:
                raise FieldError("params", "no params with the 'analytic' scene (it has no scene file)", params)
            try:
                check_overrides(self.name, params)
            except FieldError as exc:
                raise FieldError(join("params", exc.field), exc.expected, exc.value) from None
        object.__setattr__(self, "params", copy.deepcopy(params))

    def overrides(self) -> dict:
        """Scene parameter overrides of :func:`twin.world.scenes.build_scene` (plain data)."""
        out = copy.deepcopy(self.params)
        if self.light.given():
            out["light"] = {**(out.get("light") or {}), **self.light.to_dict()}
        return out


@dataclass(frozen=True)
class PlantSpec:
    """What moves the rig.

    Attributes:
        kind: 'arm' (the A0509) or 'free' (the camera alone, as the paper's simulation).
        mode: arm: 'physics' (velocity motors, PyBullet dynamics) or 'kinematic'.
        desired_joints_deg: arm: q* (deg); None = the 'ready' configuration.
        desired_pose: free: T_world_desired as (t, theta*u); None = the scene's default rig pose
            (the flange pose of 'ready' where the scene has a robot mount, else the centre of its
            first free box with the lenses horizontal).
        substeps: arm: physics (or kinematic) substeps per camera frame.
        command: 'velocity' (each twist applied for a frame period while the next image is taken)
            or 'step' (the authors' loop: the rig moves by exp(v * step_period_s) and settles
            before the next image; twin.plants).
        step_period_s: the step period dt of 'step' (s; the authors' code: 0.3 s).
        latency_frames: 'velocity': 1 applies image k's twist at frame k+1 (ignored with 'step',
            which settles before each image, so that both can be unknowns of one ensemble).
    """

    kind: str = "arm"
    mode: str = "physics"
    desired_joints_deg: tuple[float, float, float, float, float, float] | None = None
    desired_pose: Displacement | None = None
    substeps: int = 8
    command: str = "velocity"
    step_period_s: float = 0.3
    latency_frames: int = 0

    #: Fields written by :meth:`RunSpec.to_doc` only when they differ from these defaults.
    OPTIONAL = {"command": "velocity", "step_period_s": 0.3, "latency_frames": 0}

    def __post_init__(self):
        choice(self.kind, "kind", PLANTS)
        choice(self.mode, "mode", ARM_MODES)
        choice(self.command, "command", PLANT_COMMANDS)
        object.__setattr__(self, "step_period_s", number(self.step_period_s, "step_period_s", lo=0.0, lo_open=True,
                                                         hi=10.0, unit="s"))
        object.__setattr__(self, "latency_frames", number(self.latency_frames, "latency_frames", lo=0, hi=1,
                                                          integer=True))

        if self.desired_joints_deg is not None:
            if self.kind != "arm":
                raise FieldError("desired_joints_deg", "no desired_joints_deg for plant.kind 'free' (it takes desired_pose)",
                                 self.desired_joints_deg)
            object.__setattr__(self, "desired_joints_deg",
                               vector(self.desired_joints_deg, "desired_joints_deg", 6, lo=-720.0, hi=720.0, unit="deg"))
        if self.desired_pose is not None and self.kind != "free":
            raise FieldError("desired_pose", "no desired_pose for plant.kind 'arm' (the arm uses desired_joints_deg)",
                             self.desired_pose.to_doc())
        object.__setattr__(self, "substeps", number(self.substeps, "substeps", lo=1, hi=1000, integer=True))


@dataclass(frozen=True)
class CameraSpec:
    """The rig: working width (px per lens; intrinsics scaled exactly) and calibration file (None:
    ``$TWIN_CALIB`` or ``calib/insta360_one_x2.yaml``)."""

    width: int = 160
    calib: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "width", number(self.width, "width", lo=WIDTH_RANGE[0], hi=WIDTH_RANGE[1],
                                                 integer=True, unit="px per lens"))
        if self.calib is not None:
            text(self.calib, "calib", max_len=4096, allow_empty=False)


@dataclass(frozen=True)
class SceneEvent:
    """A scene event on the run's timeline: the lights switched 'off' or 'on' at an iteration."""

    iteration: int
    lights: Switch

    REQUIRED = ("iteration", "lights")

    def __post_init__(self):
        object.__setattr__(self, "iteration", number(self.iteration, "iteration", lo=0, hi=MAX_ITERATIONS,
                                                     integer=True))
        object.__setattr__(self, "lights", switch(self.lights, "lights"))   # unquoted YAML on / off too


@dataclass(frozen=True)
class CellSpec:
    """A cell file (``runs/real/cell.yaml``): what every experiment in one real cell shares and the
    twin does not know (the camera, the sensor, the arm's look...), declared once. An ensemble over
    several run files naming the same cell file draws these once per sample, for every experiment.

    ref: the path as the run file writes it (relative to the run file); source: the file read;
    title: free text; uncertain: the shared unknowns.
    """

    ref: str
    source: str
    uncertain: Unknowns
    title: str = ""


@dataclass(frozen=True)
class RunSpec:
    """A validated run file: every section as its configuration object.

    Attributes:
        experiment: the run's name (a directory name: letters, digits, '.', '_', '-').
        displacement: Delta r, the start rig frame in the desired rig frame.
        title: free text.
        scene, plant, camera: see :class:`SceneSpec`, :class:`PlantSpec`, :class:`CameraSpec`.
        methods: the servo methods to run (names of the method registry).
        method_options: {method: its Options} (every method of ``methods``; defaults where the file
            gives none).
        feature, control, loop, render, safety, sensor: the configuration of each floor (render's
            light is None: the scene's, with ``scene.light`` over it; safety's cell box None: the
            scene's).
        events: the scene's light schedule.
        seed: the run's seed (sensor noise).
        paper: what the paper reports per method ({outcome, final_error, note}).
        uncertain: the fields the twin does not know and their priors (:mod:`twin.uncertainty`;
            an ordinary run ignores them, ``--ensemble`` samples them).
        cell: the cell file the run file names (``cell:``, relative to the run file): the unknowns
            every experiment in that cell shares (:class:`CellSpec`), or None.
        source: the file it was read from.
    """

    experiment: str
    displacement: Displacement
    title: str = ""
    scene: SceneSpec = SceneSpec()
    plant: PlantSpec = PlantSpec()
    methods: tuple = METHODS
    camera: CameraSpec = CameraSpec()
    feature: FeatureConfig = FeatureConfig()
    control: ControlConfig = ControlConfig()
    loop: LoopConfig = LoopConfig()
    render: RenderSettings = RenderSettings(light=None)
    safety: SafetyConfig = SafetyConfig()
    sensor: SensorConfig = SensorConfig()
    events: tuple = ()
    seed: int = 0
    paper: dict = field(default_factory=dict)
    method_options: dict = field(default_factory=dict)
    uncertain: Unknowns = Unknowns()
    cell: "CellSpec | None" = None
    source: str = ""

    @property
    def width(self) -> int:
        return self.camera.width

    def to_doc(self) -> dict:
        """The run file of this spec (every value explicit): ``parse_run(spec.to_doc()) == spec``."""
        render = {k: v for k, v in dataclasses.asdict(self.render).items() if k != "light"}
        rev = {f: k for k, f in LightOverrides.FILE_KEYS.items()}
        render.update({rev[k]: v for k, v in self.scene.light.to_dict().items()})
        plant = {"kind": self.plant.kind, "mode": self.plant.mode, "substeps": self.plant.substeps}
        plant.update({k: getattr(self.plant, k) for k, d in PlantSpec.OPTIONAL.items() if getattr(self.plant, k) != d})
        if self.plant.desired_joints_deg is not None:
            plant["desired_joints_deg"] = list(self.plant.desired_joints_deg)
        if self.plant.desired_pose is not None:
            plant["desired_pose"] = self.plant.desired_pose.to_doc()
        sensor = {k: v for k, v in self.sensor.to_dict().items() if k != "seed"}
        camera = {"width": self.camera.width}
        if self.camera.calib is not None:
            camera["calib"] = self.camera.calib
        safety = self.safety.to_dict()
        if safety.get("enforce") is True:            # the default, left out as before the field existed
            del safety["enforce"]
        scene = {"name": self.scene.name, "seed": self.scene.seed}
        if self.scene.params:
            scene["params"] = copy.deepcopy(self.scene.params)
        doc = {
            "experiment": self.experiment, "title": self.title, "scene": scene,
            "plant": plant, "displacement": self.displacement.to_doc(), "methods": list(self.methods),
            "method_options": {m: dataclasses.asdict(o) for m, o in self.method_options.items()},
            "camera": camera, "feature": dataclasses.asdict(self.feature), "control": dataclasses.asdict(self.control),
            "loop": dataclasses.asdict(self.loop), "render": render,
            "safety": {k: v for k, v in safety.items() if v is not None}, "sensor": sensor,
            "events": [{"iteration": e.iteration, "lights": e.lights} for e in self.events],
            "seed": self.seed, "paper": copy.deepcopy(self.paper), "uncertain": self.uncertain.to_doc(),
            "cell": None if self.cell is None else self.cell.ref,
        }
        return {k: doc[k] for k in SECTIONS if (k != "uncertain" or self.uncertain) and (k != "cell" or self.cell)}

    def with_fields(self, changes: dict, source: str | None = None) -> "RunSpec":
        """A copy with run-file fields changed, given by their dotted paths (``camera.width``,
        ``loop.max_iterations``, ``sensor.vignetting_strength``, ``events.0.iteration`` -- a
        number indexes a list; a whole section by its name), validated exactly as a run file:
        errors name ``source`` (default: the spec's file)."""
        src = source or self.source
        doc = self.to_doc()
        for path, value in changes.items():
            node, parts = doc, str(path).split(".")
            for i, p in enumerate(parts):
                last = i == len(parts) - 1
                if isinstance(node, list):
                    if not (p.isdigit() and int(p) < len(node)):
                        raise located(RunFileError, src, ".".join(parts[:i + 1]),
                                      f"no such field ({'.'.join(parts[:i])} is a list of {len(node)} items)")
                    p = int(p)
                elif not isinstance(node, dict):
                    raise located(RunFileError, src, ".".join(parts[:i + 1]),
                                  f"no such field ({'.'.join(parts[:i])} is a value, not a section)")
                if last:
                    node[p] = copy.deepcopy(value)
                else:
                    if isinstance(node, dict) and node.get(p) is None:
                        node[p] = {}
                    node = node[p]
        return parse_run(doc, src)

    def replace(self, **kw) -> "RunSpec":
        """dataclasses.replace for already-validated parts."""
        return dataclasses.replace(self, **kw)


# ---------------------------------------------------------------------------------- parsing
def known_methods() -> tuple:
    """Every method a run may name: the registry's (built-ins and plug-ins)."""
    from twin import methods

    return methods.names()


def parse_methods(path, doc: dict, error: type[Exception] = RunFileError, known=None) -> tuple:
    """The document's ``methods``: a name or a non-empty list of distinct registered names (default:
    the paper's three)."""
    known = known_methods() if known is None else known
    methods = doc.get("methods", list(METHODS))
    if isinstance(methods, str):
        methods = [methods]
    try:
        methods = sequence(methods, "methods", min_len=1, max_len=32)
        for i, m in enumerate(methods):
            if m not in known:
                from twin import methods as registry

                if isinstance(m, str) and m in registry.plugin_errors():
                    raise FieldError(f"methods[{i}]", f"a working method: {registry.plugin_errors()[m]}")
            choice(m, f"methods[{i}]", known)
        if len(set(methods)) != len(methods):
            raise FieldError("methods", "distinct method names", methods)
    except FieldError as exc:
        raise located(error, path, exc.field, exc.detail) from None
    return tuple(methods)


def parse_method_options(path, doc: dict, methods: tuple, error: type[Exception] = RunFileError,
                         section: str = "method_options") -> dict:
    """``method_options``: {method name: its options mapping}, each checked by the method's Options
    (:func:`twin.methods.make_options`); returns {name: Options instance} for the named methods."""
    from twin import methods as registry

    try:
        d = mapping(doc.get("method_options"), section)
        for k in d:
            if k not in methods:
                raise FieldError(f"{section}.{k[:40]}", f"options of a method the run names ({', '.join(methods)})")
    except FieldError as exc:
        raise located(error, path, exc.field, exc.detail) from None
    return {m: registry.make_options(registry.get(m), d.get(m), source=path, section=f"{section}.{m}", error=error)
            for m in methods}


def _paper(path, doc) -> dict:
    paper = keys(doc, "paper", (), METHODS)
    out = {}
    for m, p in paper.items():
        keys(p, f"paper.{m}", ("outcome",), ("final_error", "note", "min_iterations"))
        choice(p["outcome"], f"paper.{m}.outcome", OUTCOMES_PAPER)
        entry = {"outcome": p["outcome"]}
        if "min_iterations" in p:
            entry["min_iterations"] = number(p["min_iterations"], f"paper.{m}.min_iterations", lo=1, hi=MAX_ITERATIONS,
                                             integer=True)
        if "final_error" in p:
            fe = keys(p["final_error"], f"paper.{m}.final_error", ("t_mm", "r_deg"))
            entry["final_error"] = {
                "t_mm": list(vector(fe["t_mm"], f"paper.{m}.final_error.t_mm", 3, lo=-1e5, hi=1e5, unit="mm")),
                "r_deg": list(vector(fe["r_deg"], f"paper.{m}.final_error.r_deg", 3, lo=-360.0, hi=360.0, unit="deg"))}
        if "note" in p:
            entry["note"] = text(p["note"], f"paper.{m}.note", max_len=500)
        out[m] = entry
    return out


def input_digests(calib: str | None, scene: str, arm: bool) -> dict:
    """{input: sha256 of its bytes} of the files a run reads besides its run file: the calibration
    (``camera.calib``, else ``$TWIN_CALIB`` or the shipped one), the scene files (not for the
    analytic room) and, for an arm, the URDF with every file it names. Keyed by the input's role
    and name, not its path: the same contents elsewhere hash the same. A missing or unreadable
    input is an InputError naming it (a campaign refuses up front instead of failing every run)."""
    from xml.etree.ElementTree import ParseError

    from twin.calib import CalibrationError, default_calib_path
    from twin.world.catalog import SceneError, scene_files
    from twin.yamlio import file_digest

    import os

    env = calib is None and os.environ.get("TWIN_CALIB")
    out = {"calib": file_digest(locate(calib) if calib is not None else default_calib_path(),
                                "calibration file" + (" (TWIN_CALIB)" if env else ""), CalibrationError)}
    if scene != ANALYTIC:
        out.update({f"scene/{p.name}": file_digest(p, "scene file", SceneError) for p in scene_files(scene)})
    if arm:
        from twin.world.robot import robot_files

        try:
            files = robot_files()
        except (OSError, ParseError) as exc:
            raise RunFileError(f"cannot read the robot model: {exc}") from None
        root = files[0].parent
        out.update({f"robot/{p.relative_to(root) if p.is_relative_to(root) else p.name}":
                    file_digest(p, "robot file", RunFileError) for p in files})
    return out


def spec_input_digests(spec: RunSpec) -> dict:
    """:func:`input_digests` of a run."""
    return input_digests(spec.camera.calib, spec.scene.name, spec.plant.kind == "arm")


def parse_run(doc: Any, path="<run>") -> RunSpec:
    """Validate a run document (already YAML-loaded) into a RunSpec."""
    err = RunFileError

    def section(name, cls, **kw):
        return from_mapping(cls, doc.get(name), source=path, section=name, error=err, **kw)

    try:
        keys(doc, "", ("experiment", "displacement"), [s for s in SECTIONS if s not in ("experiment", "displacement")])
        exp = text(doc["experiment"], "experiment", max_len=64, allow_empty=False, forbid=EXPERIMENT_FORBID)
        if exp.startswith(".") or not all(c.isalnum() or c in "._-" for c in exp):
            raise FieldError("experiment", "a name of letters, digits, '.', '_' and '-' (it names directories)", exp)
        title = text(doc.get("title", ""), "title", max_len=300)
        sc = keys(doc.get("scene", {"name": "lab"}), "scene", ("name",), ("seed", "params"))
        render = keys(doc.get("render"), "render", (), RENDER_KEYS)
        light_doc = {k: v for k, v in render.items() if k in LightOverrides.FILE_KEYS}
        pl = keys(doc.get("plant", {"kind": "arm"}), "plant", ("kind",),
                  ("mode", "desired_joints_deg", "desired_pose", "substeps", "command", "step_period_s",
                   "latency_frames"))
        events_doc = sequence(doc.get("events"), "events", max_len=MAX_EVENTS)
        paper = _paper(path, doc.get("paper"))
        seed = number(doc.get("seed", 0), "seed", lo=0, hi=2**63 - 1, integer=True)
        sensor_doc = mapping(doc.get("sensor"), "sensor")
        if "seed" in sensor_doc:
            raise FieldError("sensor.seed", "the run's 'seed' instead (one seed drives the sensor noise)")
    except FieldError as exc:
        raise located(err, path, exc.field, exc.detail) from None

    light = from_mapping(LightOverrides, light_doc, source=path, section="render", error=err,
                         aliases=LightOverrides.FILE_KEYS)
    scene = dataclasses.replace(from_mapping(SceneSpec, sc, source=path, section="scene", error=err), light=light)
    plant = from_mapping(PlantSpec, pl, source=path, section="plant", error=err)
    if scene.name == ANALYTIC and plant.kind != "free":
        raise located(err, path, "plant.kind", "expected 'free': the 'analytic' scene has no robot")
    render_settings = from_mapping(RenderSettings, {k: v for k, v in render.items() if k not in LightOverrides.FILE_KEYS},
                                   source=path, section="render", error=err, base=RenderSettings(light=None))
    if render_settings.renderer == "gl" and light.shadow:
        raise located(err, path, "render.shadow", "expected false with renderer 'gl' (it draws no shadows)")
    try:
        sensor = SensorConfig.from_dict(sensor_doc)
    except FieldError as exc:
        raise located(err, path, join("sensor", exc.field), exc.detail) from None
    events = tuple(from_mapping(SceneEvent, ev, source=path, section=f"events[{i}]", error=err)
                   for i, ev in enumerate(events_doc))
    methods = parse_methods(path, doc)
    spec = RunSpec(
        experiment=exp, title=title, displacement=section("displacement", Displacement), scene=scene, plant=plant, methods=methods, camera=section("camera", CameraSpec),
        feature=section("feature", FeatureConfig), control=section("control", ControlConfig),
        loop=section("loop", LoopConfig), render=render_settings, safety=section("safety", SafetyConfig),
        sensor=dataclasses.replace(sensor, seed=seed), events=events, seed=seed, paper=paper,
        method_options=parse_method_options(path, doc, methods), source=str(path))
    base = spec
    if doc.get("uncertain") is not None:
        unknowns = parse_unknowns(doc["uncertain"], source=path, error=err,
                                  check=lambda changes: base.with_fields(changes, str(path)))
        spec = spec.replace(uncertain=unknowns)
    if doc.get("cell") is not None:
        spec = spec.replace(cell=parse_cell(doc["cell"], path, base, spec.uncertain))
    return spec


def limits_off_spec(spec: RunSpec) -> RunSpec:
    """The limits-off counterfactual of a run: the same plant from the same start, every limit
    checked but none stopping it (``safety.enforce: false``)."""
    return spec.with_fields({"safety.enforce": False})


def free_rig_spec(spec: RunSpec, T_world_desired, T_world_start) -> RunSpec:
    """The free-rig counterfactual of a run: the camera alone (``plant.kind: free``) between the
    run's desired and start rig poses (an arm run's come from q* and its IK-exact start), with the
    run's loop, law, sensor and scene; the run's unknowns are left out (a single run)."""
    from twin.geometry import invert, pose_to_tu

    T_d, T_s = np.asarray(T_world_desired, float), np.asarray(T_world_start, float)
    td, rd = pose_to_tu(T_d)
    t, r = pose_to_tu(invert(T_d) @ T_s)
    doc = spec.to_doc()
    doc.pop("uncertain", None)
    plant = {k: v for k, v in doc["plant"].items() if k not in ("kind", "desired_joints_deg", "desired_pose")}
    plant.update(kind="free", desired_pose={"t_m": td.tolist(), "thetau_deg": rd.tolist()})
    doc["plant"] = plant
    doc["displacement"] = {"t_m": t.tolist(), "thetau_deg": r.tolist()}
    return parse_run(doc, spec.source)


def parse_cell(ref, path, spec: RunSpec, own: Unknowns) -> CellSpec:
    """The cell file a run file names (``cell: FILE``, relative to the run file): a mapping with
    ``uncertain:`` (the shared unknowns, checked against this run) and an optional ``title``. A
    field the run file's own ``uncertain:`` also declares is refused (it is declared once)."""
    err = RunFileError
    try:
        ref = text(ref, "cell", max_len=300, allow_empty=False)
    except FieldError as exc:
        raise located(err, path, exc.field, exc.detail) from None
    cell_path = Path(path).parent / ref
    if not cell_path.is_file():
        raise located(err, path, "cell", f"a cell file (relative to the run file); {cell_path} is not a file")
    cdoc = read_yaml(cell_path, "cell file", err)
    try:
        keys(cdoc, "", ("uncertain",), ("title",))
        title = text(cdoc.get("title", ""), "title", max_len=300)
    except FieldError as exc:
        raise located(err, cell_path, exc.field, exc.detail) from None
    shared = parse_unknowns(cdoc["uncertain"], source=cell_path, error=err,
                            check=lambda changes: spec.with_fields(changes, str(path)))
    if not shared:
        raise located(err, cell_path, "uncertain", "at least one shared unknown")
    for u in own.items:
        for c in shared.items:
            if u.path == c.path or u.path.startswith(c.path + ".") or c.path.startswith(u.path + "."):
                raise located(err, path, f"uncertain.{u.path}",
                              f"a field the cell file {cell_path} does not declare (it declares {c.path}: shared "
                              f"unknowns are declared once, in the cell file)")
    return CellSpec(str(ref), str(cell_path), shared, title)


def load_run(path) -> RunSpec:
    """Read and validate a run file."""
    path = locate(path)
    return parse_run(read_yaml(path, "run file", RunFileError), path)


def runs_dir() -> Path:
    """``$TWIN_RUNS_DIR`` or the repository's ``runs/``."""
    import os

    env = os.environ.get("TWIN_RUNS_DIR")
    return Path(env) if env else shipped_dir("runs")


__all__ = ["RunSpec", "CellSpec", "parse_cell", "RunFileError", "StartError", "Displacement", "SceneSpec", "PlantSpec",
           "CameraSpec", "SceneEvent", "parse_run", "load_run", "parse_methods", "runs_dir", "SCENES", "limits_off_spec",
           "free_rig_spec"]
