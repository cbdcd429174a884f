"""DH-PGM: the mixture, L_G against finite differences of G (also at the mask border), the
lambda_g schedule, convergence in the analytic world."""

import cv2
import numpy as np
import pytest

import twin.methods as tm
from tests.helpers import analytic_world
from twin.analytic import AnalyticBoxWorld, lens_poses
from twin.calib import load_rig
from twin.control import ControlConfig
from twin.geometry import make_pose, pose_error, pose_from_tu, se3_exp
from twin.methods.pgm import PGMLens, PGMOptions, gaussian_kernel
from twin.photometric import FeatureConfig, preprocess

W = 80


def test_mixture_is_the_gaussian_sum_over_the_mask():
    """G(u_g) = sum_{u in M} I(u) exp(-|u_g - u|^2 / (2 lambda^2)), cut at round(3 lambda), by a
    direct double sum at a few pixels (one near the image edge)."""
    cam = load_rig(width=40).cameras[0]
    lf = PGMLens(cam, np.eye(4), FeatureConfig())
    img = np.random.default_rng(2).uniform(0, 255, (40, 40)).astype(np.float32)
    lam = 1.7
    k = gaussian_kernel(lam)
    assert k.size == 2 * round(3 * lam) + 1 and k[k.size // 2] == 1.0
    G = lf.mixture(img, k)
    r = k.size // 2
    M = lf.mask > 0
    for vg, ug in ((20, 20), (3, 17), (30, 8)):
        ref = sum(img[v, u] * np.exp(-((v - vg) ** 2 + (u - ug) ** 2) / (2 * lam * lam))
                  for v in range(max(0, vg - r), min(40, vg + r + 1)) for u in range(max(0, ug - r), min(40, ug + r + 1))
                  if M[v, u])
        assert G[vg, ug] == pytest.approx(ref, rel=1e-5)


def test_levels_of_the_schedule():
    assert PGMOptions().levels() == (3.0, 1.5, 1.0)
    assert PGMOptions(lambda_start_px=4.0).levels() == (4.0, 2.0, 1.0)
    assert PGMOptions(lambda_start_px=1.0).levels() == (1.0,)
    assert PGMOptions(lambda_start_px=5.0, lambda_min_px=2.0, shrink=0.6).levels() == pytest.approx((5.0, 3.0, 2.0))


# --- L_G against finite differences --------------------------------------------------------------


@pytest.fixture(scope="module")
def world():
    rig, acq, T = analytic_world(W, 3, make_pose(t=[0.4, -0.3, 1.2]) @ se3_exp([0, 0, 0, 0.1, -0.2, 0.3]))

    fd = []
    for k in range(6):
        h = 2e-3 if k < 3 else np.radians(0.1)
        fd.append((h, acq(T @ se3_exp(np.eye(6)[k] * h))[0], acq(T @ se3_exp(-np.eye(6)[k] * h))[0]))
    return rig, acq, T, fd


def lagrangian_rows(lf: PGMLens, pre, k, lam, range_m):
    """The alternative 'Gaussians move with their pixels at constant weight' derivative,
    sum_u I(u) k(u_g - u) (u_g - u) / lambda^2 . du/dt(u), lens frame (6, H, W)."""
    r = k.size // 2
    kd = (k * np.arange(-r, r + 1) / lam**2).astype(np.float32)[::-1].copy()  # convolution = flipped correlation
    inv = np.where(range_m > 0, 1.0 / np.maximum(range_m, 1e-6), 1.0).astype(np.float32)
    out = np.empty_like(lf.A_u)
    IM = pre * lf.mask
    for c in range(6):
        s = inv if c < 3 else 1.0
        fu, fv = -lf.A_u[c] * s * IM, -lf.A_v[c] * s * IM  # I * pixel velocity rows (alpha L_x)
        out[c] = (cv2.sepFilter2D(fu, cv2.CV_32F, kd, k, borderType=cv2.BORDER_CONSTANT)
                  + cv2.sepFilter2D(fv, cv2.CV_32F, k, kd, borderType=cv2.BORDER_CONSTANT))
    return out


@pytest.mark.parametrize("lam", [2.0, 4.0])
def test_LG_against_finite_differences_of_G(world, lam):
    """L_G = the mixture filter on each column of L_I (true range here, so both translation and
    rotation columns are exact up to the 7-tap gradient), per lens and rig axis, over all pixels
    and over the band within 2 lambda of the mask border (where a missing border term would show).

    Measured (W=80): all pixels 0.997-0.9997, border band 0.997-0.9997, fitted scale 1.01-1.06.
    The constant-weight 'moving Gaussians' derivative misses the divergence of the image flow
    (and the border flux): 0.18-0.98 overall, down to -0.2 in the band.
    """
    rig, acq, T, fd = world
    im, rg = acq(T)
    k = gaussian_kernel(lam)
    for i in (0, 1):
        lf = PGMLens(rig.cameras[i], rig.T_flange_camera[i], FeatureConfig())
        pre = preprocess(im[i], 1.0)
        LT = lf.rig_rows(lf.interaction_lens(pre, k, rg[i]))
        LT_lag = lf.rig_rows(lagrangian_rows(lf, pre, k, lam, rg[i]))
        m = (lf.mask > 0).astype(np.uint8)
        d_in = cv2.distanceTransform(m, cv2.DIST_L2, 5)
        d_out = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
        band = ((((d_in > 0) & (d_in <= 2 * lam)) | ((d_out > 0) & (d_out <= 2 * lam)))).ravel()
        worse = 0
        for ax, (h, ip, imn) in enumerate(fd):
            g = ((lf.mixture(preprocess(ip[i], 1.0), k) - lf.mixture(preprocess(imn[i], 1.0), k)) / (2 * h)).ravel()
            L = LT[ax]
            assert np.corrcoef(g, L)[0, 1] > 0.995, (i, ax)
            assert np.corrcoef(g[band], L[band])[0, 1] > 0.995, (i, ax)
            assert np.dot(g, L) / np.dot(L, L) == pytest.approx(1.035, abs=0.04), (i, ax)
            worse += np.corrcoef(g, LT_lag[ax])[0, 1] < 0.9
        assert worse >= 4  # the alternative is clearly wrong on most axes


# --- schedule and servo ----------------------------------------------------------------------------


def servo(world, **options):
    rig, acq, T, _ = world
    return tm.get("dhpgm").build(rig.cameras, rig.T_flange_camera, acq(T)[0], FeatureConfig(), ControlConfig(gain=0.5),
                                 options)


def test_schedule_moves_on_when_the_cost_stalls(world):
    """The same (displaced) acquisition again and again: the cost stalls at every level, so each
    level serves two steps (the second sees no change), then lambda_g stays at its floor; the
    desired mixture follows the level (e = 0 when the current images are the desired ones)."""
    rig, acq, T, _ = world
    sv = servo(world)
    im = acq(T @ pose_from_tu([0.02, 0.0, 0.0], [0.0, 0.5, 0.0]))[0]
    lams = [sv.step(im).extra["lambda_g_px"] for _ in range(6)]
    assert lams == [3.0, 3.0, 1.5, 1.5, 1.0, 1.0]
    st = sv.step(acq(T)[0])
    assert st.extra["pgm_level"] == 2 and st.cost == 0.0 and st.extra["photometric_cost"] == 0.0
    sv.reset()
    assert sv.lambda_g_px == 3.0
    with pytest.raises(ValueError, match="level"):
        sv.reset(3)


def test_schedule_rule(world):
    """stalled: |prev - cost| <= switch_rel * gain * prev; dropped: cost <= switch_drop * the level's first cost."""
    sv = servo(world, switch_rel=1e-3, switch_drop=0.01)  # gain 0.5: stall threshold 5e-4 relative
    assert not sv._update_schedule(100.0) and not sv._update_schedule(99.9)  # -1e-3: still moving
    assert sv._update_schedule(99.86) and sv.level == 1  # -4e-4: stalled
    assert not sv._update_schedule(50.0) and not sv._update_schedule(0.6)
    assert sv._update_schedule(0.5) and sv.level == 2  # 1 % of the level's first cost
    assert not sv._update_schedule(0.5) and sv.level == 2  # the floor is the last level


@pytest.mark.parametrize("disp", [([0.25, -0.2, 0.15], [6.0, -5.0, 7.0]), ([0.5, 0.45, -0.4], [10.0, -12.0, 9.0])],
                         ids=["d1", "d2"])
def test_dhpgm_converges(disp):
    """From a d1- and a d2-size start (W=64, gain 0.7, 60 iterations): measured 0.0000 mm /
    0.0000 deg, the schedule reaching lambda_g = 1 px after ~25 iterations."""
    rig = load_rig(width=64)
    box = AnalyticBoxWorld(seed=1)
    T_des = make_pose(t=[0.3, 0.2, 1.3])

    def acq(T):
        return [a.image for a in box.render(rig.cameras, lens_poses(T, rig.T_flange_camera))]

    sv = tm.get("dhpgm").build(rig.cameras, rig.T_flange_camera, acq(T_des), FeatureConfig(), ControlConfig(gain=0.7))
    T = T_des @ pose_from_tu(*disp)
    for _ in range(60):
        st = sv.step(acq(T))
        T = T @ se3_exp(st.v_rig)
    te, re = pose_error(T, T_des)
    assert np.linalg.norm(te) < 1e-4 and np.linalg.norm(re) < 0.01
    assert st.extra["lambda_g_px"] == 1.0


@pytest.mark.parametrize("L_at", ["desired", "mean"])
def test_dhpgm_L_at_desired_and_mean(L_at):
    """L_G at the desired images (cached per level) or at the mean images also converges."""
    rig = load_rig(width=64)
    box = AnalyticBoxWorld(seed=1)
    T_des = make_pose(t=[0.3, 0.2, 1.3])

    def acq(T):
        return [a.image for a in box.render(rig.cameras, lens_poses(T, rig.T_flange_camera))]

    sv = tm.get("dhpgm").build(rig.cameras, rig.T_flange_camera, acq(T_des), FeatureConfig(),
                               ControlConfig(gain=0.7, L_at=L_at))
    T = T_des @ pose_from_tu([0.1, -0.08, 0.06], [3.0, -2.0, 3.0])
    for _ in range(50):
        T = T @ se3_exp(sv.step(acq(T)).v_rig)
    te, re = pose_error(T, T_des)
    assert np.linalg.norm(te) < 1e-3 and np.linalg.norm(re) < 0.05
