"""Ensembles (`twin replay --ensemble K`, `twin campaign --ensemble K`, `twin ensemble-report`): the
runs are the design's samples, the same file and seed give the same table, SIGINT / a SIGKILLed
worker / a Ray node killed mid-ensemble lose no finished run and --resume finishes the rest with
every run exactly once, identical to an uninterrupted ensemble; bad input is one line.

Everything runs the analytic scene at W = 32 with 30 iterations (16 runs per ensemble, ~10 s on 2
cores); the Ray test starts a real two-node cluster on this machine (skipped without Ray).
"""

from __future__ import annotations

import copy
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from tests.test_campaign import _children, n_rows
from twin.apps.ensemble import expand_replay, replay_design, replay_ensemble
from twin.apps.ensemble_report import build_report, load_cells, outcome_class
from twin.campaign_store import METRIC_COLUMNS, CampaignStore, CampaignStoreError
from twin.cli import cli
from twin.runfile import load_run

REPO = Path(__file__).resolve().parent.parent
K = 8
N_RUNS = 2 * K
DOC = {
    "experiment": "ens",
    "scene": {"name": "analytic", "seed": 1},
    "plant": {"kind": "free", "desired_pose": {"t_m": [0.0, 0.0, 1.5], "thetau_deg": [0.0, 90.0, 0.0]}},
    "displacement": {"t_m": [0.15, -0.1, 0.05], "thetau_deg": [5.0, -4.0, 8.0]},
    "methods": ["dhpvs", "hpvs-c1"],
    "camera": {"width": 32},
    "control": {"gain": 15.0},
    "loop": {"max_iterations": 30},
    "sensor": {"preset": "realistic"},
    "paper": {"dhpvs": {"outcome": "converged"}, "hpvs-c1": {"outcome": "local_minimum"}},
    "uncertain": {
        "sensor.vignetting_strength": {"uniform": [0.0, 0.6]},
        "displacement.t_m.0": {"uniform": [0.0, 1.2]},
        "feature.blur_sigma_px": {"choice": [0.5, 1.0, 2.0]},
        "seed": "seed",
    },
}
#: what must be equal between two ensembles of the same file and seed (not timings).
COLUMNS = METRIC_COLUMNS + ("sample", "experiment", "unknowns_json", "violation_kind")


def write(d: Path, doc=DOC, name="ens.yaml") -> Path:
    p = d / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def rows(out) -> dict:
    with sqlite3.connect(Path(out) / "results.sqlite") as c:
        got = c.execute(f"SELECT {', '.join(COLUMNS)} FROM runs WHERE status = 'done' ORDER BY seq").fetchall()
    return {r[0]: r for r in got}



