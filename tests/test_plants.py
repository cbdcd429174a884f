"""Plants: the commanded rig twist is realized; the free plant is exact; start poses by IK.

Twist realization error over one camera frame (dt = 1/30 s):
    err = || se3_log(T_expected^-1 T_actual) || / || v dt ||,   T_expected = T_before @ se3_exp(v dt),
the 2-norm of the 6-vector (m and rad, the twist's own units).
"""

import math
import subprocess
import sys

import numpy as np
import pybullet as p
import pytest

from twin.geometry import invert, pose_from_tu, se3_exp, se3_log
from twin.plants import ArmPlant, FreeFlyingPlant, StartPoseError, dls_joint_velocities, solve_start_configuration
from twin.safety import SafetyConfig, SafetyMonitor
from twin.world.robot import A0509

DT = 1.0 / 30.0
TWISTS = [  # rig twists (flange frame): translations, rotations, mixed; up to 0.2 m/s, 0.6 rad/s
    np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]),
    np.array([0.0, -0.08, 0.05, 0.0, 0.0, 0.0]),
    np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0]),
    np.array([0.0, 0.0, 0.0, 0.0, -0.2, 0.4]),
    np.array([0.05, -0.03, 0.04, 0.1, -0.2, 0.15]),
    np.array([0.2, -0.1, 0.15, 0.3, -0.4, 0.5]),
]


def realization_error(T_before, v, T_after, dt=DT):
    return float(np.linalg.norm(se3_log(invert(T_before @ se3_exp(v * dt)) @ T_after)) / np.linalg.norm(v * dt))




def test_import_does_not_pull_pybullet():
    code = "import sys, twin.plants, twin.safety; assert 'pybullet' not in sys.modules, 'pybullet imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_free_flying_plant_is_exact():
    T0 = pose_from_tu([0.3, -0.2, 1.1], [10.0, -20.0, 5.0])
    plant = FreeFlyingPlant(T0)
    T = T0.copy()
    rng = np.random.default_rng(0)
    for i in range(20):
        v = rng.normal(size=6) * 0.2
        res = plant.step(v, DT, i)
        T = T @ se3_exp(v * DT)
        assert res.violation is None and res.q is None
        np.testing.assert_array_equal(res.T_world_rig, T)          # bit-identical: the same operations
    assert res.time == pytest.approx(20 * DT)
    assert realization_error(np.eye(4), TWISTS[5], FreeFlyingPlant(np.eye(4)).step(TWISTS[5], DT).T_world_rig) < 1e-12


def test_free_flying_plant_cell_box():
    plant = FreeFlyingPlant(np.eye(4), cell_box_min=(-0.1, -1, -1), cell_box_max=(0.05, 1, 1))
    v = np.array([0.3, 0, 0, 0, 0, 0])
    for i in range(10):
        res = plant.step(v, DT, i)
        if res.violation:
            break
    assert res.violation.kind == "workspace" and res.violation.detail["bound"] == "cell_box_x_max"
    assert res.violation.iteration == 5 and res.violation.detail["by"] == pytest.approx(0.06 - 0.05)
    T = plant.rig_pose()
    again = plant.step(v, DT, i + 1)
    assert again.violation is res.violation
    np.testing.assert_array_equal(again.T_world_rig, T)


def test_free_flying_plant_stops_where_its_body_meets_an_obstacle():
    """With the world layer's checker the free rig's own body (here: a plane 0.25 m ahead of the
    rig origin) is a collision violation at its margin, reported in the margins on the way."""
    class Plane:
        def closest(self, T):
            return 0.25 - float(T[0, 3]), "lens_c1", "cabinet"

    plant = FreeFlyingPlant(np.eye(4), cell_box_min=(-1, -1, -1), cell_box_max=(1, 1, 1), collision=Plane(),
                            collision_margin_m=0.005)
    v = np.array([0.9, 0, 0, 0, 0, 0])                     # 3 cm per frame
    for i in range(20):
        res = plant.step(v, DT, i)
        if res.violation:
            break
        assert res.margins["env_distance_m"] >= 0.005 and res.margins["env_object"] == "cabinet"
    assert res.violation.kind == "collision" and res.violation.iteration == 8
    assert res.violation.detail == {"link": "lens_c1", "object": "cabinet", "distance_m": pytest.approx(0.25 - 0.27),
                                    "margin_m": 0.005}
    assert "collision: lens_c1 with cabinet" in res.violation.message()
    np.testing.assert_array_equal(plant.step(v, DT, i + 1).T_world_rig, res.T_world_rig)


