"""The method registry and protocol: every registered method builds, steps, keeps the sign
convention and has an interaction matrix that matches finite differences in the analytic world."""

import dataclasses

import numpy as np
import pytest

import twin.methods as tm
from tests.helpers import analytic_world
from twin.control import (
    ControlConfig,
    DegenerateInteraction,
    PhotometricServo,
    normal_equations,
)
from twin.geometry import make_pose, pose_from_tu, se3_exp
from twin.methods.base import check_method
from twin.photometric import METHODS, DHFeature, FeatureConfig, lenses_of

W = 80
BUILTINS = ("dhpvs", "hpvs-c1", "hpvs-c2", "dhpvs-robust", "dhpvs-depth", "dhpgm")


@pytest.fixture(scope="module")
def world():
    return analytic_world(W, 3, make_pose(t=[0.4, -0.3, 1.2]) @ se3_exp([0, 0, 0, 0.1, -0.2, 0.3]))


@pytest.fixture(scope="module")
def fd_acquisitions(world):
    """Acquisitions at T exp(+-h e_k) for the six rig axes (2 mm, 0.1 deg)."""
    rig, acq, T = world
    out = []
    for k in range(6):
        h = 2e-3 if k < 3 else np.radians(0.1)
        out.append((h, acq(T @ se3_exp(np.eye(6)[k] * h)), acq(T @ se3_exp(-np.eye(6)[k] * h))))
    return out


def build(name, rig, images, ranges, options=None, **control):
    return tm.get(name).build(rig.cameras, rig.T_flange_camera, images, FeatureConfig(), ControlConfig(**control),
                              options, ranges)


def ranges_for(name, ranges):
    """What the loop passes: range maps only to methods that need them."""
    return ranges if tm.get(name).needs_ranges else None


# --- registry ------------------------------------------------------------------------------------


def test_builtins_registered_in_order_and_valid():
    assert tm.names()[: len(BUILTINS)] == BUILTINS
    for name in BUILTINS:
        m = tm.get(name)
        check_method(m)
        assert m.name == name and isinstance(m.summary, str) and m.summary
    assert tm.get("dhpvs-depth").needs_ranges and not tm.get("dhpgm").needs_ranges


def test_paper_methods_keep_photometric_names():
    """twin.photometric's METHODS / lenses_of stay the paper's three, and agree with the registry."""
    assert METHODS == ("dhpvs", "hpvs-c1", "hpvs-c2")
    for name in METHODS:
        assert tm.get(name).lenses == lenses_of(name)
    assert tm.get("dhpgm").lenses == (0, 1)


def test_unknown_method_lists_the_known_names():
    with pytest.raises(tm.UnknownMethodError) as exc:
        tm.get("dhpvs-turbo")
    assert isinstance(exc.value, ValueError)
    msg = str(exc.value)
    assert "'dhpvs-turbo'" in msg and all(n in msg for n in BUILTINS)


def test_register_refuses_duplicates_and_non_methods():
    with pytest.raises(ValueError, match="already registered"):
        tm.register(tm.get("dhpvs"))
    with pytest.raises(ValueError, match="already registered"):
        tm.register(tm.get("dhpgm"), replace=True)  # built-ins cannot be replaced
    with pytest.raises(TypeError, match="missing"):
        tm.register(object())

    @dataclasses.dataclass(frozen=True)
    class BadLenses:
        name: str = "bad-lenses"
        lenses: tuple = (2,)
        needs_ranges: bool = False
        Options: type = tm.NoOptions
        summary: str = "x"

        def build(self, *a, **k):
            raise AssertionError

    with pytest.raises(TypeError, match="lenses"):
        tm.register(BadLenses())
    assert "bad-lenses" not in tm.names()


