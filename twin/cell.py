"""The robot cell of one run: :class:`Cell`, made from a :class:`~twin.runfile.RunSpec` by
:func:`open_cell` -- the world (a PyBullet cell opened by :func:`twin.world.assembly.open_world`,
or the numpy box room of :mod:`twin.analytic`), the plant that moves the rig, the sensor model,
the desired acquisition and the start.

Conventions:
    * The lens poses used for rendering come from the rig calibration (calib/*.yaml) composed with
      the flange pose, the same transforms the interaction matrix uses (the URDF's lens frames are
      tested equal to them).
    * Arm runs: q* (``plant.desired_joints_deg`` or the 'ready' configuration) gives
      T_world_desired; q0 is found by IK for T_world_start = T_world_desired @ exp(displacement)
      within every limit.
    * Free rig without ``plant.desired_pose``: the flange pose of 'ready' on the scene's robot mount,
      or, without a mount, the centre of the scene's first free box with the lenses horizontal.
    * Dynamic scenes: the desired acquisition is taken at scene time :data:`DESIRED_TIME_S` (before
      the run starts at t = 0): the occluders are elsewhere, as people never stood still in the paper.
    * Run-file light events become the scene's light schedule (iteration -> on/off).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twin.calib import DHRig, load_rig
from twin.geometry import make_pose, pose_from_tu
from twin.realism import SensorModel
from twin.records import LensImage
from twin.runfile import RunSpec, StartError
from twin.world.catalog import ANALYTIC

DESIRED_TIME_S = -20.0
#: Rig orientation of a free rig's default pose: flange z horizontal, the lenses looking sideways,
#: as the arm's 'ready' configuration holds it.
R_WORLD_RIG_DEFAULT = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
#: Free rig poses must keep this clearance (m) from every obstacle.
FREE_CLEARANCE_M = 0.05


@dataclass
class Cell:
    """Everything one run needs, ready to step (close it, or use it as a context manager).

    Attributes:
        spec: the run.
        rig: the calibrated rig at the run's width.
        world: what renders the lenses (:class:`twin.world.assembly.World` or the analytic world).
        plant: moves the rig (:class:`twin.plants.ArmPlant` or :class:`twin.plants.FreeFlyingPlant`).
        sensor: the sensor model applied to every acquisition.
        desired_images: the desired acquisition (c1, c2) as the sensor delivered it.
        desired_ranges: the desired range maps, when ``with_range``.
        T_world_desired, T_world_start: desired and start rig poses.
        q_desired, q_start: the arm's q* and q0 (rad), None for a free rig.
        lenses: the lenses rendered during the run (the others come back blank).
        with_range: acquisitions carry range maps.
        self_mask: acquisitions mark in ``robot_mask`` the pixels where the arm's own links are
            seen now or in the desired acquisition, grown by the sensor's defocus PSF (where
            their light reaches: :meth:`twin.realism.SensorModel.spread_mask`)
            (``feature.self_mask`` on an arm run).
        desired_robot_masks: where the arm is seen in the desired acquisition (with ``self_mask``).
        describe: every setting of the world, for the run summary.
        view: what a 3D view can show (the robot model), or None.
    """

    spec: RunSpec
    rig: DHRig
    world: Any
    plant: Any
    sensor: SensorModel
    desired_images: list
    T_world_desired: np.ndarray
    T_world_start: np.ndarray
    q_desired: list | None = None
    q_start: list | None = None
    desired_ranges: list | None = None
    lenses: tuple = (0, 1)
    with_range: bool = False
    self_mask: bool = False
    desired_robot_masks: list | None = None
    describe: dict = field(default_factory=dict)
    view: dict | None = None
    last_timings_ms: dict = field(default_factory=dict)
    offloaded: bool = False

    @property
    def scene(self):
        return getattr(self.world, "scene", None)

    @property
    def robot(self):
        return getattr(self.world, "robot", None)

    def render(self, T_world_rig, iteration: int = 0, lenses=None) -> list:
        """The ideal images (no sensor) at a rig pose, in the world's current state."""
        return self.world.render(T_world_rig, iteration, lenses, self.with_range)

    def offload(self, servo, needs_ranges: bool = False) -> bool:
        """With render workers, move each lens's per-frame work into the worker that renders it:
        the sensor model, the robot mask and the servo's share of the normal equations
        (``servo.lens_parts()``, :class:`twin.control.LensServo`). Acquisitions then carry each
        lens's :class:`~twin.control.LensTerms` (``LensImage.terms``) and the servo steps from
        them (``servo.step_terms``): the same calls on the same images as in one process, so the
        same trajectory bit for bit, with the two lenses' work in parallel. Returns whether it
        offloaded (not without workers, nor for a servo without ``lens_parts``). A :meth:`reset`
        undoes it."""
        parts = getattr(servo, "lens_parts", None)
        if not (getattr(self.world, "parallel", False) and callable(parts)):
            return False
        parts = parts()
        masks = self.desired_robot_masks if self.self_mask else None
        self.world.renderer.install([LensPipeline(i, self.sensor, parts.get(i), None if masks is None else masks[i],
                                                  self.self_mask, needs_ranges)
                                     for i in range(len(self.rig.cameras))])
        self.offloaded = True
        return True

    def _acquire_offloaded(self, iteration: int, time_s: float) -> list:
        t0 = time.perf_counter()
        if self.scene is not None:
            self.scene.set_time(time_s)
        sensor, n = self.sensor, len(self.rig.cameras)
        t = sensor.frame_time(time_s)
        T = self.plant.rig_pose()
        if sensor.needs_linear_for_gain():   # the first frame's AE settles on both lenses' images
            B = self.world.render(T, iteration, None, self.with_range, self.self_mask, post_args=[("linear",)] * n)
            res = self.world.renderer.repost([("finish", sensor.frame_gain(t, B), True)] * n)
        else:
            g = sensor.frame_gain(t)
            res = self.world.render(T, iteration, None, self.with_range, self.self_mask,
                                    post_args=[("finish", g, False)] * n)
        metered = 0.0
        for r in res:
            metered += r["share"]
        sensor.end_frame(t, metered)
        out = [LensImage(np.asarray(r["image"], np.float32), m, r["range_m"], r["robot_mask"], r["terms"])
               for r, m in zip(res, self.world.renderer.masks)]
        worker = {k: max(r["ms"][k] for r in res) for k in res[0]["ms"]}
        self.last_timings_ms = {"workers": 1e3 * (time.perf_counter() - t0), **{f"worker_{k}": v for k, v in worker.items()}}
        return out

    def acquire(self, iteration: int = 0, time_s: float | None = None) -> list:
        """One acquisition at the plant's current pose and scene time ``time_s`` (default: the
        iteration's frame time; with step moves, ``plant.command: step``, the plant's clock),
        through the sensor model: [LensImage c1, LensImage c2]."""
        if time_s is None:
            stepped = self.spec.plant.command == "step"
            time_s = float(self.plant.time) if stepped else iteration * self.spec.loop.frame_period_s
        time_s = float(time_s)
        if self.offloaded:
            return self._acquire_offloaded(iteration, time_s)
        t0 = time.perf_counter()
        if self.scene is not None:
            self.scene.set_time(time_s)
        raw = self.world.render(self.plant.rig_pose(), iteration, self.lenses, self.with_range, self.self_mask)
        t1 = time.perf_counter()
        out = self.sensor.apply(raw, time_s=time_s)
        if self.self_mask:
            out = [a if a.robot_mask is None else dataclasses.replace(a, robot_mask=a.robot_mask | d)
                   for a, d in zip(out, self.desired_robot_masks)]
        self.last_timings_ms = {"render": 1e3 * (t1 - t0), "sensor": 1e3 * (time.perf_counter() - t1)}
        return out

    def step(self, v_rig, dt: float | None = None, iteration: int = 0):
        """Move the rig by the twist ``v_rig`` (rig frame) for one frame period (default the run's)."""
        return self.plant.step(v_rig, self.spec.loop.frame_period_s if dt is None else dt, iteration)

    def reset(self, desired_pose=None, displacement=None, seed: int | None = None) -> None:
        """Start again without rebuilding the world: the desired acquisition taken anew, the plant
        at the start, the sensor back at its first frame. A free rig may take a new desired pose
        and displacement (each a :class:`~twin.runfile.Displacement` or six numbers t_m, then
        thetau_deg), checked as :func:`open_cell` checks them; ``seed`` replaces the run's seed
        (sensor noise). ``spec`` and the poses follow.

        Raises:
            StartError: a pose the run cannot use (the cell is left as it was).
            ValueError: a new desired pose or displacement for an arm (its q* and q0 come from
                the run file: open a new cell).
        """
        from twin.runfile import Displacement

        spec, arm = self.spec, self.spec.plant.kind == "arm"
        if arm and (desired_pose is not None or displacement is not None):
            raise ValueError("an arm cell keeps the desired configuration and start it was opened with: open a new cell")

        def pose6(v):
            if isinstance(v, Displacement):
                return v
            v = [float(x) for x in np.asarray(v, dtype=float).ravel()]
            if len(v) != 6:
                raise ValueError(f"expected six numbers (t_m[3], thetau_deg[3]), got {len(v)}")
            return Displacement(tuple(v[:3]), tuple(v[3:]))

        plant_spec = spec.plant if desired_pose is None else dataclasses.replace(spec.plant,
                                                                                 desired_pose=pose6(desired_pose))
        disp = spec.displacement if displacement is None else pose6(displacement)
        seed = spec.seed if seed is None else int(seed)
        spec = spec.replace(plant=plant_spec, displacement=disp, seed=seed,
                            sensor=dataclasses.replace(spec.sensor, seed=seed))
        T_des, T_start = self.T_world_desired, self.T_world_start
        if not arm:
            if desired_pose is not None:
                T_des = pose_from_tu(plant_spec.desired_pose.t_m, plant_spec.desired_pose.thetau_deg)
            T_start = T_des @ pose_from_tu(disp.t_m, disp.thetau_deg)
            if isinstance(self.world, AnalyticWorld):
                _check_analytic_poses(spec, self.world.room, T_des, T_start, self.rig)
            else:
                _check_free_poses(spec, self.scene, T_des, T_start, self.plant.collision)
        sensor = _sensor(spec, self.rig)
        if self.offloaded:
            self.world.renderer.install([None] * len(self.rig.cameras))
            self.offloaded = False
        if self.scene is not None:
            self.scene.set_time(DESIRED_TIME_S)
        if arm:
            self.robot.set_joint_positions(np.asarray(self.q_desired))
        raw = self.world.render(T_des, -1, None, self.with_range, self.self_mask)
        if self.scene is not None:
            self.scene.set_time(0.0)
        if arm:
            self.plant.reset(np.asarray(self.q_start))
        else:
            self.plant.reset(T_start)
        self.spec, self.sensor, self.T_world_desired, self.T_world_start = spec, sensor, T_des, T_start
        desired = sensor.desired(raw)               # robot masks grown by the sensor's PSF
        self.desired_images = [a.image for a in desired]
        self.desired_ranges = [a.range_m for a in raw] if self.with_range else None
        if self.self_mask:
            self.desired_robot_masks = [a.robot_mask for a in desired]

    def scene_view(self) -> dict:
        """What a 3D view can draw of the world, as plain data built once per call:
        ``{"scene": name, "meshes": [...], "people": {name: {"path", "floor_z"}}}`` with the
        meshes of :meth:`twin.world.scenes.Scene.visual_meshes` (the analytic room: its walls)
        and each person's path (``path.pose_xy_yaw(t_s)``: where it stands at scene time t)."""
        if isinstance(self.world, AnalyticWorld):
            return {"scene": ANALYTIC, "meshes": self.world.visual_meshes(), "people": {}}
        sc = self.scene
        return {"scene": sc.name, "meshes": sc.visual_meshes(),
                "people": {n: {"path": path, "floor_z": float(sc.floor_z)} for n, (path, _) in sc.people.items()}}

    def close(self) -> None:
        self.world.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class LensPipeline:
    """What a render worker does with its lens's image in an offloaded run (:meth:`Cell.offload`):
    the sensor model at the frame's gain, the robot mask joined with the desired one, and the
    servo's :class:`~twin.control.LensTerms` -- the calls :meth:`Cell.acquire` and
    ``PhotometricServo.step`` make for that lens in one process.

    Called as ``pipeline(lens_image, args)`` with ``("linear",)`` (the lens's linear image, for the
    first frame's auto-exposure) or ``("finish", gain, reuse_linear)``; the latter returns
    ``{"image", "range_m", "robot_mask", "share", "terms", "ms"}`` (the image as uint8 when the
    sensor quantises: the same values, a quarter of the bytes through the pipe)."""

    def __init__(self, lens: int, sensor: SensorModel, part, desired_robot_mask, self_mask: bool, needs_ranges: bool):
        self.lens, self.sensor, self.part = int(lens), sensor, part
        self.desired_robot_mask, self.self_mask, self.needs_ranges = desired_robot_mask, bool(self_mask), needs_ranges
        self._B = None

    def __call__(self, li: LensImage, args):
        t0 = time.perf_counter()
        if args[0] == "linear":
            self._B = self.sensor.lens_linear(self.lens, li)
            return self._B
        _, g, reuse = args
        B = self._B if reuse else self.sensor.lens_linear(self.lens, li)
        y, share = self.sensor.lens_finish(self.lens, B, g)
        t1 = time.perf_counter()
        robot = self.sensor.spread_mask(li.robot_mask)      # as SensorModel.apply passes it on
        if self.self_mask and robot is not None:
            robot = robot | self.desired_robot_mask
        terms = None
        if self.part is not None:
            terms = self.part.terms(y, li.range_m if self.needs_ranges else None, robot, keep_e=False)
        t2 = time.perf_counter()
        image = y.astype(np.uint8) if self.sensor.config.quantize_8bit else y
        return {"image": image, "range_m": li.range_m, "robot_mask": robot, "share": share, "terms": terms,
                "ms": {"sensor": 1e3 * (t1 - t0), "feature_L": 1e3 * (t2 - t1)}}