@pytest.mark.parametrize("mode,tol", [("kinematic", 0.02), ("physics", 0.05)])
def test_arm_realizes_the_commanded_twist(robot, mode, tol):
    """One frame from rest and three more frames of the same twist, at the ready pose.

    Measured when written: kinematic <= 0.9 % (every frame); physics <= 3.0 % in the first frame
    from rest (the largest twist: the effort-limited arm lags while it accelerates), <= 1.0 % after.
    """
    worst, worst_moving = 0.0, 0.0
    for v in TWISTS:
        robot.set_joint_positions(robot.named_configuration("ready"))
        plant = ArmPlant(robot, SafetyMonitor(robot, SafetyConfig()), mode=mode)
        for i in range(4):
            T0 = plant.rig_pose()
            res = plant.step(v, DT, i)
            assert res.violation is None
            assert res.info["damping"] == 0.0 and res.info["velocity_scale"] == 1.0
            e = realization_error(T0, v, res.T_world_rig)
            worst = max(worst, e)
            if i > 0:
                worst_moving = max(worst_moving, e)
    assert worst < tol
    assert worst_moving < 0.012


def test_step_result_fields(robot):
    robot.set_joint_positions(robot.named_configuration("ready"))
    plant = ArmPlant(robot, mode="physics")
    assert plant.substeps == 8
    res = plant.step(TWISTS[4], DT, 0)
    assert res.q.shape == (6,) and res.qdot_cmd.shape == (6,) and res.T_world_rig.shape == (4, 4)
    np.testing.assert_array_equal(res.q, robot.joint_positions())
    assert res.time == pytest.approx(DT)
    for key in ("joint_margin_rad", "joint_margin_joint", "manipulability", "self_distance_m", "self_pair",
                "env_distance_m", "cell_box_margin_m", "height_above_floor_m", "height_above_table_m"):
        assert key in res.margins
    assert 0.04 < res.margins["self_distance_m"] < 0.3 and math.isinf(res.margins["env_distance_m"])
    r2 = plant.reset(robot.named_configuration("ready"))
    assert r2.violation is None and plant.time == 0.0


def test_dls_scaling_keeps_direction_and_damping_law(robot):
    J = robot.jacobian(robot.named_configuration("ready"))
    v = np.array([2.0, -1.0, 1.5, 3.0, -2.0, 4.0])
    q_free, info_free = dls_joint_velocities(J, v)
    q_lim, info = dls_joint_velocities(J, v, robot.velocity_limits)
    assert info_free["velocity_scale"] == 1.0 and info["velocity_scale"] < 1.0
    assert np.max(np.abs(q_lim) / robot.velocity_limits) == pytest.approx(1.0)
    np.testing.assert_allclose(q_lim, info["velocity_scale"] * q_free, rtol=1e-12)
    np.testing.assert_allclose(J @ q_free, v, atol=1e-9)           # exact inverse above w0
    Js = robot.jacobian(np.radians([0, 60, 1, 0, 90, 0]))          # elbow 1 deg from straight
    _, info_s = dls_joint_velocities(Js, v)
    w = info_s["manipulability"]
    assert w < 0.02 and info_s["damping"] == pytest.approx(0.05 * math.sqrt(1 - (w / 0.02) ** 2))


def test_arm_plant_is_deterministic():
    def run():
        cid = p.connect(p.DIRECT)
        try:
            r = A0509.load(cid)
            r.set_joint_positions(r.named_configuration("ready"))
            plant = ArmPlant(r, SafetyMonitor(r, SafetyConfig()), mode="physics")
            out = [plant.step(TWISTS[5] * (1 if i % 3 else -1), DT, i) for i in range(10)]
            return np.array([o.q for o in out]), np.array([o.T_world_rig for o in out])
        finally:
            p.disconnect(physicsClientId=cid)

    (q1, T1), (q2, T2) = run(), run()
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(T1, T2)


