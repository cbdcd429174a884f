"""The arm's visual geometry is Doosan's meshes (robots/a0509/README.md "Visual meshes"): every arm
link carries its meshes in PyBullet and in the Rerun recording, both renderers draw and mask them
(tests/test_self_mask.py compares the two masks pixel by pixel), and the blue finish changes
colours only."""

import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from twin.calib import load_rig
from twin.validate import FieldError
from twin.world import tiny_shapes
from twin.world.assembly import open_world
from twin.world.catalog import check_overrides
from twin.world.gl_renderer import gl_available
from twin.world.robot import URDF_RELATIVE, robots_dir, urdf_with_finish
from twin.world.settings import RenderSettings

#: Doosan's meshes per link (../shared facts, section 4), A0509_2_1 split into tube and logo.
LINK_MESHES = {"base_link": ["0_0"], "link_1": ["1_0", "1_1", "1_2"], "link_2": ["2_0", "2_1", "2_1_mark", "2_2"],
               "link_3": ["3_0", "3_1"], "link_4": ["4_0", "4_1"], "link_5": ["5_0", "5_1"], "link_6": ["6_0"]}
URDF = robots_dir() / URDF_RELATIVE


def _visuals(path):
    """{link name: [(mesh file name, scale, rgba)]} of the arm links as PyBullet loaded ``path``."""
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        names = {-1: "base_link"}
        names.update({i: p.getJointInfo(body, i, physicsClientId=cid)[12].decode()
                      for i in range(p.getNumJoints(body, physicsClientId=cid))})
        out = {}
        for v in p.getVisualShapeData(body, physicsClientId=cid):
            out.setdefault(names[v[1]], []).append((v[4].decode(), tuple(np.round(v[3], 9)), tuple(np.round(v[7], 6))))
        return out
    finally:
        p.disconnect(cid)


def test_every_arm_link_carries_its_doosan_meshes():
    vis = _visuals(URDF)
    for link, meshes in LINK_MESHES.items():
        files = [f for f, _, _ in vis[link]]
        assert [f.rsplit("/", 1)[-1] for f in files] == [f"A0509_{m}.stl" for m in meshes], link
        for f, scale, _ in vis[link]:
            assert scale == (0.001, 0.001, 0.001)                       # raw vertices in mm
            V, _, _ = tiny_shapes.load_stl(URDF.parent / f)            # a binary STL both renderers read
            assert 50 < len(V) // 3 < 2000
    # the camera rig keeps its own primitives
    assert all("A0509" not in f for link in ("camera_mount", "camera_body", "lens_c1", "lens_c2")
               for f, _, _ in vis.get(link, []))


def test_mesh_outlines_fit_the_link_frames():
    """Each link's decimated meshes span Doosan's collision-mesh AABB of that link (facts section 4,
    within 2 mm): they sit in the right frames at the right scale."""
    aabb = {"base_link": ((-0.0910, -0.0910, 0.0), (0.0910, 0.0910, 0.0945)),
            "link_2": ((-0.0607, -0.0611, 0.0805), (0.4697, 0.0611, 0.2509)),
            "link_4": ((-0.0504, -0.0452, -0.3088), (0.0504, 0.2190, 0.0502)),
            "link_6": ((-0.0434, -0.0434, -0.0660), (0.0434, 0.0434, 0.0))}
    for link, (lo, hi) in aabb.items():
        V = np.vstack([tiny_shapes.load_stl(URDF.parent / "meshes" / f"A0509_{m}.stl")[0] for m in LINK_MESHES[link]])
        assert np.allclose(V.min(axis=0) * 1e-3, lo, atol=2e-3) and np.allclose(V.max(axis=0) * 1e-3, hi, atol=2e-3)


def test_collision_model_is_not_the_meshes():
    root = ET.parse(URDF).getroot()
    for link in root.iter("link"):
        for col in link.findall("collision"):
            assert next(iter(col.find("geometry"))).tag in ("box", "cylinder", "capsule")