class AnalyticWorld:
    """The numpy box room of :mod:`twin.analytic` behind the world's ``render`` interface."""

    scene = None
    robot = None

    def __init__(self, seed: int, rig: DHRig):
        from twin.analytic import AnalyticBoxWorld

        self.room = AnalyticBoxWorld(seed=seed)
        self.rig = rig

    def render(self, T_world_rig, iteration: int = 0, lenses=None, with_range: bool = False,
               robot_mask: bool = False) -> list:
        poses = [np.asarray(T_world_rig, float) @ T for T in self.rig.T_flange_camera]
        return [self.room.render_lens(c, T) if lenses is None or i in lenses else LensImage.blank(c)
                for i, (c, T) in enumerate(zip(self.rig.cameras, poses))]

    def visual_meshes(self) -> list[dict]:
        """The room's walls as one inward-facing mesh in mid grey (the texture's mean)."""
        from twin.world.meshes import box_mesh

        lo, hi = self.room.lo, self.room.hi
        V, I, _, N = box_mesh(0.5 * (hi - lo), 0.5 * (lo + hi))
        return [{"name": "room", "vertices": V.astype(np.float32), "normals": (-N).astype(np.float32),
                 "triangles": I.reshape(-1, 3)[:, ::-1].astype(np.uint32), "rgb": (128, 128, 128),
                 "T_world_body": np.eye(4), "person": None}]

    def close(self) -> None:
        pass


