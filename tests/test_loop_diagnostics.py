"""The loop's diagnostics end to end: the alignment of each twist with the goal's twist, the step
command's clock, command latency, and the limits-off and free-rig counterfactuals of a run that a
limit stops (with `twin analyze --counterfactual`)."""

import json
import math

import numpy as np
import pytest

from twin.apps.run import execute
from twin.geometry import invert, make_pose, pose_from_tu, se3_exp, se3_log
from twin.metrics import twist_alignment
from twin.records import RunSummary
from twin.runfile import free_rig_spec, limits_off_spec, load_run, runs_dir

from tests.test_servo import spec as analytic_spec


def test_twist_alignment_signs_and_zero_parts():
    Td = pose_from_tu([0.3, 0.2, 1.3], [0, 0, 0])
    T = Td @ pose_from_tu([0.05, -0.02, 0.01], [3.0, -2.0, 1.0])
    xi = se3_log(invert(T) @ Td)
    np.testing.assert_allclose(T @ se3_exp(xi), Td, atol=1e-12)      # xi reaches the goal in unit time
    assert twist_alignment(2.5 * xi, T, Td) == pytest.approx((1.0, 1.0))
    assert twist_alignment(-xi, T, Td) == pytest.approx((-1.0, -1.0))
    ct, cr = twist_alignment(np.r_[xi[:3], 0, 0, 0], T, Td)
    assert ct == pytest.approx(1.0) and math.isnan(cr)
    assert all(math.isnan(c) for c in twist_alignment(np.zeros(6), Td, Td))


def test_alignment_of_a_small_displacement_in_the_analytic_world(tmp_path):
    """The law's twist points at the goal for a small displacement (the Gauss-Newton step of a
    near-linear problem): cosines >= 0.99 at the start with the true depth in L (dhpvs-depth), in
    the summary, the trace and the recording. The paper's DHPVS (constant range rho = 1 m in L)
    keeps the rotation's cosine >= 0.99; its translation is biased by the range it assumes."""
    from tests.helpers import rrd_chunks

    small = {"t_m": [0.01, -0.008, 0.005], "thetau_deg": [0.8, -0.5, 0.6]}
    s = execute(analytic_spec(displacement=small, methods=["dhpvs-depth"], loop={"max_iterations": 4}),
                "dhpvs-depth", tmp_path / "run", record=True, progress=False)
    a = s.alignment
    assert a["start"]["t"] >= 0.99 and a["start"]["r"] >= 0.99, a
    assert set(a) == {"start", "mean", "end"} and a["end"]["t"] is not None
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert tr["alignment_t"].shape == (s.iterations,) and tr["alignment_t"][0] == a["start"]["t"]
    assert tr["alignment_r"][-1] == a["end"]["r"] and np.mean(tr["alignment_t"]) == pytest.approx(a["mean"]["t"])
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert RunSummary.from_dict(on_disk).alignment == a
    entities = {c["entity"] for c in rrd_chunks(tmp_path / "run" / "recording.rrd") if c["store"] == "Recording"}
    assert {"/alignment/t", "/alignment/r"} <= entities
    d = execute(analytic_spec(displacement=small, loop={"max_iterations": 2}), "dhpvs", tmp_path / "dh",
                record=False, progress=False)
    assert d.alignment["start"]["r"] >= 0.99 and d.alignment["start"]["t"] > 0.0


def test_velocity_command_keeps_the_frame_clock_and_applies_the_commanded_twist(tmp_path):
    s = execute(analytic_spec(loop={"max_iterations": 6}), "dhpvs", tmp_path / "v", record=False, progress=False)
    tr = np.load(tmp_path / "v" / "trace.npz")
    assert np.array_equal(tr["time_s"], np.arange(6) * (1.0 / 30.0))      # bit for bit it * frame period
    assert np.array_equal(tr["v_applied"], tr["v_rig"]) and "move_s" not in tr and s.move_s is None
    late = execute(analytic_spec(plant={**analytic_spec().to_doc()["plant"], "latency_frames": 1},
                                 loop={"max_iterations": 6}), "dhpvs", tmp_path / "l", record=False, progress=False)
    tl = np.load(tmp_path / "l" / "trace.npz")
    assert np.array_equal(tl["v_applied"][0], np.zeros(6))
    assert np.array_equal(tl["v_applied"][1:], tl["v_rig"][:-1])           # image k's twist applied at k+1
    assert np.array_equal(tl["T_world_rig"][1], tl["T_world_rig"][0])      # nothing moved in the first frame
    assert late.configuration["plant"]["latency_frames"] == 1


