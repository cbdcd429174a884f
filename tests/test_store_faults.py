"""The campaign store checks what it reads and says truthfully what is wrong: tampered rows are
named, left out of every number and run again on --resume; a tampered meta table is refused; a
read-only or full store is called so (and read where it can be); the configuration hash covers
the calibration's contents, and a campaign without a readable calibration is refused up front.

Read-only and full stores are real: a small tmpfs, remounted read-only (root ignores permission
bits); where mounting is not permitted those tests are skipped and say why."""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
import sqlite3
import subprocess
import uuid
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from tests.test_campaign import DOC as CAMPAIGN_DOC
from tests.test_campaign import write
from twin.apps.campaign import expand, expand_campaign, load_campaign, run_campaign, run_identities
from twin.campaign_store import DB_NAME, CampaignStore, CampaignStoreError, _lock, run_index
from twin.cli import cli

REPO = Path(__file__).resolve().parent.parent
#: one pose: 9 runs; the stores below hold the first 3 (W = 40, 30 iterations: ~2 s).
DOC = dict(CAMPAIGN_DOC, n_poses=1)
N_RUNS = 9
ROW = ("run_id, seq, pose, difficulty, method, status, outcome, cs, tl_m, ta_m2, cn_mean, cn_start, iterations, "
       "final_t_mm, final_r_deg, initial_t_mm, initial_r_deg, wall_time_s, finished_at, summary_json, error, "
       "violation_kind, sample, experiment, unknowns_json")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """(campaign file, a store of its first 3 runs), made once; tests tamper with copies."""
    d = tmp_path_factory.mktemp("store")
    cfg = write(d, DOC)
    run_campaign(cfg, out=d / "out", workers=1, limit=3, progress=False)
    return cfg, d / "out"


def _copy(made, tmp_path, sql: str | None = None) -> Path:
    out = tmp_path / "out"
    shutil.copytree(made[1], out)
    if sql:
        with contextlib.closing(sqlite3.connect(out / DB_NAME)) as c:
            c.executescript(sql)
            c.commit()
    return out