def open_cell(spec: RunSpec, *, lenses=(0, 1), workers: int = 0, with_range: bool = False) -> Cell:
    """Build the cell of ``spec``.

    Args:
        spec: the run.
        lenses: lenses rendered during the run (the desired acquisition always has both).
        workers: 2 renders the lenses in two worker processes (PyBullet scenes only).
        with_range: acquisitions (and the desired one) carry range maps.

    Raises:
        StartError (an InputError): a start, desired pose or scene the run cannot use, naming the run
        file; CalibrationError for the calibration file; GLUnavailable for renderer 'gl'.
    """
    rig = load_rig(spec.camera.calib, width=spec.camera.width)
    for i, cam in enumerate(rig.cameras):
        if not cam.mask(spec.feature.border_px).any():
            raise StartError(f"{spec.source}: field 'feature.border_px': {spec.feature.border_px} px leaves no pixel "
                             f"of lens c{i + 1} at width {spec.camera.width}")
    if spec.scene.name == ANALYTIC:
        return _open_analytic(spec, rig, tuple(lenses), with_range)
    return _open_pybullet(spec, rig, tuple(lenses), workers, with_range)


def _sensor(spec, rig):
    return SensorModel(spec.sensor, rig.cameras, frame_period_s=spec.loop.frame_period_s)


