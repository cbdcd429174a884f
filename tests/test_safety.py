"""Limit checks: every violation kind from a constructed scenario, with the right detail; no motion after."""

import json
import math

import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from twin.plants import ArmPlant
from twin.records import Violation
from twin.safety import (BOUND_GAP_M, DEFAULT_SELF_COLLISION_EXCLUDED, SafetyConfig, SafetyMonitor,
                         convex_gap_bounds, derive_self_collision_exclusions, segment_distances)




@pytest.fixture
def box(client):
    """Factory for static obstacle boxes (GEOM_BOX multibodies), removed after the test."""
    made = []

    def make(center, half_extents):
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=client)
        made.append(p.createMultiBody(0, col, basePosition=list(center), physicsClientId=client))
        return made[-1]

    yield make
    for b in made:
        p.removeBody(b, physicsClientId=client)


def joint_twist(robot, j, rate):
    """The rig twist (flange frame) that moves joint j alone at ``rate`` rad/s, at the current state."""
    J, R = robot.jacobian(), robot.flange_pose()[:3, :3]
    v_world = J[:, j] * rate
    return np.concatenate([R.T @ v_world[:3], R.T @ v_world[3:]])


def drive(plant, twist_fn, n=120):
    """Step until a violation; returns (iteration, result)."""
    for i in range(n):
        res = plant.step(twist_fn(), 1.0 / 30.0, i)
        if res.violation is not None:
            return i, res
    raise AssertionError(f"no violation in {n} frames; margins {res.margins}")


def assert_frozen(plant, robot, res):
    """After a violation the arm does not move, whatever is commanded."""
    q, T = robot.joint_positions(), robot.flange_pose()
    assert np.all(robot.joint_velocities() == 0.0)
    for k in range(3):
        again = plant.step(np.array([0.3, -0.2, 0.1, 0.5, 0.4, -0.3]), 1.0 / 30.0, res.violation.iteration + 1 + k)
        assert again.violation is res.violation
        np.testing.assert_array_equal(robot.joint_positions(), q)
        np.testing.assert_array_equal(again.T_world_rig, T)
    np.testing.assert_array_equal(res.violation.q, res.q)      # stopped where the violation was seen


def test_exclusions_derived_at_named_configurations(robot):
    confs = [robot.named_configuration(n) for n in ("zero", "home", "ready")]
    d = derive_self_collision_exclusions(robot, confs)
    derived = set(d["adjacent"]) | set(d["rigid"]) | set(d["always_in_contact"])
    assert derived == {tuple(sorted(e)) for e in DEFAULT_SELF_COLLISION_EXCLUDED}
    assert set(d["always_in_contact"]) == {("base_link", "link_2"), ("camera_mount", "link_5")}


def test_named_configurations_are_safe(robot):
    mon = SafetyMonitor(robot, SafetyConfig())
    assert len(mon.self_pairs) == 25
    for name in ("home", "ready"):
        robot.set_joint_positions(robot.named_configuration(name))
        mon.invalidate()
        viol, mg = mon.check()
        assert viol is None, viol
        assert mg["self_distance_m"] > 0.04 and mg["manipulability"] > 0.05
    robot.set_joint_positions(robot.named_configuration("zero"))
    viol, _ = mon.check()
    assert viol.kind == "workspace" and viol.detail["bound"] == "manipulability"   # zero pose is singular


def test_margins_are_exact_and_substep_checks_miss_nothing(robot, box):
    """The cached/bounded queries agree with brute force: same first violation, exact full margins."""
    table = box((0.7, 0.0, 0.0), (0.4, 0.4, 0.05))
    cfg = SafetyConfig()
    fast = SafetyMonitor(robot, cfg, obstacles={"table": table})
    brute = SafetyMonitor(robot, cfg, obstacles={"table": table})
    q0 = robot.named_configuration("ready")
    first = {}
    for k, s in enumerate(np.linspace(0, 1, 80)):
        q = q0 + s * np.radians([20, 40, 30, 40, 25, 90])
        robot.set_joint_positions(q)
        brute.invalidate()
        vb, mb = brute.check(k, 0.0, full=True)
        vf, mf = fast.check(k, 0.0, full=(k % 8 == 7))
        if vb is not None:
            first.setdefault("brute", (k, vb.kind, vb.detail))
        if vf is not None:
            first.setdefault("fast", (k, vf.kind, vf.detail))
        if k % 8 == 7:
            for key in ("self_distance_m", "self_pair", "env_distance_m", "env_link"):
                assert mf[key] == mb[key], (k, key)
    assert first["brute"][0] > 10 and first["fast"] == first["brute"]
    # exact margins against an explicit query of every pair
    robot.set_joint_positions(robot.named_configuration("ready"))
    viol, mg = fast.check(0, 0.0, full=True)
    d_all = {pair: robot.closest_distance(*pair, cfg.query_distance_m).distance for pair in fast.self_pairs}
    pair = min(d_all, key=d_all.get)
    assert mg["self_distance_m"] == d_all[pair] and tuple(mg["self_pair"]) == pair
    env = robot.closest_to_body(table, cfg.query_distance_m, other_name="table")
    env = {k: v for k, v in env.items() if k in cfg.env_collision_links}
    assert mg["env_distance_m"] == min(v.distance for v in env.values())


