"""Robust DHPVS: M-estimator weights, MAD scale, weighted rows against finite differences, and
convergence with an occluder that biases plain DHPVS."""

import numpy as np
import pytest

import twin.methods as tm
from tests.helpers import analytic_world
from twin.control import ControlConfig
from twin.geometry import make_pose, pose_error, pose_from_tu, se3_exp
from twin.methods.robust import C_FACTOR, m_weights, mad_scale, median, row_scales
from twin.photometric import FeatureConfig

W = 80


# --- weights and scale ---------------------------------------------------------------------------


def test_weights_against_hand_computed_values():
    """sigma is chosen so that C = c * sigma = 1 (C_FACTOR are ViSP's constants)."""
    assert C_FACTOR == {"tukey": 4.6851, "huber": 1.2107, "cauchy": 2.3849}
    r = np.array([0.0, 0.5, -0.5, 0.9, 1.0, 1.5, -4.0])
    tukey = m_weights(r, "tukey", 1 / 4.6851)  # (1 - r^2)^2 inside |r| < 1, else 0
    np.testing.assert_allclose(tukey, [1.0, 0.5625, 0.5625, 0.0361, 0.0, 0.0, 0.0], atol=1e-6)
    huber = m_weights(r, "huber", 1 / 1.2107)  # min(1, 1 / |r|)
    np.testing.assert_allclose(huber, [1.0, 1.0, 1.0, 1.0, 1.0, 2 / 3, 0.25], atol=1e-6)
    cauchy = m_weights(np.array([0.0, 1.0, -2.0, 3.0]), "cauchy", 1 / 2.3849)  # 1 / (1 + r^2)
    np.testing.assert_allclose(cauchy, [1.0, 0.5, 0.2, 0.1], atol=1e-6)
    for est in ("tukey", "huber", "cauchy"):
        np.testing.assert_allclose(row_scales(r, est, 0.7) ** 2, m_weights(r, est, 0.7), rtol=1e-6)


def test_mad_scale_and_floor():
    # median 3, |r - 3| = 2, 1, 0, 1, 97 -> MAD 1 -> sigma 1.4826, whatever the outlier
    assert mad_scale(np.array([1.0, 2, 3, 4, 100], np.float32), 0.1) == pytest.approx(1.4826)
    assert mad_scale(np.array([1.0, 2, 3, 4, 1e6], np.float32), 0.1) == pytest.approx(1.4826)
    # even size: median 2.5, |r - 2.5| = 1.5, .5, .5, 1.5 -> MAD 1
    assert mad_scale(np.array([1.0, 2, 3, 4], np.float32), 0.1) == pytest.approx(1.4826)
    assert mad_scale(np.zeros(100, np.float32), 1.0) == 1.0  # converged ideal images: the floor
    rng = np.random.default_rng(1)
    for n in (999, 1000):
        a = rng.normal(size=n).astype(np.float32)
        assert median(a) == pytest.approx(float(np.median(a)), abs=1e-6)


# --- the servo with an occluder --------------------------------------------------------------------


@pytest.fixture(scope="module")
def world():
    rig, acq, T_des = analytic_world(W, 1, make_pose(t=[0.3, 0.2, 1.3]))
    return rig, (lambda T: acq(T)[0]), T_des


def occlude(images, value=0.0, v0=20, u0=20, n=24):
    """A constant n x n patch pasted into lens c1 at fixed pixels (not in the desired images)."""
    c1 = images[0].copy()
    c1[v0 : v0 + n, u0 : u0 + n] = value
    return [c1, images[1]]


def test_weighted_rows_against_finite_differences_with_occluder(world):
    """With the patch in the current images, its pixels do not move with the rig (FD = 0) while L
    sees its strong edges: the plain rows lose correlation with the FD, the Tukey-weighted rows
    (the patch's residuals get weight 0) keep it. Measured (W=80, rho = 1 m): plain translations
    0.87-0.91, rotations 0.80-0.93; weighted 0.950-0.959 and 0.973-0.981 (unoccluded DHPVS:
    0.948-0.973 and 0.977-0.984, test_methods)."""
    rig, acq, T_des = world
    T = T_des @ pose_from_tu([0.01, 0.0, 0.0], [0.3, 0.0, 0.0])
    servo = tm.get("dhpvs-robust").build(rig.cameras, rig.T_flange_camera, acq(T_des), FeatureConfig(), ControlConfig())
    lin = servo.linearize(occlude(acq(T)))
    w = lin.weights
    patch_share = 24 * 24 / w.size
    assert patch_share < np.mean(w == 0) < 1.5 * patch_share  # the patch and its blurred rim are rejected
    for k in range(6):
        h = 2e-3 if k < 3 else np.radians(0.1)
        fd = (servo.linearize(occlude(acq(T @ se3_exp(np.eye(6)[k] * h)))).s
              - servo.linearize(occlude(acq(T @ se3_exp(-np.eye(6)[k] * h)))).s) / (2 * h)
        plain = np.corrcoef(fd, lin.LT[k])[0, 1]
        weighted = np.corrcoef(w * fd, w * lin.LT[k])[0, 1]
        assert weighted > (0.94 if k < 3 else 0.97) and weighted > plain + 0.02, (k, plain, weighted)