def _one_line(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "Traceback" not in res.output, res.output
    return lines[0]


# (name, SQL, the row left out, does --resume run it again)
TAMPERED_ROWS = [
    ("cn_mean 999", "UPDATE runs SET cn_mean = 999 WHERE seq = 0", "p01-d1-dhpvs", True),
    ("cn_mean null", "UPDATE runs SET cn_mean = NULL WHERE seq = 0", "p01-d1-dhpvs", True),
    ("difficulty d1 -> d3", "UPDATE runs SET difficulty = 'd3' WHERE seq = 0", "p01-d1-dhpvs", True),
    ("pose 'abc'", "UPDATE runs SET pose = 'abc' WHERE seq = 1", "p01-d1-hpvs-c1", True),
    ("method swapped", "UPDATE runs SET method = 'hpvs-c2' WHERE seq = 1", "p01-d1-hpvs-c1", True),
    ("iterations negative", "UPDATE runs SET iterations = -4 WHERE seq = 2", "p01-d1-hpvs-c2", True),
    ("cs 2", "UPDATE runs SET cs = 2 WHERE seq = 2", "p01-d1-hpvs-c2", True),
    ("unknown outcome", "UPDATE runs SET outcome = 'won' WHERE seq = 2", "p01-d1-hpvs-c2", True),
    ("final error infinite", "UPDATE runs SET final_t_mm = 9e999 WHERE seq = 2", "p01-d1-hpvs-c2", True),
    ("seq moved", "UPDATE runs SET seq = 7 WHERE seq = 2", "p01-d1-hpvs-c2", True),
    ("run id outside the run order",
     f"INSERT INTO runs ({ROW}) SELECT 'p09-d1-dhpvs', 99, {ROW.split(', ', 2)[2]} FROM runs WHERE seq = 0",
     "p09-d1-dhpvs", False),
]


@pytest.mark.parametrize("name, sql, bad, rerun", TAMPERED_ROWS, ids=[t[0] for t in TAMPERED_ROWS])
def test_a_tampered_row_is_named_left_out_and_run_again(made, tmp_path, name, sql, bad, rerun):
    cfg, _ = made
    out = _copy(made, tmp_path, sql)
    with CampaignStore.open_read(out) as st:
        invalid = dict(st.invalid_rows())
        assert list(invalid) == [bad], invalid
        assert bad not in st.done_ids() and len(st.rows("done")) == (3 if not rerun else 2)
    res = CliRunner().invoke(cli, ["table", str(out), "--no-png"])
    assert res.exit_code == 0 and "Traceback" not in res.output, res.output
    assert f"{3 if not rerun else 2} of {N_RUNS} runs done, 1 rows left out as not whole ({bad}: " in res.output
    assert "999.00" not in res.output
    csv = (out / "table.csv").read_text().splitlines()
    dhpvs_d1 = next(ln for ln in csv if ln.startswith("dhpvs,d1,"))
    assert dhpvs_d1.split(",")[2] == ("0" if bad == "p01-d1-dhpvs" else "1"), dhpvs_d1   # n_runs of the cell
    from twin import api

    (row,) = [r for r in api.read_results(out, frame=False) if r["run_id"] == bad]
    assert row["status"] == "error" and "cannot be trusted" in row["error"]
    rep = run_campaign(cfg, out=out, workers=1, limit=3, resume=True, progress=False)
    assert rep.n_done_now == (1 if rerun else 0) and rep.n_done_before == (2 if rerun else 3)
    with CampaignStore.open_read(out) as st:
        assert len(st.rows("done")) == 3 and [r for r, _ in st.invalid_rows()] == ([] if rerun else [bad])


def test_the_ensemble_report_names_a_tampered_row_and_leaves_it_out(tmp_path):
    from twin.apps.campaign import campaign_ensemble
    from twin.apps.ensemble_report import build_report

    doc = dict(DOC, difficulties={"d1": DOC["difficulties"]["d1"]})    # 3 runs per sample
    out = tmp_path / "ens"
    campaign_ensemble(write(tmp_path, doc), 1, out, workers=1, progress=False)
    with contextlib.closing(sqlite3.connect(out / DB_NAME)) as c:
        c.execute("UPDATE runs SET cs = 2 WHERE seq = 1")
        c.commit()
    head = build_report(out, png=False)
    md = (out / "ensemble.md").read_text()
    assert "2 of 3 runs done, 1 rows left out as not whole (k001-p01-d1-hpvs-c1: column cs (2)" in md, md[:600]
    assert "k001-p01-d1-hpvs-c1" not in (out / "runs.csv").read_text() and head


TAMPERED_META = [
    ("config_json [1,2]", "UPDATE meta SET value = '[1,2]' WHERE key = 'config_json'", "field 'config_json'"),
    ("emptied meta", "DELETE FROM meta", "its meta table is not whole"),
    ("store_format 1.5", "UPDATE meta SET value = '1.5' WHERE key = 'store_format'", "store format 1.5"),
    ("n_runs null", "UPDATE meta SET value = 'null' WHERE key = 'n_runs'", "field 'n_runs'"),
    ("run order cut", "UPDATE meta SET value = '[\"p01-d1-dhpvs\"]' WHERE key = 'run_order'", "field 'n_runs'"),
    ("run order edited", "UPDATE meta SET value = replace(value, 'p01-d2-dhpvs', 'p01-d2-hpvs') WHERE key = "
                         "'run_order'", "field 'run_order'"),
    ("unknown kind", "INSERT OR REPLACE INTO meta VALUES ('kind', 'party')", "field 'kind'"),
]


@pytest.mark.parametrize("name, sql, message", TAMPERED_META, ids=[t[0] for t in TAMPERED_META])
def test_a_tampered_meta_table_is_refused_in_one_line(made, tmp_path, name, sql, message):
    cfg, _ = made
    out = _copy(made, tmp_path, sql)
    before = (out / DB_NAME).read_bytes()
    for args in (["table", str(out), "--no-png"],
                 ["campaign", str(cfg), "--resume", "--out", str(out), "--limit", "4", "--workers", "1"]):
        line = _one_line(CliRunner().invoke(cli, args))
        assert message in line and DB_NAME in line, line
    assert (out / DB_NAME).read_bytes() == before


def test_the_run_order_derived_from_the_meta_is_the_expansion(tmp_path):
    """The store's view of which run id is which pose, difficulty, method and sample is the
    expansion's, for a campaign and a campaign ensemble (a replay ensemble: tests/test_ensemble.py
    reads its stores through the same check)."""
    spec = load_campaign(write(tmp_path, DOC))
    runs = expand(spec)
    meta = {"config_hash": "0" * 64, "config_json": spec.to_dict(), "n_runs": len(runs),
            "run_order": [r.run_id for r in runs]}
    assert run_index(meta) == run_identities(runs)
    ens = expand_campaign(spec, 2, seed=3)
    meta_e = dict(meta, kind="campaign-ensemble", ensemble={"k": 2}, n_runs=len(ens), run_order=[r.run_id for r in ens])
    assert run_index(meta_e) == run_identities(ens)
    with pytest.raises(CampaignStoreError, match="field 'run_order'"):
        run_index(dict(meta_e, ensemble={"k": 3}))


def test_replay_ensemble_run_order_is_the_expansion(tmp_path):
    from tests.test_ensemble import write as write_run
    from twin.apps.ensemble import expand_replay
    from twin.runfile import load_run

    spec = load_run(write_run(tmp_path))
    runs = expand_replay([spec], 3, seed=2)
    ens = {"k": 3, "experiments": [{"experiment": spec.experiment, "methods": list(spec.methods)}]}
    meta = {"kind": "replay-ensemble", "config_hash": "0" * 64, "config_json": ens, "ensemble": ens,
            "n_runs": len(runs), "run_order": [r.run_id for r in runs]}
    assert run_index(meta) == run_identities(runs)


# ---------------------------------------------------------------------------------- the disk
@pytest.fixture
def tmpfs(tmp_path):
    """mount(size) -> a fresh tmpfs directory; ro(path) remounts it read-only. Skips where the
    machine does not let the tests mount (not root, or no CAP_SYS_ADMIN in a container)."""
    mounted = []

    def mount(size="2m"):
        d = tmp_path / f"mnt-{uuid.uuid4().hex[:6]}"
        d.mkdir()
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN): {r.stderr.strip() or r.returncode}")
        mounted.append(d)
        return d

    def ro(d):
        r = subprocess.run(["mount", "-o", "remount,ro", str(d)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot remount the tmpfs read-only: {r.stderr.strip()}")

    yield mount, ro
    for d in mounted:
        if subprocess.run(["umount", str(d)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(d)], capture_output=True)   # a file still open: detach it


def _fill(d: Path) -> None:
    """Fill the file system of ``d`` to the last byte."""
    import os

    fd = os.open(d / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        for size in (1 << 16, 512, 1):
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"\0" * size)
    finally:
        os.close(fd)
    assert os.statvfs(d).f_bavail == 0


def test_a_read_only_store_is_read_and_its_resume_refused_in_one_line(made, tmpfs):
    mount, ro = tmpfs
    cfg, src = made
    d = mount("4m")
    shutil.copytree(src, d / "out")
    ro(d)
    out = d / "out"
    with CampaignStore.open_read(out) as st:
        assert len(st.rows("done")) == 3 and st.invalid_rows() == []
    from twin import api

    assert [r["status"] for r in api.read_results(out, frame=False)] == ["done"] * 3
    line = _one_line(CliRunner().invoke(cli, ["table", str(out)]))   # its files cannot be written there
    assert "table.md" in line and "read-only" in line, line
    line = _one_line(CliRunner().invoke(cli, ["campaign", str(cfg), "--resume", "--out", str(out), "--limit", "4"]))
    assert "cannot resume: read-only" in line and "not a campaign results database" not in line, line
    line = _one_line(CliRunner().invoke(cli, ["campaign", str(cfg), "--out", str(d / "new"), "--limit", "1"]))
    assert "read-only" in line, line


def test_a_read_only_store_with_a_pending_log_says_what_to_do(made, tmp_path, tmpfs):
    mount, ro = tmpfs
    _, src = made
    live = tmp_path / "live"
    shutil.copytree(src, live)
    c = sqlite3.connect(live / DB_NAME, isolation_level=None)   # a writer that has not ended: its log is pending
    c.execute("PRAGMA journal_mode=WAL")
    c.execute("INSERT OR REPLACE INTO meta VALUES ('note', '\"pending\"')")
    d = mount("4m")
    shutil.copytree(live, d / "out")
    c.close()
    (d / "out" / f"{DB_NAME}-shm").unlink()
    assert (d / "out" / f"{DB_NAME}-wal").stat().st_size > 0
    ro(d)
    with pytest.raises(CampaignStoreError, match="write-ahead log .* copy the directory somewhere writable"):
        CampaignStore.open_read(d / "out")


def test_a_full_disk_store_lock_and_resume_are_one_line(made, tmpfs):
    mount, _ = tmpfs
    cfg, src = made
    d = mount("2m")
    shutil.copytree(src, d / "out")
    (d / "fresh").mkdir()
    _fill(d)
    fd = _lock(d / "fresh")   # the pid note cannot be written: the lock holds all the same
    try:
        with pytest.raises(CampaignStoreError, match="another campaign is writing this directory"):
            _lock(d / "fresh")
    finally:
        import os

        os.close(fd)
    out = d / "out"
    with CampaignStore.open_read(out) as st:   # reading needs no space
        assert len(st.rows("done")) == 3
    line = _one_line(CliRunner().invoke(cli, ["campaign", str(cfg), "--resume", "--out", str(out), "--limit", "4"]))
    assert "no space left on the device" in line and "not a campaign results database" not in line, line
    line = _one_line(CliRunner().invoke(cli, ["campaign", str(cfg), "--out", str(d / "new"), "--limit", "1"]))
    assert "no space left on the device" in line, line
    assert not (d / "new" / DB_NAME).exists()   # nothing half-made: the next try is not told to --resume
    with CampaignStore.open_read(out) as st:
        assert len(st.rows("done")) == 3


def test_a_path_component_too_long_is_one_line(made, tmp_path):
    cfg, _ = made
    long = tmp_path / ("x" * 300)
    for args in (["campaign", str(cfg), "--out", str(long), "--limit", "1"],
                 ["campaign", str(cfg), "--out", str(long / "sub"), "--limit", "1", "--resume"],
                 ["table", str(long)]):
        line = _one_line(CliRunner().invoke(cli, args))
        assert "too long" in line, line


# ---------------------------------------------------------------------------------- the inputs
def _other_calibration(tmp_path) -> Path:
    doc = yaml.safe_load((REPO / "calib" / "insta360_one_x2.yaml").read_text())
    doc["lenses"][1]["intrinsics"]["xi"] = 1.2023
    p = tmp_path / "other-calib.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def test_resume_under_another_calibration_is_refused(made, tmp_path, monkeypatch):
    cfg, _ = made
    out = _copy(made, tmp_path)
    same = tmp_path / "same-calib.yaml"      # the same contents elsewhere: the same configuration
    shutil.copy(REPO / "calib" / "insta360_one_x2.yaml", same)
    monkeypatch.setenv("TWIN_CALIB", str(same))
    rep = run_campaign(cfg, out=out, workers=1, limit=3, resume=True, progress=False)
    assert rep.n_done_before == 3 and rep.n_done_now == 0
    monkeypatch.setenv("TWIN_CALIB", str(_other_calibration(tmp_path)))
    with pytest.raises(CampaignStoreError, match="different campaign configuration"):
        run_campaign(cfg, out=out, workers=1, limit=4, resume=True, progress=False)
    with CampaignStore.open_read(out) as st:
        assert len(st.rows("done")) == 3


def test_the_config_hash_covers_the_contents_of_calibration_and_scene(tmp_path, monkeypatch):
    from twin.apps.campaign import config_hash
    from twin.runfile import input_digests

    spec = load_campaign(write(tmp_path, DOC))
    h = config_hash(spec)
    monkeypatch.setenv("TWIN_CALIB", str(_other_calibration(tmp_path)))
    assert config_hash(spec) != h
    monkeypatch.delenv("TWIN_CALIB")
    house = dataclasses.replace(spec, scene="house")
    assert config_hash(house) != h and {"calib", "scene/house.yaml"} <= set(input_digests(None, "house", False))
    robot = input_digests(None, "lab", True)
    assert "robot/a0509.urdf" in robot and any(k.startswith("robot/meshes/") for k in robot)


@pytest.mark.parametrize("calib", ["missing", "not a calibration"])
def test_a_campaign_without_a_readable_calibration_is_refused_up_front(tmp_path, monkeypatch, calib):
    cfg = write(tmp_path, DOC)
    path = tmp_path / "calib.yaml"
    if calib != "missing":
        path.write_text("lenses: 3\n")
    monkeypatch.setenv("TWIN_CALIB", str(path))
    out = tmp_path / "out"
    for args in (["campaign", str(cfg), "--out", str(out), "--limit", "1"],
                 ["campaign", str(cfg), "--out", str(out), "--ensemble", "1"]):
        line = _one_line(CliRunner().invoke(cli, args))
        assert "calib.yaml" in line, line
    assert not (out / DB_NAME).exists()
