"""Control laws: sign convention, GN/LM, L at current/desired/mean, closed loop in the analytic world."""

import numpy as np
import pytest

from twin.analytic import AnalyticBoxWorld, lens_poses
from twin.calib import load_rig
from twin.control import ControlConfig, DegenerateInteraction, PhotometricServo, condition_number, solve_twist
from twin.geometry import make_pose, pose_error, pose_from_tu, se3_exp
from twin.photometric import DHFeature, FeatureConfig

W = 96


@pytest.fixture(scope="module")
def world_rig():
    return AnalyticBoxWorld(seed=1), load_rig(width=W), make_pose(t=[0.3, 0.2, 1.3])


def images(world, rig, T):
    return [a.image for a in world.render(rig.cameras, lens_poses(T, rig.T_flange_camera))]


def run(world, rig, Td, T0, method="dhpvs", iters=80, **cfg):
    feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(blur_sigma_px=0.0), method)
    servo = PhotometricServo(feat, images(world, rig, Td), ControlConfig(**cfg))
    T = T0
    costs = []
    for _ in range(iters):
        st = servo.step(images(world, rig, T))
        costs.append(st.cost)
        T = T @ se3_exp(st.v_rig)
    return T, costs, st


@pytest.mark.parametrize("axis", range(6))
def test_sign_convention(world_rig, axis):
    """Start displaced by +delta along one rig axis: the first twist points back (component < 0)
    and dominates, and a small step along it lowers ||e||^2."""
    world, rig, Td = world_rig
    delta = 0.02 if axis < 3 else np.radians(1.0)
    T0 = Td @ se3_exp(np.eye(6)[axis] * delta)
    feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(blur_sigma_px=0.0), "dhpvs")
    servo = PhotometricServo(feat, images(world, rig, Td), ControlConfig(gain=1.0))
    st = servo.step(images(world, rig, T0))
    assert st.v_rig[axis] < 0
    st2 = servo.step(images(world, rig, T0 @ se3_exp(0.3 * st.v_rig)))
    assert st2.cost < st.cost


def test_dhpvs_converges_from_d1_displacement(world_rig):
    world, rig, Td = world_rig
    T0 = Td @ pose_from_tu([0.25, -0.2, 0.15], [6.0, -5.0, 7.0])  # paper d1 size
    T, costs, st = run(world, rig, Td, T0, iters=60, gain=0.7)
    te, re = pose_error(T, Td)
    assert np.linalg.norm(te) < 1e-3 and np.linalg.norm(re) < 0.1
    assert costs[-1] < 1e-6 * costs[0]


@pytest.mark.parametrize("method", ["hpvs-c1", "hpvs-c2"])
def test_hpvs_runs_through_the_same_code(world_rig, method):
    world, rig, Td = world_rig
    T0 = Td @ pose_from_tu([0.1, -0.05, 0.05], [3.0, -2.0, 2.0])
    T, costs, st = run(world, rig, Td, T0, method=method, iters=40, gain=0.7)
    te, re = pose_error(T, Td)
    assert costs[-1] < 1e-3 * costs[0]
    assert np.linalg.norm(te) < 5e-3 and np.linalg.norm(re) < 0.5
    assert st.e.size == rig.cameras[int(method[-1]) - 1].mask().sum()


@pytest.mark.parametrize("cfg", [dict(law="lm", mu=0.1), dict(L_at="desired"), dict(L_at="mean")], ids=["lm", "desired", "mean"])
def test_law_variants_converge(world_rig, cfg):
    world, rig, Td = world_rig
    T0 = Td @ pose_from_tu([0.1, 0.08, -0.06], [3.0, 2.0, -3.0])
    T, costs, _ = run(world, rig, Td, T0, iters=40, gain=0.7, **cfg)
    te, re = pose_error(T, Td)
    assert np.linalg.norm(te) < 2e-3 and np.linalg.norm(re) < 0.2


def test_dh_conditioning_better_than_one_lens(world_rig):
    world, rig, Td = world_rig
    conds = {}
    for m in ["dhpvs", "hpvs-c1", "hpvs-c2"]:
        feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(blur_sigma_px=0.0), m)
        conds[m] = PhotometricServo(feat, images(world, rig, Td)).step(images(world, rig, Td @ se3_exp([0.01, 0, 0, 0, 0, 0]))).cond
    assert conds["dhpvs"] < conds["hpvs-c1"] and conds["dhpvs"] < conds["hpvs-c2"]


def test_degenerate_inputs_raise():
    H = np.eye(6)
    H[5, 5] = 0
    with pytest.raises(DegenerateInteraction, match="rank"):
        solve_twist(H, np.ones(6), ControlConfig())
    with pytest.raises(DegenerateInteraction, match="finite"):
        solve_twist(np.eye(6) * np.nan, np.ones(6), ControlConfig())
    assert condition_number(np.diag([4.0, 1, 1, 1, 1, 1])) == pytest.approx(2.0)


def test_flat_image_is_degenerate(world_rig):
    _, rig, _ = world_rig
    flat = [np.full((W, W), 100, np.float32)] * 2
    servo = PhotometricServo(DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(), "dhpvs"), flat)
    with pytest.raises(DegenerateInteraction):
        servo.step(flat)


@pytest.mark.parametrize("bad", [dict(law="newton"), dict(gain=-1), dict(L_at="later"), dict(mu=float("nan"))])
def test_bad_config(bad):
    with pytest.raises(ValueError):
        ControlConfig(**bad)
