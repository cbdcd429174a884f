"""How plants take a twist: the authors' step move (settle exactly, its duration, limits checked
along the move), a frame of command latency, and the limits-off counterfactual (every limit
checked, the first crossing recorded, the arm not stopped)."""

import math

import numpy as np
import pytest

from twin.geometry import invert, se3_exp, se3_log
from twin.plants import (A0509_ACCEL_LIMITS, STEP_IK_POS_TOL_M, STEP_IK_ROT_TOL_DEG, ArmPlant, FreeFlyingPlant,
                         joint_move_profile, limit_excess)
from twin.safety import SafetyConfig, SafetyMonitor

V = np.array([0.05, -0.03, 0.04, 0.1, -0.2, 0.15])


def _pose_residual(T_expected, T_actual):
    xi = se3_log(invert(T_expected) @ T_actual)
    return float(np.linalg.norm(xi[:3])), math.degrees(float(np.linalg.norm(xi[3:])))


def test_joint_move_profile_respects_both_limits_and_ends_at_rest():
    vlim, alim = np.radians([180, 180, 180, 360, 360, 360]), A0509_ACCEL_LIMITS
    for dq in (np.radians([2.0, -1.0, 0.5, 3.0, 0.0, -4.0]),       # short: a triangle
               np.radians([80.0, -20.0, 5.0, 30.0, 0.0, -10.0])):    # long: accelerate, cruise, decelerate
        T, s = joint_move_profile(dq, vlim, alim)
        t = np.linspace(0.0, T, 20001)
        q = np.outer([s(x) for x in t], dq)
        assert s(0.0) == 0.0 and s(T) == pytest.approx(1.0, abs=1e-12)
        qd = np.diff(q, axis=0) / np.diff(t)[:, None]
        qdd = np.diff(qd, axis=0) / np.diff(t)[1:, None]
        assert np.all(np.abs(qd).max(axis=0) <= vlim * (1 + 1e-6))
        assert np.all(np.abs(qdd).max(axis=0) <= alim * (1 + 1e-3))
        # the limiting joint reaches its velocity or its acceleration limit: the move is as fast as allowed
        assert np.max(np.abs(qd).max(axis=0) / vlim) > 0.999 or np.max(np.abs(qdd).max(axis=0) / alim) > 0.99
        assert np.abs(qd[0]).max() < 1e-2 * vlim.max() and np.abs(qd[-1]).max() < 1e-2 * vlim.max()
    # the short move is a triangle: T = 2 sqrt(d / a) of the limiting joint
    dq = np.radians([2.0, -1.0, 0.5, 3.0, 0.0, -4.0])
    T, _ = joint_move_profile(dq, vlim, alim)
    assert T == pytest.approx(max(2 * math.sqrt(abs(d) / a) for d, a in zip(dq, alim)))
    assert joint_move_profile(np.zeros(6), vlim, alim)[0] == 0.0


@pytest.mark.parametrize("mode", ["kinematic", "physics"])
def test_step_move_settles_exactly_and_reports_its_duration(robot, mode):
    robot.set_joint_positions(robot.named_configuration("ready"))
    plant = ArmPlant(robot, mode=mode, command="step", step_period_s=0.3)
    plant.reset()
    for it in range(3):
        T0, q0, t0 = plant.rig_pose(), robot.joint_positions(), plant.time
        res = plant.step(V, 1.0 / 30.0, it)                  # dt of the frame is ignored: a step move
        assert res.violation is None
        dp, dr = _pose_residual(T0 @ se3_exp(V * 0.3), res.T_world_rig)
        assert dp < STEP_IK_POS_TOL_M and dr < STEP_IK_ROT_TOL_DEG
        assert np.array_equal(robot.joint_velocities(), np.zeros(6))   # at rest
        expected, _ = joint_move_profile(res.q - q0, robot.velocity_limits, A0509_ACCEL_LIMITS)
        assert res.duration == pytest.approx(expected, rel=1e-12) and res.duration > 0
        assert plant.time - t0 == pytest.approx(res.duration, rel=1e-9)
        assert res.info["substeps"] == math.ceil(res.duration * 240.0 - 1e-9)
        np.testing.assert_array_equal(res.v_applied, V)


def test_a_limit_crossed_during_a_step_move_stops_it(robot):
    """A long step towards the J3 limit: the move stops at the substep that crosses the margin,
    short of the IK target, and later steps do not move the arm."""
    q_start = np.radians([0, 0, 135, 90, 60, 0])
    robot.set_joint_positions(q_start)
    cfg = SafetyConfig(joint_margin_deg=15.0)
    plant = ArmPlant(robot, SafetyMonitor(robot, cfg), mode="kinematic", command="step", step_period_s=1.0)
    plant.reset()
    J, R = robot.jacobian(), robot.flange_pose()[:3, :3]
    v = np.concatenate([R.T @ J[:3, 2], R.T @ J[3:, 2]]) * math.radians(20.0)   # J3 by +20 deg in one step
    res = plant.step(v, iteration=0)
    assert res.violation is not None and res.violation.kind == "joint_limit"
    assert res.violation.detail["joint"] == "joint_3"
    q3 = math.degrees(res.q[2])
    assert 145.0 <= q3 < 145.0 + 0.5          # stopped at the first substep past the 15 deg margin
    assert 0.0 < res.duration and res.violation.time == pytest.approx(res.duration)
    assert np.array_equal(robot.joint_velocities(), np.zeros(6))
    again = plant.step(v, iteration=1)
    assert again.violation is res.violation and np.array_equal(again.q, res.q)