@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted ensemble, 2 pool workers: (run file, out dir, report)."""
    d = tmp_path_factory.mktemp("ens")
    f = write(d)
    rep = replay_ensemble([load_run(f)], K, d / "out", seed=5, workers=2, progress=False)
    return f, d / "out", rep


# ------------------------------------------------------------------------------ the runs
def test_runs_are_the_design_samples(reference):
    f, out, rep = reference
    assert (rep.n_done_now, rep.n_errors, rep.n_remaining, rep.stopped_by) == (N_RUNS, 0, 0, None)
    spec = load_run(f)
    samples = [row[0] for row in replay_design([spec], K, 5)]
    got = rows(out)
    # sample-major order, both methods of a sample on the same unknowns
    assert list(got) == [f"ens-k{k:03d}-{m}" for k in range(1, K + 1) for m in ("dhpvs", "hpvs-c1")]
    with CampaignStore.open_read(out) as st:
        done = st.rows()
    for r in done:
        s = samples[r["sample"] - 1]
        assert json.loads(r["unknowns_json"]) == s
        summary = CampaignStore.summary(r)
        cfg = summary.configuration
        assert cfg["seed"] == s["seed"] and cfg["sensor"]["config"]["vignetting_strength"] == s["sensor.vignetting_strength"]
        assert cfg["displacement"]["t_m"][0] == s["displacement.t_m.0"]
        assert cfg["feature"]["blur_sigma_px"] == s["feature.blur_sigma_px"]
        assert (out / "runs" / r["run_id"] / "summary.json").is_file()
        assert not (out / "runs" / r["run_id"] / "recording.rrd").exists()
    # the unknowns matter here: not every run ends the same way
    assert len({outcome_class(r) for r in done}) > 1


def test_report_counts_and_intervals(reference):
    _, out, _ = reference
    text = build_report(out)
    for name in ("ensemble.md", "cells.csv", "sensitivity.csv", "runs.csv", "outcomes.png", "sensitivity-ens.png"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "outcomes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta, cells, done, _ = load_cells(out)
    assert [c.key for c in cells] == [("ens", "dhpvs"), ("ens", "hpvs-c1")] and all(c.n == K for c in cells)
    csv_rows = [ln.split(",") for ln in (out / "cells.csv").read_text().splitlines()]
    head = csv_rows[0]
    for c, row in zip(cells, csv_rows[1:]):
        k = sum(1 for r in done if r["method"] == c.key[1] and outcome_class(r) == "converged")
        assert float(row[head.index("p_converged")]) == pytest.approx(k / K)
        assert sum(float(row[head.index(f"p_{cls}")]) for cls in
                   ("converged", "violation", "local_minimum", "max_iterations", "degenerate")) == pytest.approx(1.0)
    assert "Over the 2 cells the paper reports" in text and "Jeffreys-smoothed" in text
    assert "| ens dhpvs | 8 |" in text and "moves it most" in text
    sens = (out / "sensitivity.csv").read_text().splitlines()
    # every unknown with a design dimension, per cell, one line per bin: 4 + 4 + 3 bins; seeds are not binned
    assert len(sens) == 1 + 2 * (4 + 4 + 3) and not any(",seed," in ln for ln in sens)
    assert build_report(out, png=False) == text


# ------------------------------------------------------------------------------ kill, resume, determinism
def _pool_workers(pid: int) -> list[int]:
    """The process-pool workers among ``pid``'s children (not multiprocessing's resource tracker)."""
    out = []
    for c in _children(pid):
        try:
            cmd = (Path("/proc") / str(c) / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "spawn_main" in cmd and "resource_tracker" not in cmd:
            out.append(c)
    return out


def _cli(args, out: Path, after_rows: int, kill):
    """Run `python -m twin.cli ARGS`; once ``after_rows`` more rows are in, call kill(proc)."""
    before = n_rows(out)
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    try:
        t0 = time.monotonic()
        while n_rows(out) < before + after_rows:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 90, "the ensemble made no progress"
            time.sleep(0.05)
        kill(proc)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, stdout, stderr


def test_sigint_and_sigkilled_worker_then_resume_give_the_uninterrupted_ensemble(reference, tmp_path):
    f, out_ref, _ = reference
    ref = rows(out_ref)
    out = tmp_path / "killed"
    base = ["replay", str(f), "--seed", "5", "--workers", "2", "--out", str(out)]
    # SIGINT while the first K/2 samples run: the runs in progress end, nothing half-written
    rc, _, err = _cli(base + ["--ensemble", str(K // 2)], out, 3, lambda p: p.send_signal(signal.SIGINT))
    assert rc == 130 and "continue with --resume" in err and "Traceback" not in err, err
    n1 = n_rows(out)
    assert 3 <= n1 < K
    # --resume with a larger K extends the same design; SIGKILL one pool worker mid-run
    def kill_worker(p):
        workers = _pool_workers(p.pid)
        assert workers, "no pool worker to kill"
        os.kill(workers[0], signal.SIGKILL)

    rc, _, err = _cli(base + ["--ensemble", str(K), "--resume"], out, 3, kill_worker)
    assert rc == 1 and "worker process died" in err and "continue with --resume" in err, err
    n2 = n_rows(out)
    assert n1 + 3 <= n2 < N_RUNS, "the test ensemble is too short to interrupt"
    got = rows(out)
    assert all(got[k] == ref[k] for k in got)  # what was committed before each kill is whole and right
    rep = replay_ensemble([load_run(f)], K, out, seed=5, workers=1, resume=True, progress=False)
    assert (rep.n_done_before, rep.n_done_now, rep.n_remaining) == (n2, N_RUNS - n2, 0)
    got = rows(out)
    assert list(got) == list(ref) and got == ref  # every run exactly once, identical to the uninterrupted one
    # same file + seed -> the same table (worker counts, interruptions and K's growth change nothing)
    assert build_report(out, png=False) == build_report(out_ref, png=False)
    assert (out / "cells.csv").read_text() == (out_ref / "cells.csv").read_text()
    assert (out / "sensitivity.csv").read_text() == (out_ref / "sensitivity.csv").read_text()


def test_ray_two_node_cluster_same_rows_and_a_killed_node_loses_nothing(reference, tmp_path):
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    f, out_ref, _ = reference
    ref = rows(out_ref)
    out = tmp_path / "ray"
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        node = cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        args = ["replay", str(f), "--ensemble", str(K), "--seed", "5", "--ray", cluster.address, "--workers", "2",
                "--out", str(out)]
        rc, stdout, err = _cli(args, out, 4, lambda p: cluster.remove_node(node, allow_graceful=False))
        assert rc in (0, 1) and "Traceback" not in err, err
        if rc == 1:  # runs that were on the killed node: lost, not recorded, --resume runs them
            assert "lost with a Ray worker or node" in err and "LOST" in stdout, (stdout, err)
        got = rows(out)
        assert 4 <= len(got) and all(got[k] == ref[k] for k in got)
        rc, stdout, err = _cli(args + ["--resume"], out, 0, lambda p: None)
        assert rc == 0, err
    finally:
        cluster.shutdown()
    got = rows(out)
    assert list(got) == list(ref) and got == ref  # row for row the process pool's


# ------------------------------------------------------------------------------ campaigns
CAMPAIGN = {
    "campaign": "tinyens", "scene": {"name": "analytic", "seed": 1}, "n_poses": 2, "seed": 7,
    "poses": {"height_m": [1.0, 2.0], "clearance_m": 0.8, "start_clearance_m": 0.3, "min_separation_m": 0.5},
    "difficulties": {"d1": {"t_range_m": [0.0, 0.33], "r_range_deg": [0.0, 7.5]},
                     "d2": {"t_range_m": [0.66, 1.0], "r_range_deg": [15.0, 22.5]}},
    "methods": ["dhpvs", "hpvs-c1"],
    "run": {"camera": {"width": 32}, "control": {"gain": 15.0}, "loop": {"max_iterations": 20}},
    "paper": {"dhpvs": {"d1": {"cs": 100}, "d2": {"cs": 88}}, "hpvs-c1": {"d1": {"cs": 88}, "d2": {"cs": 71}}},
    "uncertain": {"campaign.seed": "seed", "sensor.vignetting_strength": {"uniform": [0.0, 0.6]}},
}


def test_campaign_ensemble_draws_a_pose_set_per_sample(tmp_path):
    from twin.apps.campaign import campaign_ensemble, expand, expand_campaign
    from twin.campaignfile import load_campaign

    cfg = write(tmp_path, CAMPAIGN, "c.yaml")
    spec = load_campaign(cfg)
    runs = expand_campaign(spec, 2, seed=1)
    assert len(runs) == 2 * 2 * 2 * 2 and runs[0].run_id == "k001-p01-d1-dhpvs" and runs[-1].run_id == "k002-p02-d2-hpvs-c1"
    samples = spec.ensemble_unknowns().design(2, 1)
    import dataclasses

    for k, smp in enumerate(samples, start=1):
        own = expand(dataclasses.replace(spec, seed=smp.values["campaign.seed"]))
        mine = [r for r in runs if r.sample == k]
        assert [r.run_id for r in mine] == [f"k{k:03d}-{r.run_id}" for r in own]
        assert [r.spec.plant.desired_pose for r in mine] == [r.spec.plant.desired_pose for r in own]
        assert {r.spec.sensor.vignetting_strength for r in mine} == {smp.values["sensor.vignetting_strength"]}
    assert runs[0].spec.plant.desired_pose != runs[8].spec.plant.desired_pose  # two different pose sets
    rep = campaign_ensemble(cfg, 2, tmp_path / "out", seed=1, workers=2, progress=False)
    assert rep.n_done_now == 16
    text = build_report(tmp_path / "out", png=False)
    assert "Table I over pose sets" in text and "| DHPVS | d1 | 4 |" in text and "pose sets" in text
    res = CliRunner().invoke(cli, ["table", str(tmp_path / "out")])
    assert res.exit_code == 2 and "an ensemble (campaign-ensemble)" in res.output


# ------------------------------------------------------------------------------ bad input
def test_bad_input_is_one_line(reference, tmp_path):
    f, out_ref, _ = reference
    runner = CliRunner()
    res = runner.invoke(cli, ["replay", str(f), "--workers", "2"])
    assert res.exit_code == 2 and "--workers: only with --ensemble K" in res.output
    res = runner.invoke(cli, ["replay", str(f), "--ensemble", "2", "--no-record"])
    assert res.exit_code == 2 and "--no-record: not with --ensemble" in res.output
    plain = copy.deepcopy(DOC)
    plain.pop("uncertain")
    res = runner.invoke(cli, ["replay", str(write(tmp_path, plain, "plain.yaml")), "--ensemble", "2"])
    assert res.exit_code == 2 and "plain.yaml: field 'uncertain': expected the unknowns to sample" in res.output
    res = runner.invoke(cli, ["replay", str(f), "--ensemble", "0"])
    assert res.exit_code == 2 and "--ensemble" in res.output
    res = runner.invoke(cli, ["replay", str(f), "--ensemble", "2", "--seed", "6", "--resume", "--out", str(out_ref)])
    assert res.exit_code == 2 and "different campaign configuration" in res.output
    res = runner.invoke(cli, ["replay", str(f), "--ensemble", "2", "--seed", "5", "--out", str(out_ref)])
    assert res.exit_code == 2 and "already exists: pass --resume" in res.output
    res = runner.invoke(cli, ["campaign", str(REPO / "runs/sim/table1.yaml"), "--seed", "3"])
    assert res.exit_code == 2 and "--seed: only with --ensemble K" in res.output
    res = runner.invoke(cli, ["table", str(out_ref)])
    assert res.exit_code == 2 and "twin ensemble-report" in res.output
    res = runner.invoke(cli, ["ensemble-report", str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and "no results database" in res.output
    for r in (res,):
        assert "Traceback" not in r.output


OLD_HASH = "ab" * 32


def test_store_format_1_is_read_and_upgraded_and_later_formats_refused(tmp_path):
    """A database of the first store format (no ensemble columns) reads as it is and gains the
    columns when resumed; one of a later format is refused in one line."""
    old = tmp_path / "old"
    old.mkdir()
    with sqlite3.connect(old / "results.sqlite") as c:
        c.executescript("""
            CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
            CREATE TABLE runs (run_id TEXT PRIMARY KEY, seq INTEGER NOT NULL, pose INTEGER NOT NULL,
                difficulty TEXT NOT NULL, method TEXT NOT NULL, status TEXT NOT NULL, outcome TEXT, cs INTEGER,
                tl_m REAL, ta_m2 REAL, cn_mean REAL, cn_start REAL, iterations INTEGER, final_t_mm REAL,
                final_r_deg REAL, initial_t_mm REAL, initial_r_deg REAL, wall_time_s REAL, finished_at TEXT NOT NULL,
                summary_json TEXT, error TEXT);
            INSERT INTO meta VALUES ('config_hash', '%s');
            INSERT INTO meta VALUES ('name', 'old');
            INSERT INTO meta VALUES ('config_json', '{"n_poses": 1, "difficulties": {"d1": {}}, "methods": ["dhpvs"]}');
            INSERT INTO meta VALUES ('n_runs', '1');
            INSERT INTO meta VALUES ('run_order', '["p01-d1-dhpvs"]');