def test_accel_limited_plant_lags_but_converges(robot):
    robot.set_joint_positions(robot.named_configuration("ready"))
    plant = ArmPlant(robot, mode="physics", accel_limits="controller")
    v = TWISTS[5]
    errs = []
    for i in range(4):
        T0 = plant.rig_pose()
        errs.append(realization_error(T0, v, plant.step(v, DT, i).T_world_rig))
    assert errs[0] > 0.05 and errs[-1] < 0.05                       # lags from rest, then follows


def test_start_configuration_small_displacement(robot):
    q_star = robot.named_configuration("ready")
    q_before = np.array([0.1, 0.2, 1.0, 0.0, 0.5, 0.0])
    robot.set_joint_positions(q_before)
    for t, tu in [([0.05, -0.03, 0.04], [3.0, -5.0, 7.5]), ([-0.1, 0.15, -0.1], [-10.0, 8.0, 12.0])]:
        q0 = solve_start_configuration(robot, q_star, t, tu, SafetyConfig())
        np.testing.assert_array_equal(robot.joint_positions(), q_before)   # state restored
        robot.set_joint_positions(q_star)
        T_start = robot.flange_pose() @ pose_from_tu(t, tu)
        robot.set_joint_positions(q0)
        dt_m, dth_deg = (np.linalg.norm(x) for x in (
            se3_log(invert(T_start) @ robot.flange_pose())[:3],
            np.degrees(se3_log(invert(T_start) @ robot.flange_pose())[3:])))
        assert dt_m < 1e-4 and dth_deg < 0.01
        assert np.linalg.norm(q0 - q_star) < 1.5                   # the branch of q*, not a far one
        robot.set_joint_positions(q_before)


def test_start_configuration_refusals(robot, client):
    q_star = robot.named_configuration("ready")
    with pytest.raises(StartPoseError, match=r"unreachable: best IK residual .* mm") as e:
        solve_start_configuration(robot, q_star, [3.0, 0.0, 0.0], [0.0, 0.0, 0.0], SafetyConfig())
    assert "t = [3.000, 0.000, 0.000] m" in str(e.value) and e.value.t_m == [3.0, 0.0, 0.0]
    # the rig 10 cm lower (flange +z points down at ready): the camera body inside the table
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.4, 0.4, 0.05], physicsClientId=client)
    table = p.createMultiBody(0, col, basePosition=[0.7, 0.0, 0.20], physicsClientId=client)
    try:
        with pytest.raises(StartPoseError, match="collision: camera_body with table") as e:
            solve_start_configuration(robot, q_star, [0.0, 0.0, 0.1], [0.0, 0.0, 0.0], SafetyConfig(),
                                      obstacles={"table": table})
        assert e.value.violation.kind == "collision"
    finally:
        p.removeBody(table, physicsClientId=client)
    with pytest.raises(StartPoseError, match="joint limit: joint_3 at 135.0°"):
        solve_start_configuration(robot, np.radians([0, 0, 135, 90, 60, 0]), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                                  SafetyConfig(joint_margin_deg=30.0))


def test_plant_substeps_of_the_run_file_are_used():
    """plant.substeps sets the substeps per camera frame (it used to be parsed and ignored: 8 ran)."""
    from twin.cell import open_cell
    from twin.runfile import load_run, runs_dir

    spec = load_run(runs_dir() / "real" / "exp1.yaml").with_fields({"camera.width": 32, "plant.substeps": 4})
    with open_cell(spec) as cell:
        assert cell.plant.substeps == 4 and cell.describe["arm"]["substeps"] == 4
        t0 = cell.plant.time
        cell.step(np.zeros(6))
        assert cell.plant.time - t0 == pytest.approx(spec.loop.frame_period_s)
    ArmPlant  # the plant class the cell built
