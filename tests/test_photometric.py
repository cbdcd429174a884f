"""DH feature and interaction matrix (eqs. 7-19) against finite differences of analytic images."""

import numpy as np
import pytest

from twin.analytic import AnalyticBoxWorld, lens_poses
from twin.calib import load_rig
from twin.geometry import make_pose, se3_exp
from twin.photometric import DERIVATIVE_7TAP, DHFeature, FeatureConfig, image_gradients

W = 160


@pytest.fixture(scope="module")
def setup():
    rig = load_rig(width=W)
    world = AnalyticBoxWorld(seed=3)
    T = make_pose(t=[0.4, -0.3, 1.2]) @ se3_exp([0, 0, 0, 0.1, -0.2, 0.3])
    return rig, world, T


def fd_columns(rig, world, T, h_t=2e-3, h_r=np.radians(0.1)):
    cols = []
    for k in range(6):
        h = h_t if k < 3 else h_r
        imgs = []
        for s in (+1, -1):
            acq = world.render(rig.cameras, lens_poses(T @ se3_exp(np.eye(6)[k] * s * h), rig.T_flange_camera))
            imgs.append([a.image for a in acq])
        cols.append([(p - m) / (2 * h) for p, m in zip(*imgs)])
    return cols


def test_gradient_filter_scaling_and_direction():
    # a linear ramp I = 2u + 5v has exact gradients with the 7-tap filter
    v, u = np.mgrid[0:40, 0:50].astype(np.float32)
    gu, gv = image_gradients(2 * u + 5 * v)
    assert np.allclose(gu[5:-5, 5:-5], 2.0, atol=1e-4) and np.allclose(gv[5:-5, 5:-5], 5.0, atol=1e-4)
    assert DERIVATIVE_7TAP @ np.arange(-3, 4) == pytest.approx(1.0)


def test_au_and_av_used_for_u_and_v():
    """Eqs. 12-14 per pixel: L_I = -(au dI/du L_x[0] + av dI/dv L_x[1]) @ V. With av = 1.5 au, the
    paper code's defect (au used for dI/dv) would fail this."""
    import dataclasses

    from twin.geometry import invert, twist_transform

    rig = load_rig(width=W)
    cam = dataclasses.replace(rig.cameras[0], av=rig.cameras[0].au * 1.5)
    feat = DHFeature([cam, cam], rig.T_flange_camera, FeatureConfig(blur_sigma_px=0), "hpvs-c1")
    v, u = np.mgrid[0:W, 0:W].astype(np.float32)
    img = 0.5 * u + 3.0 * v + 0.01 * (u - 80) ** 2
    LT = feat.interaction_T([img, img])
    gu, gv = image_gradients(img)
    lf = feat.lenses[0]
    idx = lf.flat_index[:: max(1, lf.n_pixels // 50)]
    sel = np.searchsorted(lf.flat_index, idx)
    Lx = cam.point_interaction_matrix(np.stack([lf.x[sel], lf.y[sel]], 1), 1.0)
    V = twist_transform(invert(rig.T_flange_camera[0]))
    ref = -(cam.au * gu.ravel()[idx, None] * Lx[:, 0] + cam.av * gv.ravel()[idx, None] * Lx[:, 1]) @ V
    np.testing.assert_allclose(LT[:, sel].T, ref, rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("method", ["dhpvs", "hpvs-c1", "hpvs-c2"])
def test_interaction_matrix_against_finite_differences(setup, method):
    """Correlation of L_Theta columns with finite-difference image derivatives, per rig axis.

    Measured (W=160, 1 px pre-blur, 2 mm / 0.1 deg steps): true range 0.992-0.997 per axis, constant
    rho = 1 m 0.955-0.991 (the constant range is an approximation: translations suffer); the fitted
    finite differences are 1.03-1.08 times L with true range (the 7-tap filter's frequency response
    falls below 1 at the texture's finer scales, so gradients are slightly underestimated). Without pre-blur
    the true-range correlations drop to 0.955-0.985 (the 7-tap filter vs the texture's finest scale).
    """
    rig, world, T = setup
    feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(blur_sigma_px=1.0), method)
    acq = world.render(rig.cameras, lens_poses(T, rig.T_flange_camera))
    pre = feat.preprocess([a.image for a in acq])
    LT_true = feat.interaction_T(pre, [a.range_m for a in acq])
    LT_rho1 = feat.interaction_T(pre)
    cols = fd_columns(rig, world, T)
    for k in range(6):
        fd = feat.features(feat.preprocess(cols[k]))
        c_true = np.corrcoef(fd, LT_true[k])[0, 1]
        c_rho1 = np.corrcoef(fd, LT_rho1[k])[0, 1]
        assert c_true > 0.99, (k, c_true)
        assert c_rho1 > 0.95, (k, c_rho1)
        # magnitude too, not just direction (true range)
        scale = np.dot(fd, LT_true[k]) / np.dot(LT_true[k], LT_true[k])
        assert scale == pytest.approx(1.0, abs=0.1), (k, scale)


def test_full_lever_arm_matters(setup):
    """What the rotation-only twist transform (the paper code's defect) misses in the rotation
    columns is the lever-arm term [t]x R: regressing the defective model's residual on that term
    gives a coefficient near 1 (measured 0.81-1.37 per axis)."""
    rig, world, T = setup
    cfg = FeatureConfig(blur_sigma_px=1.0)
    feat = DHFeature(rig.cameras, rig.T_flange_camera, cfg, "dhpvs")
    rot_only = [np.block([[P[:3, :3], np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]) for P in rig.T_flange_camera]
    feat_bad = DHFeature(rig.cameras, rot_only, cfg, "dhpvs")
    acq = world.render(rig.cameras, lens_poses(T, rig.T_flange_camera))
    ranges = [a.range_m for a in acq]
    pre = feat.preprocess([a.image for a in acq])
    L_good, L_bad = feat.interaction_T(pre, ranges), feat_bad.interaction_T(pre, ranges)
    cols = fd_columns(rig, world, T)
    for k in range(3, 6):
        fd = feat.features(feat.preprocess(cols[k]))
        D = L_good[k] - L_bad[k]
        coef = np.dot(fd - L_bad[k], D) / np.dot(D, D)
        assert 0.6 < coef < 1.5, (k, coef)
        assert np.linalg.norm(fd - L_good[k]) < np.linalg.norm(fd - L_bad[k])


def test_feature_stacks_c1_then_c2(setup):
    rig, world, T = setup
    feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(blur_sigma_px=0), "dhpvs")
    imgs = [np.full((W, W), 10, np.float32), np.full((W, W), 20, np.float32)]
    s = feat.features(feat.preprocess(imgs))
    n1 = feat.lenses[0].n_pixels
    assert np.all(s[:n1] == 10) and np.all(s[n1:] == 20)
    assert feat.n_pixels == rig.cameras[0].mask().sum() + rig.cameras[1].mask().sum()
    f2 = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(), "hpvs-c2")
    assert f2.features(f2.preprocess(imgs)).mean() == pytest.approx(20)
