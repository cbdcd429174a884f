"""`twin analyze`: the report names the cause of constructed violations of every kind, renders its
plots headless, and copes with converged, interrupted, degenerate and broken run directories.

The violation runs are real run directories: the arm plant (kinematic mode) driven by a stub control
law through twin.servo.run_loop into twin.sinks.summary.SummarySink, in the scenarios of
tests/test_safety.py.
"""

import json
import shutil
import subprocess
import sys
from types import SimpleNamespace

import cv2
import numpy as np
import pybullet as p
import pytest

from twin.records import LensImage
from twin.apps.analyze import AnalyzeError, analyze, cause_sentence
from twin.apps.run import execute
from twin.geometry import pose_from_tu
from twin.plants import ArmPlant
from twin.safety import SafetyConfig, SafetyMonitor
from twin.servo import LoopConfig, RunInfo, StopFlag, run_loop
from twin.sinks.summary import SummarySink
from twin.world.robot import A0509

from tests.test_servo import spec as analytic_spec

W = 48


def images(k: int):
    """Two textured 'acquisitions' that drift with k (the report shows their differences)."""
    y, x = np.mgrid[0:W, 0:W].astype(np.float32)
    a = 128 + 100 * np.sin(0.25 * x + 0.05 * k) * np.cos(0.2 * y)
    b = 128 + 100 * np.cos(0.3 * x - 0.04 * k) * np.sin(0.15 * y + 0.02 * k)
    return [np.clip(a, 0, 255), np.clip(b, 0, 255)]


class StubLaw:
    """A control law that sends a scripted twist and reports a decreasing photometric cost."""

    def __init__(self, twist_fn):
        self.twist_fn, self.k = twist_fn, 0

    def step(self, imgs, ranges=None):
        self.k += 1
        return SimpleNamespace(v_rig=np.asarray(self.twist_fn(), float), cost=1e6 / self.k, cond=3.0 + 0.01 * self.k)


def joint_twist(robot, j, rate):
    J, R = robot.jacobian(), robot.flange_pose()[:3, :3]
    v = J[:, j] * rate
    return np.concatenate([R.T @ v[:3], R.T @ v[3:]])


