"""`twin bench`: measured speeds of the twin's stages, written to a results file.

Speed goals live here, never in unit tests. Each section is a function returning a dict.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from twin.rundir import make_dir, write_text
from twin.threads import one_blas_thread
from twin.timing import median_ms


def bench_control_law(widths=(200, 300, 400), n: int = 30) -> dict:
    """One control-law iteration for both lenses (pre-blur, gradients, L_Theta, 6x6 solve) on
    textured synthetic images, median ms per width; blur 1 px (the default) and none."""
    import cv2

    from twin.calib import load_rig
    from twin.control import ControlConfig, PhotometricServo
    from twin.photometric import DHFeature, FeatureConfig

    rng = np.random.default_rng(0)
    out = {}
    for W in widths:
        rig = load_rig(width=W)
        imgs, imgs_star = ([cv2.GaussianBlur(rng.uniform(0, 255, (W, W)).astype(np.float32), (0, 0), 3) for _ in range(2)] for _ in range(2))
        row = {}
        for blur in (1.0, 0.0):
            feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(blur_sigma_px=blur), "dhpvs")
            servo = PhotometricServo(feat, imgs_star, ControlConfig())
            row[f"blur{blur:g}_ms"] = round(median_ms(lambda: servo.step(imgs), n), 3)
            row["n_pixels"] = feat.n_pixels
        out[str(W)] = row
    out["methods"] = bench_methods(repeats=4 * n)
    return out


def analytic_setup(width: int):
    """(rig, world, T_world_desired): the method benchmarks' and studies' reference set-up -- the
    default rig at ``width`` px in the analytic room of seed 1, desired pose at (0.3, 0.2, 1.3) m."""
    from twin.analytic import AnalyticBoxWorld
    from twin.calib import load_rig
    from twin.geometry import make_pose

    return load_rig(width=width), AnalyticBoxWorld(seed=1), make_pose(t=[0.3, 0.2, 1.3])


def bench_methods(width: int = 200, repeats: int = 120) -> dict:
    """Control-law cost of every registered method at ``width``: step()'s ``feature_L`` +
    ``solve`` (pre-blur, s, e, L, weights, normal equations, solve), median ms over ``repeats``
    steps interleaved across the methods (all see the same load), on one analytic-world
    acquisition 0.09 m / 3 deg from the desired pose; dhpgm at every lambda_g level of its
    schedule. Each with its ratio to dhpvs's."""
    import twin.methods as tm
    from twin.control import ControlConfig
    from twin.geometry import pose_from_tu
    from twin.methods.pgm import PGMOptions
    from twin.photometric import FeatureConfig

    rig, world, T_world_desired = analytic_setup(width)

    im_star, r_star = world.acquire(rig, T_world_desired)
    im, r = world.acquire(rig, T_world_desired @ pose_from_tu([0.06, -0.05, 0.05], [2.0, -1.5, 2.0]))
    cases = []
    for name in tm.names():
        if name == "dhpgm":
            cases += [(f"dhpgm (lambda_g {lam:g} px)", name, {"lambda_start_px": lam, "lambda_min_px": min(lam, 1.0)})
                      for lam in PGMOptions().levels()]
        else:
            cases.append((name, name, None))
    servos, ranges = {}, {}
    for label, name, opts in cases:
        m = tm.get(name)
        servos[label] = m.build(rig.cameras, rig.T_flange_camera, im_star, FeatureConfig(), ControlConfig(), opts, r_star)
        ranges[label] = r if m.needs_ranges else None  # as the loop passes them
    for label, servo in servos.items():
        servo.step(im, ranges[label])  # warm-up (buffers, desired mixtures)
    times = {label: [] for label in servos}
    for _ in range(repeats):
        for label, servo in servos.items():
            st = servo.step(im, ranges[label])
            times[label].append((st.timings_ms["feature_L"], st.timings_ms["solve"]))
            if hasattr(servo, "reset"):
                servo.reset()  # keep dhpgm at the level under test
    rows = {}
    for label, ts in times.items():
        ts = np.asarray(ts)
        rows[label] = {"feature_L_ms": round(float(np.median(ts[:, 0])), 3), "solve_ms": round(float(np.median(ts[:, 1])), 3),
                       "ms": round(float(np.median(ts.sum(axis=1))), 3)}
    base = rows["dhpvs"]["ms"] if "dhpvs" in rows else None
    for row in rows.values():
        row["ratio_to_dhpvs"] = round(row["ms"] / base, 2) if base else None
    return {"width": width, "repeats": repeats, "by_method": rows}