""" % OLD_HASH + """
            INSERT INTO runs (run_id, seq, pose, difficulty, method, status, finished_at, error)
                VALUES ('p01-d1-dhpvs', 0, 1, 'd1', 'dhpvs', 'error', 'then', 'boom');
        """)
    with CampaignStore.open_read(old) as st:
        (r,) = st.rows("error")
        assert r["sample"] is None and r["unknowns_json"] is None and r["error"] == "boom"
    with CampaignStore.resume(old, OLD_HASH) as st:
        assert st.meta()["store_format"] == 2
    with sqlite3.connect(old / "results.sqlite") as c:
        cols = {row[1] for row in c.execute("PRAGMA table_info(runs)")}
        assert {"sample", "experiment", "unknowns_json", "violation_kind"} <= cols
        c.execute("INSERT OR REPLACE INTO meta VALUES ('store_format', '3')")
    with pytest.raises(CampaignStoreError, match="store format 3; this twin reads formats 1..2"):
        CampaignStore.open_read(old)


def test_expansion_needs_unknowns_and_valid_k(tmp_path):
    from twin.apps.campaign import EnsembleError

    spec = load_run(write(tmp_path))
    with pytest.raises(EnsembleError, match="--ensemble: expected a number of samples"):
        expand_replay([spec], 0)
    a, b = expand_replay([spec], 3, seed=2), expand_replay([spec], 3, seed=2)
    assert [(r.run_id, r.spec, r.unknowns) for r in a] == [(r.run_id, r.spec, r.unknowns) for r in b]
    assert [r.unknowns for r in expand_replay([spec], 3, seed=3)] != [r.unknowns for r in a]


def test_report_tables_with_only_seeds_or_no_variation():
    """Cells whose unknowns are all seeds (a campaign's pose seed alone) or whose samples all end
    alike name why no unknown is ranked."""
    from twin.apps.ensemble_report import Cell, ranking_table, sensitivity
    from twin.uncertainty import parse_unknowns

    def row(cs, outcome, i):
        return {"run_id": f"r{i}", "outcome": outcome, "cs": cs, "violation_kind": None, "final_t_mm": 1.0,
                "final_r_deg": 0.1, "unknowns_json": json.dumps({"campaign.seed": i, "x.y": i / 10})}

    seeds = Cell(("m", "d1"), "seeds only", parse_unknowns({"campaign.seed": "seed"}, source="t"),
                 rows=[row(1, "converged", 0), row(0, "local_minimum", 1)])
    same = Cell(("m", "d2"), "all alike", parse_unknowns({"x.y": {"uniform": [0, 1]}}, source="t"),
                rows=[row(1, "converged", 0), row(1, "converged", 1)])
    sens = {c.key: sensitivity(c) for c in (seeds, same)}
    assert sens[seeds.key] == [] and sens[same.key][0].eta2 == 0.0
    text = ranking_table([seeds, same], sens)
    assert "only seeds vary" in text and "every sample converged" in text


def test_table1_has_one_cs_definition_and_twin_tables_means():
    """Ensemble Table I: pooled CS and CS per pose set both count the paper's CS criterion (the
    ``cs`` column: final error < 1 cm and < 1 deg, also for a run a violation stopped), and TL / TA
    / CN are twin table's means."""
    from twin.apps.ensemble_report import Cell, table1
    from twin.apps.table import aggregate
    from twin.uncertainty import parse_unknowns

    def row(sample, outcome, cs, tl):
        return {"run_id": f"r{sample}{tl}", "sample": sample, "method": "dhpvs", "difficulty": "d1",
                "outcome": outcome, "cs": cs, "violation_kind": "collision" if outcome == "violation" else None,
                "tl_m": tl, "ta_m2": tl / 10, "cn_mean": 3.0 + tl, "cn_start": 4.0}

    rows = [row(1, "violation", 1, 0.5), row(1, "converged", 1, 0.4),
            row(2, "local_minimum", 0, 0.9), row(2, "max_iterations", 1, float("nan"))]
    cell = Cell(("dhpvs", "d1"), "dhpvs d1", parse_unknowns({"campaign.seed": "seed"}, source="t"), paper_cs=75.0,
                rows=rows)
    line = next(ln for ln in table1([cell], ["dhpvs"], ["d1"]).splitlines() if ln.startswith("| DHPVS"))
    cols = [c.strip() for c in line.strip("|").split("|")]
    agg = aggregate(rows, ["dhpvs"], ["d1"])[("dhpvs", "d1")]
    assert agg["cs_pct"] == 75.0
    assert cols[3].startswith("75 [") and cols[4] == "75 (50–100)" and cols[6] == "1/2"
    assert cols[7:] == [f"{agg['tl_m']:.3g}", f"{agg['ta_m2']:.3g}", f"{agg['cn']:.3g}"]


