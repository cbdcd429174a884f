"""Choose a desired arm configuration q* for a real-experiment displacement.

The paper gives each real experiment's displacement Delta r but not the arm configuration it was
run from. The twin needs one where both the desired and the start rig poses are reachable and the
straight (geodesic) path between them stays inside every limit with margin -- the path DHPVS
nearly follows -- so that failures come from the method, not from an impossible set-up.

Search (deterministic from a seed): rig orientations like the 'ready' pose (flange pointing down,
camera horizontal), rotated about the vertical by a yaw, at sampled flange positions in front of
the base; for each, IK by continuation along the geodesic T_desired @ exp(s log Delta r),
s = 0..1 in 8 steps, each checked by the SafetyMonitor. Score: the smallest manipulability along
the path and the smallest self/environment distance along it, each normalised (0.03 m^3, 0.15 m)
and capped at 1, plus the fraction of a **tube** around the path that is inside every limit: each
path pose shifted by +-``tube_m`` (0.25 m) along, and turned by +-``tube_deg`` (15 deg) about, the
world axes (12 poses per path point), reached by IK from the path configuration. No servo follows the straight path exactly (DHPVS's first
iterations head off it by 0.1-0.2 m in the large-rotation experiments), so a start pose at the edge
of the reach would make the *set-up* fail, not the method. `twin plan-desired` prints the best q*.
"""

from __future__ import annotations

import click
import numpy as np

from twin.apps.cliutil import Finite, fail, input_errors

from twin.geometry import make_pose, pose_from_tu, se3_exp, se3_log


def path_poses(T_world_desired, D, n=8) -> list:
    """The n + 1 poses T_desired @ exp(k/n log D), k = 0..n, of the geodesic to the start."""
    xi = se3_log(D)
    return [T_world_desired @ se3_exp(xi * k / n) for k in range(n + 1)]


def _reach(robot, monitor, T, q_seed):
    """IK to T from q_seed and a full limit check there: (q, violation, margins), or None when
    IK misses T by more than 1 mm / 0.05 deg."""
    from twin.plants import _newton_ik

    q, ep, er = _newton_ik(robot, T, q_seed, 60, 1e-4, 0.01)
    if ep > 1e-3 or er > 0.05:
        return None
    viol, mg = monitor.check_configuration(q)
    return q, viol, mg


def path_check(robot, monitor, q_star, T_world_desired, D, n=8):
    """IK by continuation along the geodesic; returns (ok, min manipulability, min env distance, qs)."""
    q = np.asarray(q_star, float)
    wmin, dmin, qs = np.inf, np.inf, []
    for T in path_poses(T_world_desired, D, n):
        reached = _reach(robot, monitor, T, q)
        if reached is None or reached[1] is not None:
            return False, 0.0, 0.0, qs
        q, _, mg = reached
        wmin = min(wmin, mg.get("manipulability", np.inf))
        dmin = min(dmin, mg.get("env_distance_m", np.inf), mg.get("self_distance_m", np.inf))
        qs.append(q.copy())
    return True, wmin, dmin, qs


def tube_fraction(robot, monitor, T_world_desired, D, qs, tube_m=0.25, tube_deg=15.0, n=8):
    """Fraction of the poses around the path points T_desired @ exp(k/n log D) -- shifted by
    +-tube_m along the world axes, and turned by +-tube_deg about the world axes through the rig
    origin -- that IK reaches (from the path configuration) inside every limit (0 when the tube
    is empty)."""
    from scipy.spatial.transform import Rotation

    ok = total = 0
    for T, q_path in zip(path_poses(T_world_desired, D, n), qs):
        shifted = []
        for axis in range(3):
            for sgn in (-1.0, 1.0):
                if tube_m > 0:
                    Ts = T.copy()
                    Ts[axis, 3] += sgn * tube_m
                    shifted.append(Ts)
                if tube_deg > 0:
                    Ts = T.copy()
                    Ts[:3, :3] = Rotation.from_rotvec(np.eye(3)[axis] * sgn * np.radians(tube_deg)).as_matrix() @ T[:3, :3]
                    shifted.append(Ts)
        for Ts in shifted:
            total += 1
            reached = _reach(robot, monitor, Ts, q_path)
            ok += reached is not None and reached[1] is None
    return ok / max(total, 1)


