"""Faults lose nothing: a killed run leaves its last checkpoint (summary, trace) and the recording's
finished segments up to it (`twin repair` joins them); a full disk is one line and leaves the files as they were; campaign stores are
locked against a second writer, checked on --resume, and refused (never overwritten) when corrupt."""

import errno
import hashlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from tests.test_campaign import DOC, write
from twin.apps.campaign import run_campaign
from twin.campaign_store import CampaignStore, CampaignStoreError
from twin.cli import cli
from twin.rundir import read_summary

RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")
SERVO = ["servo", "--plant", "free", "--scene", "analytic", "--desired-pose", "0.3", "0.2", "1.3", "0", "0", "0",
         "--displacement", "0.2", "-0.15", "0.1", "5", "-4", "6", "--width", "48"]


def test_sigkill_mid_run_leaves_the_last_checkpoint_and_a_readable_recording(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", *SERVO, "--gain", "0.05", "--max-iter", "100000",
                             "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 90
    while time.time() < deadline:
        try:
            if read_summary(out).iterations >= 100:
                break
        except Exception:  # noqa: BLE001 - not written yet
            pass
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    s = read_summary(out)                      # a valid summary: the last checkpoint
    assert s.outcome == "incomplete" and s.iterations >= 100 and s.iterations % 50 == 0
    import numpy as np

    with np.load(out / "trace.npz") as tr:
        assert len(tr["iteration"]) == s.iterations
    from twin.sinks.rerun_sink import segments_dir

    parts = sorted(segments_dir(out / "recording.rrd").glob("*.rrd"))
    assert parts and 50 * len(parts) >= s.iterations and not (out / "recording.rrd").exists()
    for p in parts:                            # each segment is a finished recording
        subprocess.run([RERUN, "rrd", "verify", str(p)], check=True, capture_output=True)
    assert CliRunner().invoke(cli, ["repair", str(out)]).exit_code == 0
    subprocess.run([RERUN, "rrd", "verify", str(out / "recording.rrd")], check=True, capture_output=True)


def test_disk_full_is_one_line_and_keeps_the_previous_files(tmp_path, monkeypatch):
    import twin.rundir as rundir

    real = os.replace
    calls = {"n": 0}

    def replace(src, dst):
        calls["n"] += 1
        if calls["n"] > 6:                      # after the first checkpoint and a few files
            os.unlink(src)
            raise OSError(errno.ENOSPC, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(rundir.os, "replace", replace)
    out = tmp_path / "full"
    res = CliRunner().invoke(cli, [*SERVO, "--gain", "0.05", "--max-iter", "400", "--no-record", "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert lines[-1].startswith("twin: error:") and "no space left on the device" in lines[-1]
    assert "Traceback" not in res.output
    s = read_summary(out)                       # the last summary that was written is whole
    assert s.outcome == "incomplete"
    assert not [p for p in out.rglob(".*.tmp")]  # nothing half-written left behind


@pytest.mark.parametrize("verb", ["replay", "servo", "campaign", "bench", "snapshot"])
def test_unwritable_out_is_one_line(tmp_path, verb):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = blocker / "below"
    args = {"replay": ["replay", "1", "--method", "dhpvs", "--width", "32", "--max-iter", "1", "--out", str(out)],
            "servo": [*SERVO, "--max-iter", "1", "--out", str(out)],
            "campaign": ["campaign", str(write(tmp_path, DOC)), "--limit", "1", "--out", str(out)],
            "bench": ["bench", "--section", "control", "--quick", "--out", str(out / "b.json")],
            "snapshot": ["snapshot", "--scene", "house", "--width", "32", "--out", str(out / "s.png")]}[verb]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and "cannot write" in lines[0] and "Traceback" not in res.output, res.output


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


@pytest.mark.parametrize("damage", ["truncated", "random", "no runs table", "a directory"])
def test_corrupt_store_is_refused_and_left_as_it_is(tmp_path, damage):
    cfg = write(tmp_path, DOC)
    out = tmp_path / "out"
    run_campaign(cfg, out=out, workers=1, limit=2, progress=False)
    db = out / "results.sqlite"
    for suffix in ("-wal", "-shm"):
        (out / f"results.sqlite{suffix}").unlink(missing_ok=True)
    if damage == "truncated":
        db.write_bytes(db.read_bytes()[:1500])
    elif damage == "random":
        db.write_bytes(os.urandom(8192))
    elif damage == "no runs table":
        with sqlite3.connect(db) as c:
            c.execute("DROP TABLE runs")
    else:
        db.unlink()
        db.mkdir()
    before = _digest(db)
    for args in (["table", str(out)], ["campaign", str(cfg), "--resume", "--out", str(out), "--limit", "3"]):
        res = CliRunner().invoke(cli, args)
        assert res.exit_code == 2, (args, res.output)
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and "results.sqlite" in lines[0] and "Traceback" not in res.output, res.output
    assert _digest(db) == before


def test_second_writer_is_refused(tmp_path):
    cfg = write(tmp_path, DOC)
    out = tmp_path / "out"
    run_campaign(cfg, out=out, workers=1, limit=1, progress=False)
    holder = CampaignStore.resume(out, json.loads(json.dumps(CampaignStore.open_read(out).meta()["config_hash"])))
    try:
        with pytest.raises(CampaignStoreError, match="another campaign is writing this directory"):
            run_campaign(cfg, out=out, workers=1, limit=2, resume=True, progress=False)
    finally:
        holder.close()
    rep = run_campaign(cfg, out=out, workers=1, limit=2, resume=True, progress=False)   # the lock went with it
    assert rep.n_done_now == 1


def test_resume_redoes_rows_that_are_not_whole(tmp_path):
    cfg = write(tmp_path, DOC)
    out = tmp_path / "out"
    run_campaign(cfg, out=out, workers=1, limit=3, progress=False)
    with sqlite3.connect(out / "results.sqlite") as c:
        c.execute("UPDATE runs SET tl_m = NULL WHERE seq = 0")
        c.execute("UPDATE runs SET summary_json = '{\"format\": \"twin-run/1\"}' WHERE seq = 1")
    with CampaignStore.open_read(out) as store:
        bad = dict(store.invalid_rows())
        assert len(bad) == 2 and store.count("done") == 1
    assert "2 rows left out as not whole" in CliRunner().invoke(cli, ["table", str(out), "--no-png"]).output
    rep = run_campaign(cfg, out=out, workers=1, limit=3, resume=True, progress=False)
    assert rep.n_done_before == 1 and rep.n_done_now == 2
    with CampaignStore.open_read(out) as store:
        assert store.invalid_rows() == [] and store.count("done") == 3


def test_a_failing_sink_does_not_stop_the_others_from_closing(tmp_path):
    from twin import api

    class Boom:
        def on_start(self, info):
            pass

        def on_step(self, record):
            pass

        def on_end(self, result):
            raise RuntimeError("sink failed")

    class After:
        result = None

        def on_start(self, info):
            pass

        def on_step(self, record):
            pass

        def on_end(self, result):
            After.result = result

    run = {"experiment": "sink-fault", "scene": {"name": "analytic"}, "plant": {"kind": "free"},
           "displacement": {"t_m": [0.05, 0, 0], "thetau_deg": [0, 0, 2]}, "methods": ["dhpvs"],
           "camera": {"width": 32}, "loop": {"max_iterations": 3}}
    path = tmp_path / "run.yaml"
    path.write_text(json.dumps(run))
    with pytest.raises(RuntimeError, match="sink failed"):
        api.run(str(path), out=tmp_path / "out", sinks=[Boom(), After()], record=True)
    s = read_summary(tmp_path / "out")
    assert s.outcome == "max_iterations" and s.iterations == 3 and After.result.iterations == 3
    assert subprocess.run([RERUN, "rrd", "verify", str(tmp_path / "out" / "recording.rrd")],
                          capture_output=True).returncode == 0
