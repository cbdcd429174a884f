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
and capped at 1, summed. `twin plan-desired` prints the best q* for a run file.
"""

from __future__ import annotations

import numpy as np

from twin.geometry import make_pose, pose_from_tu, se3_exp, se3_log


def path_check(robot, monitor, q_star, T_world_desired, D, n=8):
    """IK by continuation along the geodesic; returns (ok, min manipulability, min env distance, qs)."""
    from twin.plants import _newton_ik

    xi = se3_log(D)
    q = np.asarray(q_star, float)
    wmin, dmin, qs = np.inf, np.inf, []
    for k in range(0, n + 1):
        T = T_world_desired @ se3_exp(xi * k / n)
        q, ep, er = _newton_ik(robot, T, q, 60, 1e-4, 0.01)
        if ep > 1e-3 or er > 0.05:
            return False, 0.0, 0.0, qs
        robot.set_joint_positions(q)
        monitor.invalidate()
        viol, mg = monitor.check(0, 0.0, full=True)
        if viol is not None:
            return False, 0.0, 0.0, qs
        wmin = min(wmin, mg.get("manipulability", np.inf))
        dmin = min(dmin, mg.get("env_distance_m", np.inf), mg.get("self_distance_m", np.inf))
        qs.append(q.copy())
    return True, wmin, dmin, qs


def find_desired_configuration(scene_name: str, t_m, thetau_deg, seed: int = 0, n_samples: int = 200):
    """Best q* (rad) for a displacement in a scene (see module doc); None if nothing was feasible."""
    from twin.plants import _newton_ik
    from twin.safety import SafetyConfig, SafetyMonitor
    from twin.world.robot import A0509
    from twin.world.scenes import build_scene

    from twin.world.client import connect_direct, disconnect

    cid = connect_direct()
    try:
        scene = build_scene(cid, scene_name, 0, people=[])
        robot = A0509.load(cid, scene.T_world_base)
        box = scene.cell_box
        monitor = SafetyMonitor(robot, SafetyConfig(cell_box_min=tuple(box[0]), cell_box_max=tuple(box[1])),
                                obstacles=scene.obstacles, floor_z=scene.floor_z, table_top_z=scene.table_top_z,
                                table_xy_box=scene.table_xy_box)
        q_ready = robot.named_configuration("ready")
        robot.set_joint_positions(q_ready)
        R_ready = robot.flange_pose()[:3, :3]
        base = np.asarray(scene.T_world_base)
        D = pose_from_tu(t_m, thetau_deg)
        rng = np.random.default_rng(seed)
        best = None
        for _ in range(n_samples):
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
            ok, wmin, dmin, _ = path_check(robot, monitor, q_star, robot.flange_pose(), D)
            if not ok:
                continue
            score = (min(wmin / 0.03, 1.0) + min(dmin / 0.15, 1.0), wmin, dmin)
            if best is None or score > best[0]:
                best = (score, q_star.copy())
        return None if best is None else {"q_star_rad": best[1], "min_manipulability": best[0][1],
                                          "min_distance_m": best[0][2]}
    finally:
        disconnect(cid)
