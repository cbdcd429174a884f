"""Execute one (run file, method) pair: build the world and plant, run the loop, write outputs.

Output directory per run: ``summary.json``, ``trace.npz``, ``images/`` and ``recording.rrd``.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from twin.calib import load_rig
from twin.control import ControlConfig, PhotometricServo
from twin.geometry import pose_from_tu
from twin.photometric import DHFeature, FeatureConfig
from twin.runfile import RunSpec, StartError  # noqa: F401 - StartError re-exported for callers
from twin.servo import LoopConfig, RunInfo, StopFlag, run_loop
from twin.sinks.progress import ProgressSink
from twin.sinks.summary import SummarySink


def _analytic_world(spec: RunSpec, rig, lenses=(0, 1)):
    """The numpy box room and a free-flying plant (no PyBullet)."""
    from twin.analytic import AnalyticBoxWorld, LensImage, lens_poses
    from twin.plants import FreeFlyingPlant

    world = AnalyticBoxWorld(seed=spec.scene_seed)
    dp = spec.plant.desired_pose
    T_world_desired = pose_from_tu(dp.t_m, dp.thetau_deg)
    T_world_start = T_world_desired @ pose_from_tu(spec.displacement.t_m, spec.displacement.thetau_deg)
    for name, T in (("desired", T_world_desired), ("start", T_world_start)):
        if not world.contains(T[:3, 3], 0.2):
            raise StartError(f"{spec.source}: the {name} rig pose {np.round(T[:3, 3], 3).tolist()} is not inside the analytic room with 0.2 m clearance")
    # the room's walls are the workspace: leaving it (less 5 cm) is a violation, not a crash
    plant = FreeFlyingPlant(T_world_start, cell_box_min=world.lo + 0.05, cell_box_max=world.hi - 0.05)
    desired = [a.image for a in world.render(rig.cameras, lens_poses(T_world_desired, rig.T_flange_camera))]

    def acquire(iteration, time_s):
        poses = lens_poses(plant.rig_pose(), rig.T_flange_camera)
        return [world.render_lens(c, T) if i in lenses else LensImage.blank(c) for i, (c, T) in enumerate(zip(rig.cameras, poses))]

    return dict(plant=plant, acquire=acquire, desired_images=desired, T_world_desired=T_world_desired,
                T_world_start=T_world_start, describe={"scene": "analytic", "seed": spec.scene_seed},
                robot_view=None, close=lambda: None, q_desired=None, q_start=None)


def build(spec: RunSpec, rig, render_workers: int = 0, lenses=(0, 1)):
    """World, plant and acquisition for a run spec; only ``lenses`` are rendered during the run
    (the desired acquisition always has both)."""
    if spec.scene == "analytic":
        return _analytic_world(spec, rig, lenses)
    from twin.world.cell import build_cell_run

    return build_cell_run(spec, rig, workers=render_workers, lenses=lenses)


def execute(spec: RunSpec, method: str, out_dir, record: bool = True, stop: StopFlag | None = None,
            progress: bool | None = None, render_workers: int = 0) -> dict:
    """Run ``method`` of ``spec``; returns the summary dict (also written to out_dir/summary.json).

    ``render_workers=2`` renders the two lenses in two worker processes: the same trajectory as one
    process (the renderer pins TinyRenderer's call parity: :mod:`twin.world.renderer`)."""
    out_dir = Path(out_dir)
    rig = load_rig(spec.calib, width=spec.width)
    feature_cfg = FeatureConfig(**spec.feature)
    control_cfg = ControlConfig(**spec.control)
    loop_cfg = LoopConfig(**spec.loop)
    from twin.photometric import lenses_of
    from twin.realism import SensorConfig, SensorModel

    sensor_cfg = SensorConfig.from_dict({"seed": spec.seed, **spec.sensor})
    # Without a recording nobody looks at the lens HPVS does not use: skip rendering it (1/3 less
    # time). Not with auto-exposure, which meters both lenses (the trajectory must not change).
    skip = not record and not sensor_cfg.auto_exposure
    w = build(spec, rig, render_workers, lenses=lenses_of(method) if skip else (0, 1))
    try:
        sensor = SensorModel(sensor_cfg, rig.cameras, frame_period_s=loop_cfg.frame_period_s)
        desired_images = sensor.desired(w["desired_images"])
        raw_acquire = w["acquire"]

        def acquire(iteration, time_s):
            t0 = time.perf_counter()
            raw = raw_acquire(iteration, time_s)
            t1 = time.perf_counter()
            out = sensor.apply(raw, time_s=time_s)
            acquire.last_timings_ms = {"render": 1e3 * (t1 - t0), "sensor": 1e3 * (time.perf_counter() - t1)}
            return out

        feature = DHFeature(rig.cameras, rig.T_flange_camera, feature_cfg, method)
        servo = PhotometricServo(feature, desired_images, control_cfg)
        config = {
            "run_file": spec.source,
            "experiment": spec.experiment,
            "method": method,
            "width": spec.width,
            "calibration": rig.to_dict(),
            "feature": feature_cfg.to_dict(),
            "control": control_cfg.to_dict(),
            "loop": loop_cfg.to_dict(),
            "plant": asdict(spec.plant),
            "displacement": asdict(spec.displacement),
            "world": w["describe"],
            "events": [asdict(e) for e in spec.events],
            "sensor": sensor.describe(),
            "seed": spec.seed,
            "n_pixels": feature.n_pixels,
        }
        header = {"experiment": spec.experiment, "method": method, "plant": spec.plant.kind, "scene": spec.scene,
                  "paper": spec.paper.get(method)}
        sinks = [SummarySink(out_dir, header)]
        if record:
            from twin.sinks.rerun_sink import RerunSink

            sinks.append(RerunSink(out_dir / "recording.rrd", name=f"{spec.experiment}-{method}", robot=w["robot_view"]))
        sinks.append(ProgressSink(f"{spec.experiment} {method}", loop_cfg.max_iterations, force=progress))
        info = RunInfo(T_world_desired=w["T_world_desired"], T_world_start=w["T_world_start"],
                       desired_images=desired_images, config=config, q_desired=w["q_desired"], q_start=w["q_start"])
        run_loop(acquire, w["plant"], servo, w["T_world_desired"], loop_cfg, sinks=sinks, info=info, stop=stop)
        return sinks[0].summary
    finally:
        w["close"]()
