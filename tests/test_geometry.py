"""SE(3) helpers and the twist transform of eq. 17, checked with scipy's expm/logm."""

import numpy as np
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from twin.calib import load_rig
from twin.geometry import invert, pose_error, pose_from_tu, pose_to_tu, se3_exp, se3_log, twist_transform

from tests.test_camera import twist_matrix


def random_pose(rng):
    return pose_from_tu(rng.normal(size=3), rng.uniform(-120, 120, 3) / np.sqrt(3))


def test_exp_log_against_scipy(rng):
    for _ in range(50):
        v = rng.normal(size=6)
        np.testing.assert_allclose(se3_exp(v), expm(twist_matrix(v)), atol=1e-12)
        np.testing.assert_allclose(se3_log(se3_exp(v * 0.5)), v * 0.5, atol=1e-9)
    np.testing.assert_allclose(se3_exp(np.zeros(6)), np.eye(4))


def test_twist_transform_moves_each_lens_by_eq17(rng):
    """Moving the rig by exp(v dt) moves lens i by exp((^{ci}V_Theta v) dt), exactly."""
    rig = load_rig()
    T_world_rig = random_pose(rng)
    for T_rig_lens in rig.T_flange_camera:
        V = twist_transform(invert(T_rig_lens))
        for _ in range(10):
            v = rng.normal(size=6)
            dt = 0.01
            T_world_rig2 = T_world_rig @ expm(twist_matrix(v * dt))
            T_lens_lens2 = invert(T_world_rig @ T_rig_lens) @ (T_world_rig2 @ T_rig_lens)
            v_lens = np.real(logm(T_lens_lens2))
            v_lens = np.array([v_lens[0, 3], v_lens[1, 3], v_lens[2, 3], v_lens[2, 1], v_lens[0, 2], v_lens[1, 0]]) / dt
            np.testing.assert_allclose(V @ v, v_lens, atol=1e-8)
    # the lever arm matters: a pure rig rotation translates the lenses (16 cm out on the flange)
    V1 = twist_transform(invert(rig.T_flange_camera[0]))
    assert np.linalg.norm((V1 @ np.array([0, 0, 0, 0, 0, 1.0]))[:3]) > 0.1


def test_minimal_form_round_trip(rng):
    t, tu = np.array([0.1, -0.2, 0.3]), np.array([10.0, -20.0, 5.0])
    T = pose_from_tu(t, tu)
    t2, tu2 = pose_to_tu(T)
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(tu2, tu, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(np.radians(tu)).as_matrix())
    Td = random_pose(rng)
    te, re = pose_error(Td @ T, Td)
    np.testing.assert_allclose(te, t, atol=1e-12)
    np.testing.assert_allclose(re, tu, atol=1e-9)


def test_pose_from_quat_matches_scipy():
    from scipy.spatial.transform import Rotation

    from twin.geometry import pose_from_quat

    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        t = rng.normal(size=3)
        T = pose_from_quat(t, q)
        assert np.allclose(T[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
        assert np.allclose(T[:3, 3], t) and np.allclose(T[3], [0, 0, 0, 1])