@pytest.mark.parametrize("command", ["campaign", "replay"])
def test_ctrl_c_while_writing_the_report_says_so(tmp_path, monkeypatch, command):
    """Ctrl-C after the runs, while the ensemble's report is written: the message says that (and
    how to write the report), not that no run started; exit code 130."""
    from click.testing import CliRunner

    import twin.apps.campaign as campaign_mod
    import twin.apps.ensemble as ensemble_mod
    import twin.apps.ensemble_report as report_mod
    from twin.apps.campaign import CampaignReport
    from twin.cli import cli

    out = tmp_path / "ens"
    rep = CampaignReport(out_dir=str(out), n_runs=2, n_selected=2, n_done_before=0, n_done_now=2, n_errors=0,
                         n_remaining=0, wall_time_s=1.0, runs_per_min=120.0, workers=1, backend="pool")

    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(campaign_mod, "campaign_ensemble", lambda *a, **kw: rep)
    monkeypatch.setattr(ensemble_mod, "replay_ensemble", lambda *a, **kw: rep)
    monkeypatch.setattr(report_mod, "build_report", interrupted)
    args = (["campaign", str(REPO / "runs/sim/table1-small.yaml")] if command == "campaign" else ["replay", "1"])
    res = CliRunner().invoke(cli, args + ["--ensemble", "2", "--out", str(out)])
    assert res.exit_code == 130, res.output
    assert "before any run started" not in res.output
    assert "while writing the report" in res.output and f"twin ensemble-report {out}" in res.output


