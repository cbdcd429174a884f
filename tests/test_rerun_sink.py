"""The Rerun sink's background writer: same file as in-line writing; a writer's error surfaces at
the next hook (the loop then ends the run at once), as one line naming the recording."""

import os
import subprocess
import sys
from dataclasses import replace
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


def test_writer_error_is_raised_at_the_next_hook(tmp_path, monkeypatch):
    from twin.rundir import OutputError

    sink = RerunSink(tmp_path / "rec.rrd", name="t", background=True)

    def boom(*a, **k):
        raise ValueError("disk full")

    monkeypatch.setattr(sink, "_image", boom)
    with pytest.raises(OutputError, match="rec.rrd: cannot record: ValueError: disk full"):
        sink.on_start(_info())
        for i in range(40):   # the writer is behind by at most its queue: the error comes within it
            sink.on_step(_record(i))
    with pytest.raises(OutputError, match="disk full"):
        sink.on_end(_result())


def test_checkpoint_segments_each_verify_and_join(tmp_path):
    from twin.sinks.rerun_sink import segments_dir

    path = tmp_path / "rec.rrd"
    sink = RerunSink(path, name="t", checkpoint_every=3)
    sink.on_start(_info())
    for i in range(7):
        sink.on_step(_record(i))
    parts = sorted(segments_dir(path).glob("*.rrd"))
    assert len(parts) == 2 and not path.exists()       # iterations 0-2 and 3-5, finished
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    for p in parts:
        subprocess.run([rerun, "rrd", "verify", str(p)], check=True, capture_output=True)
    sink.on_end(_result())
    assert path.is_file() and not segments_dir(path).exists()
    subprocess.run([rerun, "rrd", "verify", str(path)], check=True, capture_output=True)


class _Walk:
    """A person's path: x = t, heading 0.1 t (what the scene's PersonPath offers the sink)."""

    def pose_xy_yaw(self, t):
        return float(t), 0.0, 0.1 * float(t)


def _view():
    from twin.world.meshes import box_mesh

    V, I, _, N = box_mesh((0.5, 0.4, 0.3), (0.0, 0.0, 0.3))
    T_crate = np.eye(4)
    T_crate[:3, 3] = [1.0, 2.0, 0.0]
    T_lens = np.eye(4)
    T_lens[:3, 3] = [0.0, 0.0, 0.02]

    def mesh(name, rgb, T, person=None):
        return {"name": name, "vertices": V.astype(np.float32), "normals": N.astype(np.float32),
                "triangles": I.reshape(-1, 3).astype(np.uint32), "rgb": rgb, "T_world_body": T, "person": person}

    return {"robot": None, "T_rig_lenses": [T_lens, np.linalg.inv(T_lens)],
            "scene": {"scene": "test", "meshes": [mesh("crate", (200, 100, 50), T_crate),
                                                  mesh("walker_body", (20, 100, 50), np.eye(4), "walker")],
                      "people": {"walker": {"path": _Walk(), "floor_z": 0.25}}}}


