"""The servo loop end to end in the analytic world: outcomes, summary, recording, determinism,
interruption."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from twin.records import LensImage
from twin.apps.run import execute
from twin.control import ControlConfig, PhotometricServo
from twin.calib import load_rig
from twin.photometric import DHFeature, FeatureConfig
from twin.plants import FreeFlyingPlant
from twin.rundir import read_summary
from twin.runfile import parse_run
from twin.servo import LoopConfig, StopFlag, run_loop

RUN = {
    "experiment": "analytic-d1",
    "scene": {"name": "analytic", "seed": 1},
    "plant": {"kind": "free", "desired_pose": {"t_m": [0.3, 0.2, 1.3], "thetau_deg": [0, 0, 0]}},
    "displacement": {"t_m": [0.2, -0.15, 0.1], "thetau_deg": [5, -4, 6]},
    "methods": ["dhpvs"],
    "camera": {"width": 80},
    "feature": {"blur_sigma_px": 0.0},
    "control": {"gain": 15.0},
    "loop": {"max_iterations": 150, "stall_window": 10, "stall_rel": 0.01},
}


def spec(**over):
    d = json.loads(json.dumps(RUN))
    for k, v in over.items():
        d[k] = v
    return parse_run(d, "test-run")


def test_converges_and_writes_summary(tmp_path):
    s = execute(spec(), "dhpvs", tmp_path / "run", record=True, progress=False)
    assert s.outcome == "converged" and s.converged
    assert s.final_error.t_norm_mm < 1.0 and s.final_error.r_norm_deg < 0.1
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    for key in ("experiment", "method", "plant", "scene", "outcome", "converged", "iterations", "final_error", "initial_error",
                "trajectory_length_m", "trajectory_area_m2", "condition_number_mean", "violation", "wall_time_s",
                "iterations_per_s", "configuration", "versions"):
        assert key in on_disk, key
    assert on_disk["initial_error"]["t_norm_mm"] == pytest.approx(1000 * np.linalg.norm([0.2, -0.15, 0.1]), rel=1e-6)
    assert set(on_disk["versions"]) >= {"numpy", "pybullet", "rerun-sdk"}
    tm = on_disk["timings_ms"]  # the per-stage split (render, sensor, feature/L, solve, plant, recording)
    assert all(tm[k] > 0 for k in ("acquire/render", "acquire/sensor", "control/feature_L", "control/solve", "plant"))
    assert tm["control/feature_L"] + tm["control/solve"] <= tm["control"] * 1.05 + 0.05
    tr = np.load(tmp_path / "run" / "trace.npz")
    assert tr["T_world_rig"].shape == (s.iterations, 4, 4)
    assert (tmp_path / "run" / "images" / "final.png").exists()
    subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "rrd", "verify", str(tmp_path / "run" / "recording.rrd")],
                   check=True, capture_output=True)


def test_deterministic(tmp_path):
    a = execute(spec(), "hpvs-c1", tmp_path / "a", record=False, progress=False)
    b = execute(spec(), "hpvs-c1", tmp_path / "b", record=False, progress=False)
    ta, tb = np.load(tmp_path / "a" / "trace.npz"), np.load(tmp_path / "b" / "trace.npz")
    assert a.iterations == b.iterations
    assert np.array_equal(ta["T_world_rig"], tb["T_world_rig"]) and np.array_equal(ta["v_rig"], tb["v_rig"])


def test_max_iterations_and_local_minimum_outcomes(tmp_path):
    s = execute(spec(loop={"max_iterations": 5}), "dhpvs", tmp_path / "m", record=False, progress=False)
    assert s.outcome == "max_iterations" and s.iterations == 5 and not s.converged
    # the rig moving slowly but steadily is not a stall: it runs out of iterations instead
    s = execute(spec(control={"gain": 0.3}, loop={"max_iterations": 40, "stall_window": 10, "stall_rel": 0.5}),
                "dhpvs", tmp_path / "l", record=False, progress=False)
    assert s.outcome == "max_iterations"


def test_local_minimum_when_the_goal_image_cannot_be_matched():
    """Desired images from another room: the law settles somewhere, far from the goal pose."""
    from twin.analytic import AnalyticBoxWorld, lens_poses
    from twin.geometry import make_pose, pose_from_tu

    rig = load_rig(width=64)
    world, other = AnalyticBoxWorld(seed=1), AnalyticBoxWorld(seed=2)
    Td = make_pose(t=[0.3, 0.2, 1.3])
    plant = FreeFlyingPlant(Td @ pose_from_tu([0.1, 0, 0], [0, 0, 0]))
    desired = [a.image for a in other.render(rig.cameras, lens_poses(Td, rig.T_flange_camera))]
    res = run_loop(lambda i, t: world.render(rig.cameras, lens_poses(plant.rig_pose(), rig.T_flange_camera)), plant,
                   _servo(rig, desired), Td, LoopConfig(frame_period_s=1 / 30, max_iterations=400,
                                                        stall_window=20, stall_motion_m=0.001, stall_motion_deg=0.1))
    assert res.outcome == "local_minimum", res.reason
    assert not res.converged and "stalled" in res.reason


def _servo(rig, images, gain=15.0):
    return PhotometricServo(DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(), "dhpvs"), images,
                            ControlConfig(gain=gain))


def test_degenerate_never_moves_the_plant():
    rig = load_rig(width=48)
    flat = [np.full((48, 48), 90, np.float32)] * 2
    T0 = np.eye(4)
    plant = FreeFlyingPlant(T0)
    res = run_loop(lambda i, t: [LensImage(f, None) for f in flat], plant, _servo(rig, flat), np.eye(4), LoopConfig())
    assert res.outcome == "degenerate" and "texture" in res.reason
    assert np.array_equal(plant.rig_pose(), T0)


def test_violation_outcome(tmp_path):
    from twin.analytic import AnalyticBoxWorld, lens_poses
    from twin.geometry import make_pose, pose_from_tu

    rig = load_rig(width=64)
    world = AnalyticBoxWorld(seed=1)
    Td = make_pose(t=[0.3, 0.2, 1.3])
    T0 = Td @ pose_from_tu([0.2, 0, 0], [0, 0, 0])
    plant = FreeFlyingPlant(T0, cell_box_min=(0.45, -1, 0), cell_box_max=(1, 1, 2))  # the goal lies outside
    desired = [a.image for a in world.render(rig.cameras, lens_poses(Td, rig.T_flange_camera))]
    res = run_loop(lambda i, t: world.render(rig.cameras, lens_poses(plant.rig_pose(), rig.T_flange_camera)), plant,
                   _servo(rig, desired), Td, LoopConfig(frame_period_s=1 / 30))
    assert res.outcome == "violation" and res.violation.kind == "workspace"
    assert res.violation.detail["bound"] == "cell_box_x_min"


def test_stop_flag_interrupts_with_valid_outputs(tmp_path):
    stop = StopFlag()
    stop.set("SIGINT")
    s = execute(spec(), "dhpvs", tmp_path / "i", record=True, stop=stop, progress=False)
    assert s.outcome == "interrupted" and "SIGINT" in s.reason
    assert json.loads((tmp_path / "i" / "summary.json").read_text())["outcome"] == "interrupted"


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_sigint_mid_run_leaves_summary_and_verifiable_recording(tmp_path, sig, code):
    """A real SIGINT / SIGTERM to a running `twin servo` (analytic scene, long budget): the run
    writes its outputs, then the command exits 128 + the signal's number."""
    out = tmp_path / "sig"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "twin.cli", "servo", "--plant", "free", "--scene", "analytic",
           "--desired-pose", "0.3", "0.2", "1.3", "0", "0", "0", "--displacement", "0.2", "-0.15", "0.1", "5", "-4", "6",
           "--width", "64", "--gain", "0.05", "--max-iter", "100000", "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    while not (out / "images" / "initial.png").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr.decode()
    s = read_summary(out)
    assert s.outcome == "interrupted" and sig.name in s.reason and s.iterations > 0
    subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "rrd", "verify", str(out / "recording.rrd")],
                   check=True, capture_output=True)