@pytest.mark.parametrize("mode", ["kinematic", "physics"])
def test_joint_limit_j3(robot, mode):
    """J3 driven past its limit (margin 15 deg: with Doosan's capsules the folded arm collides with
    itself near J3 = 150 deg, before the default 2-deg margin of the 160-deg limit)."""
    robot.set_joint_positions(np.radians([0, 0, 135, 90, 60, 0]))
    mon = SafetyMonitor(robot, SafetyConfig(joint_margin_deg=15.0))
    plant = ArmPlant(robot, mon, mode=mode)
    i, res = drive(plant, lambda: joint_twist(robot, 2, 1.0))
    v = res.violation
    assert v.kind == "joint_limit"
    assert v.detail["joint"] == "joint_3" and v.detail["bound"] == "upper"
    assert v.detail["limit_deg"] == pytest.approx(160.0, abs=0.01)
    assert 145.0 <= v.detail["value_deg"] < 145.5
    assert v.iteration == i and v.time == pytest.approx(plant.time)
    np.testing.assert_array_equal(v.T_world_flange, res.T_world_rig)
    assert_frozen(plant, robot, res)


@pytest.mark.parametrize("side", ["lower", "upper"])
def test_joint_exactly_at_limit_plus_margin(robot, side):
    """A joint at its limit +- the margin, and one ulp to either side, for every joint: the check
    decides with one comparison (distance to the hard limit < margin), never crashes, and a
    violation names that joint and side with a non-negative excess over the margin."""
    cfg = SafetyConfig()
    mon = SafetyMonitor(robot, cfg)
    m = math.radians(cfg.joint_margin_deg)
    for j in range(6):
        lo, hi = float(robot.lower[j]), float(robot.upper[j])
        edge = lo + m if side == "lower" else hi - m
        for a in (np.nextafter(edge, -math.inf), edge, np.nextafter(edge, math.inf)):
            q = robot.named_configuration("ready").copy()
            q[j] = a
            robot.set_joint_positions(q)
            mon.invalidate()
            v, mg = mon.check()
            dist = min(a - lo, hi - a)
            assert mg["joint_margin_rad"] <= dist
            if dist < m:
                assert v is not None and v.kind == "joint_limit", (j, a, v)
                assert v.detail["joint"] == robot.joint_names[j] and v.detail["bound"] == side
                assert v.detail["beyond_margin_rad"] >= 0.0
            else:
                assert v is None or v.kind != "joint_limit", (j, a, v)

def test_self_collision_forearm_meets_upper_arm(robot):
    robot.set_joint_positions(np.radians([0, 0, 130, 0, -45, 0]))
    plant = ArmPlant(robot, SafetyMonitor(robot, SafetyConfig()), mode="physics")
    _, res = drive(plant, lambda: joint_twist(robot, 2, 1.0))
    v = res.violation
    assert v.kind == "self_collision"
    assert {v.detail["link_a"], v.detail["link_b"]} == {"link_2", "link_4"}
    assert v.detail["distance_m"] < 0.005 and v.detail["margin_m"] == 0.005
    assert 145 < math.degrees(v.q[2]) < 152
    assert_frozen(plant, robot, res)


def test_self_collision_camera_against_arm(robot):
    """The camera body swung into the upper arm by the wrist (J5), HPVS c1's failure on the real arm."""
    robot.set_joint_positions(np.radians([0, 0, 120, 0, 40, 0]))
    plant = ArmPlant(robot, SafetyMonitor(robot, SafetyConfig()), mode="kinematic")
    i, res = drive(plant, lambda: joint_twist(robot, 4, 1.0))
    v = res.violation
    assert i > 10 and v.kind == "self_collision"
    assert (v.detail["link_a"], v.detail["link_b"]) == ("link_2", "camera_body")
    assert_frozen(plant, robot, res)