def test_step_command_in_the_analytic_world(tmp_path):
    """The free rig's step moves: exp(v dt) exactly, the clock advances by dt per image."""
    plant = {**analytic_spec().to_doc()["plant"], "command": "step", "step_period_s": 0.5}
    s = execute(analytic_spec(plant=plant, control={"gain": 1.0}, loop={"max_iterations": 30, "stall_window": 5}),
                "dhpvs", tmp_path / "s", record=False, progress=False)
    tr = np.load(tmp_path / "s" / "trace.npz")
    n = s.iterations
    np.testing.assert_allclose(tr["time_s"], 0.5 * np.arange(n), rtol=0, atol=1e-12)
    assert np.all(tr["move_s"] == 0.5) and s.move_s == {"mean": 0.5, "max": 0.5, "total": 0.5 * n}
    for k in range(n - 1):
        np.testing.assert_allclose(tr["T_world_rig"][k + 1], tr["T_world_rig"][k] @ se3_exp(tr["v_rig"][k] * 0.5),
                                   atol=1e-12)
    # a step fraction of lambda dt = 0.5 per image: within the CS criterion in 30 images
    assert s.converged and s.final_error.t_norm_mm < 0.01 * s.initial_error.t_norm_mm, s.final_error


def test_step_command_on_the_arm_takes_its_time_from_the_moves(tmp_path):
    spec = load_run(runs_dir() / "real" / "exp1.yaml").with_fields({
        "camera.width": 32, "loop.max_iterations": 5, "sensor.preset": "ideal", "plant.command": "step",
        "control.gain": 0.8})
    s = execute(spec, "dhpvs", tmp_path / "arm", record=False, progress=False)
    tr = np.load(tmp_path / "arm" / "trace.npz")
    assert s.iterations == 5 and np.all(tr["move_s"] > 0)
    np.testing.assert_allclose(np.diff(tr["time_s"]), tr["move_s"][:-1], rtol=1e-9)   # the clock is the moves'
    assert s.move_s["total"] == pytest.approx(tr["move_s"].sum()) and s.move_s["max"] == tr["move_s"].max()
    # each image's pose is the previous one moved by exp(v dt), dt = 0.3 s, within the IK tolerance
    for k in range(4):
        T = tr["T_world_rig"][k] @ se3_exp(tr["v_rig"][k] * 0.3)
        assert np.linalg.norm(T[:3, 3] - tr["T_world_rig"][k + 1][:3, 3]) < 1e-5


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """Real experiment 1 on the arm (32 px, 25 iterations) with a cell box floor 2 cm below the
    start and the desired pose: DHPVS's path dips below it at once, the run stops on the box, then
    `twin analyze --counterfactual` runs its counterfactuals."""
    from twin.apps.analyze import analyze

    root = tmp_path_factory.mktemp("stopped")
    spec = load_run(runs_dir() / "real" / "exp1.yaml").with_fields({
        "camera.width": 32, "loop.max_iterations": 25, "sensor.preset": "ideal",
        "safety.cell_box_min": [-2.9, -2.4, 1.14], "safety.cell_box_max": [2.9, 2.4, 2.9]})
    s = execute(spec, "dhpvs", root / "run", record=False, progress=False)
    report = analyze(root / "run", counterfactual=True)
    return spec, s, root / "run", report