def bench_render(widths=(200, 300, 400), n: int = 30, scene: str = "lab", seed: int = 0, calib=None,
                 settings=None, parallel: bool = True, robot: bool = True,
                 repeats: int = 3, overrides: dict | None = None) -> dict:
    """Pair rates of the dual-fisheye renderer (not a timed test; ``twin bench`` writes it out).

    For each width: ``repeats`` rounds of ``n`` DH pairs rendered in one process (DHRenderer) and
    with two render workers (ParallelDHRenderer), at lens poses around the arm's ready
    configuration (or a free rig in the scene's free box without the arm), and the share of the
    single-process render time spent outside ``getCameraImage``. The machine is shared: the best
    round approximates the unloaded rate, the median shows the spread; load averages are recorded.

    Args:
        widths: image widths per lens (px).
        n: pairs per round.
        scene, seed: the scene.
        calib: rig calibration (default calibration if None).
        settings: RenderSettings (defaults if None).
        parallel: also measure ParallelDHRenderer.
        robot: load the A0509 (when the scene has a mount and the model is available).
        repeats: rounds per measurement.
        overrides: scene parameter overrides (e.g. ``{'objects': []}`` for a bare room).

    Returns:
        ``{'scene', 'seed', 'n', 'repeats', 'robot', 'cpu_count', 'loadavg_start', 'loadavg_end',
        'settings', 'results': [{'width', 'pairs_per_s_1proc', 'pairs_per_s_1proc_median',
        'ms_per_pair_1proc', 'share_outside_getcam', 'pairs_per_s_2workers',
        'pairs_per_s_2workers_median', 'ms_per_pair_2workers', 'tiles_per_lens', 'face_px',
        'face_equivalents', 'rendered_px_per_lens'}]}``
    """
    from twin.calib import load_rig
    from twin.world.assembly import open_world
    from twin.world.assembly import ParallelDHRenderer
    from twin.world.renderer import DHRenderer, settings_record
    from twin.world.scenes import scene_params
    from twin.world.settings import RenderSettings

    settings = settings if settings is not None else RenderSettings()
    load_start = os.getloadavg()
    with_arm = bool(robot) and scene_params(scene, **(overrides or {})).get("robot_mount") is not None
    with open_world(scene, seed, overrides=overrides, robot=with_arm) as world:
        sc, arm, cid = world.scene, world.robot, world.client_id
        results = []
        for width in widths:
            rig = load_rig(calib, width=int(width))
            poses = _bench_poses(sc, arm, rig, n)
            r = DHRenderer(cid, rig.cameras, settings)
            for _, T in poses[:2]:
                r.render(T)
            rates, shares = [], []
            for _ in range(max(1, repeats)):
                r.reset_stats()
                t0 = time.perf_counter()
                for q, T in poses:
                    if arm is not None:
                        arm.set_joint_positions(q)
                    r.render(T)
                dt = time.perf_counter() - t0
                rates.append(n / dt)
                shares.append(1.0 - r.stats["t_getcam_s"] / r.stats["t_total_s"])
            best = int(np.argmax(rates))
            res = {
                "width": int(width),
                "pairs_per_s_1proc": rates[best],
                "pairs_per_s_1proc_median": float(np.median(rates)),
                "ms_per_pair_1proc": 1e3 / rates[best],
                "share_outside_getcam": shares[best],
                "tiles_per_lens": [len(pl.tiles) for pl in r.plans],
                "face_px": [pl.face_px for pl in r.plans],
                "face_equivalents": [round(pl.pixels / pl.face_px**2, 3) for pl in r.plans],
                "rendered_px_per_lens": [pl.pixels for pl in r.plans],
            }
            if parallel:
                with ParallelDHRenderer(rig.cameras, settings, scene=sc, robot=arm) as pr:
                    for q, T in poses[:2]:
                        pr.render(T, joint_positions=q)
                    prates = []
                    for _ in range(max(1, repeats)):
                        t0 = time.perf_counter()
                        for q, T in poses:
                            pr.render(T, joint_positions=q)
                        prates.append(n / (time.perf_counter() - t0))
                res["pairs_per_s_2workers"] = max(prates)
                res["pairs_per_s_2workers_median"] = float(np.median(prates))
                res["ms_per_pair_2workers"] = 1e3 / max(prates)
            results.append(res)
            r.close()
            if arm is not None:
                arm.set_joint_positions(poses[0][0])
        return {"scene": scene, "seed": seed, "overrides": overrides or {}, "n": n, "repeats": repeats,
                "robot": arm is not None,
                "cpu_count": os.cpu_count(), "loadavg_start": list(load_start), "loadavg_end": list(os.getloadavg()),
                "settings": settings_record(settings), "results": results}