def drive_to_run_dir(out_dir, robot, plant, twist_fn, experiment, safety_cfg, method="hpvs-c1"):
    """run_loop with the stub law until the plant reports a violation; returns the summary."""
    T0 = plant.rig_pose()
    Td = T0 @ pose_from_tu([0.05, -0.03, 0.04], [3, -2, 4])
    sink = SummarySink(out_dir, {"experiment": experiment, "method": method, "plant": "arm", "scene": "constructed"})
    safety = {k: (list(v) if isinstance(v, tuple) else v) for k, v in safety_cfg.__dict__.items()}
    info = RunInfo(T_world_desired=Td, T_world_start=T0, desired_images=images(-20),
                   config={"world": {"scene": {"name": "constructed"}, "safety": safety}},
                   q_start=robot.joint_positions().tolist())
    k = iter(range(10_000))
    res = run_loop(lambda i, t: [LensImage(im, None) for im in images(next(k))], plant, StubLaw(twist_fn), Td,
                   LoopConfig(max_iterations=150, stall_window=200, min_iterations=1000), sinks=[sink], info=info)
    assert res.outcome == "violation", res.reason
    return sink.summary


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run directories with one constructed violation of each kind (and the stretched-arm singularity)."""
    root = tmp_path_factory.mktemp("violations")
    cid = p.connect(p.DIRECT)
    try:
        robot = A0509.load(cid)
        out = {}

        def arm(name, q, cfg, twist, obstacles=None):
            robot.set_joint_positions(q)
            plant = ArmPlant(robot, SafetyMonitor(robot, cfg, obstacles=obstacles), mode="kinematic")
            out[name] = (root / name, drive_to_run_dir(root / name, robot, plant, twist, name, cfg))

        cfg = SafetyConfig(joint_margin_deg=15.0)     # the folded arm collides near J3 = 150 deg otherwise
        arm("joint_limit", np.radians([0, 0, 135, 90, 60, 0]), cfg, lambda: joint_twist(robot, 2, 1.0))
        # the camera body swung into the upper arm by the wrist: HPVS c1's failure on the real arm
        arm("self_collision", np.radians([0, 0, 120, 0, 40, 0]), SafetyConfig(), lambda: joint_twist(robot, 4, 1.0))
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.4, 0.4, 0.05], physicsClientId=cid)
        table = p.createMultiBody(0, col, basePosition=[0.7, 0.0, 0.20], physicsClientId=cid)
        arm("collision", robot.named_configuration("ready"), SafetyConfig(), lambda: np.array([0, 0, 0.1, 0, 0, 0]),
            obstacles={"table": table})
        p.removeBody(table, physicsClientId=cid)
        robot.set_joint_positions(robot.named_configuration("ready"))
        p0 = robot.flange_pose()[:3, 3]
        cfg = SafetyConfig(cell_box_min=tuple(p0 - 0.3), cell_box_max=tuple(p0 + [0.02, 0.3, 0.3]))
        arm("workspace", robot.named_configuration("ready"), cfg,
            lambda: np.concatenate([robot.flange_pose()[:3, :3].T @ [0.1, 0.0, 0.0], np.zeros(3)]))

        def outward():
            T = robot.flange_pose()
            d = T[:3, 3] - robot.link_pose("link_2")[:3, 3]
            return np.concatenate([T[:3, :3].T @ (0.1 * d / np.linalg.norm(d)), np.zeros(3)])

        arm("singular", np.radians([0, 60, 8, 0, 90, 0]), SafetyConfig(), outward)
        return out
    finally:
        p.disconnect(physicsClientId=cid)


def assert_png(path, min_h=150, min_w=300):
    assert path.is_file(), path
    img = cv2.imread(str(path))
    assert img is not None, path
    assert img.shape[0] >= min_h and img.shape[1] >= min_w, (path, img.shape)


# what the report must say, per scenario: the kind and the joint / link pair / bound
EXPECTED = {
    "joint_limit": ("joint_limit", "joint limit: joint_3 at 145.", "(upper limit 160.0°, margin 15°)"),
    "self_collision": ("self_collision", "self-collision between link_2 and camera_body", "margin 5 mm)"),
    "collision": ("collision", "collision: camera_body with table", "margin 5 mm)"),
    "workspace": ("workspace", "workspace: rig left the cell box at x_max by", "cell box, face x_max"),
    "singular": ("workspace", "workspace: manipulability 0.00", "< 0.0050 (the arm is near a singularity)"),
}


@pytest.fixture(scope="module")
def reports(runs):
    """analyze() of every constructed run directory (default output DIR/analysis/)."""
    return {name: analyze(run_dir) for name, (run_dir, _) in runs.items()}


@pytest.mark.parametrize("name", list(EXPECTED))
def test_report_names_the_cause(runs, reports, name):
    run_dir, summary = runs[name]
    kind, words, more = EXPECTED[name]
    assert summary.violation.kind == kind
    report = reports[name]
    assert report == run_dir / "analysis" / "report.md"
    md = report.read_text()
    cause = md.split("## Cause", 1)[1].split("##", 1)[0]
    assert words in cause and more in cause, cause
    it = summary.violation.iteration
    assert f"at iteration {it} (t = " in cause
    assert f"| {kind} | {it} |" in cause                  # the facts table
    for png in ("trajectory", "joints", "safety", "error", "acquisitions"):
        assert f"]({png}.png)" in md
        assert_png(run_dir / "analysis" / f"{png}.png")
    assert "could not be drawn" not in md
    assert "Nothing: summary.json, trace.npz and the three acquisitions were all read." in md


def test_closest_approach_matches_the_violation(runs, reports):
    """The closest approach to the violated limit is the violation's own value, at its iteration."""
    s = runs["self_collision"][1]
    md = reports["self_collision"].read_text()
    d = s.violation.detail
    row = next(ln for ln in md.splitlines() if ln.startswith("| self-collision |"))
    assert f"{1e3 * d['distance_m']:.1f} mm (link_2 – camera_body)" in row and f"| {s.violation.iteration} |" in row
    md = reports["joint_limit"].read_text()
    row = next(ln for ln in md.splitlines() if ln.startswith("| joint limit |"))
    assert "joint_3" in row and "from its upper limit 160.0°" in row
    md = reports["workspace"].read_text()
    row = next(ln for ln in md.splitlines() if ln.startswith("| cell box |"))
    assert "(face x_max)" in row and f"| {runs['workspace'][1].violation.iteration} |" in row