# ------------------------------------------------------------------------------ one camera per sample
CELL_DOC = {"title": "test cell", "uncertain": {"sensor.vignetting_strength": {"uniform": [0.0, 0.6]},
                                                "feature.blur_sigma_px": {"choice": [0.5, 1.0, 2.0]}}}


def cell_files(d: Path) -> list[Path]:
    """Two experiments of one cell: the cell file shares the camera, each run file keeps its own start."""
    (d / "cell.yaml").write_text(yaml.safe_dump(CELL_DOC, sort_keys=False))
    out = []
    for name in ("ea", "eb"):
        doc = copy.deepcopy(DOC)
        doc["experiment"] = name
        doc["methods"] = ["dhpvs"]
        doc["paper"] = {"dhpvs": {"outcome": "converged"}}
        doc["cell"] = "cell.yaml"
        doc["uncertain"] = {"displacement.t_m.0": {"uniform": [0.0, 1.2]}, "seed": "seed"}
        out.append(write(d, doc, f"{name}.yaml"))
    return out


def test_cell_unknowns_are_drawn_once_per_sample_for_every_experiment(tmp_path):
    specs = [load_run(p) for p in cell_files(tmp_path)]
    assert specs[0].cell.uncertain.paths == ("sensor.vignetting_strength", "feature.blur_sigma_px")
    runs = expand_replay(specs, 4, seed=7)
    assert [r.run_id for r in runs] == [f"{e}-k{k:03d}-dhpvs" for k in range(1, 5) for e in ("ea", "eb")]
    by = {(r.experiment, r.sample): r for r in runs}
    vign = [by["ea", k].unknowns["sensor.vignetting_strength"] for k in range(1, 5)]
    assert len(set(vign)) == 4   # a new camera per sample ...
    for k in range(1, 5):        # ... the same camera for every experiment of a sample
        a, b = by["ea", k], by["eb", k]
        for p in CELL_DOC["uncertain"]:
            assert a.unknowns[p] == b.unknowns[p]
        assert a.spec.sensor.vignetting_strength == a.unknowns["sensor.vignetting_strength"]
        assert a.unknowns["displacement.t_m.0"] != b.unknowns["displacement.t_m.0"]   # own unknowns: per experiment
        assert a.spec.cell is None and not a.spec.uncertain
    # prefix-stable: K = 2 is the start of K = 4, and samples 3..4 alone (a later round's numbering) are the rest
    assert [(r.run_id, r.unknowns) for r in expand_replay(specs, 2, seed=7)] == [(r.run_id, r.unknowns) for r in runs[:4]]
    assert [(r.run_id, r.unknowns) for r in expand_replay(specs, 2, seed=7, first=3)] == \
        [(r.run_id, r.unknowns) for r in runs[4:]]
    # one design, every unknown on its own dimension: with K = 64 the camera's and each experiment's
    # own unknown fill all 8 x 8 pairs of their 1/8 strata (separate designs would fill 8)
    design = replay_design(specs, 64, 7)
    assert vign == [row[0]["sensor.vignetting_strength"] for row in design[:4]]
    for n in (0, 1):
        pairs = {(int(8 * row[n]["sensor.vignetting_strength"] / 0.6), int(8 * row[n]["displacement.t_m.0"] / 1.2))
                 for row in design}
        assert len(pairs) == 64
    pairs = {(int(8 * row[0]["displacement.t_m.0"] / 1.2), int(8 * row[1]["displacement.t_m.0"] / 1.2)) for row in design}
    assert len(pairs) == 64
    assert [r.unknowns for r in expand_replay(specs, 4, seed=8)] != [r.unknowns for r in runs]