def _bench_poses(sc, robot, rig, n):
    """n (q, [T_world_c1, T_world_c2]) states: small deterministic motions around a nominal pose."""
    from twin.geometry import pose_from_tu

    rng = np.random.default_rng(1234)
    out = []
    if robot is not None:
        q0 = np.asarray(robot.named_configuration("ready"), dtype=float)
        for _ in range(n):
            q = q0 + rng.uniform(-0.05, 0.05, q0.shape)
            robot.set_joint_positions(q)
            out.append((q, robot.lens_pose_list()))
        robot.set_joint_positions(q0)
    else:
        c = 0.5 * (np.asarray(sc.free_box[0]) + np.asarray(sc.free_box[1]))
        for _ in range(n):
            T_wf = pose_from_tu(c + rng.uniform(-0.05, 0.05, 3), rng.uniform(-5, 5, 3))
            out.append((None, [T_wf @ T for T in rig.T_flange_camera]))
    return out


def bench_render_section(n: int = 30, renderers=("tiny",)) -> dict:
    """DH pair rates of the renderer (one process and two workers), W = 200 / 300 / 400. The
    TinyRenderer figures at the top level; ``by_renderer[r]`` for every renderer measured."""
    from twin.world.settings import RenderSettings

    out = {}
    for r in renderers:
        out[r] = bench_render(widths=(200, 300, 400), n=n, settings=RenderSettings(renderer=r))
    top = dict(out.get("tiny") or next(iter(out.values())))
    top["by_renderer"] = {r: v["results"] for r, v in out.items()}
    return top