def find_desired_configurations(scene_name: str, t_m, thetau_deg, seed: int = 0, n_samples: int = 200,
                                tube_m: float = 0.25, tube_deg: float = 15.0, safety=None, scene_seed: int = 0,
                                stop=None, top: int = 1) -> list[dict]:
    """The ``top`` best q* (rad) for a displacement in a scene, best first (see module doc); [] if
    nothing was feasible. Candidates come from one seeded draw, so the best of ``top = N`` is the
    q* of ``top = 1`` and the list grows by its tail as N grows.

    Args:
        safety: the run's SafetyConfig (default limits if None; the scene's cell box where it sets none).
        scene_seed: the scene's texture seed (the people are left out: the run checks them itself).
        stop: a StopFlag checked between candidates (the search ends early, with the best so far).
        top: how many configurations to keep.

    Returns:
        [{q_star_rad, min_manipulability, min_distance_m, tube_fraction, score}], score descending
        (ties keep the order of the draws).
    """
    from twin.cell import scene_safety
    from twin.plants import _newton_ik
    from twin.safety import SafetyConfig, SafetyMonitor
    from twin.world.assembly import open_world

    top = max(1, int(top))
    with open_world(scene_name, scene_seed, overrides={"people": []}, robot=True) as world:
        scene, robot = world.scene, world.robot
        monitor = SafetyMonitor(robot, scene_safety(safety or SafetyConfig(), scene), obstacles=scene.obstacles,
                                floor_z=scene.floor_z, table_top_z=scene.table_top_z, table_xy_box=scene.table_xy_box)
        q_ready = robot.named_configuration("ready")
        robot.set_joint_positions(q_ready)
        R_ready = robot.flange_pose()[:3, :3]
        base = np.asarray(scene.T_world_base)
        D = pose_from_tu(t_m, thetau_deg)
        rng = np.random.default_rng(seed)
        kept: list = []  # [(score tuple, q)], best first
        for _ in range(n_samples):
            if stop is not None and stop.is_set():
                break
            yaw = rng.uniform(-np.pi, np.pi)
            r = rng.uniform(0.30, 0.70)
            az = rng.uniform(-np.pi / 2, np.pi / 2)
            h = rng.uniform(0.25, 0.65)
            pos = base[:3, 3] + base[:3, :3] @ np.array([r * np.cos(az), r * np.sin(az), h])
            Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
            T_d = make_pose(Rz @ R_ready, pos)
            seed_q = q_ready.copy()
            seed_q[0] = q_ready[0] + az
            q_star, ep, er = _newton_ik(robot, T_d, seed_q, 100, 1e-4, 0.01)
            if ep > 1e-4 or er > 0.01:
                continue
            T_star = robot.flange_pose()
            ok, wmin, dmin, qs = path_check(robot, monitor, q_star, T_star, D)
            if not ok:
                continue
            base_score = min(wmin / 0.03, 1.0) + min(dmin / 0.15, 1.0)
            if len(kept) >= top and base_score + 1.0 <= kept[-1][0][0]:
                continue  # cannot enter the list even with the whole tube free: skip the tube's IK
            tube = tube_fraction(robot, monitor, T_star, D, qs, tube_m, tube_deg)
            score = (base_score + tube, wmin, dmin, tube)
            at = next((i for i, (s, _) in enumerate(kept) if score > s), len(kept))
            if at < top:
                kept.insert(at, (score, q_star.copy()))
                del kept[top:]
        return [{"q_star_rad": q, "min_manipulability": s[1], "min_distance_m": s[2], "tube_fraction": s[3],
                 "score": s[0]} for s, q in kept]


def find_desired_configuration(scene_name: str, t_m, thetau_deg, seed: int = 0, n_samples: int = 200,
                               tube_m: float = 0.25, tube_deg: float = 15.0, safety=None, scene_seed: int = 0,
                               stop=None):
    """Best q* (rad) for a displacement in a scene (see module doc); None if nothing was feasible.
    The first of :func:`find_desired_configurations`."""
    best = find_desired_configurations(scene_name, t_m, thetau_deg, seed, n_samples, tube_m, tube_deg, safety,
                                       scene_seed, stop, top=1)
    return best[0] if best else None


#: Most candidates one search may try (each costs an IK and the path checks: 0.1-0.3 s, so
#: this is a search of minutes, not hours).
MAX_SAMPLES = 2000


@click.command("plan-desired")
@click.argument("run_file")
@click.option("--samples", default=300, show_default=True, type=click.IntRange(1, MAX_SAMPLES),
              help="candidate desired flange poses (0.1-0.3 s each; SIGINT ends the search with the best so far)")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**63 - 1))
@click.option("--tube", "tube_m", default=0.25, show_default=True, type=Finite(0.0, 2.0),
              help="tube half-width around the path (m); 0: off")
@click.option("--tube-deg", "tube_deg", default=15.0, show_default=True, type=Finite(0.0, 90.0),
              help="tube half-angle around the path (deg); 0: off")
@click.option("--top", default=1, show_default=True, type=click.IntRange(1, 100),
              help="print the N best configurations, and an `uncertain:` prior choosing among them")
def plan_desired_command(run_file, samples, seed, tube_m, tube_deg, top):
    """Print a desired arm configuration q* (deg) for RUN_FILE's scene, displacement and limits
    (its safety section and scene seed); with --top N the N best, as a run file's q* prior."""
    from twin.runfile import load_run
    from twin.servo import StopFlag, stop_on_signals

    stop = StopFlag()
    try:
        spec = load_run(run_file)
        if spec.plant.kind != "arm":
            fail(f"{run_file}: field 'plant.kind': q* is planned for the arm, got {spec.plant.kind!r}")
        with stop_on_signals(stop):
            found = find_desired_configurations(spec.scene.name, spec.displacement.t_m, spec.displacement.thetau_deg,
                                                seed, samples, tube_m, tube_deg, safety=spec.safety,
                                                scene_seed=spec.scene.seed, stop=stop, top=top)
    except input_errors() as exc:
        fail(str(exc))
    if stop.is_set():
        click.echo(f"interrupted ({stop.signal_name}): the best of the candidates tried so far", err=True)
    if not found:
        fail(f"{run_file}: no feasible desired configuration in {samples} samples")

    def line(res):
        return (f"{(np.round(np.degrees(res['q_star_rad']), 1) + 0.0).tolist()}   # min manipulability "
                f"{res['min_manipulability']:.3f}, min distance {res['min_distance_m']:.3f} m, tube "
                f"{res['tube_fraction']:.2f}")

    click.echo(f"desired_joints_deg: {line(found[0])}")
    if top > 1:
        click.echo(f"# the {len(found)} best of {samples} candidates (seed {seed}), as the prior of q*:")
        click.echo("uncertain:")
        click.echo("  plant.desired_joints_deg:")
        click.echo("    choice:")
        for res in found:
            click.echo(f"      - {line(res)}")