def test_shared_unknowns_in_the_store_the_report_and_runs_csv(tmp_path):
    specs = [load_run(p) for p in cell_files(tmp_path)]
    replay_ensemble(specs, 2, tmp_path / "out", seed=3, workers=1, progress=False)
    meta, cells, done, _ = load_cells(tmp_path / "out")
    ens = meta["ensemble"]
    assert [e["shared"] for e in ens["experiments"]] == [list(CELL_DOC["uncertain"])] * 2
    assert ens["cells"][0]["unknowns"] == CELL_DOC["uncertain"] and len(ens["cells"]) == 1
    assert list(cells[0].unknowns.paths) == list(CELL_DOC["uncertain"]) + ["displacement.t_m.0", "seed"]
    vals = {(r["experiment"], r["sample"]): json.loads(r["unknowns_json"]) for r in done}
    assert set(vals["ea", 1]) == set(cells[0].unknowns.paths)
    assert vals["ea", 1]["sensor.vignetting_strength"] == vals["eb", 1]["sensor.vignetting_strength"]
    build_report(tmp_path / "out", png=False)
    md = (tmp_path / "out" / "ensemble.md").read_text()
    assert "**shared by every experiment of" in md and "shares 2 unknowns of" in md
    import csv

    lines = list(csv.DictReader((tmp_path / "out" / "runs.csv").open()))
    assert len(lines) == 4
    for ln in lines:
        sh = json.loads(ln["shared_json"])
        assert set(sh) == set(CELL_DOC["uncertain"]) and sh.items() <= json.loads(ln["unknowns_json"]).items()