def bench_control_frame(n: int = 200, seed: int = 0, scene: str | None = None) -> dict:
    """Median cost of one camera frame's control on the arm plant at the ready pose (ms).

    One frame = flange Jacobian, DLS solve, velocity scaling, 8 substeps (physics: velocity motors
    + stepSimulation at 240 Hz; kinematic: joint resets) each followed by the limit checks
    (the last one full). Without ``scene``: a DIRECT client with a table box as the only obstacle
    and a cell box; with one (e.g. ``lab``): the arm on the scene's mount with every obstacle,
    the cell box and heights of a run there. The commanded twist alternates sign every frame so
    the arm stays near ready.

    Returns:
        {"physics_ms", "kinematic_ms", and component medians: "jacobian_ms", "dls_ms",
        "physics_step_ms", "check_full_ms", "check_substep_ms" (the checks after a 0.01-deg joint
        move, reset included), "sync_obstacles_ms" (once per frame), "analytic_bounds_ms" (every
        pair's distance bound, recomputed only when the kinematic bounds are not enough),
        "obstacles", "pairs", "queries_per_frame" (getClosestPoints calls, physics); "n",
        "substeps"}.
    """
    from twin.plants import ArmPlant, dls_joint_velocities
    from twin.safety import SafetyConfig, SafetyMonitor
    from twin.world.assembly import open_world
    from twin.world.client import add_box_obstacle

    with open_world(scene, robot=True) as world:
        robot = world.robot
        if scene is None:
            obstacles = {"table": add_box_obstacle(world.client_id, [0.6, 0.8, 0.02], [0.5, 0.0, -0.02])}
            cfg = SafetyConfig(cell_box_min=(-0.5, -1.0, 0.0), cell_box_max=(1.2, 1.0, 1.5))
            limits = dict(floor_z=-1.0, table_top_z=0.0)
        else:
            sc = world.scene
            obstacles = dict(sc.obstacles)
            cfg = SafetyConfig(cell_box_min=tuple(map(float, sc.cell_box[0])), cell_box_max=tuple(map(float, sc.cell_box[1])))
            limits = dict(floor_z=sc.floor_z, table_top_z=sc.table_top_z, table_xy_box=sc.table_xy_box)
        q_ready = robot.named_configuration("ready")
        rng = np.random.default_rng(seed)
        v0 = rng.uniform(-1, 1, 6) * np.array([0.05, 0.05, 0.05, 0.2, 0.2, 0.2])
        out = {"n": int(n), "scene": scene, "obstacles": len(obstacles)}
        for mode in ("physics", "kinematic"):
            robot.set_joint_positions(q_ready)
            mon = SafetyMonitor(robot, cfg, obstacles=obstacles, **limits)
            plant = ArmPlant(robot, mon, mode=mode)
            out["substeps"] = plant.substeps
            out["pairs"] = len(mon.self_pairs) + len(mon.env_pairs)
            queries = [0]
            query = mon._query

            def counted(k, q):
                queries[0] += 1
                return query(k, q)

            mon._query = counted
            ts = []
            for i in range(int(n)):
                v = v0 if i % 2 == 0 else -v0
                t0 = time.perf_counter()
                res = plant.step(v, 1.0 / 30.0, i)
                ts.append(time.perf_counter() - t0)
                if res.violation is not None:
                    raise RuntimeError(f"benchmark run hit a limit: {res.violation.message()}")
            out[f"{mode}_ms"] = 1e3 * float(np.median(ts))
            if mode == "physics":
                out["queries_per_frame"] = queries[0] / int(n)
        robot.set_joint_positions(q_ready)
        mon = SafetyMonitor(robot, cfg, obstacles=obstacles, **limits)

        def med(f, k=max(20, int(n) // 2)):
            return median_ms(f, k, warmup=False)

        J = robot.jacobian()
        out["jacobian_ms"] = med(lambda: robot.jacobian())
        out["dls_ms"] = med(lambda: dls_joint_velocities(J, v0, robot.velocity_limits))
        qa, qb = q_ready, q_ready + np.radians(0.01)        # a substep's worth of motion, back and forth
        flip = [qa, qb]

        def moved_check(full):
            flip.reverse()
            robot.set_joint_positions(flip[0])
            mon.check(0, 0.0, full=full)

        out["check_full_ms"] = med(lambda: moved_check(True))       # incl. a joint reset (~0.01 ms)
        out["check_substep_ms"] = med(lambda: moved_check(False))
        out["sync_obstacles_ms"] = med(mon.sync_obstacles)
        out["analytic_bounds_ms"] = med(mon._bounds)
        robot.configure_physics()
        out["physics_step_ms"] = med(lambda: robot.step_physics(1))
        return out


def bench_sensor(widths=(200,), n: int = 200) -> dict:
    """The sensor model's ms per DH pair: ``realistic`` preset (AE, vignetting, defocus, shot and
    read noise, 8 bits) on textured synthetic images whose brightness steps every 10 frames (the
    AE keeps adapting), median and minimum of ``n`` pairs; and its desired acquisition (AE settled
    by Newton, own noise stream)."""
    import cv2

    from twin.calib import load_rig
    from twin.realism import SensorModel, preset

    rng = np.random.default_rng(0)
    out = {}
    for W in widths:
        rig = load_rig(width=W)
        imgs = [1.3 * cv2.GaussianBlur(rng.uniform(0, 255, (c.height, c.width)).astype(np.float32), (0, 0), 3)
                for c in rig.cameras]
        brighter = [1.5 * im for im in imgs]
        model = SensorModel(preset("realistic"), rig.cameras)
        model.apply(imgs)
        ts = []
        for k in range(int(n)):
            scene = imgs if (k // 10) % 2 == 0 else brighter
            t0 = time.perf_counter()
            model.apply(scene)
            ts.append(time.perf_counter() - t0)
        out[str(W)] = {"realistic_ms": round(1e3 * float(np.median(ts)), 4),
                       "realistic_min_ms": round(1e3 * float(np.min(ts)), 4),
                       "desired_ms": round(median_ms(lambda: model.desired(imgs), max(5, int(n) // 4)), 4)}
    return out


def bench_arm_frame(n: int = 200) -> dict:
    """One camera frame of arm control: Jacobian, DLS solve, substeps, limit checks; beside a
    table box alone (top level) and in the ``lab`` scene with its obstacles (``lab``)."""
    out = bench_control_frame(n=n)
    out["lab"] = bench_control_frame(n=n, scene="lab")
    return out


def bench_replay(n: int = 300, width: int = 200, workers=(0, 2), renderers=("tiny",)) -> dict:
    """Iterations per second of a replay (real experiment 1, DHPVS, with recording) and the
    per-stage split, in one process and with two render workers, per renderer (``workers_<w>``
    for TinyRenderer, ``<renderer>/workers_<w>`` for the others)."""
    import tempfile

    from twin.apps.run import execute
    from twin.runfile import load_run, runs_dir

    out = {}
    base = load_run(runs_dir() / "real" / "exp1.yaml")
    for r in renderers:
        # no early stop: a fixed count of iterations
        spec = base.with_fields({"camera.width": width, "loop.max_iterations": int(n), "loop.stall_window": int(n),
                                 "render.renderer": r})
        for w in workers:
            with tempfile.TemporaryDirectory() as d:
                s = execute(spec, "dhpvs", d, record=True, progress=False, render_workers=w)
            key = f"workers_{w}" if r == "tiny" else f"{r}/workers_{w}"
            out[key] = {"iterations": s.iterations, "wall_time_s": round(s.wall_time_s, 2),
                        "iterations_per_s": round(s.iterations_per_s, 1),
                        "stage_ms": {k: round(v, 2) for k, v in s.timings_ms.items()}}
    return out


SECTIONS = {"control": bench_control_law, "sensor": bench_sensor, "render": bench_render_section,
            "arm": bench_arm_frame, "replay": bench_replay}


def run_bench(sections, out_path: Path, quick: bool = False, renderers=None) -> dict:
    """Run the named sections and write ``out_path`` (JSON). ``renderers``: for the render and
    replay sections (default: 'tiny', and 'gl' where an OpenGL context can be made)."""
    if renderers is None:
        from twin.world.gl_renderer import gl_available

        renderers = ("tiny", "gl") if gl_available() else ("tiny",)
    results = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"), "blas_threads": 1},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    with one_blas_thread():     # as in a run (twin.apps.run.execute), for every section
        for name in sections:
            fn = SECTIONS[name]
            kw = {"renderers": tuple(renderers)} if name in ("render", "replay") else {}
            results[name] = fn(n={"replay": 30, "arm": 20}.get(name, 5), **kw) if quick else fn(**kw)
    make_dir(out_path.parent)
    write_text(out_path, json.dumps(results, indent=2))
    return results
