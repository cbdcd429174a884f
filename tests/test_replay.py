"""Real-experiment replays in the PyBullet cell, headless (small width)."""

import os
import subprocess
import sys

import numpy as np

from twin.apps.run import execute
from twin.rundir import read_summary
from twin.runfile import load_run, runs_dir


def rerun_verify(path):
    subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "rrd", "verify", str(path)],
                   check=True, capture_output=True)


def test_replay_1_dhpvs_converges_headless(tmp_path):
    out = tmp_path / "replay"
    r = subprocess.run([sys.executable, "-m", "twin.cli", "replay", "1", "--method", "dhpvs", "--width", "64",
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    s = read_summary(out / "exp1-dhpvs")
    assert s.outcome == "converged" and s.converged
    assert s.final_error.t_norm_mm < 10 and s.final_error.r_norm_deg < 1
    assert s.plant == "arm" and s.configuration["world"]["render"]["pybullet_renderer"] == "ER_TINY_RENDERER"
    assert "| exp1 | dhpvs | converged |" in (out / "replay.md").read_text()
    rerun_verify(out / "exp1-dhpvs" / "recording.rrd")


def test_arm_run_is_deterministic(tmp_path):
    spec = load_run(runs_dir() / "real" / "exp2.yaml")
    spec = spec.with_fields({"camera.width": 96, "loop.max_iterations": 12})
    a = execute(spec, "dhpvs", tmp_path / "a", record=False, progress=False)
    b = execute(spec, "dhpvs", tmp_path / "b", record=False, progress=False)
    ta, tb = np.load(tmp_path / "a" / "trace.npz"), np.load(tmp_path / "b" / "trace.npz")
    assert a.iterations == b.iterations == 12
    for k in ("T_world_rig", "q", "v_rig", "cost"):
        assert np.array_equal(ta[k], tb[k]), k


def test_renderer_gl_unavailable_is_a_one_line_error(tmp_path, monkeypatch):
    """Without moderngl or EGL, --renderer gl exits 2 naming the run file and the field."""
    from click.testing import CliRunner

    from twin.cli import cli
    from twin.world.gl_renderer import GLTiles, GLUnavailable

    def no_gl():
        raise GLUnavailable("renderer 'gl' needs moderngl: pip install 'twin[gl]'")

    monkeypatch.setattr(GLTiles, "_context", staticmethod(no_gl))
    runner = CliRunner()
    res = runner.invoke(cli, ["replay", "1", "--method", "dhpvs", "--renderer", "gl", "--width", "48", "--max-iter", "1",
                              "--no-record", "--out", str(tmp_path)])
    assert res.exit_code == 2, res.output
    assert "exp1.yaml: field 'render.renderer': renderer 'gl' needs moderngl" in res.output
    assert "Traceback" not in res.output
    res = runner.invoke(cli, ["snapshot", "--renderer", "gl", "--width", "48", "--out", str(tmp_path / "s.png")])
    assert res.exit_code == 2 and "needs moderngl" in res.output


def test_flags_map_to_run_file_fields():
    from twin.apps.replay import flag_changes

    assert flag_changes() == {}
    assert flag_changes(width=64, preset="ideal", self_mask=False) == {
        "camera.width": 64, "sensor": {"preset": "ideal"}, "feature.self_mask": False}
    spec = load_run(runs_dir() / "real" / "exp1.yaml").with_fields(flag_changes(self_mask=False))
    assert spec.feature.self_mask is False


def test_one_outcome_grouping_for_replay_and_ensemble():
    """The replay table's agreement and the ensemble report's classes group every finished run
    alike: a violation is a violation, else the CS criterion decides 'converged' (also for a run
    that ended on max_iterations or degenerate with the final pose inside CS)."""
    from types import SimpleNamespace

    from twin.apps import ensemble_report
    from twin.apps.replay import agreement
    from twin.records import OUTCOME_GROUP, PAPER_OUTCOME_GROUP, outcome_class

    assert outcome_class("max_iterations", True) == outcome_class("degenerate", True) == "converged"
    assert outcome_class("violation", True) == "violation" and outcome_class("max_iterations", False) == "max_iterations"
    for outcome in ("converged", "local_minimum", "max_iterations", "violation", "degenerate"):
        for cs in (False, True):
            cls = ensemble_report.outcome_class({"outcome": outcome, "cs": int(cs)})
            assert cls == outcome_class(outcome, cs)
            for paper, group in PAPER_OUTCOME_GROUP.items():
                got = agreement({"outcome": paper}, SimpleNamespace(outcome=outcome, converged=cs))
                assert got == ("agree" if OUTCOME_GROUP[cls] == group else "disagree"), (outcome, cs, paper)