@pytest.mark.parametrize("change, file, field, says", [
    (lambda run, cell: run.update(cell="nowhere.yaml"), "run", "cell", "is not a file"),
    (lambda run, cell: run.update(cell=3), "run", "cell", "expected a non-empty string"),
    (lambda run, cell: cell.update(lens="x"), "cell", "lens", ""),
    (lambda run, cell: cell.pop("uncertain"), "cell", "uncertain", "missing"),
    (lambda run, cell: cell.update(uncertain={}), "cell", "uncertain", "at least one shared unknown"),
    (lambda run, cell: cell["uncertain"].update({"sensor.vignetting_strength": {"uniform": [0.0, 1.5]}}), "cell",
     "uncertain.sensor.vignetting_strength", "which the run refuses"),
    (lambda run, cell: run["uncertain"].update({"feature.blur_sigma_px": {"choice": [1.0]}}), "run",
     "uncertain.feature.blur_sigma_px", "does not declare (it declares feature.blur_sigma_px"),
    (lambda run, cell: run["uncertain"].update({"sensor": {"choice": [{}]}}), "run",
     "uncertain.sensor", "does not declare (it declares sensor.vignetting_strength"),
])
def test_bad_cell_files_and_references_name_the_file_and_field(tmp_path, change, file, field, says):
    from twin.runfile import RunFileError

    run = copy.deepcopy(DOC)
    run["cell"] = "cell.yaml"
    run["uncertain"] = {"seed": "seed"}
    cell = copy.deepcopy(CELL_DOC)
    change(run, cell)
    (tmp_path / "cell.yaml").write_text(yaml.safe_dump(cell, sort_keys=False))
    p = write(tmp_path, run, "run.yaml")
    with pytest.raises(RunFileError) as ei:
        load_run(p)
    msg = str(ei.value)
    where = p if file == "run" else tmp_path / "cell.yaml"
    assert msg.startswith(f"{where}: field '{field}'") and says in msg and "\n" not in msg, msg
