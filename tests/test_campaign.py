"""`twin campaign` / `twin table`: file validation, deterministic expansion, pool runs, kill + resume
(nothing lost, nothing duplicated), the table files, and a Ray run (slow, when Ray is installed).

Everything runs the analytic scene at tiny widths (3 poses x 3 difficulties x 3 methods, W = 40,
30 iterations: ~10 s per campaign on 2 cores).
"""

from __future__ import annotations

import copy
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.helpers import assert_refuses_unreadable_and_invalid_yaml
from twin.apps.campaign import CampaignError, config_hash, expand, load_campaign, parse_campaign, run_campaign
from twin.apps.table import build_table
from twin.campaign_store import METRIC_COLUMNS, CampaignStore, CampaignStoreError
from twin.geometry import pose_from_tu
from twin.photometric import FeatureConfig

REPO = Path(__file__).resolve().parent.parent

DOC = {
    "campaign": "tiny",
    "title": "test campaign",
    "scene": {"name": "analytic", "seed": 1},
    "n_poses": 3,
    "seed": 7,
    "poses": {"height_m": [1.0, 2.0], "clearance_m": 0.8, "start_clearance_m": 0.3, "min_separation_m": 0.5},
    "difficulties": {
        "d1": {"t_range_m": [0.0, 0.33], "r_range_deg": [0.0, 7.5]},
        "d2": {"t_range_m": [0.33, 0.66], "r_range_deg": [7.5, 15.0]},
        "d3": {"t_range_m": [0.66, 1.0], "r_range_deg": [15.0, 22.5]},
    },
    "methods": ["dhpvs", "hpvs-c1", "hpvs-c2"],
    "run": {"camera": {"width": 40}, "control": {"gain": 15.0}, "loop": {"max_iterations": 30}},
    "paper": {"dhpvs": {"d1": {"cs": 100, "tl": 0.41, "ta": 1.12, "cn": 2.92}}},
}
N_RUNS = 27


