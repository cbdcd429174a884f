"""Faults a user's machine throws at a run's outputs, provoked for real: a file-size limit
(RLIMIT_FSIZE), a full disk (a small tmpfs), a read-only file system (a tmpfs remounted ro),
SIGKILL at a seeded random iteration, two writers on one directory, a name too long, a directory
where a file goes. Each ends in one line naming the file and the cause (exit 2), or, for a kill,
leaves the last checkpoint whole: summary, trace and a recording `rerun rrd verify` accepts.

The long randomized version: ``python tools/fault_soak.py --kills 40 --seed 1`` (docs/reliability.md).
"""

import json
import os
import random
import resource
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from twin.cli import cli
from twin.rundir import read_summary
from twin.sinks.rerun_sink import rerun_cli, segments_dir

RUN = {"experiment": "fault", "scene": {"name": "analytic"}, "plant": {"kind": "free"},
       "displacement": {"t_m": [0.2, -0.15, 0.1], "thetau_deg": [5, -4, 6]}, "methods": ["dhpvs"],
       "camera": {"width": 48}, "control": {"gain": 0.05}, "loop": {"max_iterations": 100000, "checkpoint_every": 5}}


def run_file(tmp_path, **loop) -> Path:
    doc = json.loads(json.dumps(RUN))
    doc["loop"].update(loop)
    path = tmp_path / "fault.yaml"
    path.write_text(json.dumps(doc))
    return path


def twin(*args, preexec=None, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "twin.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=preexec, **kw)


def error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]


def verify(path):
    done = subprocess.run([*rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]


def wait_for(pred, timeout=90.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            if pred():
                return True
        except Exception:  # noqa: BLE001 - not written yet
            pass
        time.sleep(0.05)
    raise AssertionError("timed out")


@contextmanager
def tmpfs(path: Path, size: str = "2m", read_only: bool = False):
    """A small tmpfs at ``path`` (skips the test where mounting is not allowed)."""
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN): {r.stderr.strip()[:120]}")
    try:
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True, capture_output=True)
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


# ------------------------------------------------------------------------------------------ kills
def kill_at(tmp_path, target: int, extra_s: float):
    """SIGKILL a replay once its checkpoint has passed ``target`` iterations (plus ``extra_s``);
    returns the run directory."""
    out = tmp_path / "out"
    proc = twin("replay", run_file(tmp_path), "--out", out)
    run = out / "fault-dhpvs"
    try:
        wait_for(lambda: read_summary(run).iterations >= target)
        time.sleep(extra_s)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    return run