def test_cli_bad_input_exits_nonzero_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiment: x\ndisplacement: {t_m: [1, 2], thetau_deg: [0, 0, 0]}\n")
    r = subprocess.run([sys.executable, "-m", "twin.cli", "replay", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and "displacement.t_m" in lines[0] and str(bad) in lines[0]


def test_skipping_the_unused_lens_does_not_change_hpvs(tmp_path):
    a = execute(spec(), "hpvs-c2", tmp_path / "rec", record=True, progress=False)
    b = execute(spec(), "hpvs-c2", tmp_path / "norec", record=False, progress=False)
    ta, tb = np.load(tmp_path / "rec" / "trace.npz"), np.load(tmp_path / "norec" / "trace.npz")
    assert a.iterations == b.iterations and np.array_equal(ta["T_world_rig"], tb["T_world_rig"])


def test_one_lens_image_class_for_every_producer():
    """The analytic world and the renderer hand the loop the same record type."""
    import twin.analytic
    import twin.world.renderer
    from twin.records import LensImage

    assert twin.analytic.LensImage is LensImage and twin.world.renderer.LensImage is LensImage
    rig = load_rig(width=32)
    from twin.analytic import AnalyticBoxWorld, lens_poses
    from twin.geometry import make_pose

    acq = AnalyticBoxWorld().render(rig.cameras, lens_poses(make_pose(t=[0, 0, 1.3]), rig.T_flange_camera))
    assert all(type(a) is LensImage for a in acq)


def test_servo_free_rig_without_desired_pose_uses_the_scene_default(tmp_path):
    """`twin servo --plant free` needs no --desired-pose: the analytic room's default is its centre."""
    r = subprocess.run([sys.executable, "-m", "twin.cli", "servo", "--plant", "free", "--scene", "analytic",
                        "--displacement", "0.05", "0", "0", "0", "0", "2", "--width", "48", "--max-iter", "3",
                        "--no-record", "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    s = read_summary(tmp_path / "o")
    assert s.iterations == 3 and np.allclose(s.T_world_desired[:3, 3], [0.0, 0.0, 1.5])