def write(tmp_path, doc, name="tiny.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def metric_rows(out_dir) -> dict:
    with sqlite3.connect(Path(out_dir) / "results.sqlite") as c:
        rows = c.execute(f"SELECT {', '.join(METRIC_COLUMNS)} FROM runs ORDER BY seq").fetchall()
    return {r[0]: r for r in rows}


def n_rows(out_dir) -> int:
    db = Path(out_dir) / "results.sqlite"
    if not db.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as c:
            return c.execute("SELECT COUNT(*) FROM runs WHERE status = 'done'").fetchone()[0]
    except sqlite3.OperationalError:  # schema not created yet
        return 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted campaign with 2 workers: (config path, out dir, report)."""
    d = tmp_path_factory.mktemp("ref")
    cfg = write(d, DOC)
    rep = run_campaign(cfg, out=d / "out", workers=2, progress=False)
    return cfg, d / "out", rep


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("edit, field", [
    (lambda d: d.pop("n_poses"), "n_poses"),
    (lambda d: d.update(bogus=1), "bogus"),
    (lambda d: d["scene"].update(name="garden"), "scene.name"),
    (lambda d: d.update(n_poses=0), "n_poses"),
    (lambda d: d["poses"].update(clearance_m=-1), "poses.clearance_m"),
    (lambda d: d["poses"].update(height_m=[2.0, 1.0]), "poses.height_m"),
    (lambda d: d["poses"].update(wiggle=3), "poses.wiggle"),
    (lambda d: d["difficulties"].update(d1={"t_range_m": [0.4, 0.1], "r_range_deg": [0, 1]}), "difficulties.d1.t_range_m"),
    (lambda d: d["difficulties"].pop("d2"), "difficulties.d3"),
    (lambda d: d["difficulties"]["d2"].pop("r_range_deg"), "difficulties.d2.r_range_deg"),
    (lambda d: d.update(methods=["dhpvs", "ibvs"]), "methods[1]"),
    (lambda d: d["run"]["loop"].update(max_iterationz=3), "run.loop.max_iterationz"),
    (lambda d: d["run"]["control"].update(gain=-1.0), "run.control.gain"),
    (lambda d: d["run"]["camera"].update(width="big"), "run.camera.width"),
    (lambda d: d["paper"]["dhpvs"].update(d9={"cs": 1}), "paper.dhpvs.d9"),
    (lambda d: d["paper"]["dhpvs"]["d1"].update(tl=None), "paper.dhpvs.d1.tl"),
])
def test_config_errors_name_file_and_field(tmp_path, edit, field):
    doc = copy.deepcopy(DOC)
    edit(doc)
    path = write(tmp_path, doc)
    with pytest.raises(CampaignError) as ei:
        load_campaign(path)
    msg = str(ei.value)
    assert msg.startswith(f"{path}: field '{field}'"), msg


def test_unreadable_and_impossible_files(tmp_path):
    assert_refuses_unreadable_and_invalid_yaml(load_campaign, CampaignError, tmp_path, "campaign: [unclosed\n")
    doc = copy.deepcopy(DOC)
    doc["poses"]["clearance_m"] = 5.0  # nothing in a 6 x 5 x 3 m room is 5 m from every wall
    doc["poses"]["max_tries"] = 50
    with pytest.raises(CampaignError, match="field 'poses': no desired pose 1"):
        expand(parse_campaign(doc, "x.yaml"))


def test_repository_campaign_files_parse():
    full = load_campaign(REPO / "runs/sim/table1.yaml")
    small = load_campaign(REPO / "runs/sim/table1-small.yaml")
    assert (full.n_poses, len(full.difficulties), len(full.methods)) == (17, 3, 3)
    assert (small.n_poses, len(small.difficulties), len(small.methods)) == (3, 3, 3)
    assert full.scene == small.scene == "house" and full.seed == small.seed
    assert [(d.t_range_m, d.r_range_deg) for d in full.difficulties] == [
        ((0.0, 0.33), (0.0, 7.5)), ((0.33, 0.66), (7.5, 15.0)), ((0.66, 1.0), (15.0, 22.5))]
    assert full.paper["dhpvs"]["d1"] == {"cs": 100, "tl": 0.41, "ta": 1.12, "cn": 2.92}
    assert full.paper["hpvs-c2"]["d3"] == {"cs": 35, "tl": 4.07, "ta": 8.21, "cn": 4.99}
    assert full.poses == small.poses and full.difficulties == small.difficulties


def test_house_expansion_is_collision_free_and_small_is_a_prefix():
    from twin.apps.campaign import free_space

    full = load_campaign(REPO / "runs/sim/table1.yaml")
    small = load_campaign(REPO / "runs/sim/table1-small.yaml")
    space = free_space(full)
    try:
        runs = expand(full, space=space)
        assert len(runs) == 153
        for r in runs[::3]:
            dp = r.spec.plant.desired_pose
            Td = pose_from_tu(dp.t_m, dp.thetau_deg)
            Ts = Td @ pose_from_tu(r.spec.displacement.t_m, r.spec.displacement.thetau_deg)
            # the whole camera (rig origin, body, lenses) is clear, not only the rig origin
            assert space.rig_clearance(Td, 20.0) >= full.poses.clearance_m
            assert space.inside(Ts[:3, 3]) and space.rig_clearance(Ts, 20.0) >= full.poses.start_clearance_m
    finally:
        space.close()
    sm = expand(small)
    assert [r.run_id for r in sm] == [r.run_id for r in runs[:27]]
    assert [(r.spec.plant, r.spec.displacement) for r in sm] == [(r.spec.plant, r.spec.displacement) for r in runs[:27]]


# ------------------------------------------------------------------------------ expansion
def test_expansion_is_deterministic_and_ordered():
    spec = parse_campaign(DOC, "tiny.yaml")
    a, b = expand(spec), expand(spec)
    assert [(r.run_id, r.spec) for r in a] == [(r.run_id, r.spec) for r in b]
    ids = [r.run_id for r in a]
    assert len(ids) == N_RUNS == len(set(ids))
    assert ids[:4] == ["p01-d1-dhpvs", "p01-d1-hpvs-c1", "p01-d1-hpvs-c2", "p01-d2-dhpvs"] and ids[-1] == "p03-d3-hpvs-c2"
    # the three methods of a (pose, difficulty) share one start
    assert a[0].spec is a[1].spec is a[2].spec and a[0].spec != a[3].spec
    # different seed -> different poses; fewer poses -> a prefix of the same draws
    other = expand(parse_campaign(dict(DOC, seed=8), "tiny.yaml"))
    assert [r.spec.plant for r in other] != [r.spec.plant for r in a]
    two = expand(parse_campaign(dict(DOC, n_poses=2), "tiny.yaml"))
    assert [(r.run_id, r.spec.plant, r.spec.displacement) for r in two] == \
           [(r.run_id, r.spec.plant, r.spec.displacement) for r in a[:18]]
    # --width goes into every run and into the config hash; --limit is not part of the hash
    assert {r.spec.width for r in expand(spec, width=32)} == {32}
    assert config_hash(spec) != config_hash(spec, 32) and config_hash(spec) == config_hash(parse_campaign(DOC, "moved.yaml"))


def test_displacements_follow_the_protocol():
    from twin.analytic import AnalyticBoxWorld

    from twin.calib import load_rig
    from twin.world.rig_body import box_room_clearance, camera_parts

    spec = parse_campaign(dict(DOC, n_poses=6), "tiny.yaml")
    world = AnalyticBoxWorld(seed=1)
    parts = camera_parts(load_rig().T_flange_camera)
    for r in expand(spec)[::3]:
        d = next(x for x in spec.difficulties if x.name == r.difficulty)
        t, u = np.abs(r.spec.displacement.t_m), np.abs(r.spec.displacement.thetau_deg)
        assert np.all((d.t_range_m[0] <= t) & (t <= d.t_range_m[1]))
        assert np.all((d.r_range_deg[0] <= u) & (u <= d.r_range_deg[1]))
        dp = r.spec.plant.desired_pose
        Td = pose_from_tu(dp.t_m, dp.thetau_deg)
        Ts = Td @ pose_from_tu(r.spec.displacement.t_m, r.spec.displacement.thetau_deg)
        assert world.contains(Td[:3, 3], 0.8) and world.contains(Ts[:3, 3], 0.3)
        # ... and so is the whole camera (rig origin, body, lenses)
        assert box_room_clearance(parts, Td, world.lo, world.hi) >= 0.8
        assert box_room_clearance(parts, Ts, world.lo, world.hi) >= 0.3
        assert 1.0 <= Td[2, 3] <= 2.0
        assert r.spec.plant.kind == "free" and r.spec.scene.name == "analytic" and r.spec.feature == FeatureConfig()


# ------------------------------------------------------------------------------ running
def test_campaign_with_two_workers_fills_the_database(reference):
    cfg, out, rep = reference
    assert (rep.n_done_now, rep.n_errors, rep.n_remaining, rep.workers, rep.stopped_by) == (N_RUNS, 0, 0, 2, None)
    with CampaignStore.open_read(out) as st:
        rows = st.rows()
        meta = st.meta()
    assert [r["run_id"] for r in rows] == meta["run_order"] and len(rows) == N_RUNS
    assert meta["config_hash"] == config_hash(load_campaign(cfg))
    for r in rows:
        assert r["status"] == "done" and r["outcome"] in ("converged", "local_minimum", "max_iterations", "violation")
        assert r["tl_m"] > 0 and r["ta_m2"] >= 0 and r["cn_start"] >= 1 and r["cn_mean"] >= 1
        assert (out / "runs" / r["run_id"] / "trace.npz").exists()
    by = {(r["method"], r["difficulty"]): [] for r in rows}
    for r in rows:
        by[(r["method"], r["difficulty"])].append(r)
    assert all(len(v) == 3 for v in by.values())
    d1 = [r for r in rows if r["difficulty"] == "d1"]
    assert all(r["cs"] for r in d1)  # small displacements converge within 30 iterations


def test_existing_directory_needs_resume_and_the_same_config(reference, tmp_path):
    cfg, out, _ = reference
    with pytest.raises(CampaignStoreError, match="--resume"):
        run_campaign(cfg, out=out, workers=1, progress=False)
    with pytest.raises(CampaignStoreError, match="different campaign configuration"):
        run_campaign(cfg, out=out, workers=1, width=32, resume=True, progress=False)
    with pytest.raises(CampaignStoreError, match="nothing to resume"):
        run_campaign(cfg, out=tmp_path / "empty", workers=1, resume=True, progress=False)
    rep = run_campaign(cfg, out=out, workers=1, resume=True, progress=False)  # all done: runs nothing
    assert (rep.n_done_before, rep.n_done_now) == (N_RUNS, 0)
    r = subprocess.run([sys.executable, "-m", "twin.cli", "campaign", str(cfg), "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "already exists: pass --resume" in r.stderr


def test_limit_runs_a_prefix_of_the_fixed_order(reference, tmp_path):
    cfg, out_ref, _ = reference
    rep = run_campaign(cfg, out=tmp_path / "lim", workers=1, limit=2, progress=False)
    assert (rep.n_selected, rep.n_done_now) == (2, 2)
    got = metric_rows(tmp_path / "lim")
    ref = metric_rows(out_ref)
    assert list(got) == ["p01-d1-dhpvs", "p01-d1-hpvs-c1"]
    assert all(got[k] == ref[k] for k in got)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _start_and_interrupt(cfg, out, sig, after_rows: int, resume: bool):
    """Start `python -m twin.cli campaign` and send ``sig`` once ``after_rows`` more rows are in."""
    before = n_rows(out)
    cmd = [sys.executable, "-m", "twin.cli", "campaign", str(cfg), "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(cmd + (["--resume"] if resume else []), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    try:
        t0 = time.monotonic()
        while n_rows(out) < before + after_rows:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 60, "campaign made no progress"
            time.sleep(0.05)
        kids = _children(proc.pid)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, stdout, stderr, kids


def test_kill_and_resume_loses_and_duplicates_nothing(reference, tmp_path):
    cfg, out_ref, _ = reference
    ref = metric_rows(out_ref)
    out = tmp_path / "killed"
    # SIGTERM, then SIGINT: the parent stops submitting, lets the workers end their runs, exits cleanly
    rc, _, err, _ = _start_and_interrupt(cfg, out, signal.SIGTERM, 3, resume=False)
    assert rc == 143 and "continue with --resume" in err and "Traceback" not in err
    n1 = n_rows(out)
    assert 3 <= n1 < N_RUNS
    rc, _, err, _ = _start_and_interrupt(cfg, out, signal.SIGINT, 3, resume=True)
    assert rc == 130 and "Traceback" not in err
    # SIGKILL: no chance to clean up; the committed rows survive and the workers exit by themselves
    rc, _, _, kids = _start_and_interrupt(cfg, out, signal.SIGKILL, 3, resume=True)
    assert rc == -signal.SIGKILL
    t0 = time.monotonic()
    while any(_alive(k) for k in kids) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert not any(_alive(k) for k in kids), "orphaned campaign workers"
    n3 = n_rows(out)
    assert n1 + 6 <= n3 < N_RUNS, "killed too late: the test campaign is too short to interrupt"
    got = metric_rows(out)
    assert all(got[k] == ref[k] for k in got)  # rows committed before a kill are whole and right
    rep = run_campaign(cfg, out=out, workers=2, resume=True, progress=False)
    assert (rep.n_done_before, rep.n_done_now, rep.n_remaining) == (n3, N_RUNS - n3, 0)
    got = metric_rows(out)
    assert list(got) == list(ref)  # every run exactly once, in the fixed order
    assert got == ref  # same metrics as the uninterrupted campaign


def test_table_files_and_determinism(reference, tmp_path):
    cfg, out_ref, _ = reference
    text = build_table(out_ref)
    for f in ("table.md", "table.csv", "table.png"):
        assert (out_ref / f).stat().st_size > 0
    assert (out_ref / "table.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| DHPVS | 100 (100) |" in text and "| HPVS_c1 |" in text and "| HPVS_c2 |" in text
    assert "converged runs only" in text and "Does the paper's ordering hold?" in text
    csv = (out_ref / "table.csv").read_text().splitlines()
    assert csv[0].startswith("method,difficulty,n_runs,n_converged,cs_pct,tl_m,ta_m2,cn_mean")
    assert len(csv) == 1 + 9
    # a second campaign from the same file and seed (1 worker this time) -> the same table
    again = tmp_path / "again"
    run_campaign(cfg, out=again, workers=1, progress=False)
    assert build_table(again, png=False) == text
    assert (again / "table.csv").read_text() == (out_ref / "table.csv").read_text()
    r = subprocess.run([sys.executable, "-m", "twin.cli", "table", str(tmp_path / "nowhere")], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "no results database" in r.stderr


@pytest.mark.slow
def test_ray_local_instance_gives_the_same_results(reference, tmp_path):
    ray = pytest.importorskip("ray")
    cfg, out_ref, _ = reference
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        rep = run_campaign(cfg, out=tmp_path / "ray", workers=2, ray="auto", progress=False)
    finally:
        ray.shutdown()
    assert (rep.backend, rep.n_done_now) == ("ray", N_RUNS)
    assert metric_rows(tmp_path / "ray") == metric_rows(out_ref)


def test_ordering_is_dhpvs_against_the_two_hpvs_only():
    from twin.apps.table import ordering

    methods = ("dhpvs", "hpvs-c1", "hpvs-c2", "dhpgm")
    vals = {("dhpvs", "d1"): {"cs_pct": 80, "tl_m": 1.0, "ta_m2": 0.1, "cn": 2.0},
            ("hpvs-c1", "d1"): {"cs_pct": 70, "tl_m": 2.0, "ta_m2": 0.2, "cn": 5.0},
            ("hpvs-c2", "d1"): {"cs_pct": 60, "tl_m": 2.0, "ta_m2": 0.2, "cn": 5.0},
            ("dhpgm", "d1"): {"cs_pct": 90, "tl_m": 0.5, "ta_m2": 0.05, "cn": 1.5}}   # better than DHPVS everywhere
    got = ordering(vals, methods, ("d1",))
    assert all(got[(k, "d1")] is True for k in ("cs_pct", "tl_m", "ta_m2", "cn"))


def test_errors_arriving_while_stopping_are_recorded_and_counted(tmp_path, monkeypatch):
    """A run that fails after the stop began is an error like any other: recorded and counted."""
    import twin.apps.campaign as campaign_mod
    from twin.apps.campaign import run_runs
    from twin.servo import StopFlag

    from twin import __version__
    from twin.campaignfile import config_hash

    spec = parse_campaign(DOC, "tiny.yaml")
    every = expand(spec)
    runs = every[:3]
    meta = {"config_json": spec.to_dict(), "config_path": spec.source, "name": spec.name, "kind": "campaign",
            "n_runs": len(every), "run_order": [r.run_id for r in every], "twin_version": __version__}
    stop = StopFlag()
    answers = {runs[0].run_id: (None, "RuntimeError: first"), runs[1].run_id: (None, "RuntimeError: while stopping"),
               runs[2].run_id: (None, None)}                          # cancelled by the stop

    class FakeBackend:
        workers, capacity = 1, 3

        def __init__(self, *a):
            self.stopped = False

        def submit(self, run, out_dir):
            return run.run_id

        def wait(self, handles, timeout):
            return handles if self.stopped else handles[:1]

        def result(self, h):
            if h == runs[0].run_id:
                stop.set("SIGINT")                                     # the stop arrives with the first result
            return answers[h]

        def stop(self, handles):
            self.stopped = True

        def close(self):
            pass

    monkeypatch.setattr(campaign_mod, "_PoolBackend", FakeBackend)
    rep = run_runs(tmp_path / "out", every, runs, config_hash(spec, None), meta, progress=False, stop=stop)
    assert rep.stopped_by and rep.n_errors == 2 and rep.n_done_now == 0
    with CampaignStore.open_read(tmp_path / "out") as st:
        errs = {r["run_id"]: r["error"] for r in st.rows("error")}
    assert errs == {runs[0].run_id: "RuntimeError: first", runs[1].run_id: "RuntimeError: while stopping"}


def test_pose_sampling_weights_boxes_by_their_volume_inside_the_height_band():
    """Desired poses are uniform over the free space inside poses.height_m: a box is chosen with
    probability ∝ its volume clipped to the band (a box wholly outside the band never)."""
    import dataclasses

    from twin.apps.campaign import _FreeSpace, sample_poses

    spec = parse_campaign(dict(DOC, n_poses=400), "tiny.yaml")
    spec = dataclasses.replace(spec, poses=dataclasses.replace(spec.poses, min_separation_m=0.0))
    tall = ([0.0, 0.0, 0.0], [1.0, 1.0, 10.0])       # 10 m³, 1 m³ inside the 1-2 m band
    flat = ([2.0, 0.0, 1.0], [3.0, 1.0, 2.0])        # 1 m³, all inside
    above = ([4.0, 0.0, 3.0], [9.0, 9.0, 9.0])       # 243 m³, none inside
    space = _FreeSpace([tall, flat, above], ([-10.0] * 3, [20.0] * 3), lambda p: 5.0, lambda T, d: 5.0)
    xs = np.array([d[0] for d, _ in sample_poses(spec, space)])
    assert np.all(xs < 3.0)                                              # never in the box above the band
    share_tall = float(np.mean(xs < 1.0))
    assert abs(share_tall - 0.5) < 0.1, share_tall                       # 1 : 1, not 10 : 1
