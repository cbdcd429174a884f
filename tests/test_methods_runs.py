"""Every registered method runs through the registry in a replay and in a campaign (pool workers),
the example plug-in included: it is made discoverable as an installed distribution would be (a
.dist-info with its entry point on PYTHONPATH, which spawned workers inherit), without pip."""

import os

import pytest
import yaml

import twin.methods as tm
from tests.test_campaign import DOC, write
from tests.test_methods_plugins import EXAMPLE_SRC, example_entry_point_value
from twin.apps.campaign import run_campaign
from twin.apps.table import build_table
from twin.campaign_store import CampaignStore
from twin.rundir import read_summary

ALL = ("dhpvs", "hpvs-c1", "hpvs-c2", "dhpvs-robust", "dhpvs-depth", "dhpgm", "dhpvs-lm")


@pytest.fixture
def installed_example(tmp_path, monkeypatch):
    """The example package on sys.path and PYTHONPATH with a dist-info declaring its entry point."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "twin_method_example").symlink_to(EXAMPLE_SRC / "twin_method_example")
    info = site / "twin_method_example-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: twin-method-example\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(f"[twin.methods]\ndhpvs-lm = {example_entry_point_value()}\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])]))
    tm.reload_plugins()
    assert "dhpvs-lm" in tm.names()
    yield
    tm.reload_plugins()


def test_every_method_in_a_campaign(tmp_path, installed_example):
    doc = dict(DOC, n_poses=1, difficulties={"d1": DOC["difficulties"]["d1"]}, methods=list(ALL),
               method_options={"dhpvs-robust": {"estimator": "huber"}, "dhpgm": {"lambda_start_px": 2.0}},
               run=dict(DOC["run"], loop={"max_iterations": 25}))
    cfg = write(tmp_path, doc)
    rep = run_campaign(cfg, out=tmp_path / "out", workers=2, progress=False)
    assert rep.n_done_now == len(ALL) and rep.n_errors == 0
    with CampaignStore.open_read(tmp_path / "out") as store:
        rows = {r["method"]: r for r in store.rows("done")}
        assert set(rows) == set(ALL)
        s = store.summary(rows["dhpvs-robust"])
        assert s.configuration["method_options"]["estimator"] == "huber" and s.extra_final["scale_dn"] >= 1.0
        assert store.summary(rows["dhpgm"]).extra_final["lambda_g_px"] <= 2.0
    md = build_table(tmp_path / "out", png=False)
    assert "dhpvs-lm" in md and "dhpgm" in md


@pytest.mark.parametrize("method", ["dhpvs-depth", "dhpvs-lm"])
def test_replay_of_any_method(tmp_path, installed_example, method):
    from click.testing import CliRunner

    from twin.cli import cli

    run = tmp_path / "run.yaml"
    run.write_text(yaml.safe_dump({
        "experiment": "analytic-d1", "scene": {"name": "analytic", "seed": 1},
        "plant": {"kind": "free", "desired_pose": {"t_m": [0.3, 0.2, 1.3], "thetau_deg": [0, 0, 0]}},
        "displacement": {"t_m": [0.1, -0.05, 0.05], "thetau_deg": [2, -2, 3]}, "methods": ["dhpvs", method],
        "camera": {"width": 48}, "control": {"gain": 15.0}, "loop": {"max_iterations": 60}}))
    res = CliRunner().invoke(cli, ["replay", str(run), "--method", method, "--no-record", "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    s = read_summary(tmp_path / "o" / f"analytic-d1-{method}")
    assert s.method == method and s.converged, s.reason