def run(world, name, T0, options=None, iters=100, occluder=occlude):
    rig, acq, T_des = world
    servo = tm.get(name).build(rig.cameras, rig.T_flange_camera, acq(T_des), FeatureConfig(blur_sigma_px=0.0),
                               ControlConfig(gain=0.7), options)
    T = T0
    for _ in range(iters):
        st = servo.step(occluder(acq(T)))
        T = T @ se3_exp(st.v_rig)
    te, re = pose_error(T, T_des)
    return 1e3 * np.linalg.norm(te), np.linalg.norm(re), st


def test_robust_converges_where_plain_dhpvs_is_biased(world):
    """A black 24 x 24 px patch on lens c1 (9 % of its image), d1-size start, 100 iterations.
    Measured (W=80): plain DHPVS stops 85.7 mm / 1.12 deg off; Tukey 0.000 mm / 0.0000 deg (the
    patch's rows get weight 0 and the rest converges exactly); Huber 0.47 mm, Cauchy 0.012 mm."""
    T0 = world[2] @ pose_from_tu([0.25, -0.2, 0.15], [6.0, -5.0, 7.0])
    te_plain, re_plain, _ = run(world, "dhpvs", T0)
    te_rob, re_rob, st = run(world, "dhpvs-robust", T0)
    assert te_plain > 20.0 and re_plain > 0.3  # measurably biased
    assert te_rob < 0.1 and re_rob < 0.01  # sub-0.1 mm
    assert st.extra["scale_dn"] == 1.0  # converged: the MAD is below the floor
    assert 0.85 < st.extra["weight_mean"] < 0.95  # about the patch's share of the rows is rejected


def test_huber_and_visp_row_scale_also_remove_the_bias(world):
    T0 = world[2] @ pose_from_tu([0.1, -0.08, 0.06], [3.0, -2.0, 3.0])
    for options, bound_mm in ((dict(estimator="huber"), 1.0), (dict(row_scale="w"), 0.1)):
        te, re, _ = run(world, "dhpvs-robust", T0, options, iters=60)
        assert te < bound_mm and re < 0.05, (options, te, re)


@pytest.mark.parametrize("row_scale", ["sqrt_w", "w"])
def test_step_solves_the_weighted_normal_equations(world, row_scale):
    """v_rig = -lambda (L^T W L)^-1 L^T W e with W = diag(linearize().weights): w for 'sqrt_w'
    (IRLS), w^2 for 'w' (ViSP / libPeR)."""
    rig, acq, T_des = world
    servo = tm.get("dhpvs-robust").build(rig.cameras, rig.T_flange_camera, acq(T_des), FeatureConfig(),
                                         ControlConfig(gain=0.5), {"row_scale": row_scale})
    im = occlude(acq(T_des @ pose_from_tu([0.03, -0.02, 0.02], [1.0, -0.5, 1.0])))
    lin = servo.linearize(im)
    e = lin.s - servo.s_star
    w_est = m_weights(e, "tukey", mad_scale(e, 1.0))
    np.testing.assert_allclose(lin.weights, w_est if row_scale == "sqrt_w" else w_est**2, rtol=1e-5, atol=1e-7)
    L = lin.LT.T.astype(np.float64)
    w = lin.weights.astype(np.float64)
    v_ref = -0.5 * np.linalg.solve(L.T @ (w[:, None] * L), L.T @ (w * e))
    np.testing.assert_allclose(servo.step(im).v_rig, v_ref, rtol=1e-3, atol=1e-6 * np.abs(v_ref).max())


@pytest.mark.parametrize("L_at", ["desired", "mean"])
def test_robust_L_at_desired_and_mean_with_occluder(world, L_at):
    T0 = world[2] @ pose_from_tu([0.1, -0.08, 0.06], [3.0, -2.0, 3.0])
    rig, acq, T_des = world
    servo = tm.get("dhpvs-robust").build(rig.cameras, rig.T_flange_camera, acq(T_des), FeatureConfig(blur_sigma_px=0.0),
                                         ControlConfig(gain=0.7, L_at=L_at))
    T = T0
    for _ in range(50):
        T = T @ se3_exp(servo.step(occlude(acq(T))).v_rig)
    te, re = pose_error(T, T_des)
    assert np.linalg.norm(te) < 1e-4 and np.linalg.norm(re) < 0.01