def test_camera_body_meets_table(robot, box):
    """Ready pose, the rig driven down (flange +z points down there) onto a table box."""
    table = box((0.7, 0.0, 0.20), (0.4, 0.4, 0.05))          # top at z = 0.25
    robot.set_joint_positions(robot.named_configuration("ready"))
    mon = SafetyMonitor(robot, SafetyConfig(), obstacles={"table": table})   # no height bound
    plant = ArmPlant(robot, mon, mode="physics")
    _, res = drive(plant, lambda: np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]))
    v = res.violation
    assert v.kind == "collision"
    assert v.detail == {"link": "camera_body", "object": "table", "distance_m": v.detail["distance_m"],
                        "margin_m": 0.005}
    assert 0.0 < v.detail["distance_m"] < 0.005                 # caught within one substep (~0.4 mm)
    assert_frozen(plant, robot, res)


def test_moving_occluder_is_seen(robot, box, client):
    """A scripted occluder moved between frames (resetBasePositionAndOrientation) onto the camera."""
    person = box((2.0, 2.0, 0.3), (0.05, 0.05, 0.05))
    robot.set_joint_positions(robot.named_configuration("ready"))
    mon = SafetyMonitor(robot, SafetyConfig(), obstacles={"person": person})
    plant = ArmPlant(robot, mon, mode="kinematic")
    res = plant.step(np.zeros(6), 1.0 / 30.0, 0)
    assert res.violation is None and math.isinf(res.margins["env_distance_m"])
    lens = robot.lens_poses()["c1"][:3, 3]
    p.resetBasePositionAndOrientation(person, [lens[0], lens[1] + 0.25, lens[2]], [0, 0, 0, 1], physicsClientId=client)
    res = plant.step(np.zeros(6), 1.0 / 30.0, 1)
    assert res.violation is None and 0.05 < res.margins["env_distance_m"] < 0.3     # seen, not yet touching
    p.resetBasePositionAndOrientation(person, [lens[0], lens[1] + 0.05, lens[2]], [0, 0, 0, 1], physicsClientId=client)
    res = plant.step(np.zeros(6), 1.0 / 30.0, 2)
    v = res.violation
    assert v.kind == "collision" and v.detail["object"] == "person" and v.iteration == 2


def test_height_above_table(robot, box):
    table = box((0.7, 0.0, 0.20), (0.4, 0.4, 0.05))
    robot.set_joint_positions(robot.named_configuration("ready"))
    mon = SafetyMonitor(robot, SafetyConfig(), obstacles={"table": table}, floor_z=0.0, table_top_z=0.25,
                        table_xy_box=((0.3, -0.4), (1.1, 0.4)))
    plant = ArmPlant(robot, mon, mode="kinematic")
    _, res = drive(plant, lambda: np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]))
    v = res.violation
    assert v.kind == "workspace" and v.detail["bound"] == "table_height"
    assert v.detail["point"] in ("lens_c1", "lens_c2") and v.detail["limit"] == 0.05
    assert 0.0 < v.detail["by"] < 0.001
    # off the table's xy box only the floor counts
    mon2 = SafetyMonitor(robot, SafetyConfig(), floor_z=0.0, table_top_z=0.25, table_xy_box=((2.0, 2.0), (3.0, 3.0)))
    robot.set_joint_positions(robot.named_configuration("ready"))
    viol, mg = mon2.check()
    assert viol is None and math.isinf(mg["height_above_table_m"]) and 0.3 < mg["height_above_floor_m"] < 0.4


def test_rig_leaves_cell_box(robot):
    robot.set_joint_positions(robot.named_configuration("ready"))
    p0 = robot.flange_pose()[:3, 3]
    cfg = SafetyConfig(cell_box_min=tuple(p0 - 0.3), cell_box_max=tuple(p0 + [0.02, 0.3, 0.3]))
    plant = ArmPlant(robot, SafetyMonitor(robot, cfg), mode="physics")

    def forward():                                   # +x world, in the flange frame
        return np.concatenate([robot.flange_pose()[:3, :3].T @ [0.1, 0.0, 0.0], np.zeros(3)])

    _, res = drive(plant, forward)
    v = res.violation
    assert v.kind == "workspace" and v.detail["bound"] == "cell_box_x_max"
    assert v.detail["limit"] == pytest.approx(p0[0] + 0.02)
    assert 0.0 < v.detail["by"] < 0.1 / 240 * 1.5             # caught within one substep
    assert res.margins["cell_box_margin_m"] < 0 and res.margins["cell_box_bound"] == "x_max"
    assert_frozen(plant, robot, res)