def _open_analytic(spec: RunSpec, rig: DHRig, lenses, with_range) -> Cell:
    from twin.plants import FreeFlyingPlant

    world = AnalyticWorld(spec.scene.seed, rig)
    room = world.room
    dp = spec.plant.desired_pose
    T_world_desired = (pose_from_tu(dp.t_m, dp.thetau_deg) if dp is not None
                       else make_pose(R_WORLD_RIG_DEFAULT, 0.5 * (room.lo + room.hi)))
    T_world_start = T_world_desired @ pose_from_tu(spec.displacement.t_m, spec.displacement.thetau_deg)
    _check_analytic_poses(spec, room, T_world_desired, T_world_start, rig)
    # the room's walls are the workspace: a lens coming within 5 cm of one is a violation, not a crash
    margin = analytic_margin(rig)
    plant = FreeFlyingPlant(T_world_start, cell_box_min=room.lo + margin, cell_box_max=room.hi - margin,
                            **_command(spec), enforce=spec.safety.enforce)
    sensor = _sensor(spec, rig)
    raw = world.render(T_world_desired, -1, None, with_range)
    return Cell(spec=spec, rig=rig, world=world, plant=plant, sensor=sensor, desired_images=[a.image for a in sensor.desired(raw)],
                desired_ranges=[a.range_m for a in raw] if with_range else None, T_world_desired=T_world_desired,
                T_world_start=T_world_start, lenses=lenses, with_range=with_range,
                describe={"scene": ANALYTIC, "seed": spec.scene.seed})


