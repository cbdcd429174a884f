"""q* planning: the tube around the straight path (twin.apps.plan_desired)."""

import numpy as np

from twin.apps.plan_desired import path_check, tube_fraction
from twin.geometry import pose_from_tu
from twin.safety import SafetyConfig, SafetyMonitor


def test_tube_fraction_sees_the_reach_limit(robot):
    """A small displacement from 'ready' keeps a thin tube inside every limit; a tube wider than
    the arm's reach cannot be (some shifted poses are unreachable or violate a limit)."""
    monitor = SafetyMonitor(robot, SafetyConfig(cell_box_min=(-3, -3, 0.0), cell_box_max=(3, 3, 3)), floor_z=-1.0)
    q = robot.named_configuration("ready")
    robot.set_joint_positions(q)
    T_star = robot.flange_pose()
    D = pose_from_tu([0.03, -0.02, 0.02], [3.0, -2.0, 2.0])
    ok, wmin, _dmin, qs = path_check(robot, monitor, q, T_star, D, n=4)
    assert ok and len(qs) == 5 and wmin > 0.005
    assert tube_fraction(robot, monitor, T_star, D, qs, tube_m=0.03, tube_deg=3.0, n=4) == 1.0
    wide = tube_fraction(robot, monitor, T_star, D, qs, tube_m=1.2, tube_deg=0.0, n=4)
    assert 0.0 <= wide < 1.0
    # the rotational part counts on its own
    assert tube_fraction(robot, monitor, T_star, D, qs, tube_m=0.0, tube_deg=3.0, n=4) == 1.0
    assert np.isfinite(wmin)


def test_plan_desired_command_refuses_bad_input(tmp_path):
    """Bad input: exit code 2 and one line naming the file and the field, no traceback."""
    from click.testing import CliRunner

    from twin.cli import cli

    runner = CliRunner()
    res = runner.invoke(cli, ["plan-desired", str(tmp_path / "missing.yaml")])
    assert res.exit_code == 2 and "missing.yaml: cannot read run file" in res.output
    free = tmp_path / "free.yaml"
    free.write_text("experiment: x\nscene: {name: analytic}\nplant: {kind: free, desired_pose: {t_m: [0, 0, 1.4], thetau_deg: [180, 0, 0]}}\n"
                    "displacement: {t_m: [0.1, 0, 0], thetau_deg: [0, 0, 5]}\n")
    res = runner.invoke(cli, ["plan-desired", str(free)])
    assert res.exit_code == 2 and "free.yaml: field 'plant.kind'" in res.output and "Traceback" not in res.output


def test_plan_desired_uses_the_run_files_limits(tmp_path):
    """The planner checks the run's own safety section (and scene seed): limits no arm configuration can
    meet leave no feasible q*, where the default limits give one."""
    from click.testing import CliRunner

    from twin.cli import cli

    base = ("experiment: p\nscene: {name: lab, seed: 3}\nplant: {kind: arm}\n"
            "displacement: {t_m: [0.02, 0, 0], thetau_deg: [0, 0, 2]}\n")
    ok, strict = tmp_path / "ok.yaml", tmp_path / "strict.yaml"
    ok.write_text(base)
    strict.write_text(base + "safety: {manipulability_min: 0.9}\n")
    runner = CliRunner()
    res = runner.invoke(cli, ["plan-desired", str(ok), "--samples", "6", "--tube", "0", "--tube-deg", "0"])
    assert res.exit_code == 0 and "desired_joints_deg:" in res.output, res.output
    res = runner.invoke(cli, ["plan-desired", str(strict), "--samples", "6", "--tube", "0", "--tube-deg", "0"])
    assert res.exit_code == 2 and "no feasible desired configuration" in res.output
