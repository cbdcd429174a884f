"""The free rig's own body against a scene: its parts from the URDF and the calibration, exact
distances to an obstacle, no trace in the images, and the cell stopping a free rig at furniture."""

import numpy as np
import pybullet as p
import pytest

from twin.calib import load_rig
from twin.geometry import make_pose, pose_from_tu
from twin.runfile import parse_run
from twin.world.rig_body import RIG_PARTS, RigCollision, box_room_clearance, camera_parts

#: The rig's axes in the world with rig x pointing down (the camera body and the lenses below the
#: rig origin, ~0.16 m): R_world_rig = [[0,0,1],[0,1,0],[-1,0,0]].
R_DOWN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def test_parts_come_from_the_urdf_and_the_calibration():
    rig = load_rig()
    parts = {pt.name: pt for pt in camera_parts(rig.T_flange_camera)}
    assert tuple(parts) == RIG_PARTS
    assert parts["camera_body"].size == pytest.approx((0.0565, 0.0065, 0.023))
    for i, name in enumerate(("lens_c1", "lens_c2")):
        lens = parts[name]
        T = np.asarray(rig.T_flange_camera[i])
        # the cylinder's front face is the lens centre, its axis the optical axis
        front = lens.T_rig_part @ np.array([0, 0, 0.5 * lens.size[1], 1.0])
        np.testing.assert_allclose(front[:3], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(lens.T_rig_part[:3, 2], T[:3, 2], atol=1e-12)
        assert lens.size[0] == pytest.approx(0.0115) and 0.003 < lens.size[1] < 0.005
    # the lenses are ~0.17 m from the rig origin: what a point check at the origin misses
    assert 0.15 < min(np.linalg.norm(np.asarray(T)[:3, 3]) for T in rig.T_flange_camera) < 0.2


def _lowest_z(part, T):
    """Lowest world z of a part at rig pose T (the true cylinder, not its bounding box)."""
    Tp = T @ part.T_rig_part
    if part.kind == "sphere":
        return float(Tp[2, 3])
    if part.kind == "box":
        return float(np.min((part.vertices() @ T[:3, :3].T + T[:3, 3])[:, 2]))
    az = abs(float(Tp[2, 2]))
    return float(Tp[2, 3] - 0.5 * part.size[1] * az - part.size[0] * np.sqrt(max(0.0, 1.0 - az * az)))


def test_distances_to_a_box_are_exact_and_leave_no_trace(client):
    from types import SimpleNamespace

    rig = load_rig(width=48)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.5], physicsClientId=client)
    floor = p.createMultiBody(0, col, basePosition=[0, 0, -0.5], physicsClientId=client)   # top face z = 0
    rc = RigCollision(SimpleNamespace(client_id=client, obstacles={"floor": floor}), camera_parts(rig.T_flange_camera))
    T = make_pose(R_DOWN, [0.1, 0.05, 0.28])
    got = {name: (d, ob) for name, d, ob in rc.distances(T)}
    for part in rc.parts:
        d, ob = got[part.name]
        assert ob == "floor" and d == pytest.approx(_lowest_z(part, T), abs=1e-4), part.name
    d, part, ob = rc.closest(T)
    assert part != "rig_origin" and d < 0.28 - 0.15 and ob == "floor"
    assert rc.closest(make_pose(R_DOWN, [0, 0, 0.9])) == (np.inf, None, None)       # beyond the query distance
    for b in rc._bodies:                                                          # parked out of every view
        assert p.getBasePositionAndOrientation(b, physicsClientId=client)[0][2] < -50
    # the analytic room's version: the parts' vertices (a cylinder's bounding box: never more)
    room = box_room_clearance(rc.parts, T, [-1.0, -1.0, 0.0], [1.0, 1.0, 2.0])
    assert min(_lowest_z(pt, T) for pt in rc.parts) - 0.002 <= room <= min(_lowest_z(pt, T) for pt in rc.parts)
    rc.close()
    p.removeBody(floor, physicsClientId=client)


def _house_free(desired_t, thetau_deg=(0.0, 90.0, 0.0), disp=(0.0, 0.0, 0.0)):
    return parse_run({"experiment": "furniture", "scene": {"name": "house"}, "plant": {"kind": "free",
                      "desired_pose": {"t_m": list(desired_t), "thetau_deg": list(thetau_deg)}},
                      "displacement": {"t_m": list(disp), "thetau_deg": [0, 0, 0]}, "methods": ["dhpvs"],
                      "camera": {"width": 32}}, "furniture test")


def test_free_rig_stops_at_furniture_and_poses_need_the_whole_camera_clear():
    """thetau (0, 90, 0) deg turns rig x to world -z: the lenses hang 0.16 m below the rig origin."""
    from twin.cell import StartError, open_cell

    np.testing.assert_allclose(pose_from_tu([0, 0, 0], [0, 90, 0])[:3, :3], R_DOWN, atol=1e-12)
    # over the dining table (top at z 0.75): the rig origin 0.15 m clear, a lens inside the top
    with pytest.raises(StartError, match="camera"):
        open_cell(_house_free((9.0, 2.2, 0.9)))
    # in the bedroom, 0.3 m from the wardrobe (y 5.16): driven towards it, the lens stops it
    with open_cell(_house_free((10.2, 5.5, 1.5))) as cell:
        before = [a.image for a in cell.render(cell.plant.rig_pose())]
        v = np.array([0.0, -0.6, 0.0, 0.0, 0.0, 0.0])                   # rig y = world y
        for i in range(40):
            res = cell.step(v, iteration=i)
            if res.violation is not None:
                break
        assert res.violation is not None and res.violation.kind == "collision", res.margins
        assert res.violation.detail["object"] == "wardrobe" and res.violation.detail["link"] in RIG_PARTS
        assert cell.plant.rig_pose()[1, 3] > 5.16 + 0.005
        after = cell.render(cell.T_world_start)                          # the checker's bodies are not seen
        assert all(np.array_equal(a, b.image) for a, b in zip(before, after))
