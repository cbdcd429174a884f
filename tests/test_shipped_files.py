"""Every file shipped under runs/ runs, with every renderer this machine has: each run file's
methods for a few iterations at a small width, each campaign file's first runs. A shipped file can
no longer break without a test noticing (the full-size runs are the docs' commands)."""

import pytest
import yaml

from twin import api
from twin.runfile import runs_dir
from twin.world.gl_renderer import gl_available

RENDERERS = ["tiny"] + (["gl"] if gl_available() else [])
RUN_FILES = sorted((runs_dir() / "real").glob("exp*.yaml"))
CAMPAIGNS = sorted((runs_dir() / "sim").glob("*.yaml"))


@pytest.mark.parametrize("renderer", RENDERERS)
@pytest.mark.parametrize("path", RUN_FILES, ids=[p.stem for p in RUN_FILES])
def test_run_file_runs(tmp_path, path, renderer):
    spec = api.load_run(path)
    for method in spec.methods:
        s = api.run(spec, method, out=tmp_path / method, record=False,
                    fields={"camera.width": 48, "loop.max_iterations": 3, "render.renderer": renderer})
        assert s.outcome in ("max_iterations", "violation", "converged", "local_minimum"), (method, s.reason)
        assert s.iterations >= 1 and s.configuration["world"]["render"]["renderer"] == renderer


@pytest.mark.parametrize("renderer", RENDERERS)
@pytest.mark.parametrize("path", CAMPAIGNS, ids=[p.stem for p in CAMPAIGNS])
def test_campaign_file_runs(tmp_path, path, renderer):
    doc = yaml.safe_load(path.read_text())
    run = doc.setdefault("run", {})
    run.setdefault("loop", {})["max_iterations"] = 3
    run.setdefault("render", {})["renderer"] = renderer
    report = api.run_campaign(api.load_campaign(doc, source=str(path)), out=tmp_path / "c", workers=1, width=24,
                              limit=2, progress=False)
    assert report.n_done_now == 2 and report.n_errors == 0, report
    rows = api.read_results(tmp_path / "c", frame=False)
    assert len(rows) == 2 and all(r["outcome"] != "error" for r in rows), rows


def test_the_real_cell_file_holds_the_camera_once():
    """Every real run file names runs/real/cell.yaml; the camera, sensor, the arm's look, the loop's gain
    and latency and the twin's limits are declared there once and nowhere else; each file keeps its own
    q*, texture and seed."""
    from twin.runfile import load_run

    shared = {"sensor.vignetting_strength", "sensor.defocus_sigma_px", "sensor.ae_target_dn",
              "sensor.ae_time_constant_s", "sensor.lens_gain.1", "feature.self_mask", "scene.params.arm_finish",
              "control.gain", "plant.latency_frames", "safety.manipulability_min", "safety.env_collision_margin_m",
              "safety.self_collision_margin_m", "safety.min_height_table_m"}
    for p in RUN_FILES:
        spec = load_run(p)
        assert spec.cell is not None and spec.cell.ref == "cell.yaml", p
        assert set(spec.cell.uncertain.paths) == shared, p
        assert not shared & set(spec.uncertain.paths), p
        assert {"seed", "plant.desired_joints_deg", "scene.seed"} <= set(spec.uncertain.paths), p
