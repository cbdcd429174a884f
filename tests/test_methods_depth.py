"""True-range DHPVS: L with the range map equals the paper's L at that range, falls back to rho_m
where the map has no surface, and servoes."""

import numpy as np
import pytest

import twin.methods as tm
from tests.helpers import analytic_world
from twin.control import ControlConfig
from twin.geometry import make_pose, pose_error, pose_from_tu, se3_exp
from twin.photometric import DHFeature, FeatureConfig

W = 64


@pytest.fixture(scope="module")
def world():
    return analytic_world(W, 1, make_pose(t=[0.3, 0.2, 1.3]))


def build(rig, images, ranges, **control):
    return tm.get("dhpvs-depth").build(rig.cameras, rig.T_flange_camera, images, FeatureConfig(rho_m=1.5),
                                       ControlConfig(**control), desired_ranges=ranges)


def test_rows_equal_the_paper_rows_at_the_same_ranges(world):
    """Same L as DHFeature.interaction_T with the range maps (eqs. 12-19), and as the constant-rho
    rows when the map is constant rho_m."""
    rig, acq, T_des = world
    im, rg = acq(T_des @ pose_from_tu([0.03, 0.0, -0.02], [1.0, 2.0, 0.0]))
    servo = build(rig, im, rg)
    feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(rho_m=1.5), "dhpvs")
    pre = feat.preprocess(im)
    ref = feat.interaction_T(pre, rg)
    LT = servo.linearize(im, rg).LT
    np.testing.assert_allclose(LT, ref, rtol=2e-4, atol=2e-3 * np.abs(ref).max())
    const = [np.full((W, W), 1.5, np.float32)] * 2
    np.testing.assert_allclose(servo.linearize(im, const).LT, feat.interaction_T(pre), rtol=2e-4,
                               atol=2e-3 * np.abs(ref).max())


def test_invalid_ranges_fall_back_to_rho(world):
    rig, acq, T_des = world
    im, rg = acq(T_des)
    servo = build(rig, im, rg)
    bad = [r.copy() for r in rg]
    lf = servo.feature.lenses[0]
    pix = lf.flat_index[[5, 50, 500, 700]]
    for p, val in zip(pix, (np.nan, np.inf, 0.0, -2.0)):
        bad[0].reshape(-1)[p] = val
    LT = servo.linearize(im, bad).LT
    const = servo.linearize(im, [np.full((W, W), 1.5, np.float32)] * 2).LT
    cols = [5, 50, 500, 700]
    assert np.all(np.isfinite(LT))
    np.testing.assert_allclose(LT[:, cols], const[:, cols], rtol=1e-5, atol=1e-5)
    st = servo.step(im, bad)
    assert st.extra["range_fallback_fraction"] == pytest.approx(4 / st.e.size)


def test_ranges_are_required(world):
    rig, acq, T_des = world
    im, rg = acq(T_des)
    with pytest.raises(ValueError, match="needs the range maps"):
        build(rig, im, rg).step(im, None)
    with pytest.raises(ValueError, match="desired_ranges"):
        build(rig, im, None, L_at="desired")


@pytest.mark.parametrize("L_at", ["current", "desired", "mean"])
def test_depth_converges_from_d1(world, L_at):
    rig, acq, T_des = world
    im_d, r_d = acq(T_des)
    servo = build(rig, im_d, r_d, gain=0.7, L_at=L_at)
    T = T_des @ pose_from_tu([0.2, -0.15, 0.1], [5.0, -4.0, 5.0])
    for _ in range(50):
        im, rg = acq(T)
        T = T @ se3_exp(servo.step(im, rg).v_rig)
    te, re = pose_error(T, T_des)
    assert np.linalg.norm(te) < 1e-3 and np.linalg.norm(re) < 0.05