def test_stretched_arm_is_near_singular(robot):
    """The elbow straightened by pulling the flange away from the shoulder: manipulability bound."""
    robot.set_joint_positions(np.radians([0, 60, 8, 0, 90, 0]))
    plant = ArmPlant(robot, SafetyMonitor(robot, SafetyConfig()), mode="kinematic")

    def outward():
        T = robot.flange_pose()
        d = T[:3, 3] - robot.link_pose("link_2")[:3, 3]
        return np.concatenate([T[:3, :3].T @ (0.1 * d / np.linalg.norm(d)), np.zeros(3)])

    _, res = drive(plant, outward)
    v = res.violation
    assert v.kind == "workspace" and v.detail["bound"] == "manipulability"
    assert v.detail["value"] < 0.005 and v.detail["limit"] == 0.005
    assert abs(math.degrees(v.q[2])) < 4.0                      # the elbow nearly straight
    assert res.info["damping"] > 0.0                            # DLS damping active near the singularity
    assert_frozen(plant, robot, res)


def test_violation_record_is_json_ready(robot):
    robot.set_joint_positions(np.zeros(6))
    viol, mg = SafetyMonitor(robot, SafetyConfig()).check(iteration=7, time=0.25)
    d = viol.to_dict()
    assert set(d) == {"kind", "iteration", "time", "detail", "q", "T_world_flange"}
    assert d["iteration"] == 7 and d["time"] == 0.25
    assert np.asarray(d["T_world_flange"]).shape == (4, 4) and len(d["q"]) == 6
    json.dumps(d)
    assert "manipulability" in viol.message()
    with pytest.raises(Exception):
        viol.kind = "x"                                         # frozen
    assert isinstance(Violation(**d), Violation)


def test_safety_config_validation():
    with pytest.raises(ValueError):
        SafetyConfig(cell_box_min=(0, 0, 0))
    with pytest.raises(ValueError):
        SafetyConfig(cell_box_min=(0, 0, 0), cell_box_max=(1, -1, 1))
    with pytest.raises(ValueError):
        SafetyConfig(self_collision_margin_m=-0.1)



# --- analytic distance bounds -----------------------------------------------------------------------

CAPSULE_PAIRS = ({"link_2", "link_4"}, {"link_2", "link_5"}, {"link_3", "link_5"})   # capsules on both sides


def random_configurations(robot, n, seed):
    rng = np.random.default_rng(seed)
    q0 = robot.named_configuration("ready")
    return [q0 + rng.uniform(-1, 1, 6) * np.radians([90, 60, 80, 120, 100, 180]) for _ in range(n)]


def pybullet_distance(robot, mon, n, qd, bodies):
    if n < mon._ns:
        return robot.closest_distance(*mon.self_pairs[n], qd).distance
    ln, ob = mon.env_pairs[n - mon._ns]
    res = robot.closest_to_body(bodies[ob], qd, link=ln)
    return res[ln].distance if ln in res else math.inf