@pytest.mark.parametrize("name, bad", [
    ("dhpvs-robust", dict(estimator="bisquare")),
    ("dhpvs-robust", dict(scale_floor_dn=0.0)),
    ("dhpvs-robust", dict(scale_floor_dn=float("nan"))),
    ("dhpvs-robust", dict(row_scale="sqrt")),
    ("dhpgm", dict(lambda_start_px=0.5, lambda_min_px=1.0)),
    ("dhpgm", dict(lambda_min_px=-1.0)),
    ("dhpgm", dict(shrink=1.0)),
    ("dhpgm", dict(switch_rel=float("inf"))),
    ("dhpgm", dict(kernel_cut=True)),
], ids=lambda v: v if isinstance(v, str) else ",".join(v))
def test_bad_options_name_the_field(name, bad):
    field = next(iter(bad))
    with pytest.raises(ValueError, match=rf"field 'options\.{field}': expected .*, got "):
        tm.make_options(tm.get(name), bad)


def test_make_options_unknown_field_and_types():
    m = tm.get("dhpvs-robust")
    with pytest.raises(ValueError, match=r"'options\.c': expected one of the fields estimator, scale_floor_dn, row_scale"):
        tm.make_options(m, {"c": 4.6851})
    with pytest.raises(ValueError, match=r"'options\.mu': expected no field here"):
        tm.make_options(tm.get("dhpvs"), {"mu": 1})
    assert tm.make_options(m, None) == m.Options()
    assert tm.make_options(m, {"estimator": "huber"}).estimator == "huber"
    with pytest.raises(ValueError, match="expected a mapping"):
        tm.make_options(m, ["huber"])


# --- the paper's methods are unchanged -----------------------------------------------------------


@pytest.mark.parametrize("name", METHODS)
@pytest.mark.parametrize("control", [dict(gain=0.7), dict(law="lm", mu=0.05, L_at="desired"), dict(L_at="mean")],
                         ids=["gn", "lm-desired", "mean"])
def test_paper_methods_bit_identical_to_photometric_servo(world, name, control):
    """Through the registry, dhpvs / hpvs-c1 / hpvs-c2 give exactly PhotometricServo's twists
    along a short closed loop (same e, cost, cond)."""
    rig, acq, T_des = world
    im_d, r_d = acq(T_des)
    cfg = ControlConfig(**control)
    ref = PhotometricServo(DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(), name), im_d, cfg)
    new = tm.get(name).build(rig.cameras, rig.T_flange_camera, im_d, FeatureConfig(), cfg)
    T_a = T_b = T_des @ pose_from_tu([0.05, -0.04, 0.03], [2.0, -1.0, 1.5])
    for _ in range(3):
        a, b = ref.step(acq(T_a)[0]), new.step(acq(T_b)[0])
        assert np.array_equal(a.v_rig, b.v_rig) and np.array_equal(a.e, b.e)
        assert a.cost == b.cost and a.cond == b.cond and b.extra == {}
        T_a, T_b = T_a @ se3_exp(a.v_rig), T_b @ se3_exp(b.v_rig)


def test_normal_equations_weights_hook():
    """w=None is the former computation bit for bit; weights give L^T W L and L^T W e."""
    rng = np.random.default_rng(0)
    LT = rng.normal(size=(6, 500)).astype(np.float32)
    e = rng.normal(size=500).astype(np.float32)
    H, g = normal_equations(LT, e)
    assert np.array_equal(H, (LT @ LT.T).astype(np.float64)) and np.array_equal(g, (LT @ e).astype(np.float64))
    w = rng.uniform(0, 1, 500)
    Hw, gw = normal_equations(LT, e, w)
    L = LT.T.astype(np.float64)
    np.testing.assert_allclose(Hw, L.T @ (w[:, None] * L), rtol=1e-5)
    np.testing.assert_allclose(gw, L.T @ (w * e), rtol=1e-4, atol=1e-4)
    assert np.array_equal(Hw, Hw.T)


def test_row_scale_hook_of_the_feature(world):
    """DHFeature.interaction_T(row_scale=r) = diag(r) L, for the constant and the range-map rows."""
    rig, acq, T = world
    im, rg = acq(T)
    feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(), "dhpvs")
    pre = feat.preprocess(im)
    r = np.random.default_rng(3).uniform(0, 1, feat.n_pixels).astype(np.float32)
    for ranges in (None, rg):
        LT = feat.interaction_T(pre, ranges)
        np.testing.assert_allclose(feat.interaction_T(pre, ranges, row_scale=r), LT * r, rtol=1e-5,
                                   atol=1e-5 * np.abs(LT).max())


# --- protocol sweep over every registered method ---------------------------------------------------