def test_cause_sentence_formats():
    v = {"kind": "self_collision", "iteration": 143, "time": 4.7667,
         "detail": {"link_a": "link_3", "link_b": "camera_body", "distance_m": -0.0021, "margin_m": 0.005}}
    assert cause_sentence(v) == ("self-collision between link_3 and camera_body (distance \u22122.1 mm, margin 5 mm) "
                                 "at iteration 143 (t = 4.77 s)")
    v = {"kind": "joint_limit", "iteration": 3, "time": 0.1,
         "detail": {"joint": "joint_3", "value_deg": 158.3, "bound": "upper", "limit_deg": 160.0, "margin_deg": 2.0}}
    assert cause_sentence(v).startswith("joint limit: joint_3 at 158.3° (upper limit 160.0°, margin 2°)")
    v = {"kind": "workspace", "iteration": 1, "time": 0.0,
         "detail": {"bound": "cell_box_x_max", "value": 1.012, "limit": 1.0, "by": 0.012}}
    assert cause_sentence(v).startswith("workspace: rig left the cell box at x_max by 12.0 mm")
    v = {"kind": "workspace", "iteration": 1, "time": 0.0,
         "detail": {"bound": "table_height", "point": "lens_c1", "value": 0.0496, "limit": 0.05, "by": 0.0004}}
    assert cause_sentence(v).startswith("workspace: lens_c1 49.6 mm above the table top (minimum 50 mm)")
    # unknown kinds and missing keys fall back to the raw detail, never raise
    assert cause_sentence({"kind": "collision", "detail": {"link": "x"}}).startswith('collision: {"link": "x"}')
    assert cause_sentence({"kind": "weird"}).startswith("weird: {}")


def test_converged_run_has_no_violation_section(tmp_path):
    s = execute(analytic_spec(camera={"width": W}), "dhpvs", tmp_path / "run", record=False, progress=False)
    assert s.outcome == "converged"
    md = analyze(tmp_path / "run").read_text()
    cause = md.split("## Cause", 1)[1].split("##", 1)[0]
    assert "No limit was hit. The run ended converged" in cause and "|" not in cause
    assert "No joint positions in the trace (free-flying plant)" in md
    for png in ("trajectory", "error", "acquisitions"):
        assert_png(tmp_path / "run" / "analysis" / f"{png}.png")
    assert not (tmp_path / "run" / "analysis" / "joints.png").exists()


def test_replay_directory_cross_method_table(tmp_path, runs):
    root = tmp_path / "replay"
    budgets = {"dhpvs": 150, "hpvs-c1": 12, "hpvs-c2": 12}
    for m, n in budgets.items():
        execute(analytic_spec(camera={"width": W}, loop={"max_iterations": n, "stall_window": 10, "stall_rel": 0.01}),
                m, root / f"analytic-d1-{m}", record=False, progress=False)
    shutil.copytree(runs["self_collision"][0], root / "constructed-hpvs-c1", ignore=shutil.ignore_patterns("analysis*"))
    (root / "killed-dhpvs" / "images").mkdir(parents=True)                 # a run that never wrote its summary
    report = analyze(root, tmp_path / "out")
    assert report == tmp_path / "out" / "report.md"
    md = report.read_text()
    assert "## analytic-d1" in md and "## self_collision" in md
    rows = [ln for ln in md.splitlines() if ln.startswith("| [")]
    assert len(rows) == 4
    by_method = {ln.split("]")[0][3:]: ln for ln in rows if "analytic-d1-" in ln}
    assert set(by_method) == set(budgets)
    assert "| converged |" in by_method["dhpvs"] and "| max_iterations |" in by_method["hpvs-c1"]
    constructed = next(ln for ln in rows if "constructed-hpvs-c1" in ln)
    assert "violation (self_collision)" in constructed and "link_2 – camera_body" in constructed
    assert "**hpvs-c1**: self-collision between link_2 and camera_body" in md
    assert "`killed-dhpvs`: no summary.json" in md
    assert_png(tmp_path / "out" / "analytic-d1-trajectories.png")
    for m in budgets:
        sub = (tmp_path / "out" / f"analytic-d1-{m}" / "report.md").read_text()
        if m != "dhpvs":           # the DHPVS trajectory from the same start is drawn beside
            assert "dhpvs from the same start:" in sub
        assert_png(tmp_path / "out" / f"analytic-d1-{m}" / "trajectory.png")
    # one run of the replay directory on its own: its DHPVS sibling is still the comparison
    md = analyze(root / "analytic-d1-hpvs-c2", tmp_path / "single").read_text()
    assert "dhpvs from the same start:" in md and "](trajectory.png)" in md