def test_limits_off_counterfactual_of_a_run_a_limit_stops(stopped):
    spec, s, run_dir, _ = stopped
    assert s.outcome == "violation" and s.violation.detail["bound"] == "cell_box_z_min"
    k = s.violation.iteration
    off_dir = run_dir / "counterfactual" / "limits-off"
    off = RunSummary.from_dict(json.loads((off_dir / "summary.json").read_text()))
    assert off.configuration["run"]["safety"]["enforce"] is False
    assert off.outcome != "violation" and off.violation is None and off.iterations > k + 1
    c = off.would_have_stopped
    assert c["violation"]["kind"] == "workspace" and c["violation"]["detail"] == s.violation.detail
    assert c["violation"]["iteration"] == k and c["unit"] == "m"
    assert c["by"] == pytest.approx(s.violation.detail["by"]) and c["max_by"] >= c["by"]
    a, b = np.load(run_dir / "trace.npz"), np.load(off_dir / "trace.npz")
    assert np.array_equal(a["T_world_rig"][:k + 1], b["T_world_rig"][:k + 1])    # the same run up to the stop
    assert np.array_equal(a["v_rig"][:k + 1], b["v_rig"][:k + 1])


def test_free_rig_counterfactual_and_the_report(stopped):
    spec, s, run_dir, report = stopped
    free = RunSummary.from_dict(json.loads((run_dir / "counterfactual" / "free-rig" / "summary.json").read_text()))
    assert free.plant == "free" and free.q_start is None
    np.testing.assert_allclose(free.T_world_start, s.T_world_start, atol=1e-9)
    np.testing.assert_allclose(free.T_world_desired, s.T_world_desired, atol=1e-9)
    text = report.read_text()
    assert "## Without the limits" in text and "limits-off" in text and "free-rig" in text
    assert "(the limit that stopped the run)" in text
    assert "workspace: rig left the cell box at z_min by" in text
    assert "## Twist against the goal" in text and "at the start" in text


def test_summaries_without_the_new_fields_still_read(stopped):
    _, s, run_dir, _ = stopped
    doc = json.loads((run_dir / "summary.json").read_text())
    for k in ("alignment", "move_s", "would_have_stopped"):
        doc.pop(k)
    old = RunSummary.from_dict(doc)
    assert old.format == "twin-run/1" and old.alignment is None and old.would_have_stopped is None
    with pytest.raises(Exception, match="would_have_stopped"):
        RunSummary.from_dict({**doc, "would_have_stopped": {"by": 1.0}})


def test_free_rig_spec_keeps_the_poses_and_the_loop():
    spec = load_run(runs_dir() / "real" / "exp1.yaml").with_fields({"plant.command": "step", "control.gain": 0.8})
    Td = make_pose(t=[0.1, -0.3, 1.1]) @ pose_from_tu([0, 0, 0], [10, -20, 30])
    Ts = Td @ pose_from_tu([0.05, 0.02, -0.01], [5, 4, -3])
    f = free_rig_spec(spec, Td, Ts)
    assert f.plant.kind == "free" and f.plant.command == "step" and f.control.gain == 0.8 and not f.uncertain
    np.testing.assert_allclose(pose_from_tu(f.plant.desired_pose.t_m, f.plant.desired_pose.thetau_deg), Td, atol=1e-12)
    np.testing.assert_allclose(pose_from_tu(f.displacement.t_m, f.displacement.thetau_deg), invert(Td) @ Ts,
                               atol=1e-12)
    assert limits_off_spec(spec).safety.enforce is False and spec.safety.enforce is True


def test_the_loop_settings_are_valid_prior_paths():
    import yaml

    from twin.runfile import parse_run

    doc = yaml.safe_load((runs_dir() / "real" / "exp1.yaml").read_text())
    doc["uncertain"] = {"plant.command": {"choice": ["velocity", "step"]},
                        "plant.step_period_s": {"uniform": [0.2, 0.5]}, "control.gain": {"uniform": [0.6, 1.5]},
                        "plant.latency_frames": {"choice": [0, 1]}, "safety.enforce": {"choice": [True, False]}}
    doc.pop("cell", None)                                   # the shared unknowns are not what this checks
    spec = parse_run(doc, "priors.yaml")
    assert {u.path for u in spec.uncertain.items} >= {"plant.command", "plant.step_period_s", "control.gain"}
    s = spec.with_fields({"plant.command": "step", "plant.step_period_s": 0.25, "control.gain": 1.2})
    assert (s.plant.command, s.plant.step_period_s, s.control.gain) == ("step", 0.25, 1.2)
