"""Cell.reset (a new desired pose and displacement without rebuilding the world) gives what a fresh
open_cell gives, bit for bit; Cell.scene_view hands out the scene's meshes as plain data."""

import json

import numpy as np
import pytest

from twin.cell import open_cell
from twin.runfile import StartError, parse_run

FREE = {
    "experiment": "reset",
    "scene": {"name": "analytic", "seed": 1},
    "plant": {"kind": "free", "desired_pose": {"t_m": [0.3, 0.2, 1.3], "thetau_deg": [0, 0, 10]}},
    "displacement": {"t_m": [0.2, -0.15, 0.1], "thetau_deg": [5, -4, 6]},
    "methods": ["dhpvs"],
    "camera": {"width": 40},
}


def spec(**over):
    d = json.loads(json.dumps(FREE))
    d.update(over)
    return parse_run(d, "test-reset")


def same_start(a, b):
    assert np.array_equal(a.T_world_desired, b.T_world_desired) and np.array_equal(a.T_world_start, b.T_world_start)
    for x, y in zip(a.desired_images, b.desired_images):
        assert np.array_equal(x, y)
    for x, y in zip(a.acquire(0), b.acquire(0)):
        assert np.array_equal(x.image, y.image)
    assert a.spec.plant == b.spec.plant and a.spec.displacement == b.spec.displacement and a.spec.seed == b.spec.seed


@pytest.mark.parametrize("scene", ["analytic", "house"])
def test_reset_equals_a_fresh_cell(scene):
    # house: the first desired pose of runs/sim/table1.yaml
    desired = {"t_m": [-1.0, 0.5, 1.3] if scene == "analytic" else [2.448, 1.962, 1.277], "thetau_deg": [2, -3, 40]}
    target = spec(scene={"name": scene, "seed": 0},
                  plant={"kind": "free", "desired_pose": desired},
                  displacement={"t_m": [0.1, 0.05, -0.1], "thetau_deg": [3, 2, -4]}, seed=5)
    first = spec(scene={"name": scene, "seed": 0}, plant={"kind": "free", "desired_pose": desired})
    with open_cell(target) as fresh, open_cell(first) as cell:
        cell.step(np.array([0.1, 0, 0, 0, 0.2, 0]))
        cell.acquire(1)
        cell.reset(desired_pose=[*desired["t_m"], *desired["thetau_deg"]], displacement=[0.1, 0.05, -0.1, 3, 2, -4],
                   seed=5)
        same_start(cell, fresh)
        assert cell.spec.sensor.seed == 5


def test_a_refused_reset_leaves_the_cell_as_it_was():
    with open_cell(spec()) as cell:
        before = (cell.T_world_desired.copy(), cell.T_world_start.copy(), [d.copy() for d in cell.desired_images])
        with pytest.raises(StartError, match="start rig pose"):
            cell.reset(displacement=[5.0, 0, 0, 0, 0, 0])       # through the wall
        assert np.array_equal(cell.T_world_desired, before[0]) and np.array_equal(cell.T_world_start, before[1])
        assert all(np.array_equal(a, b) for a, b in zip(cell.desired_images, before[2]))
        assert cell.spec.displacement.t_m == (0.2, -0.15, 0.1)


def test_arm_reset_returns_to_the_start_and_keeps_its_poses():
    arm = parse_run({"experiment": "arm", "scene": {"name": "lab"}, "displacement": {"t_m": [0.03, 0, 0],
                                                                                      "thetau_deg": [0, 0, 3]},
                     "camera": {"width": 32}, "plant": {"kind": "arm", "mode": "kinematic"}}, "test-arm")
    with open_cell(arm) as cell:
        start = cell.plant.rig_pose()
        first = [a.image.copy() for a in cell.acquire(0)]
        cell.step(np.array([0.05, 0, 0, 0, 0, 0.1]))
        assert not np.allclose(cell.plant.rig_pose(), start)
        cell.reset()
        assert np.array_equal(cell.plant.rig_pose(), start)
        assert all(np.array_equal(a.image, b) for a, b in zip(cell.acquire(0), first))
        with pytest.raises(ValueError, match="open a new cell"):
            cell.reset(displacement=[0.01, 0, 0, 0, 0, 0])


def test_scene_view_is_plain_data_of_every_body():
    from twin.world.meshes import mean_rgb, mesh_of, texture_path

    s = parse_run({"experiment": "view", "scene": {"name": "lab_people"}, "plant": {"kind": "free"},
                   "displacement": {"t_m": [0, 0, 0], "thetau_deg": [0, 0, 0]}, "camera": {"width": 16}}, "test-view")
    with open_cell(s) as cell:
        view = cell.scene_view()
        scene = cell.scene
        names = [m["name"] for m in view["meshes"]]
        assert names == list(scene.obstacles) and {"floor", "wall_north", "table", "person_1_head"} <= set(names)
        assert set(view["people"]) == set(scene.people)
        floor = view["meshes"][names.index("floor")]
        mv = mesh_of(scene.client_id, scene.obstacles["floor"])
        assert floor["triangles"].shape == (len(mv.indices) // 3, 3) and floor["vertices"].shape == mv.vertices.shape
        assert floor["rgb"] == mean_rgb(texture_path(scene.client_id, mv.texture_id))  # white rgba: the texture's mean
        assert floor["person"] is None and view["meshes"][names.index("person_1_head")]["person"] == "person_1"
        # a person's frame is where its path puts it at the scene's time
        scene.set_time(3.0)
        x, y, yaw = view["people"]["person_2"]["path"].pose_xy_yaw(3.0)
        T = {m["name"]: m["T_world_body"] for m in cell.scene_view()["meshes"]}["person_2"]
        assert np.allclose(T[:3, 3], [x, y, scene.floor_z]) and np.isclose(np.arctan2(T[1, 0], T[0, 0]), yaw)
    with open_cell(spec()) as cell:
        (room,) = cell.scene_view()["meshes"]
        centre = 0.5 * (cell.world.room.lo + cell.world.room.hi)
        tri = room["vertices"][room["triangles"][0]]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        assert np.dot(n, centre - tri[0]) > 0            # the walls face the inside (counter-clockwise seen from it)