@pytest.mark.parametrize("renderer", ["tiny"] + (["gl"] if gl_available() else []))
def test_blue_finish_changes_the_arms_colours_only(renderer, tmp_path, monkeypatch):
    with monkeypatch.context() as m:
        m.setenv("TWIN_CACHE_DIR", str(tmp_path))
        blue = urdf_with_finish(URDF, "blue")
    assert blue.parent == tmp_path / "robots" and urdf_with_finish(URDF, "white") == URDF
    white_vis, blue_vis = _visuals(URDF), _visuals(blue)
    changed = set()
    for link in white_vis:
        for (fw, sw, cw), (fb, sb, cb) in zip(white_vis[link], blue_vis[link], strict=True):
            assert fb.endswith(fw) and sw == sb
            if cw != cb:
                changed.add(fw.rsplit("/", 1)[-1])
                assert cw == (1, 1, 1, 1) and cb == pytest.approx((0.1384, 0.188, 0.2384, 1))
    assert changed == {f"A0509_{m}.stl" for m in ("1_1", "2_0", "2_1", "2_2", "3_1", "4_0", "4_1", "5_1")}
    # same pixels marked, the image changes only where the arm is
    rig = load_rig(width=64)
    out = {}
    for finish in ("white", "blue"):
        with open_world("lab", 0, overrides={"arm_finish": finish}, robot=True, cameras=rig.cameras,
                        T_flange_lens=rig.T_flange_camera, settings=RenderSettings(renderer=renderer)) as w:
            assert w.robot.finish == finish and w.robot.urdf_path == URDF
            w.robot.set_joint_positions(w.robot.named_configuration("ready"))
            out[finish] = w.render(w.robot.flange_pose(), robot_mask=True)
    for a, b in zip(out["white"], out["blue"]):
        assert a.robot_mask.sum() > 50 and np.array_equal(a.robot_mask, b.robot_mask)
        differs = a.image != b.image
        assert differs.any() and not (differs & ~a.robot_mask).any()
        assert b.image[a.robot_mask & a.mask].mean() < a.image[a.robot_mask & a.mask].mean()


def test_unknown_finish_is_refused(tmp_path, monkeypatch):
    with pytest.raises(FieldError, match="arm_finish: expected one of white, blue, got 'pink'"):
        check_overrides("lab", {"arm_finish": "pink"})
    with pytest.raises(ValueError, match="arm finish 'pink'"):
        urdf_with_finish(URDF, "pink")
    bare = tmp_path / "bare.urdf"
    bare.write_text('<robot name="r"><material name="m"><color rgba="1 1 1 1"/></material><link name="a"/></robot>')
    with pytest.raises(ValueError, match="no material has a '_blue' variant"):
        urdf_with_finish(bare, "blue")


def test_rerun_recording_holds_the_arm_meshes_in_the_finish(tmp_path, monkeypatch):
    """The Rerun sink logs the painted URDF through the viewer's loader: every arm mesh as an STL
    asset in its link, the shells in the finish's colour (Rerun takes URDF colours as linear)."""
    from types import SimpleNamespace

    from tests.helpers import rrd_chunks
    from twin.sinks.rerun_sink import RerunSink
    from twin.world.robot import ARM_JOINT_NAMES

    monkeypatch.setenv("TWIN_CACHE_DIR", str(tmp_path))
    img = np.full((16, 16), 100.0, np.float32)
    info = SimpleNamespace(desired_images=[img, img], T_world_desired=np.eye(4), T_world_start=np.eye(4))
    albedo = {}
    for finish in ("white", "blue"):
        path = tmp_path / f"{finish}.rrd"
        sink = RerunSink(path, name=finish, robot={"urdf_path": urdf_with_finish(URDF, finish), "T_world_base": np.eye(4),
                                                   "joint_names": list(ARM_JOINT_NAMES)})
        sink.on_start(info)
        sink.on_end(SimpleNamespace(T_world_final=np.eye(4), outcome="converged", reason="test"))
        chunks = rrd_chunks(path)
        assert not [r for c in chunks if c["entity"] == "/events" for r in c["rows"] if "URDF not logged" in str(r)]
        assets = {c["entity"].split("visual_geometries/")[-1]: r for c in chunks for r in c["rows"]
                  if "visual_geometries" in c["entity"] and "Asset3D:blob" in r}
        for link, meshes in LINK_MESHES.items():
            for k in range(len(meshes)):
                assert assets[f"{link}/visual_{k}"]["Asset3D:media_type"] == "[model/stl]"
        albedo[finish] = {e: r["Asset3D:albedo_factor"] for e, r in assets.items()}
    changed = {e for e in albedo["white"] if albedo["white"][e] != albedo["blue"][e]}
    assert changed == {"link_1/visual_1", "link_2/visual_0", "link_2/visual_1", "link_2/visual_3", "link_3/visual_1",
                       "link_4/visual_0", "link_4/visual_1", "link_5/visual_1"}
    assert albedo["white"]["link_1/visual_1"] == f"[{0xFFFFFFFF}]"
