"""The A0509 + ONE X2 URDF against the facts file and the calibration, and the robot wrapper's kinematics."""

import math
import shutil
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
import yaml
from scipy.spatial.transform import Rotation

from twin.geometry import pose_from_quat
from twin.world.robot import A0509, robots_dir

REPO = Path(__file__).resolve().parent.parent
URDF = REPO / "robots" / "a0509" / "a0509.urdf"
CALIB = REPO / "calib" / "insta360_one_x2.yaml"

# Doosan's published joint limits and link data (robots/a0509/README.md, sources R1, R2, C1), typed in
# again here: an independent copy of what the URDF was written from
FACT_LIMITS = [6.2832, 6.2832, 2.7925, 6.2832, 6.2832, 6.2832]
FACT_VEL = [3.1416, 3.1416, 3.1416, 6.2832, 6.2832, 6.2832]
FACT_EFFORT = [194, 194, 163, 50, 50, 50]
FACT_INERTIALS = {  # mass, com, (ixx, ixy, ixz, iyy, iyz, izz)
    "base_link": (2.198, (-1e-6, -0.001096, 0.058957), (0.010511, 4.9786e-6, 7.1839e-6, 0.012033, -2.3529e-5, 0.012481)),
    "link_1": (3.715, (-6.9e-5, 0.024423, -0.007375), (0.01899, 7.8574e-7, 1.865e-5, 0.013731, -7.2828e-4, 0.01686)),
    "link_2": (6.837, (0.20449, 0.0, 0.13271), (0.019399, 1.0317e-4, 4.2985e-6, 0.25627, 5.1674e-6, 0.25442)),
    "link_3": (2.769, (7.1e-5, -0.005123, 0.033009), (0.012526, -7.1869e-6, 1.3345e-5, 0.013868, -4.7287e-4, 0.0088186)),
    "link_4": (2.679, (-8.6e-5, 0.086348, -0.086031), (0.056068, 2.2109e-5, 1.4522e-5, 0.047122, -0.014997, 0.013329)),
    "link_5": (2.051, (9.1e-5, -0.006457, 0.015434), (0.0090788, -5.3997e-6, 8.3955e-6, 0.0084721, -1.816e-4, 0.010453)),
    "link_6": (0.773, (-2.2e-5, -7e-6, -0.051746), (0.0087483, 7.9428e-6, 1.7034e-6, 0.0078566, 9.6857e-6, 0.0044452)),
}
FACT_CAPSULES = {  # link: [(A, B, r)] in link frames (facts sec. 4, Doosan's BV model)
    "link_2": [((0.0195, 0, 0.025), (0.0195, 0, 0.155), 0.100), ((0.0945, 0, 0.140), (0.3645, 0, 0.140), 0.060)],
    "link_3": [((0, 0.0095, 0.015), (0, 0.0095, 0.170), 0.090)],
    "link_4": [((0, 0, -0.2815), (0, 0.170, 0.0085), 0.060)],
    "link_5": [((0, 0.0465, 0), (0, -0.0785, 0), 0.055)],
}
# controller DH (C1): a, d; alpha and theta offsets follow from the zero-pose joint axes (facts sec. 1),
# modified (Craig) convention T_i = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i + off_i) TransZ(d_i)
DH_A = [0, 0, 0.409, 0, 0, 0]
DH_D = [0.1555, 0, 0, 0.367, 0, 0.124]
DH_ALPHA = np.radians([0, -90, 0, 90, -90, 90])
DH_OFF = np.radians([0, -90, 90, 0, 0, 0])


def dh_fk(q):
    T = np.eye(4)
    for a, d, al, off, qi in zip(DH_A, DH_D, DH_ALPHA, DH_OFF, q):
        ca, sa, ct, st = math.cos(al), math.sin(al), math.cos(qi + off), math.sin(qi + off)
        T = T @ np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -sa * d], [st * sa, ct * sa, ca, ca * d],
                          [0, 0, 0, 1]])
    return T


def rot_angle_deg(Ra, Rb):
    return math.degrees(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec()))