def test_segment_distances_against_dense_sampling(rng):
    """Random, parallel, crossing and point-like segments against the minimum over 2001 x 2001 samples."""
    P1, Q1, P2, Q2 = (rng.uniform(-1, 1, (200, 3)) for _ in range(4))
    Q2[:20] = P2[:20] + (Q1[:20] - P1[:20]) * rng.uniform(-2, 2, (20, 1))       # parallel
    Q1[20:30] = P1[20:30]                                                       # a point
    Q2[25:35] = P2[25:35]
    d = segment_distances(P1, Q1, P2, Q2)
    t = np.linspace(0, 1, 2001)
    for k in range(0, 200, 7):
        A = P1[k] + t[:, None] * (Q1[k] - P1[k])
        B = P2[k] + t[:, None] * (Q2[k] - P2[k])
        ref = np.sqrt(((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)).min()
        assert ref - 2e-3 <= d[k] <= ref + 1e-12, k


def test_capsule_distances_match_pybullet(robot):
    """Where both links are Doosan capsules, the numpy distance is PyBullet's to 1e-6 m (both solve
    the same segment-segment problem in double precision: measured agreement ~1e-15 m)."""
    mon = SafetyMonitor(robot, SafetyConfig(query_distance_m=2.0))
    pairs = [n for n, pr in enumerate(mon.self_pairs) if set(pr) in CAPSULE_PAIRS]
    assert len(pairs) == 3
    worst = 0.0
    for q in random_configurations(robot, 300, seed=1):
        robot.set_joint_positions(q)
        lb = mon._bounds() + BOUND_GAP_M
        for n in pairs:
            worst = max(worst, abs(lb[n] - robot.closest_distance(*mon.self_pairs[n], 2.0).distance))
    assert worst < 1e-6


def test_bounds_never_exceed_pybullet(robot, client):
    """Every pair's analytic bound (without its gap) is at most PyBullet's distance, for the arm's own
    pairs and for boxes in every orientation, over random configurations: the 1 mm gap is headroom."""
    rng = np.random.default_rng(2)
    bodies = {}
    for k in range(6):
        he = rng.uniform(0.02, 0.3, 3)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=he.tolist(), physicsClientId=client)
        pos = rng.uniform([-0.9, -0.9, -0.1], [0.9, 0.9, 1.1])
        quat = Rotation.random(random_state=k).as_quat()
        bodies[f"box{k}"] = p.createMultiBody(0, col, basePosition=pos.tolist(), baseOrientation=quat.tolist(),
                                              physicsClientId=client)
    try:
        qd = 1.0
        mon = SafetyMonitor(robot, SafetyConfig(query_distance_m=qd), obstacles=bodies)
        excess, compared = -math.inf, 0
        for q in random_configurations(robot, 120, seed=3):
            robot.set_joint_positions(q)
            mon.invalidate()
            lb = mon._bounds() + BOUND_GAP_M
            for n in np.flatnonzero(lb < qd):
                d = pybullet_distance(robot, mon, n, qd, bodies)
                if math.isfinite(d):
                    excess, compared = max(excess, lb[n] - d), compared + 1
            far = np.flatnonzero(lb >= qd)                                # out of query range by the bound
            for n in far[:: max(1, len(far) // 10)]:
                assert math.isinf(pybullet_distance(robot, mon, n, qd, bodies))
        assert compared > 2000 and excess < 1e-6
    finally:
        for b in bodies.values():
            p.removeBody(b, physicsClientId=client)


def test_convex_gap_bounds_exact_face_on_and_valid_at_corners():
    """Box-box and capsule-box: exact when the closest features face each other, a lower bound (and
    within 10 % of the distance) off the corners."""
    I = np.eye(3)[None]
    box = (np.zeros((1, 3)), I, np.array([[0.5, 0.4, 0.3]]), np.zeros(1))
    cap = lambda c, ax, a, r: (np.array([c], float), np.eye(3)[None] if ax == "z" else
                               Rotation.from_euler("y", 90, degrees=True).as_matrix()[None],
                               np.array([[0.0, 0.0, a]]), np.array([r]))
    assert convex_gap_bounds(cap([0.0, 0.0, 1.0], "x", 0.2, 0.1), box)[0] == pytest.approx(0.6, abs=1e-12)
    other = (np.array([[2.0, 0.1, 0.0]]), I, np.array([[0.5, 0.1, 0.1]]), np.zeros(1))
    assert convex_gap_bounds(other, box)[0] == pytest.approx(1.0, abs=1e-12)
    rng = np.random.default_rng(4)
    for _ in range(200):
        c = rng.uniform(-2, 2, 3)
        c += np.sign(c) * 0.6
        R = Rotation.random(random_state=int(rng.integers(1e9))).as_matrix()
        a, r = rng.uniform(0, 0.3), rng.uniform(0, 0.1)
        lb = convex_gap_bounds((c[None], R[None], np.array([[0.0, 0.0, a]]), np.array([r])), box)[0]
        s = np.linspace(-a, a, 401)[:, None] * R[:, 2] + c                 # the capsule's axis
        d = np.linalg.norm(s - np.clip(s, -box[2][0], box[2][0]), axis=1).min() - r
        assert d - 0.1 * abs(d) - 1e-9 <= lb <= d + 1e-9


def test_random_walks_agree_with_brute_force(robot, box, client):
    """Cached and bounded checks against a brute-force monitor along random joint walks, with an
    obstacle moved between frames and every workspace bound on: the same first violation, equal
    margins at every full check and at the violation."""
    table = box((0.6, 0.0, 0.05), (0.35, 0.5, 0.05))
    person = box((0.0, 0.9, 0.6), (0.1, 0.1, 0.4))
    obstacles = {"table": table, "person": person}
    cfg = SafetyConfig(cell_box_min=(-0.2, -0.8, 0.0), cell_box_max=(0.95, 0.8, 0.75))
    limits = dict(obstacles=obstacles, floor_z=-0.3, table_top_z=0.25, table_xy_box=((0.2, -0.9), (0.95, -0.3)))
    rng = np.random.default_rng(5)
    first_kinds = set()
    fast = SafetyMonitor(robot, cfg, **limits)
    brute = SafetyMonitor(robot, cfg, **limits)
    for walk in range(12):
        q = robot.named_configuration("ready") + rng.uniform(-0.3, 0.3, 6)
        while brute.check_configuration(q)[0] is not None:
            q = robot.named_configuration("ready") + rng.uniform(-0.3, 0.3, 6)
        rate = rng.uniform(-1, 1, 6) * np.radians([40, 40, 60, 90, 90, 90])
        fast.invalidate()
        for k in range(600):
            if k % 8 == 0:
                p.resetBasePositionAndOrientation(person, [0.4 * math.sin(0.05 * k), 0.7, 0.6], [0, 0, 0, 1],
                                                  physicsClientId=client)
                fast.sync_obstacles()
            q = q + rate / 240.0
            robot.set_joint_positions(q)
            full = k % 8 == 7
            vf, mf = fast.check(k, 0.0, full=full, sync=False)
            brute.invalidate()
            vb, mb = brute.check(k, 0.0, full=True)
            assert (vf is None) == (vb is None), (walk, k)
            if full or vf is not None:
                assert mf == mb, (walk, k)
            if vf is not None:
                assert vf.to_dict() == vb.to_dict()
                first_kinds.add((vf.kind, vf.detail.get("bound")))
                break
    assert {("self_collision", None), ("collision", None)} <= first_kinds
    bounds = {b for k, b in first_kinds if k == "workspace"}
    assert "table_height" in bounds and any(b.startswith("cell_box") for b in bounds)


def test_obstacles_without_boxes(robot, client):
    """A sphere obstacle (bounded through its AABB) and a body without a collision shape: the same
    margins as a brute-force monitor while the rig moves towards the sphere."""
    sphere = p.createMultiBody(0, p.createCollisionShape(p.GEOM_SPHERE, radius=0.05, physicsClientId=client),
                               basePosition=[0.55, 0.25, 0.45], physicsClientId=client)
    ghost = p.createMultiBody(0, -1, basePosition=[0.55, 0.0, 0.45], physicsClientId=client)
    try:
        obstacles = {"sphere": sphere, "ghost": ghost}
        robot.set_joint_positions(robot.named_configuration("ready"))
        plant = ArmPlant(robot, SafetyMonitor(robot, SafetyConfig(), obstacles=obstacles), mode="kinematic")
        brute = SafetyMonitor(robot, SafetyConfig(), obstacles=obstacles)
        seen = set()
        for i in range(60):
            res = plant.step(np.array([0.0, 0.1, 0.0, 0.0, 0.0, 0.0]), 1.0 / 30.0, i)
            _, mb = brute.check_configuration(res.q)
            assert res.margins == mb, i
            seen.add(res.margins["env_object"])
            if res.violation is not None:
                break
        assert "sphere" in seen and "ghost" not in seen
    finally:
        for b in (sphere, ghost):
            p.removeBody(b, physicsClientId=client)


def test_substep_check_right_after_invalidate(robot, box):
    """A substep check as the first check after invalidate() still sees an obstacle in contact."""
    robot.set_joint_positions(robot.named_configuration("ready"))
    lens = robot.lens_poses()["c1"][:3, 3]
    wall = box((lens[0], lens[1] + 0.051, lens[2]), (0.05, 0.05, 0.05))
    mon = SafetyMonitor(robot, SafetyConfig(), obstacles={"wall": wall})
    mon.invalidate()
    viol, mg = mon.check(0, 0.0, full=False)
    assert viol is not None and viol.kind == "collision" and viol.detail["object"] == "wall"
    _, mb = SafetyMonitor(robot, SafetyConfig(), obstacles={"wall": wall}).check_configuration(robot.joint_positions())
    assert mg == mb