@pytest.mark.parametrize("seed", [1, 2])
def test_sigkill_at_a_random_iteration_leaves_a_verifiable_recording(tmp_path, seed):
    rng = random.Random(seed)
    run = kill_at(tmp_path, rng.randint(8, 40), rng.uniform(0.0, 0.4))
    s = read_summary(run)
    assert s.outcome == "incomplete" and s.iterations % 5 == 0
    with np.load(run / "trace.npz") as tr:
        assert len(tr["iteration"]) == s.iterations
    parts = sorted(segments_dir(run / "recording.rrd").glob("*.rrd"))
    assert not (run / "recording.rrd").exists()           # no file that claims to be the whole recording
    assert 5 * len(parts) >= s.iterations                 # a segment is on disk before its checkpoint's summary
    for p in parts:
        verify(p)
    r = subprocess.run([sys.executable, "-m", "twin.cli", "repair", str(run)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    verify(run / "recording.rrd")
    from tests.helpers import rrd_chunks

    its = [int(row["iteration"]) for c in rrd_chunks(run / "recording.rrd") if c["entity"] == "/error/cost"
           for row in c["rows"] if row.get("iteration", "").isdigit()]
    assert its and max(its) >= s.iterations - 1           # the viewer shows the run up to its last checkpoint


# ----------------------------------------------------------------------------- file-size limit
def test_file_size_limit_ends_the_run_at_once_with_an_error_summary(tmp_path):
    limit = 200_000                 # the first recording segment (50 iterations at W = 48) is ~300 kB

    def cap():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "out"
    proc = twin("replay", run_file(tmp_path, max_iterations=400, checkpoint_every=50), "--out", out, preexec=cap)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    lines = error_lines(err)
    assert lines[-1].startswith("twin: error:") and "file too large" in lines[-1] and ".rrd" in lines[-1], err
    assert "Traceback" not in err
    s = read_summary(out / "fault-dhpvs")
    assert s.outcome == "error" and "file too large" in s.reason and s.iterations in (49, 50)   # at once
    assert s.iterations < 400                               # not at the end
    assert not list((out / "fault-dhpvs").rglob(".*.tmp"))


# ---------------------------------------------------------------------------------- full disk
def test_full_disk_is_one_line_and_the_summary_says_error(tmp_path):
    with tmpfs(tmp_path / "small", "512k") as disk:
        proc = twin("replay", run_file(tmp_path, max_iterations=2000, checkpoint_every=50), "--out", disk / "out")
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 2, err
        lines = error_lines(err)
        assert lines[-1].startswith("twin: error:") and "no space left on the device" in lines[-1], err
        assert "Traceback" not in err
        run = disk / "out" / "fault-dhpvs"
        s = read_summary(run)                            # a whole summary: the error one or the last checkpoint
        assert s.outcome in ("error", "incomplete")
        assert not list(run.rglob(".*.tmp"))
        for p in segments_dir(run / "recording.rrd").glob("*.rrd"):
            verify(p)


def test_full_disk_snapshot_and_analyze_leave_no_empty_file(tmp_path):
    src = tmp_path / "run"
    r = CliRunner().invoke(cli, ["replay", str(run_file(tmp_path, max_iterations=3)), "--out", str(src)])
    assert r.exit_code == 0, r.output
    with tmpfs(tmp_path / "tiny", "16k") as disk:
        (disk / "filler").write_bytes(b"x" * 8192)
        for args in (["snapshot", "--scene", "house", "--width", "200", "--out", str(disk / "s.png")],
                     ["analyze", str(src / "fault-dhpvs"), "--out", str(disk / "analysis")]):
            r = CliRunner().invoke(cli, args)
            assert r.exit_code == 2, (args, r.output)
            assert "no space left on the device" in r.output and "Traceback" not in r.output
        assert [p.stat().st_size for p in disk.rglob("*") if p.is_file() and p.name != "filler"] == []


# ---------------------------------------------------------------------------------- read-only
@pytest.mark.parametrize("verb", ["servo", "replay", "snapshot", "analyze"])
def test_read_only_file_system_is_one_line(tmp_path, verb):
    src = tmp_path / "src"
    if verb == "analyze":
        r = CliRunner().invoke(cli, ["replay", str(run_file(tmp_path, max_iterations=2)), "--no-record", "--out",
                                     str(src)])
        assert r.exit_code == 0, r.output
    with tmpfs(tmp_path / "ro", "1m", read_only=True) as ro:
        args = {"servo": ["servo", "--plant", "free", "--scene", "analytic", "--displacement", "0.05", "0", "0", "0",
                          "0", "2", "--width", "32", "--max-iter", "2", "--out", str(ro / "o")],
                "replay": ["replay", str(run_file(tmp_path, max_iterations=2)), "--out", str(ro / "o")],
                "snapshot": ["snapshot", "--scene", "house", "--width", "32", "--out", str(ro / "s.png")],
                "analyze": ["analyze", str(src / "fault-dhpvs"), "--out", str(ro / "a")]}[verb]
        r = CliRunner().invoke(cli, args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip() and ln.startswith("twin:")]
    assert len(lines) == 1 and "read-only file system" in lines[0] and str(ro) in lines[0], r.output
    assert "Traceback" not in r.output


def test_a_directory_where_the_table_goes_and_a_name_too_long(tmp_path):
    from tests.test_campaign import DOC, write
    from twin.apps.campaign import run_campaign

    out = tmp_path / "camp"
    run_campaign(write(tmp_path, DOC), out=out, workers=1, limit=1, progress=False)
    (out / "table.md").mkdir()
    r = CliRunner().invoke(cli, ["table", str(out), "--no-png"])
    assert r.exit_code == 2 and "table.md: cannot write: a directory is in the way" in r.output, r.output
    long = tmp_path / ("x" * 300)
    r = CliRunner().invoke(cli, ["servo", "--plant", "free", "--scene", "analytic", "--displacement", "0.05", "0",
                                 "0", "0", "0", "2", "--width", "32", "--max-iter", "1", "--out", str(long)])
    assert r.exit_code == 2 and "file name too long" in r.output and "Traceback" not in r.output, r.output


# ---------------------------------------------------------------------------------- ownership
def test_a_second_writer_is_refused_with_the_holders_pid(tmp_path):
    out = tmp_path / "out"
    first = twin("replay", run_file(tmp_path), "--out", out)
    try:
        wait_for(lambda: read_summary(out / "fault-dhpvs").iterations >= 5)
        second = twin("replay", run_file(tmp_path), "--out", out)
        _, err = second.communicate(timeout=120)
        assert second.returncode == 2, err
        assert f"another twin process (pid {first.pid}) is writing" in error_lines(err)[-1], err
    finally:
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=60)
    assert first.returncode == 143, err
    run = out / "fault-dhpvs"
    assert read_summary(run).outcome == "interrupted"
    verify(run / "recording.rrd")                          # the first writer's recording, whole


def test_a_reused_directory_keeps_nothing_of_the_earlier_run(tmp_path):
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["replay", str(run_file(tmp_path, max_iterations=3)), "--out", str(out)])
    assert r.exit_code == 0, r.output
    run = out / "fault-dhpvs"
    assert (run / "images" / "final.png").is_file()
    (run / "notes.txt").write_text("mine")
    run_kill = kill_at(tmp_path, 5, 0.0)                     # the same directory, killed after its first checkpoint
    assert run_kill == run
    assert not (run / "images" / "final.png").exists()     # the earlier run's final image is gone ...
    assert not (run / "recording.rrd").exists()
    assert read_summary(run).outcome == "incomplete"
    assert (run / "notes.txt").read_text() == "mine"       # ... what the user put there is kept


