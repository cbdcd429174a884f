"""Scenes: every scene builds headless, parameters from data, geometry helpers, scripted people,
light schedule, clearance queries."""

import json

import numpy as np
import pybullet as p
import pytest

from twin.world.scenes import (
    SCENE_NAMES,
    PersonPath,
    SceneError,
    box_mesh,
    build_scene,
    scene_params,
)


@pytest.fixture()
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def _inside(box, q, tol=1e-9):
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    return bool(np.all(np.asarray(q) >= lo - tol) and np.all(np.asarray(q) <= hi + tol))


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_every_scene_builds_headless(client, name):
    sc = build_scene(client, name, seed=0)
    assert sc.name == name and sc.seed == 0
    for wall in ("floor", "ceiling", "wall_north", "wall_south", "wall_east", "wall_west"):
        assert wall in sc.obstacles
    assert len(sc.obstacles) >= 20
    assert p.getNumBodies(physicsClientId=client) >= len(sc.obstacles)
    json.dumps(sc.describe())  # recordable in run summaries
    # boxes nest: free boxes inside the cell box
    for fb in sc.free_boxes.values():
        assert _inside(sc.cell_box, fb[0]) and _inside(sc.cell_box, fb[1])
    if name == "house":
        assert sc.T_world_base is None and sc.table_top_z is None and sc.table_xy_box is None
        assert len(sc.free_boxes) >= 3
    else:
        T = sc.T_world_base
        assert T.shape == (4, 4) and np.isclose(T[2, 3], sc.table_top_z)
        (x0, y0), (x1, y1) = sc.table_xy_box
        assert x0 < T[0, 3] < x1 and y0 < T[1, 3] < y1
        # the base sits on the top: just above it is free, just below is inside the table
        assert sc.clearance(T[:3, 3] + [0, 0, 0.01]) == pytest.approx(0.01, abs=2e-3)
        assert sc.clearance(T[:3, 3] - [0, 0, 0.02]) < 0


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_free_boxes_have_clearance(client, name):
    sc = build_scene(client, name, seed=0)
    rng = np.random.default_rng(0)
    for room, (lo, hi) in sc.free_boxes.items():
        pts = rng.uniform(lo, hi, size=(25, 3))
        pts = np.vstack([pts, lo, hi])  # corners too
        d = [sc.clearance(q) for q in pts]
        assert min(d) > 0.2, f"{name}/{room}: clearance {min(d):.3f} m at {pts[int(np.argmin(d))]}"


def test_clearance_is_a_distance(client):
    sc = build_scene(client, "lab", seed=0, objects=[], wall_items=[], robot_mount=None)
    lo, hi = sc.cell_box
    # 1.0 m from the floor, far from walls: nearest obstacle is the floor
    assert sc.clearance([0.0, 0.0, 1.0]) == pytest.approx(1.0, abs=2e-3)
    assert sc.clearance([2.5, 0.0, 1.5]) == pytest.approx(0.5, abs=2e-3)  # east wall at x = 3
    assert sc.clearance([3.05, 0.0, 1.5]) < 0  # inside the wall
    assert sc.clearance([0.0, 0.0, 1.0], max_distance=0.3) == pytest.approx(0.3)


def test_build_is_deterministic(client):
    a = build_scene(client, "lab", seed=3).describe()
    cid2 = p.connect(p.DIRECT)
    try:
        b = build_scene(cid2, "lab", seed=3).describe()
    finally:
        p.disconnect(cid2)
    assert a == b


def test_overrides_and_errors(client):
    sc = build_scene(client, "lab", seed=1, light={"ambient": 0.45}, objects=[])
    assert sc.light_at(0).ambient == 0.45
    assert "shelf_1" not in sc.obstacles and "poster_n1" in sc.obstacles
    assert sc.spec == ("lab", 1, {"light": {"ambient": 0.45}, "objects": []})
    with pytest.raises(SceneError, match="unknown scene"):
        build_scene(client, "castle")
    # lab_people extends lab
    pp = scene_params("lab_people")
    assert len(pp["people"]) == 4 and pp["robot_mount"] == scene_params("lab")["robot_mount"]


def test_hall_light_schedule(client):
    sc = build_scene(client, "hall", seed=0)
    on = sc.light_at(0)
    sched = sc.params["light_schedule"]
    off_it = min(e["iteration"] for e in sched["events"] if e["state"] == "off")
    on_it = min(e["iteration"] for e in sched["events"] if e["state"] == "on" and e["iteration"] > off_it)
    assert sc.light_at(off_it - 1) == on
    off = sc.light_at(off_it)
    assert off.ambient < on.ambient and off.diffuse < on.diffuse and off.direction == on.direction
    assert sc.light_at(on_it - 1) == off and sc.light_at(on_it) == on
    # no schedule: constant light
    lab = build_scene(client, "lab", seed=0)
    assert lab.light_at(0) == lab.light_at(10_000) and lab.light_at(0).specular == 0.0
    # events without an "off" block (e.g. from a run file): the default dimming
    lab = build_scene(client, "lab", seed=0, light_schedule={"events": [{"iteration": 5, "state": "off"}]})
    assert lab.light_at(5).ambient == pytest.approx(0.5 * lab.light_at(4).ambient)
    assert lab.light_at(5).diffuse == pytest.approx(0.3 * lab.light_at(4).diffuse)