def test_interrupted_degenerate_and_broken_runs(tmp_path):
    # interrupted before the first iteration: no trace.npz, no initial / final images
    stop = StopFlag()
    stop.set("SIGINT")
    execute(analytic_spec(camera={"width": W}), "dhpvs", tmp_path / "int", record=False, stop=stop, progress=False)
    md = analyze(tmp_path / "int").read_text()
    assert "interrupted" in md and "trace.npz missing (the run recorded no iteration)" in md
    assert "images/final.png missing" in md
    # degenerate: flat images, NaN cost, no twist sent
    from twin.calib import load_rig
    from twin.control import ControlConfig, PhotometricServo
    from twin.photometric import DHFeature, FeatureConfig
    from twin.plants import FreeFlyingPlant

    rig = load_rig(width=W)
    flat = [np.full((W, W), 90, np.float32)] * 2
    servo = PhotometricServo(DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(), "dhpvs"), flat, ControlConfig())
    sink = SummarySink(tmp_path / "deg", {"experiment": "flat", "method": "dhpvs", "plant": "free", "scene": "flat"})
    run_loop(lambda i, t: [LensImage(f, None) for f in flat], FreeFlyingPlant(np.eye(4)), servo, np.eye(4), LoopConfig(),
             sinks=[sink], info=RunInfo(np.eye(4), np.eye(4), flat, {}))
    md = analyze(tmp_path / "deg").read_text()
    assert "degenerate" in md and "No finite photometric error" in md and "No limit was hit" in md
    # a corrupt trace and a missing image
    shutil.copytree(tmp_path / "deg", tmp_path / "broken", ignore=shutil.ignore_patterns("analysis*"))
    (tmp_path / "broken" / "trace.npz").write_bytes(b"not a zip")
    (tmp_path / "broken" / "images" / "initial.png").unlink()
    md = analyze(tmp_path / "broken").read_text()
    assert "trace.npz unreadable" in md and "images/initial.png missing" in md
    # odd contents: a malformed violation record, a null limit, a 3-joint trace with NaN costs
    odd = tmp_path / "odd"
    odd.mkdir()
    (odd / "summary.json").write_text(json.dumps({
        "experiment": "odd", "method": "hpvs-c2", "plant": "arm", "outcome": "violation",
        "violation": {"kind": "joint_limit", "iteration": 2, "detail": "oops"},
        "configuration": {"world": {"scene": "lab", "safety": {"self_collision_margin_m": None}}}}))
    np.savez(odd / "trace.npz", iteration=np.arange(4), cost=np.full(4, np.nan), q=np.zeros((4, 3)),
             T_world_rig=np.tile(np.eye(4), (4, 1, 1)), **{"margin/self_distance_m": np.full(4, np.inf)})
    md = analyze(odd).read_text()
    assert 'joint_limit: "oops" at iteration 2' in md and "No finite photometric error" in md


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(AnalyzeError) as e:
        analyze(tmp_path)
    assert isinstance(e.value, ValueError) and e.value.path == tmp_path and "no summary.json" in str(e.value)
    (tmp_path / "images").mkdir()
    with pytest.raises(AnalyzeError, match="did not finish writing"):
        analyze(tmp_path)
    with pytest.raises(AnalyzeError, match="no such directory"):
        analyze(tmp_path / "nope")
    r = subprocess.run([sys.executable, "-m", "twin.cli", "analyze", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(tmp_path) in lines[0] and "no summary.json" in lines[0]


def test_cli_prints_the_report_path(tmp_path):
    stop = StopFlag()
    stop.set("SIGINT")
    execute(analytic_spec(camera={"width": W}), "dhpvs", tmp_path / "run", record=False, stop=stop, progress=False)
    r = subprocess.run([sys.executable, "-m", "twin.cli", "analyze", str(tmp_path / "run"), "--out", str(tmp_path / "rep")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "rep" / "report.md")
    assert "interrupted" in (tmp_path / "rep" / "report.md").read_text()
