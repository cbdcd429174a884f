"""The Rerun sink's background writer: same file as in-line writing, errors surface at on_end."""

import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from twin.records import PoseError, StepRecord
from twin.sinks.rerun_sink import RerunSink


def _info():
    img = np.full((32, 32), 100.0, np.float32)
    return SimpleNamespace(desired_images=[img, img], T_world_desired=np.eye(4), T_world_start=np.eye(4))


def _record(i):
    img = np.full((32, 32), 100.0 + i, np.float32)
    return StepRecord(iteration=i, time_s=i / 30, T_world_rig=np.eye(4), error=PoseError((0, 0, 0), (0, 0, 0), 0.0, 0.0),
                      cost=float(i), cond=1.5, v_rig=np.zeros(6), images=[img, img])


def _result():
    return SimpleNamespace(T_world_final=np.eye(4), outcome="converged", reason="test")


@pytest.mark.parametrize("background", [True, False])
def test_recording_verifies(tmp_path, background):
    path = tmp_path / "rec.rrd"
    sink = RerunSink(path, name="t", background=background)
    logged = []
    original = sink._image

    def spy(entity, img, static=False):
        if entity == "images/c1/current":
            logged.append(float(np.mean(img)))
        original(entity, img, static)

    sink._image = spy
    sink.on_start(_info())
    for i in range(5):
        r = _record(i)
        sink.on_step(r)
        r.images[0][:] = -1.0  # the caller reuses its buffers: the sink must have copied them
    sink.on_end(_result())
    assert logged == [100.0 + i for i in range(5)]
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    subprocess.run([rerun, "rrd", "verify", str(path)], check=True, capture_output=True)


def test_writer_error_is_raised_at_end(tmp_path, monkeypatch):
    sink = RerunSink(tmp_path / "rec.rrd", name="t", background=True)

    def boom(*a, **k):
        raise ValueError("disk full")

    monkeypatch.setattr(sink, "_image", boom)
    sink.on_start(_info())
    sink.on_step(_record(0))
    with pytest.raises(RuntimeError, match="rec.rrd: ValueError: disk full"):
        sink.on_end(_result())