def test_limits_off_records_the_first_crossing_and_moves_on(robot):
    q_start = np.radians([0, 0, 135, 90, 60, 0])
    cfg = SafetyConfig(joint_margin_deg=15.0)
    J = None

    def drive(enforce):
        nonlocal J
        robot.set_joint_positions(q_start)
        c = SafetyConfig(**{**cfg.__dict__, "enforce": enforce})
        plant = ArmPlant(robot, SafetyMonitor(robot, c), mode="kinematic")
        plant.reset()
        out = []
        for it in range(40):
            J, R = robot.jacobian(), robot.flange_pose()[:3, :3]
            v = np.concatenate([R.T @ J[:3, 2], R.T @ J[3:, 2]]) * 0.5          # J3 at 0.5 rad/s
            out.append(plant.step(v, 1.0 / 30.0, it))
        return plant, out

    stopped, a = drive(True)
    free, b = drive(False)
    k = next(i for i, r in enumerate(a) if r.violation is not None)
    assert stopped.would_have_stopped is None
    c = free.would_have_stopped
    assert all(r.violation is None for r in b) and free.violation is None
    # the same crossing, at the same place, as the run that stopped
    assert c.violation.kind == "joint_limit" and c.violation.iteration == k
    assert c.violation.detail == a[k].violation.detail and c.violation.q == a[k].violation.q
    assert k > 0 and np.array_equal(b[k - 1].q, a[k - 1].q)       # the same path up to there
    assert math.degrees(b[k].q[2]) > math.degrees(a[k].q[2])       # the stopped arm stays; this one goes on
    # by how much: at detection (within one substep of the margin), and the most over the run
    assert c.unit == "deg" and 0.0 <= c.by < 0.5 and c.by == pytest.approx(limit_excess(a[k].violation)[0])
    assert c.max_iteration == 39 and c.max_by > 10.0
    assert math.degrees(b[-1].q[2]) == pytest.approx(math.degrees(robot.upper[2]) - 15.0 + c.max_by, abs=1e-9)
    assert c.to_dict()["violation"]["kind"] == "joint_limit"


def test_command_latency_applies_each_twist_one_frame_late():
    T0 = np.eye(4)
    rng = np.random.default_rng(1)
    vs = [rng.normal(size=6) * 0.1 for _ in range(5)]
    late, now = FreeFlyingPlant(T0, latency_frames=1), FreeFlyingPlant(T0)
    applied = [late.step(v, 1 / 30, i).v_applied for i, v in enumerate(vs)]
    assert np.array_equal(applied[0], np.zeros(6))
    for i in range(1, 5):
        assert np.array_equal(applied[i], vs[i - 1])
    for v in vs[:-1]:
        now.step(v, 1 / 30)
    np.testing.assert_array_equal(late.rig_pose(), now.rig_pose())
    late.reset(T0)                               # a reset forgets the pending twist
    assert np.array_equal(late.step(vs[0], 1 / 30).v_applied, np.zeros(6))


def test_arm_latency_and_step_validation(robot):
    robot.set_joint_positions(robot.named_configuration("ready"))
    plant = ArmPlant(robot, mode="kinematic", latency_frames=1)
    plant.reset()
    T0 = plant.rig_pose()
    r0 = plant.step(V, 1 / 30, 0)
    assert np.array_equal(r0.v_applied, np.zeros(6)) and np.array_equal(r0.T_world_rig, T0)
    assert np.array_equal(plant.step(2 * V, 1 / 30, 1).v_applied, V)
    stepped = ArmPlant(robot, mode="kinematic", command="step", latency_frames=1)   # settles: no latency
    stepped.reset()
    assert np.array_equal(stepped.step(V, iteration=0).v_applied, V)
    with pytest.raises(ValueError, match="latency_frames"):
        ArmPlant(robot, latency_frames=2)
    with pytest.raises(ValueError, match="command"):
        FreeFlyingPlant(np.eye(4), command="jump")


def test_free_rig_step_is_exact_and_its_clock_follows():
    T0 = np.eye(4)
    plant = FreeFlyingPlant(T0, command="step", step_period_s=0.4)
    res = plant.step(V, 1 / 30, 0)
    np.testing.assert_array_equal(res.T_world_rig, T0 @ se3_exp(V * 0.4))
    assert res.duration == 0.4 and plant.time == 0.4


def test_free_rig_limits_off_keeps_going():
    v = np.array([0.3, 0, 0, 0, 0, 0])
    plant = FreeFlyingPlant(np.eye(4), cell_box_min=(-0.1, -1, -1), cell_box_max=(0.05, 1, 1), enforce=False)
    for i in range(10):
        assert plant.step(v, 1 / 30, i).violation is None
    c = plant.would_have_stopped
    assert c.violation.detail["bound"] == "cell_box_x_max" and c.violation.iteration == 5
    assert c.by == pytest.approx(0.01) and c.max_by == pytest.approx(0.1 - 0.05) and c.max_iteration == 9


def test_a_step_target_out_of_reach_is_a_workspace_violation(robot):
    robot.set_joint_positions(robot.named_configuration("ready"))
    plant = ArmPlant(robot, mode="kinematic", command="step", step_period_s=1.0)
    plant.reset()
    q0 = robot.joint_positions()
    T = plant.rig_pose()
    away = T[:3, 3] - robot.link_pose("link_2")[:3, 3]
    v = np.concatenate([T[:3, :3].T @ (2.0 * away / np.linalg.norm(away)), np.zeros(3)])   # 2 m outwards
    res = plant.step(v, iteration=3)
    assert res.violation.kind == "workspace" and res.violation.detail["bound"] == "ik_unreachable"
    assert res.violation.detail["value"] > 100.0 and res.duration == 0.0        # mm short; nothing moved
    assert np.array_equal(robot.joint_positions(), q0)
    assert "out of the arm's reach" in res.violation.message()