def _command(spec) -> dict:
    """The plant's command settings of a run (``plant.command``, ``step_period_s``, ``latency_frames``)."""
    p = spec.plant
    return {"command": p.command, "step_period_s": p.step_period_s, "latency_frames": p.latency_frames}


def analytic_margin(rig: DHRig) -> float:
    """How far the rig origin must stay from the analytic room's walls (m): the lens centres'
    distance from it plus 5 cm, so that every lens stays inside the room it renders."""
    return max(float(np.linalg.norm(np.asarray(T)[:3, 3])) for T in rig.T_flange_camera) + 0.05


def _check_analytic_poses(spec, room, T_world_desired, T_world_start, rig) -> None:
    margin = analytic_margin(rig)
    for name, T in (("desired", T_world_desired), ("start", T_world_start)):
        if not room.contains(T[:3, 3], margin):
            raise StartError(f"{spec.source}: the {name} rig pose {np.round(T[:3, 3], 3).tolist()} is not inside the "
                             f"analytic room with {margin:.2f} m clearance (the lenses are "
                             f"{margin - 0.05:.2f} m from the rig origin)")


def _check_free_poses(spec, scene, T_world_desired, T_world_start, rig_collision) -> None:
    """A free rig's desired and start poses: the rig origin inside the cell box, the whole camera
    (rig origin, camera body, lenses: :class:`twin.world.rig_body.RigCollision`) at least
    FREE_CLEARANCE_M from every obstacle."""
    box = scene.cell_box
    for name, T in (("desired", T_world_desired), ("start", T_world_start)):
        p = T[:3, 3]
        if np.any(p < box[0]) or np.any(p > box[1]):
            raise StartError(f"{spec.source}: the {name} rig pose {np.round(p, 3).tolist()} is outside the cell "
                             f"box of scene '{spec.scene.name}' {np.asarray(box).round(3).tolist()}")
        part, d, ob = min(rig_collision.distances(T, FREE_CLEARANCE_M), key=lambda x: x[1])
        if d < FREE_CLEARANCE_M:
            raise StartError(f"{spec.source}: at the {name} rig pose {np.round(p, 3).tolist()} the camera ({part}) is "
                             f"inside or within {100 * FREE_CLEARANCE_M:g} cm of '{ob}' of scene '{spec.scene.name}'")