@pytest.mark.parametrize("name", BUILTINS + ("dhpvs-authors",))
def test_protocol_step_and_sign(world, name):
    """step(): a finite rig twist, timings, e = linearize().s - s*, cost = ||e||^2; moving along
    a fraction of v_rig lowers the cost (sign convention of eq. 10)."""
    rig, acq, T_des = world
    im_d, r_d = acq(T_des)
    servo = build(name, rig, im_d, r_d, gain=1.0)
    T0 = T_des @ pose_from_tu([0.02, -0.015, 0.01], [0.8, -0.5, 0.6])
    im0, r0 = acq(T0)
    st = servo.step(im0, ranges_for(name, r0))
    assert st.v_rig.shape == (6,) and np.all(np.isfinite(st.v_rig))
    assert set(st.timings_ms) >= {"feature_L", "solve"} and isinstance(st.extra, dict)
    assert st.cost == pytest.approx(float(np.dot(st.e.astype(np.float64), st.e)), rel=1e-9)
    assert np.isfinite(st.cond) and st.cond >= 1
    lin = servo.linearize(im0, ranges_for(name, r0))
    assert lin.LT.shape == (6, st.e.size) and lin.s.shape == st.e.shape and lin.LT.dtype == np.float32
    im1, r1 = acq(T0 @ se3_exp(0.3 * st.v_rig))
    assert servo.step(im1, ranges_for(name, r1)).cost < st.cost


@pytest.mark.parametrize("name", BUILTINS)
def test_flat_images_are_degenerate(world, name):
    rig, _, _ = world
    flat = [np.full((W, W), 100, np.float32)] * 2
    ranges = [np.full((W, W), 2.0, np.float32)] * 2
    servo = build(name, rig, flat, ranges)
    with pytest.raises(DegenerateInteraction):
        servo.step(flat, ranges_for(name, ranges))


@pytest.mark.parametrize("name", BUILTINS)
def test_interaction_matrix_against_finite_differences(world, fd_acquisitions, name):
    """Per rig axis k: the k-th row of L^T (at the desired pose, e = 0) against (s(+h) - s(-h)) / 2h.

    Measured (W=80, 1 px pre-blur, 2 mm / 0.1 deg): rho = 1 m methods (dhpvs, hpvs-c*, robust,
    dhpgm) translations 0.948-0.973 with fitted scale 0.36-0.49 (rho = 1 m against a room 1.2-3.4 m
    away); rotations 0.977-0.984, scale 1.07-1.11 (dhpgm 0.992-0.997, scale 1.005-1.019: its wide
    kernel undoes the 7-tap filter's loss at fine scales); dhpvs-depth all axes 0.984-0.993, scale
    1.06-1.11. Robust rows are weighted (all weights 1 at e = 0; occluded: test_methods_robust).
    """
    rig, acq, T = world
    im, rg = acq(T)
    servo = build(name, rig, im, rg)
    lin = servo.linearize(im, ranges_for(name, rg))
    w = np.ones(lin.s.size) if lin.weights is None else lin.weights
    for k, (h, (ip, rp), (imn, rn)) in enumerate(fd_acquisitions):
        fd = (servo.linearize(ip, ranges_for(name, rp)).s - servo.linearize(imn, ranges_for(name, rn)).s) / (2 * h)
        L = lin.LT[k]
        c = np.corrcoef(w * fd, w * L)[0, 1]
        scale = np.dot(w * fd, w * L) / np.dot(w * L, w * L)
        if k >= 3 or name == "dhpvs-depth":
            assert c > 0.975, (k, c)
            assert scale == pytest.approx(1.07, abs=0.08), (k, scale)
        else:
            assert c > 0.94, (k, c)
            assert 0.3 < scale < 0.6, (k, scale)  # rho = 1 m against a room 1.2-3.4 m away


def test_bench_times_every_registered_method():
    from twin.apps.bench import bench_methods

    out = bench_methods(width=48, repeats=1)
    assert {k.split(" ")[0] for k in out["by_method"]} == set(tm.names())
    assert all(r["ms"] > 0 for r in out["by_method"].values())
    assert out["by_method"]["dhpvs"]["ratio_to_dhpvs"] == 1.0