# ------------------------------------------------------------------------------------ signals
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_replay_stopped_between_its_methods_exits_with_the_signal(tmp_path, sig, code):
    doc = json.loads(json.dumps(RUN))
    doc["methods"] = ["dhpvs", "hpvs-c1"]
    doc["loop"] = {"max_iterations": 20, "checkpoint_every": 5}
    path = tmp_path / "two.yaml"
    path.write_text(json.dumps(doc))
    out = tmp_path / "out"
    proc = twin("replay", path, "--out", out)
    wait_for(lambda: read_summary(out / "fault-dhpvs").outcome != "incomplete")
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert (out / "replay.md").is_file()                   # the outputs were written before it exited


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_verb_without_a_run_exits_with_the_signal(tmp_path, sig, code):
    proc = twin("snapshot", "--scene", "house", "--width", "1600", "--out", tmp_path / "s.png")
    for line in proc.stderr:                                # pybullet is imported when the world opens
        if "pybullet build time" in line:
            break
    time.sleep(1.0)                                         # in the render (W = 1600: ~20 s more)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and not (tmp_path / "s.png").exists()


# -------------------------------------------------------------------------------------- width
@pytest.mark.parametrize("verb", ["servo", "snapshot"])
def test_a_width_beyond_the_widest_atlas_is_one_line(tmp_path, verb):
    from twin.world.renderer import WIDTH_MAX_PX

    args = {"servo": ["servo", "--plant", "free", "--scene", "analytic", "--displacement", "0.05", "0", "0", "0",
                      "0", "2", "--max-iter", "1", "--out", str(tmp_path / "o")],
            "snapshot": ["snapshot", "--out", str(tmp_path / "s.png")]}[verb]
    r = CliRunner().invoke(cli, [*args, "--width", str(WIDTH_MAX_PX + 1)])
    assert r.exit_code == 2 and f"{WIDTH_MAX_PX}" in r.output and "Traceback" not in r.output, r.output


def test_the_final_summary_is_written_after_the_recording_is_whole(tmp_path, monkeypatch):
    """The order that makes a kill at any moment safe: when a summary that says the run ended is
    written, recording.rrd is already joined and verifies (a kill between the two leaves the
    checkpoint summary, 'incomplete')."""
    import twin.sinks.summary as summary_sink
    from twin.apps.run import execute
    from twin.runfile import load_run

    seen = []
    real = summary_sink.write_summary

    def spy(run_dir, s):
        rec = run_dir / "recording.rrd"
        seen.append((s.outcome, rec.is_file()))
        if s.outcome != "incomplete":
            verify(rec)
        return real(run_dir, s)

    monkeypatch.setattr(summary_sink, "write_summary", spy)
    s = execute(load_run(run_file(tmp_path, max_iterations=12)), "dhpvs", tmp_path / "o", progress=False)
    assert s.outcome == "max_iterations"
    assert seen == [("incomplete", False), ("incomplete", False), ("max_iterations", True)]