def test_recording_explains_itself(tmp_path):
    """Read back: the blueprint (image grid, 3D cell, time series), the scene's meshes, the people
    moving, the lens frames and the violation marker on every plot at the violation's iteration."""
    from tests.helpers import rrd_chunks
    from twin.records import Violation
    from twin.sinks.rerun_sink import MARKER_GROUPS

    path = tmp_path / "rec.rrd"
    sink = RerunSink(path, name="t")
    info = _info()
    info.view = _view()
    sink.on_start(info)
    viol = Violation("workspace", 3, 0.1, {"bound": "cell_box_x_min", "value": 0.1, "limit": 0.2, "by": 0.1,
                                           "rig_origin": [0.1, 0.0, 0.0]}, None, np.eye(4).tolist())
    for i in range(4):
        r = _record(i)
        sink.on_step(r if i < 3 else replace(r, violation=viol))
    sink.on_end(_result())
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    subprocess.run([rerun, "rrd", "verify", str(path)], check=True, capture_output=True)

    chunks = rrd_chunks(path)
    views = {r["ViewBlueprint:display_name"].strip("[]"): (r["ViewBlueprint:class_identifier"].strip("[]"),
                                                           r["ViewBlueprint:space_origin"].strip("[]"))
             for c in chunks if c["store"] == "Blueprint" for r in c["rows"] if "ViewBlueprint:display_name" in r}
    for lens in ("c1", "c2"):
        for kind in ("current", "desired", "difference"):
            assert views[f"{lens} {kind}"] == ("2D", f"/images/{lens}/{kind}")
    assert views["cell"] == ("3D", "/world")
    assert {o for k, o in views.values() if k == "TimeSeries"} >= {"/error", "/velocity", "/pose_error", "/safety"}

    data = {}
    for c in chunks:
        if c["store"] == "Recording":
            data.setdefault(c["entity"], []).extend(c["rows"])

    def column(entity, name):
        return [r for r in data.get(entity, []) if name in r]

    (crate,) = column("/world/scene/crate", "Mesh3D:vertex_positions")
    assert "iteration" not in crate and crate["Mesh3D:triangle_indices"].startswith("[[0, 2, 3]")
    (where,) = column("/world/scene/crate", "Transform3D:translation")
    assert where["Transform3D:translation"] == "[[1.0, 2.0, 0.0]]"
    assert column("/world/scene/people/walker/walker_body", "Mesh3D:vertex_positions")
    walk = column("/world/scene/people/walker", "Transform3D:translation")
    assert [int(r["iteration"]) for r in walk] == [0, 1, 2, 3]
    assert walk[3]["Transform3D:translation"] == "[[0.1, 0.0, 0.25]]"      # x = t = 3/30 s, on the floor
    assert column("/world/rig/c1", "Transform3D:translation")[0]["Transform3D:translation"] == "[[0.0, 0.0, 0.02]]"
    assert column("/world/desired/c2", "Transform3D:translation")
    for group in MARKER_GROUPS:
        (marker,) = column(f"/{group}/violation", "Scalars:scalars")
        assert marker["iteration"] == "3"
        assert column(f"/{group}/violation", "SeriesPoints:markers")
    assert column("/error/violation", "Scalars:scalars")[0]["Scalars:scalars"] == "[3.0]"   # on the cost curve


def test_a_run_records_its_scene(tmp_path):
    """execute() hands the sink the cell's own geometry: lab_people's walls and furniture, its
    people walking, the lens frames."""
    from tests.helpers import rrd_chunks
    from twin.apps.run import execute
    from twin.runfile import parse_run

    spec = parse_run({"experiment": "rec", "scene": {"name": "lab_people"}, "plant": {"kind": "free"},
                      "displacement": {"t_m": [0.02, 0, 0], "thetau_deg": [0, 0, 2]}, "methods": ["dhpvs"],
                      "camera": {"width": 24}, "loop": {"max_iterations": 3}}, "test-rec")
    execute(spec, "dhpvs", tmp_path / "run", record=True, progress=False)
    chunks = [c for c in rrd_chunks(tmp_path / "run" / "recording.rrd") if c["store"] == "Recording"]
    meshes = {c["entity"] for c in chunks if any("Mesh3D:vertex_positions" in r for r in c["rows"])}
    assert {"/world/scene/wall_north", "/world/scene/floor", "/world/scene/table",
            "/world/scene/people/person_1/person_1_head"} <= meshes
    walking = [r for c in chunks if c["entity"] == "/world/scene/people/person_1" for r in c["rows"]]
    assert sorted(int(r["iteration"]) for r in walking) == [0, 1, 2]
    assert {"/world/rig/c1", "/world/rig/c2", "/world/desired/c1"} <= {c["entity"] for c in chunks}
