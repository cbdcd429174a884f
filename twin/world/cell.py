"""The robot cell for one run: PyBullet client, scene, robot, renderer and plant, behind one call.

:func:`build_cell_run` turns a :class:`~twin.runfile.RunSpec` into what the servo loop needs:
a plant, an ``acquire(iteration, time_s)`` callable, the desired acquisition and poses, a
description of every setting for the run summary, and ``close()``.

Conventions:
    * The lens poses used for rendering come from the rig calibration (calib/*.yaml) composed with
      the flange pose, the same transforms the interaction matrix uses (the URDF's lens frames are
      tested equal to them).
    * Arm runs: q* (``desired_joints_deg`` or the 'ready' configuration) gives T_world_desired;
      q0 is found by IK for T_world_start = T_world_desired @ exp(displacement) within every limit.
    * Dynamic scenes: the desired acquisition is taken at scene time ``DESIRED_TIME_S`` (before the
      run starts at t = 0): the occluders are elsewhere, as people never stood still in the paper.
    * Run-file light events become the scene's light schedule (iteration -> on/off).
"""

from __future__ import annotations

import numpy as np

from twin.geometry import pose_from_tu
from twin.runfile import StartError
from twin.world.client import connect_direct, disconnect

DESIRED_TIME_S = -20.0


def build_cell_run(spec, rig, workers: int = 0, lenses=(0, 1)):
    """Build the world of ``spec`` (see module doc). ``workers=2`` renders the lenses in two
    worker processes (ParallelDHRenderer); 0 renders in this process. During the run only
    ``lenses`` are rendered (the others come back blank); the desired acquisition has both."""
    from twin.analytic import LensImage
    from twin.plants import ArmPlant, FreeFlyingPlant, StartPoseError, solve_start_configuration
    from twin.safety import SafetyConfig, SafetyMonitor
    from twin.world.renderer import DHRenderer, ParallelDHRenderer, RenderSettings
    from twin.world.robot import A0509
    from twin.world.scenes import SceneError, build_scene

    overrides = {}
    light_keys = {"ambient": "ambient", "diffuse": "diffuse", "specular": "specular", "light_direction": "direction",
                  "light_color": "color", "shadow": "shadow"}
    light_over = {light_keys[k]: v for k, v in spec.render.items() if k in light_keys}
    if light_over:
        overrides["light"] = light_over
    if spec.events:
        overrides["light_schedule"] = {"events": [{"iteration": e.iteration, "state": e.lights} for e in spec.events]}
    cid = connect_direct()
    closers = [lambda: disconnect(cid)]

    def close():
        for c in reversed(closers):
            try:
                c()
            except Exception:  # noqa: BLE001 - best effort at teardown
                pass

    try:
        try:
            scene = build_scene(cid, spec.scene, spec.scene_seed, **overrides)
        except SceneError as exc:
            raise StartError(f"{spec.source}: scene '{spec.scene}': {exc}") from None
        try:  # geometry from the run file, the default light from the scene (per call: scene.light_at)
            settings = RenderSettings(**{k: v for k, v in spec.render.items() if k not in light_keys},
                                      light=scene.base_light)
        except (TypeError, ValueError) as exc:
            raise StartError(f"{spec.source}: field 'render': {exc}") from None
        T_flange_lens = list(rig.T_flange_camera)

        robot = None
        if spec.plant.kind == "arm":
            if scene.T_world_base is None:
                raise StartError(f"{spec.source}: scene '{spec.scene}' has no robot mount: use plant.kind 'free'")
            robot = A0509.load(cid, scene.T_world_base)
            q_star = (np.radians(spec.plant.desired_joints_deg) if spec.plant.desired_joints_deg is not None
                      else robot.named_configuration("ready"))
            box = scene.cell_box
            safety_cfg = SafetyConfig(**{"cell_box_min": tuple(box[0]), "cell_box_max": tuple(box[1]), **spec.safety})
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
            T_world_desired = pose_from_tu(dp.t_m, dp.thetau_deg)
            q_star = q0 = None

        T_world_start = T_world_desired @ pose_from_tu(spec.displacement.t_m, spec.displacement.thetau_deg)

        parallel = bool(workers and workers > 1)
        if settings.renderer == "gl":
            from twin.world.gl_renderer import GLTiles, GLUnavailable

            try:  # fail here with the run file's name, not in a render worker
                GLTiles.check()
            except GLUnavailable as exc:
                raise StartError(f"{spec.source}: field 'render.renderer': {exc}") from None
        if parallel:
            renderer = ParallelDHRenderer(rig.cameras, settings, scene=scene, robot=robot if robot is not None else None)
            closers.append(renderer.close)
        else:
            renderer = DHRenderer(cid, rig.cameras, settings)
            closers.append(renderer.close)

        def render_at(T_world_rig, iteration, only=None):
            """Both lenses, or only the lenses ``only`` (others blank; workers always render both)."""
            light = scene.light_at(iteration)
            if only is None or parallel or tuple(only) == (0, 1):
                return renderer.render([T_world_rig @ T for T in T_flange_lens], light=light)
            return [renderer.render_lens(i, T_world_rig @ T, light) if i in only else LensImage.blank(c)
                    for i, (c, T) in enumerate(zip(rig.cameras, T_flange_lens))]

        # desired acquisition at q* / the desired pose, lights on, occluders elsewhere
        scene.set_time(DESIRED_TIME_S)
        desired = [a.image for a in render_at(T_world_desired, -1)]

        if robot is not None:
            plant = ArmPlant(robot, monitor, mode=spec.plant.mode, frame_period_s=spec.loop.get("frame_period_s", 1 / 30))
            scene.set_time(0.0)
            res = plant.reset(q0)
            if res.violation is not None:
                raise StartError(f"{spec.source}: the start configuration violates a limit: {res.violation.message()}")
            T_world_start = plant.rig_pose()  # IK-exact to 0.1 mm / 0.01 deg
        else:
            box = scene.cell_box
            plant = FreeFlyingPlant(T_world_start, box[0], box[1])
            for name, T in (("desired", T_world_desired), ("start", T_world_start)):
                if scene.clearance(T[:3, 3]) < 0.05:
                    raise StartError(f"{spec.source}: the {name} rig pose {np.round(T[:3, 3], 3).tolist()} is inside or "
                                     f"within 5 cm of an obstacle of scene '{spec.scene}'")

        def acquire(iteration, time_s):
            scene.set_time(time_s)
            return render_at(plant.rig_pose(), iteration, lenses)

        describe = {
            "scene": scene.describe(),
            "render": settings.to_dict(),
            "opengl": (renderer.worker_describe[0] if parallel else renderer.describe()).get("opengl"),
            "render_workers": int(workers or 0),
            "desired_scene_time_s": DESIRED_TIME_S,
        }
        robot_view = None
        if robot is not None:
            describe["safety"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in safety_cfg.__dict__.items()}
            describe["arm"] = {"mode": spec.plant.mode, "substeps": plant.substeps, "dls_lambda0": plant.dls_lambda0,
                               "dls_w0": plant.dls_w0}
            robot_view = {"urdf_path": str(robot.urdf_path), "T_world_base": np.asarray(scene.T_world_base),
                          "joint_names": list(robot.joint_names)}
        return dict(plant=plant, acquire=acquire, desired_images=desired, T_world_desired=T_world_desired,
                    T_world_start=T_world_start, describe=describe, robot_view=robot_view, close=close,
                    q_desired=None if q_star is None else np.asarray(q_star).tolist(),
                    q_start=None if q0 is None else np.asarray(q0).tolist())
    except BaseException:
        close()
        raise
