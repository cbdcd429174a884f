"""twin.api: the same runs and summaries as the command line, step-by-step cells, campaigns from a
mapping, results as rows; the gain-sweep example runs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twin import api
from twin.apps.run import execute
from twin.rundir import json_default, read_summary
from twin.runfile import RunFileError

REPO = Path(__file__).resolve().parent.parent
RUN = {
    "experiment": "api",
    "scene": {"name": "analytic", "seed": 1},
    "plant": {"kind": "free", "desired_pose": {"t_m": [0.3, 0.2, 1.3], "thetau_deg": [0, 0, 0]}},
    "displacement": {"t_m": [0.2, -0.15, 0.1], "thetau_deg": [5, -4, 6]},
    "methods": ["dhpvs", "hpvs-c1"],
    "camera": {"width": 48},
    "control": {"gain": 15.0},
    "loop": {"max_iterations": 40},
}


def as_json(summary):
    return json.loads(json.dumps(summary.to_dict(), default=json_default))


class Collect:
    """A sink of the caller's: keeps what the loop hands out."""

    def __init__(self):
        self.started, self.costs, self.result = None, [], None

    def on_start(self, info):
        self.started = info

    def on_step(self, record):
        self.costs.append(record.cost)

    def on_end(self, result):
        self.result = result


def test_run_is_execute_and_returns_summary_json(tmp_path):
    sink = Collect()
    s = api.run(RUN, out=tmp_path / "a", sinks=[sink], seed=3, fields={"control.gain": 20.0})
    assert as_json(s) == as_json(read_summary(tmp_path / "a"))
    assert (tmp_path / "a" / "recording.rrd").is_file()                 # out given: recorded by default
    assert s.method == "dhpvs" and s.configuration["seed"] == 3 and s.configuration["control"]["gain"] == 20.0
    assert len(sink.costs) == s.iterations and sink.result.outcome == s.outcome
    assert sink.costs[0] == pytest.approx(s.cost_initial) and sink.started.view["scene"] is not None
    by_hand = execute(api.load_run(RUN).with_fields({"control.gain": 20.0, "seed": 3}), "dhpvs", tmp_path / "b",
                      record=False, progress=False)
    ta, tb = np.load(tmp_path / "a" / "trace.npz"), np.load(tmp_path / "b" / "trace.npz")
    assert np.array_equal(ta["T_world_rig"], tb["T_world_rig"]) and by_hand.outcome == s.outcome


def test_run_without_out_leaves_nothing_and_refuses_a_recording(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)
    s = api.run(RUN, method="hpvs-c1", fields={"loop.max_iterations": 3})
    assert s.outcome == "max_iterations" and s.iterations == 3 and s.method == "hpvs-c1"
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="needs an out directory"):
        api.run(RUN, record=True)


def test_load_run_takes_paths_numbers_mappings_and_specs():
    one = api.load_run(1)
    assert one.experiment == "exp1" and api.load_run("1") == one
    assert api.load_run(REPO / "runs" / "real" / "exp1.yaml") == one and api.load_run(one) is one
    assert api.load_run(RUN).camera.width == 48
    with pytest.raises(RunFileError, match=r"my-run: field 'camera.width'"):
        api.load_run({**RUN, "camera": {"width": 2}}, source="my-run")
    with pytest.raises(RunFileError, match="expected 1..6"):
        api.load_run(9)


def test_a_cell_step_by_step_converges():
    with api.open_cell(RUN, fields={"camera.width": 64}) as cell:
        servo = api.make_servo(cell, "dhpvs")
        start = np.linalg.norm(cell.plant.rig_pose()[:3, 3] - cell.T_world_desired[:3, 3])
        for i in range(40):
            cell.step(servo.step([a.image for a in cell.acquire(i)]).v_rig, iteration=i)
        end = np.linalg.norm(cell.plant.rig_pose()[:3, 3] - cell.T_world_desired[:3, 3])
    assert start > 0.25 and end < 0.002


def test_campaign_from_a_mapping_and_its_rows(tmp_path):
    doc = {"campaign": "api", "scene": {"name": "analytic", "seed": 1}, "n_poses": 1, "seed": 7,
           "poses": {"height_m": [1.0, 2.0], "clearance_m": 0.8}, "methods": ["dhpvs", "hpvs-c2"],
           "difficulties": {"d1": {"t_range_m": [0.0, 0.1], "r_range_deg": [0.0, 3.0]}},
           "run": {"camera": {"width": 24}, "loop": {"max_iterations": 4}}}
    rep = api.run_campaign(doc, out=tmp_path / "c", workers=1, progress=False)
    assert rep.n_done_now == 2 and rep.n_errors == 0
    rows = api.read_results(tmp_path / "c", fields=["configuration.width", "configuration.no.such"],
                            frame=False)
    assert [r["run_id"] for r in rows] == ["p01-d1-dhpvs", "p01-d1-hpvs-c2"]
    assert all(r["status"] == "done" and r["difficulty"] == "d1" and r["pose"] == 1 and r["iterations"] == 4
               and r["width"] == 24 and r["no.such"] is None for r in rows)
    assert list(rows[0])[: len(api.RESULT_COLUMNS)] == list(api.RESULT_COLUMNS)
    pd = pytest.importorskip("pandas")
    frame = api.read_results(tmp_path / "c", fields=["configuration.width"])
    assert isinstance(frame, pd.DataFrame) and list(frame["method"]) == ["dhpvs", "hpvs-c2"]
    assert list(frame.columns) == list(api.RESULT_COLUMNS) + ["width"]


def test_read_results_of_run_directories(tmp_path):
    api.run(RUN, out=tmp_path / "runs" / "a", record=False, fields={"loop.max_iterations": 2})
    (tmp_path / "runs" / "broken").mkdir()
    (tmp_path / "runs" / "broken" / "summary.json").write_text(json.dumps({"format": "twin-run/1"}))
    rows = api.read_results(tmp_path / "runs", frame=False)
    assert [(r["run_id"], r["status"]) for r in rows] == [("a", "done"), ("broken", "error")]
    assert "field 'experiment' is missing" in rows[1]["error"]
    assert api.read_results(tmp_path / "runs" / "a", frame=False)[0]["iterations"] == 2
    with pytest.raises(FileNotFoundError):
        api.read_results(tmp_path / "nowhere")


def test_the_gain_sweep_example_runs(tmp_path):
    out = tmp_path / "sweep"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    res = subprocess.run([sys.executable, str(REPO / "examples" / "gain_sweep.py"), "--gains", "5", "30", "--width",
                          "32", "--max-iter", "4", "--out", str(out)], capture_output=True, text=True, env=env,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert [ln.split()[1] for ln in res.stdout.splitlines() if ln.startswith("gain")] == ["5:", "30:"]
    rows = api.read_results(out, fields=["configuration.control.gain"], frame=False)
    assert sorted(r["control.gain"] for r in rows) == [5.0, 30.0]
    assert all(r["experiment"] == "exp1" and r["method"] == "dhpvs" and r["iterations"] == 4 for r in rows)