def test_people_move_deterministically_without_collisions(client):
    sc = build_scene(client, "lab_people", seed=0)
    assert sorted(sc.people) == ["person_1", "person_2", "person_3", "person_4"]

    def poses():
        return [p.getBasePositionAndOrientation(bs[0], physicsClientId=client) for _, bs in sc.people.values()]

    sc.set_time(12.5)
    a = poses()
    sc.set_time(3.0)
    sc.set_time(12.5)
    assert poses() == a and sc.time_s == 12.5
    sc.set_time(13.0)
    assert poses() != a

    person_bodies = {b: n for n, (_, bs) in sc.people.items() for b in bs}
    others = {n: b for n, b in sc.obstacles.items() if b not in person_bodies and n != "floor"}
    lens_xy = sc.T_world_base[:2, 3] + np.array([0.61, 0.0])  # lenses at the ready configuration
    for t in np.arange(0.0, 60.0, 0.5):
        sc.set_time(t)
        for name, (path, bodies) in sc.people.items():
            x, y, _ = path.pose_xy_yaw(t)
            assert np.hypot(x - lens_xy[0], y - lens_xy[1]) > 1.0
            for b in bodies:
                for on, ob in others.items():
                    pts = p.getClosestPoints(b, ob, distance=0.02, physicsClientId=client)
                    assert not pts, f"t={t}: {name} touches {on}"
                for ob, other in person_bodies.items():
                    if other != name:
                        assert not p.getClosestPoints(b, ob, distance=0.02, physicsClientId=client), \
                            f"t={t}: {name} touches {other}"


def test_person_path():
    loop = PersonPath(((0, 0), (2, 0), (2, 1), (0, 1)), speed_mps=1.0)
    assert loop.length_m == pytest.approx(6.0)
    assert loop.pose_xy_yaw(0.5) == pytest.approx((0.5, 0.0, 0.0))
    assert loop.pose_xy_yaw(2.5) == pytest.approx((2.0, 0.5, np.pi / 2))
    assert loop.pose_xy_yaw(6.5) == pytest.approx(loop.pose_xy_yaw(0.5))
    line = PersonPath(((0, 0), (1, 0)), speed_mps=0.5, closed=False)
    assert line.pose_xy_yaw(1.0) == pytest.approx((0.5, 0.0, 0.0))
    x, y, yaw = line.pose_xy_yaw(3.0)  # walking back
    assert (x, y) == pytest.approx((0.5, 0.0)) and abs(np.cos(yaw) + 1.0) < 1e-12
    assert line.pose_xy_yaw(4.0) == pytest.approx(line.pose_xy_yaw(0.0))


def test_box_mesh_uvs_normals_tiling():
    he = np.array([1.5, 0.2, 1.0])
    V, I, UV, N = box_mesh(he, center=(1.0, 2.0, 3.0), tile_m=0.5, uv_offset=(0.1, 0.2), max_cell_m=1.0)
    assert UV.min() >= 0.0
    tri = V[I.reshape(-1, 3)]
    n_geo = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n_vert = N[I.reshape(-1, 3)[:, 0]]
    # counter-clockwise seen from outside (TinyRenderer culls the other winding), normals outward
    assert np.all(np.einsum("ij,ij->i", n_geo, n_vert) > 0)
    assert np.all(np.einsum("ij,ij->i", tri.mean(axis=1) - [1.0, 2.0, 3.0], n_vert) > 0)
    # UVs advance by 1 per tile_m: the 3 m long face spans 6 texture repeats
    top = N[:, 2] > 0.5
    assert UV[top, 0].max() - UV[top, 0].min() == pytest.approx(2 * he[0] / 0.5)
    assert UV[top, 1].max() - UV[top, 1].min() == pytest.approx(2 * he[1] / 0.5)
    # subdivision: no cell longer than max_cell_m
    edges = np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1)
    assert edges.max() <= np.sqrt(2) * 1.0 + 1e-9
    only_top = box_mesh(he, faces=("+z",))
    assert np.all(only_top[3][:, 2] == 1.0)


def test_hall_depth_range(client):
    """The hall spans ~1-20 m of depth from the robot's workspace."""
    from twin.calib import load_rig
    from twin.geometry import pose_from_tu
    from twin.world.renderer import DHRenderer

    sc = build_scene(client, "hall", seed=0)
    rig = load_rig(width=64)
    lo, hi = sc.free_boxes["workspace"]
    T_wf = pose_from_tu(0.5 * (lo + hi), [0.0, 90.0, 0.0])  # flange z along +x: lenses look along +-y
    out = DHRenderer(client, rig.cameras).render([T_wf @ T for T in rig.T_flange_camera], with_range=True)
    rng = np.concatenate([li.range_m[li.mask] for li in out])
    assert np.all(np.isfinite(rng))
    assert np.percentile(rng, 1) < 1.5 and rng.max() > 18.0, (np.percentile(rng, 1), rng.max())


def test_texture_scale_multiplies_every_tile(client):
    """texture_scale (scene field) stretches every texture tile: lower-frequency surfaces."""
    from twin.world.scenes import _Builder

    b = _Builder(client, 0, {"name": "t", "texture_scale": 4.0})
    _, tile = b.texture({"kind": "wall", "tile_m": 2.0}, "north")
    assert tile == 8.0
    assert _Builder(client, 0, {"name": "t"}).texture({"kind": "wall", "tile_m": 2.0}, "north")[1] == 2.0
    assert build_scene(client, "lab", 0).describe()["texture_scale"] == scene_params("lab")["texture_scale"] == 4.0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(SceneError, match="texture_scale"):
            build_scene(client, "lab", 0, texture_scale=bad)