def test_urdf_loads_with_named_links(robot):
    assert robot.joint_names == tuple(f"joint_{i}" for i in range(1, 7))
    for ln in ("base_link", "link_1", "link_6", "camera_mount", "camera_body", "lens_c1", "lens_c2"):
        assert ln in robot.link_names
    assert robot.urdf_path.resolve() == URDF.resolve()


def test_zero_pose_flange_height(client):
    T_world_base = np.eye(4)
    T_world_base[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T_world_base[:3, 3] = (0.4, -0.2, 0.75)
    r = A0509.load(client, T_world_base=T_world_base)
    try:
        r.set_joint_positions(np.zeros(6))
        np.testing.assert_allclose(r.base_pose(), T_world_base, atol=1e-12)
        T_base_flange = np.linalg.inv(T_world_base) @ r.flange_pose()
        assert T_base_flange[2, 3] == pytest.approx(1.0555, abs=1e-4)     # R1's J1 height 0.1555
        assert np.hypot(*T_base_flange[:2, 3]) < 5e-4                      # straight up (1.571 vs pi/2)
    finally:
        p.removeBody(r.body_id, physicsClientId=client)


def test_joint_limits_match_facts(robot):
    np.testing.assert_array_equal(robot.upper, FACT_LIMITS)
    np.testing.assert_array_equal(robot.lower, -np.array(FACT_LIMITS))
    np.testing.assert_array_equal(robot.velocity_limits, FACT_VEL)
    np.testing.assert_array_equal(robot.efforts, FACT_EFFORT)


def test_joint_origins_and_inertials_match_facts():
    root = ET.parse(URDF).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    expect = {"joint_1": ("0 0 0.1555", "0 0 0"), "joint_2": ("0 0 0", "0 -1.571 -1.571"),
              "joint_3": ("0.409 0 0", "0 0 1.571"), "joint_4": ("0 -0.367 0", "1.571 0 0"),
              "joint_5": ("0 0 0", "-1.571 0 0"), "joint_6": ("0 -0.124 0", "1.571 0 0")}
    for jn, (xyz, rpy) in expect.items():
        o = joints[jn].find("origin")
        assert (o.get("xyz"), o.get("rpy")) == (xyz, rpy)
        assert joints[jn].find("axis").get("xyz") == "0 0 1"
    links = {ln.get("name"): ln for ln in root.iter("link")}
    total = 0.0
    for ln, (m, com, I) in FACT_INERTIALS.items():
        inert = links[ln].find("inertial")
        assert float(inert.find("mass").get("value")) == m
        np.testing.assert_array_equal([float(v) for v in inert.find("origin").get("xyz").split()], com)
        ii = inert.find("inertia")
        np.testing.assert_array_equal([float(ii.get(k)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")], I)
        total += m
    assert total == pytest.approx(21.02, abs=0.005)


def test_collision_capsules_match_doosan_model():
    root = ET.parse(URDF).getroot()
    for link in root.iter("link"):
        caps = []
        for col in link.iter("collision"):
            c = col.find("geometry/capsule")
            if c is None:
                continue
            o = col.find("origin")
            xyz = np.array([float(v) for v in o.get("xyz").split()])
            R = Rotation.from_euler("xyz", [float(v) for v in o.get("rpy").split()]).as_matrix()
            half = 0.5 * float(c.get("length")) * R[:, 2]
            caps.append((xyz - half, xyz + half, float(c.get("radius"))))
        want = FACT_CAPSULES.get(link.get("name"), [])
        assert len(caps) == len(want), link.get("name")
        for (A, B, r), (Aw, Bw, rw) in zip(caps, want):
            assert r == rw
            ok = min(np.abs(A - Aw).max() + np.abs(B - Bw).max(), np.abs(A - Bw).max() + np.abs(B - Aw).max())
            assert ok < 1e-9, (link.get("name"), A, B)


def _yaml_lenses():
    with open(CALIB) as f:
        data = yaml.safe_load(f)
    out = {}
    for lens in data["lenses"]:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(lens["T_flange_lens"]["quaternion_xyzw"]).as_matrix()
        T[:3, 3] = lens["T_flange_lens"]["translation_m"]
        out[lens["name"]] = T
    return out


def test_lens_frames_equal_calibration(robot):
    ref = _yaml_lenses()
    rng = np.random.default_rng(3)
    for q in [np.zeros(6), robot.named_configuration("ready")] + list(rng.uniform(-3, 3, (3, 6))):
        robot.set_joint_positions(q)
        T_flange_world = np.linalg.inv(robot.flange_pose())
        for name, T_world_lens in robot.lens_poses().items():
            np.testing.assert_allclose(T_flange_world @ T_world_lens, ref[name], atol=1e-9, rtol=0)
    for name, T in robot.T_flange_lens.items():
        np.testing.assert_allclose(T, ref[name], atol=1e-9, rtol=0)


def test_camera_body_stays_behind_both_lens_planes():
    """No part of the ONE X2 body box reaches in front of either lens plane (it cannot occlude a lens)."""
    root = ET.parse(URDF).getroot()
    joints = {j.find("child").get("link"): j for j in root.iter("joint")}

    def T_of(j):
        o = j.find("origin")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", [float(v) for v in o.get("rpy").split()]).as_matrix()
        T[:3, 3] = [float(v) for v in o.get("xyz").split()]
        return T

    T_flange_body = T_of(joints["camera_mount"]) @ T_of(joints["camera_body"])
    body = next(ln for ln in root.iter("link") if ln.get("name") == "camera_body")
    ref = _yaml_lenses()
    for col in body.iter("collision"):
        size = np.array([float(v) for v in col.find("geometry/box").get("size").split()])
        c = np.array([float(v) for v in col.find("origin").get("xyz").split()])
        corners = np.array([c + 0.5 * size * s for s in np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T])
        corners_f = corners @ T_flange_body[:3, :3].T + T_flange_body[:3, 3]
        assert size[1] <= 0.015                            # thin along the optical axes
        for T in ref.values():
            ahead = (corners_f - T[:3, 3]) @ T[:3, 2]       # signed distance along the optical axis
            assert ahead.max() < -0.002


def test_fk_matches_controller_dh(client, robot, tmp_path):
    """Independent check of the chain: the controller's DH a/d (facts C1) against PyBullet's FK."""
    rng = np.random.default_rng(7)
    qs = rng.uniform(-math.pi, math.pi, (20, 6))
    # (1) the URDF with pi/2 in place of 1.571 equals the DH model to rounding
    text = URDF.read_text()
    exact = re.sub(r'rpy="([^"]*)"', lambda m: 'rpy="' + m.group(1).replace("1.571", repr(math.pi / 2)) + '"', text)
    path = tmp_path / "a0509_exact.urdf"
    path.write_text(exact)
    shutil.copytree(URDF.parent / "meshes", tmp_path / "meshes")
    r_exact = A0509.load(client, urdf_path=path)
    try:
        for q in qs:
            r_exact.set_joint_positions(q)
            np.testing.assert_allclose(r_exact.flange_pose(), dh_fk(q), atol=1e-9)
    finally:
        p.removeBody(r_exact.body_id, physicsClientId=client)
    # (2) the project's URDF (rpy 1.571, 0.2 mrad off pi/2 per joint) stays within 1 mm / 0.06 deg
    for q in qs:
        robot.set_joint_positions(q)
        T, Td = robot.flange_pose(), dh_fk(q)
        assert np.linalg.norm(T[:3, 3] - Td[:3, 3]) < 1e-3
        assert rot_angle_deg(T[:3, :3], Td[:3, :3]) < 0.06


def fd_jacobian(robot, q, h=1e-6):
    """World-frame flange Jacobian by central differences: positions and rotvec(R+ R-^T)."""
    Jn = np.zeros((6, 6))
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        robot.set_joint_positions(q + dq)
        Tp = robot.flange_pose()
        robot.set_joint_positions(q - dq)
        Tm = robot.flange_pose()
        Jn[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        Jn[3:, i] = Rotation.from_matrix(Tp[:3, :3] @ Tm[:3, :3].T).as_rotvec() / (2 * h)
    return Jn


def rel_err(J, Jn):
    return np.abs(J - Jn).max() / np.abs(Jn).max()


def test_jacobian_matches_finite_differences(robot):
    """World-frame geometric Jacobian at the link_6 origin vs central differences of flange_pose."""
    rng = np.random.default_rng(11)
    for q in [robot.named_configuration("ready")] + list(rng.uniform(-2.5, 2.5, (4, 6))):
        J = robot.jacobian(q)
        assert rel_err(J, fd_jacobian(robot, q)) < 1e-4
        robot.set_joint_positions(q)
        np.testing.assert_allclose(robot.jacobian(), J, atol=1e-12)   # q=None: the current state


def test_jacobian_frames_with_a_moved_base(client, robot):
    """World vs base frame when T_world_base is not the identity (calculateJacobian answers in base)."""
    q = robot.named_configuration("ready")
    T_world_base = np.eye(4)
    T_world_base[:3, :3] = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
    T_world_base[:3, 3] = (1.0, 2.0, 0.5)
    r2 = A0509.load(client, T_world_base=T_world_base)
    try:
        assert rel_err(r2.jacobian(q), fd_jacobian(r2, q)) < 1e-4
        np.testing.assert_allclose(r2.jacobian_base(q), robot.jacobian(q), atol=1e-9)
        assert r2.manipulability(q) == pytest.approx(robot.manipulability(q), rel=1e-9)
    finally:
        p.removeBody(r2.body_id, physicsClientId=client)


def test_manipulability(robot):
    q = robot.named_configuration("ready")
    J = robot.jacobian(q)
    assert robot.manipulability(q) == pytest.approx(math.sqrt(np.linalg.det(J @ J.T)), rel=1e-9)
    assert robot.manipulability(np.zeros(6)) < 1e-9        # zero pose: J3 = J5 = 0, singular


def test_named_configurations(robot):
    confs = A0509.named_configurations()
    assert set(confs) >= {"zero", "home", "ready"}
    np.testing.assert_array_equal(confs["zero"], np.zeros(6))
    q = robot.named_configuration("ready")
    margin = math.radians(10)
    assert np.all(q > robot.lower + margin) and np.all(q < robot.upper - margin)
    robot.set_joint_positions(q)
    T = robot.flange_pose()
    assert 0.5 <= T[0, 3] <= 0.6 and abs(T[1, 3]) < 0.05 and 0.3 <= T[2, 3] <= 0.5
    for T_lens in robot.lens_poses().values():
        assert abs(T_lens[2, 2]) < 0.1                     # optical axes horizontal
    assert robot.manipulability() > 0.05
    with pytest.raises(KeyError, match="known"):
        robot.named_configuration("nope")


def test_set_state_and_readouts(robot):
    q = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    robot.set_joint_positions(q)
    np.testing.assert_array_equal(robot.joint_positions(), q)
    np.testing.assert_array_equal(robot.joint_velocities(), np.zeros(6))
    np.testing.assert_allclose(robot.link_pose("link_6"), robot.flange_pose(), atol=0)
    prox = robot.closest_distance("link_2", "link_4", 0.3)
    assert prox.link_a == "link_2" and prox.other == "link_4" and prox.distance > 0
    assert math.isinf(robot.closest_distance("base_link", "camera_body", 1e-3).distance)


def test_batched_readouts(robot, client):
    """link_poses matches link_pose; collision_geometry is what PyBullet loaded (kinds, sizes, and the
    shapes' poses through the links' inertial frames); other bodies' boxes and poses as given."""
    robot.set_joint_positions([0.3, -0.5, 1.1, 0.4, -0.9, 2.0])
    names = list(robot.link_names)
    T = robot.link_poses(names)
    for k, nm in enumerate(names):
        np.testing.assert_allclose(T[k], robot.link_pose(nm), atol=1e-12)
    geo = robot.collision_geometry()
    kinds = {"box": p.GEOM_BOX, "capsule": p.GEOM_CAPSULE, "cylinder": p.GEOM_MESH, "sphere": p.GEOM_SPHERE}
    for nm in names:
        loaded = p.getCollisionShapeData(robot.body_id, robot.link_index(nm), physicsClientId=client)
        assert len(loaded) == len(geo[nm]), nm
        T_com_link = robot._T_com_link[nm]
        for (kind, size, T_link_shape), s in zip(geo[nm], loaded):
            assert s[2] == kinds[kind], nm                  # PyBullet loads URDF cylinders as hulls
            if kind == "box":
                np.testing.assert_allclose(s[3], size, atol=1e-12)
            elif kind == "capsule":
                np.testing.assert_allclose(s[3][:2], (size[1], size[0]), atol=1e-12)
            if kind != "cylinder":                          # the hull's frame is its own
                T_com_shape = T_com_link @ T_link_shape
                np.testing.assert_allclose(s[5], T_com_shape[:3, 3], atol=1e-6)
                R = Rotation.from_quat(s[6]).as_matrix()
                assert np.allclose(R, T_com_shape[:3, :3], atol=1e-6) or kind == "capsule" and \
                    np.allclose(R[:, 2], T_com_shape[:3, 2], atol=1e-6)
    col = p.createCollisionShapeArray([p.GEOM_BOX] * 2, halfExtents=[[0.1, 0.2, 0.3], [0.05, 0.05, 0.05]],
                                      collisionFramePositions=[[0, 0, 0], [0.5, 0, 0]], physicsClientId=client)
    quat = Rotation.from_euler("z", 30, degrees=True).as_quat().tolist()
    body = p.createMultiBody(0, col, basePosition=[1, 2, 3], baseOrientation=quat, physicsClientId=client)
    try:
        boxes = robot.other_body_boxes(body)
        np.testing.assert_allclose([he for he, _ in boxes], [[0.1, 0.2, 0.3], [0.05, 0.05, 0.05]])
        pos, orn = robot.other_body_poses([body])[0]
        T_world = pose_from_quat(pos, orn) @ boxes[1][1]
        np.testing.assert_allclose(T_world[:3, 3], [1 + 0.5 * math.cos(math.pi / 6), 2 + 0.5 * math.sin(math.pi / 6), 3],
                                   atol=1e-9)
        lo, hi = robot.other_body_aabb(body)
        assert np.all(lo <= T_world[:3, 3] - 0.05 + 1e-9) and np.all(hi >= T_world[:3, 3] + 0.05 - 1e-9)
    finally:
        p.removeBody(body, physicsClientId=client)


def test_urdf_path_resolution(client, tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="missing.urdf"):
        A0509.load(client, urdf_path=tmp_path / "missing.urdf")
    (tmp_path / "a0509").mkdir()
    for name in ("a0509.urdf", "configurations.yaml"):
        (tmp_path / "a0509" / name).write_text((URDF.parent / name).read_text())
    shutil.copytree(URDF.parent / "meshes", tmp_path / "a0509" / "meshes")
    monkeypatch.setenv("TWIN_ROBOTS_DIR", str(tmp_path))
    assert robots_dir() == tmp_path
    r = A0509.load(client)
    try:
        assert r.urdf_path == tmp_path / "a0509" / "a0509.urdf"
    finally:
        p.removeBody(r.body_id, physicsClientId=client)
    monkeypatch.setenv("TWIN_ROBOTS_DIR", str(tmp_path / "nowhere"))
    assert robots_dir() == REPO / "robots"                 # falls back to the source tree


def test_pybullet_ik_frames(client):
    """robot.inverse_kinematics converts the target to PyBullet's IK frames (identity and moved base)."""
    from twin.geometry import invert, pose_from_tu, se3_log
    for T_world_base in (np.eye(4), None):
        if T_world_base is None:
            T_world_base = np.eye(4)
            T_world_base[:3, :3] = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
            T_world_base[:3, 3] = (1.0, 2.0, 0.5)
        r = A0509.load(client, T_world_base=T_world_base)
        try:
            q_star = r.named_configuration("ready")
            r.set_joint_positions(q_star)
            T_target = r.flange_pose() @ pose_from_tu([-0.1, 0.15, -0.1], [-10.0, 8.0, 12.0])
            q = r.inverse_kinematics(T_target, q_star, use_limits=False, residual_threshold=1e-10)
            np.testing.assert_array_equal(r.joint_positions(), q_star)          # state untouched
            r.set_joint_positions(q)
            assert np.linalg.norm(se3_log(invert(T_target) @ r.flange_pose())) < 1e-6
        finally:
            p.removeBody(r.body_id, physicsClientId=client)