def _check_gl(spec):
    if spec.render.renderer == "gl":
        from twin.world.gl_renderer import GLTiles, GLUnavailable

        try:  # fail here with the run file's name, not in a render worker
            GLTiles.check()
        except GLUnavailable as exc:
            raise StartError(f"{spec.source}: field 'render.renderer': {exc}") from None


def ready_rig_pose(T_world_base) -> np.ndarray:
    """T_world_flange of the arm's 'ready' configuration on a mount at ``T_world_base`` (forward
    kinematics in a scratch client: the world the run renders is not touched)."""
    from twin.world.assembly import open_world

    with open_world(None, robot=True) as w:
        w.robot.set_joint_positions(w.robot.named_configuration("ready"))
        return np.asarray(T_world_base, float) @ w.robot.flange_pose()


def _open_pybullet(spec: RunSpec, rig: DHRig, lenses, workers: int, with_range) -> Cell:
    from twin.plants import ArmPlant, FreeFlyingPlant, StartPoseError, solve_start_configuration
    from twin.safety import SafetyMonitor
    from twin.world.assembly import open_world
    from twin.world.catalog import SceneError
    from twin.world.renderer import settings_record

    overrides = spec.scene.overrides()
    if spec.events:
        overrides["light_schedule"] = {"events": [{"iteration": e.iteration, "state": e.lights} for e in spec.events]}
    _check_gl(spec)
    arm = spec.plant.kind == "arm"
    try:
        world = open_world(spec.scene.name, spec.scene.seed, overrides=overrides, robot=arm, cameras=rig.cameras,
                           T_flange_lens=rig.T_flange_camera, settings=spec.render, workers=workers)
    except SceneError as exc:
        msg = str(exc)
        if "has no robot mount" in msg:
            msg += ": use plant.kind 'free'"
        raise StartError(f"{spec.source}: scene '{spec.scene.name}': {msg}") from None
    try:
        scene, robot = world.scene, world.robot
        settings = world.renderer.settings
        q_star = q0 = None
        monitor = safety_cfg = None
        if arm:
            q_star = (np.radians(spec.plant.desired_joints_deg) if spec.plant.desired_joints_deg is not None
                      else robot.named_configuration("ready"))
            safety_cfg = scene_safety(spec.safety, scene)
            monitor = SafetyMonitor(robot, safety_cfg, obstacles=scene.obstacles, floor_z=scene.floor_z,
                                    table_top_z=scene.table_top_z, table_xy_box=scene.table_xy_box)
            robot.set_joint_positions(q_star)
            scene.set_time(DESIRED_TIME_S)
            viol, _ = monitor.check(0, 0.0, full=True)
            if viol is not None:
                raise StartError(f"{spec.source}: the desired configuration violates a limit: {viol.message()}")
            T_world_desired = robot.flange_pose()
            try:
                q0 = solve_start_configuration(robot, q_star, spec.displacement.t_m, spec.displacement.thetau_deg,
                                               monitor=monitor)
            except StartPoseError as exc:
                raise StartError(f"{spec.source}: {exc}") from None
            robot.set_joint_positions(q_star)
        else:
            dp = spec.plant.desired_pose
            if dp is not None:
                T_world_desired = pose_from_tu(dp.t_m, dp.thetau_deg)
            elif scene.T_world_base is not None:
                T_world_desired = ready_rig_pose(scene.T_world_base)
            else:
                T_world_desired = make_pose(R_WORLD_RIG_DEFAULT, 0.5 * (scene.free_box[0] + scene.free_box[1]))
        T_world_start = T_world_desired @ pose_from_tu(spec.displacement.t_m, spec.displacement.thetau_deg)

        # desired acquisition at q* / the desired pose, lights on, occluders elsewhere
        self_mask = arm and spec.feature.self_mask
        scene.set_time(DESIRED_TIME_S)
        raw = world.render(T_world_desired, -1, None, with_range, self_mask)
        if arm:
            plant = ArmPlant(robot, monitor, mode=spec.plant.mode, frame_period_s=spec.loop.frame_period_s,
                             substeps=spec.plant.substeps, **_command(spec))
            scene.set_time(0.0)
            res = plant.reset(q0)
            if res.violation is not None:
                raise StartError(f"{spec.source}: the start configuration violates a limit: {res.violation.message()}")
            T_world_start = plant.rig_pose()  # IK-exact to 0.1 mm / 0.01 deg
        else:
            from twin.world.rig_body import RigCollision, camera_parts

            box = scene.cell_box
            rig_collision = RigCollision(scene, camera_parts(rig.T_flange_camera), spec.safety.query_distance_m)
            _check_free_poses(spec, scene, T_world_desired, T_world_start, rig_collision)
            plant = FreeFlyingPlant(T_world_start, box[0], box[1], collision=rig_collision,
                                    collision_margin_m=spec.safety.env_collision_margin_m, **_command(spec),
                                    enforce=spec.safety.enforce)

        describe = {
            "scene": scene.describe(),
            "render": settings_record(settings),
            "opengl": (world.renderer.worker_describe[0] if world.parallel else world.renderer.describe()).get("opengl"),
            "render_workers": int(workers or 0),
            "desired_scene_time_s": DESIRED_TIME_S,
        }
        view = None
        if arm:
            describe["safety"] = safety_cfg.to_dict()
            describe["arm"] = {"mode": spec.plant.mode, "substeps": plant.substeps, "dls_lambda0": plant.dls_lambda0,
                               "dls_w0": plant.dls_w0}
            view = {"urdf_path": str(robot.visual_urdf_path), "T_world_base": np.asarray(scene.T_world_base),
                    "joint_names": list(robot.joint_names)}
        sensor = _sensor(spec, rig)
        desired = sensor.desired(raw)               # robot masks grown by the sensor's PSF
        return Cell(spec=spec, rig=rig, world=world, plant=plant, sensor=sensor, desired_images=[a.image for a in desired],
                    desired_ranges=[a.range_m for a in raw] if with_range else None, T_world_desired=T_world_desired,
                    T_world_start=T_world_start, q_desired=None if q_star is None else np.asarray(q_star).tolist(),
                    q_start=None if q0 is None else np.asarray(q0).tolist(), lenses=lenses, with_range=with_range,
                    self_mask=self_mask, desired_robot_masks=[a.robot_mask for a in desired] if self_mask else None,
                    describe=describe, view=view)
    except BaseException:
        world.close()
        raise


def scene_safety(safety, scene):
    """The run's SafetyConfig with the scene's cell box where the run file sets none."""
    import dataclasses

    if safety.cell_box_min is None:
        box = scene.cell_box
        return dataclasses.replace(safety, cell_box_min=tuple(map(float, box[0])), cell_box_max=tuple(map(float, box[1])))
    return safety
