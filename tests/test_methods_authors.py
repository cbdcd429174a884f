"""``dhpvs-authors``: the paper's public code's feature and L, against finite differences with its
two defects off, and against the stated approximations with them on."""

import numpy as np
import pytest

import twin.methods as tm
from tests.helpers import analytic_world
from twin.control import ControlConfig
from twin.geometry import invert, make_pose, pose_error, pose_from_tu, se3_exp, twist_transform
from twin.methods.authors import AuthorsLens, AuthorsOptions, rig_twist_transform
from twin.photometric import FeatureConfig

W = 80


@pytest.fixture(scope="module")
def world():
    return analytic_world(W, 3, make_pose(t=[0.4, -0.3, 1.2]) @ se3_exp([0, 0, 0, 0.1, -0.2, 0.3]))


def build(rig, images, **options):
    return tm.get("dhpvs-authors").build(rig.cameras, rig.T_flange_camera, images, FeatureConfig(),
                                         ControlConfig(gain=1.0), options)


def test_pixels_rectangle_minus_border_and_zero_rows_outside_the_model(world):
    rig, acq, T = world
    cam = rig.cameras[0]
    lens = AuthorsLens(cam, rig.T_flange_camera[0], AuthorsOptions())
    assert lens.n_pixels == (cam.width - 20) * (cam.height - 20)       # no circular mask, 10 px border
    assert (lens.mask & ~cam.mask(border=0)).any()                      # corners beyond the fisheye circle
    full = AuthorsLens(cam, rig.T_flange_camera[0], AuthorsOptions(border_px=0))   # the corners leave the UCM
    Au, Av = full.rows(full.inv_rho)
    assert (~full.valid).any() and np.all(Au[:, ~full.valid] == 0) and np.all(Av[:, ~full.valid] == 0)
    im = acq(T)[0]
    servo = build(rig, im)
    s = servo.linearize(im).s
    assert s.size == 2 * lens.n_pixels
    outside = ~lens.circle.reshape(-1)[lens.flat_index]
    assert outside.any() and np.all(s[: lens.n_pixels][outside] == 0)   # black beyond the image circle


def test_range_is_constant_depth_along_the_axis(world):
    """1/rho = Z_s / Z: the range of each pixel's ray to the plane Z = depth_z_m (negative beyond 90 deg)."""
    rig, _, _ = world
    cam = rig.cameras[1]
    for z in (1.0, 2.5):
        lens = AuthorsLens(cam, rig.T_flange_camera[1], AuthorsOptions(depth_z_m=z))
        idx = lens.flat_index[lens.valid]
        uv = np.stack([idx % cam.width, idx // cam.width], 1).astype(float)
        Xs = cam.unproject(uv)
        np.testing.assert_allclose(lens.inv_rho[lens.valid], Xs[:, 2] / z, rtol=1e-12)
        assert (lens.inv_rho[lens.valid] < 0).any()                     # the 191 deg lens sees past 90 deg


def test_interaction_matrix_against_finite_differences_defects_off(world):
    """With the true range in place of Z/Z_s, and the defects off, each rig axis's row of L
    matches (s(+h) - s(-h)) / 2h inside the image circle (as the paper's L does; 1 px pre-blur).

    Measured (W = 80, 2 mm / 0.1 deg): correlation 0.983-0.992 per axis, fitted scale 1.07-1.11 (the
    7-tap filter's loss at fine scales, as for dhpvs); with the method's own 1/rho = Z_s / Z the
    rotation rows keep 0.983-0.987, the translation rows drop to 0.88-0.91 (scale 0.57-0.66).
    """
    rig, acq, T = world
    im, rg = acq(T)
    servo = build(rig, im, blur_sigma_px=1.0)
    pre = servo.preprocess(im)
    rows, inner = [], []
    for lf, r in zip(servo.lenses, rg):
        rho = r.reshape(-1)[lf.flat_index].astype(float)
        rows.append(lf.interaction_T(pre[len(rows)], lf.rows(np.where(rho > 0, 1.0 / np.maximum(rho, 1e-9), 0.0))))
        inner.append(lf.camera.mask(border=6).reshape(-1)[lf.flat_index])
    LT, inner = np.concatenate(rows, 1), np.concatenate(inner)
    for k in range(6):
        h = 2e-3 if k < 3 else np.radians(0.1)
        sp = servo.linearize(acq(T @ se3_exp(np.eye(6)[k] * h))[0]).s
        sm = servo.linearize(acq(T @ se3_exp(-np.eye(6)[k] * h))[0]).s
        fd = ((sp - sm) / (2 * h))[inner]
        L = LT[k][inner]
        assert np.corrcoef(fd, L)[0, 1] > 0.98, k
        assert np.dot(fd, L) / np.dot(L, L) == pytest.approx(1.07, abs=0.08), k


def test_defects_on_are_the_stated_approximations(world):
    """y_gradient_scale 'au': the v-gradient rows scale by au/av, the u rows unchanged;
    lever_arm False: the rows of the rotation-only twist [R 0; 0 R], i.e. eq. 17 without [t]x R."""
    rig, _, _ = world
    cam, T = rig.cameras[0], rig.T_flange_camera[0]
    ref = AuthorsLens(cam, T, AuthorsOptions())
    au = AuthorsLens(cam, T, AuthorsOptions(y_gradient_scale="au"))
    np.testing.assert_array_equal(au.rows(ref.inv_rho)[0], ref.rows(ref.inv_rho)[0])
    np.testing.assert_allclose(au.rows(ref.inv_rho)[1], ref.rows(ref.inv_rho)[1] * (cam.au / cam.av), rtol=1e-6)
    assert cam.au != cam.av
    noarm = AuthorsLens(cam, T, AuthorsOptions(lever_arm=False))
    T_rot = T.copy()
    T_rot[:3, 3] = 0.0
    rot = AuthorsLens(cam, T_rot, AuthorsOptions())
    for a, b in zip(noarm.rows(ref.inv_rho), rot.rows(ref.inv_rho)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6 * np.abs(b).max())
    V = twist_transform(invert(T))
    Vd = rig_twist_transform(T, lever_arm=False)
    np.testing.assert_array_equal(Vd[:3, :3], V[:3, :3])
    np.testing.assert_array_equal(Vd[3:, 3:], V[3:, 3:])
    assert np.all(Vd[:3, 3:] == 0) and np.abs(V[:3, 3:]).max() > 0.01


@pytest.mark.parametrize("options", [{}, {"y_gradient_scale": "au", "lever_arm": False}], ids=["paper-L", "defects"])
def test_converges_from_a_small_displacement(world, options):
    rig, acq, T_des = world
    servo = build(rig, acq(T_des)[0], **options)
    T = T_des @ pose_from_tu([0.05, -0.04, 0.03], [2.0, -1.5, 1.5])
    for _ in range(60):
        T = T @ se3_exp(0.5 * servo.step(acq(T)[0]).v_rig)
    te, re = pose_error(T, T_des)
    assert np.linalg.norm(te) < 2e-3 and np.linalg.norm(re) < 0.1


def test_options_are_checked():
    m = tm.get("dhpvs-authors")
    for bad in ({"y_gradient_scale": "ay"}, {"border_px": -1}, {"depth_z_m": 0.0}, {"lever_arm": "no"}):
        with pytest.raises(ValueError, match=rf"options\.{next(iter(bad))}"):
            tm.make_options(m, bad)
