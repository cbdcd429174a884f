"""UnifiedCamera: round trips, an independent projection reference, eq. 15 against finite differences."""

import numpy as np
import pytest
from scipy.linalg import expm

from twin.calib import load_rig
from twin.camera import UnifiedCamera

ONE_X2 = dict(au=905.63493, av=907.68850, u0=577.15881, v0=579.63735, xi=1.60230, width=1152, height=1152)


def cameras():
    return [UnifiedCamera(**ONE_X2), UnifiedCamera(**{**ONE_X2, "xi": 0.0}), UnifiedCamera(**{**ONE_X2, "xi": 0.8})]


def twist_matrix(v):
    v = np.asarray(v, float)
    M = np.zeros((4, 4))
    w = v[3:]
    M[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    M[:3, 3] = v[:3]
    return M


def directions(rng, n, max_angle_deg):
    """Random unit directions within max_angle of +z (uniform in angle)."""
    th = np.radians(rng.uniform(0, max_angle_deg, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)


@pytest.mark.parametrize("cam", cameras(), ids=["onex2", "xi0", "xi0.8"])
def test_unproject_project_round_trip(cam, rng):
    max_angle = 95.5 if cam.xi >= 1 else (np.degrees(np.arccos(-min(cam.xi, 1 / max(cam.xi, 1e-9)))) - 1 if cam.xi > 0 else 80)
    d = directions(rng, 5000, max_angle)
    X = d * rng.uniform(0.2, 20.0, (len(d), 1))
    uv = cam.project(X)
    assert np.all(np.isfinite(uv))
    Xs = cam.unproject(uv)
    np.testing.assert_allclose(Xs, X / np.linalg.norm(X, axis=1, keepdims=True), atol=1e-10)
    # the sample reaches the edge of the lens's domain, beyond 90 deg where the model goes there
    angles = np.degrees(np.arccos(d[:, 2]))
    assert angles.max() > max_angle - 2
    assert np.any(angles > 90) == (max_angle > 90)


def test_project_unproject_round_trip_whole_image():
    cam = UnifiedCamera(**ONE_X2).scaled(200)
    u, v = cam.pixel_grid()
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    Xs = cam.unproject(uv)
    ok = np.isfinite(Xs[:, 0])
    ang = np.degrees(np.arccos(Xs[ok, 2]))
    assert ang.max() > 95.5  # the image holds the whole 191 deg field of view and more
    np.testing.assert_allclose(cam.project(Xs[ok]), uv[ok], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(Xs[ok], axis=1), 1.0, atol=1e-12)


def test_projection_matches_independent_radial_formula(rng):
    """r = alpha sin(theta) / (cos(theta) + xi) (the fisheye form of the UCM, twin/camera.py), in polar form."""
    cam = UnifiedCamera(**ONE_X2)
    d = directions(rng, 2000, 100)
    th = np.arccos(d[:, 2])
    ph = np.arctan2(d[:, 1], d[:, 0])
    r = np.sin(th) / (np.cos(th) + cam.xi)
    ref = np.stack([cam.au * r * np.cos(ph) + cam.u0, cam.av * r * np.sin(ph) + cam.v0], axis=1)
    np.testing.assert_allclose(cam.project(d * 3.0), ref, atol=1e-9)
    # the documented fov check: 95.5 deg lands ~599 px from the centre
    r955 = cam.au * np.sin(np.radians(95.5)) / (np.cos(np.radians(95.5)) + cam.xi)
    assert 595 < r955 < 603


def test_unprojectable_points_are_nan():
    cam = UnifiedCamera(**ONE_X2)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [np.sin(np.radians(140)), 0, np.cos(np.radians(140))], [0, 0, 1.0]])
    uv = cam.project(pts)
    assert np.all(np.isnan(uv[:3])) and np.all(np.isfinite(uv[3]))
    far = cam.unproject(np.array([[cam.u0 + 5 * cam.au, cam.v0]]))
    assert np.all(np.isnan(far))


@pytest.mark.parametrize("xi", [1.6023, 0.0, 0.7])
def test_point_interaction_matrix_finite_differences(xi, rng):
    cam = UnifiedCamera(**{**ONE_X2, "xi": xi})
    max_angle = 95 if xi > 1 else 70
    d = directions(rng, 300, max_angle)
    rho = rng.uniform(0.5, 5.0, len(d))
    X = d * rho[:, None]
    x0 = cam.pixel_to_normalized(cam.project(X))
    L = cam.point_interaction_matrix(x0, rho)
    h = 1e-6
    worst = 0.0
    for k in range(6):
        cols = []
        for s in (+1, -1):
            T = expm(twist_matrix(np.eye(6)[k] * s * h))  # lens pose after the motion, in the old lens frame
            Xn = (X - T[:3, 3]) @ T[:3, :3]  # inv(T) X
            cols.append(cam.pixel_to_normalized(cam.project(Xn)))
        fd = (cols[0] - cols[1]) / (2 * h)
        err = np.linalg.norm(fd - L[:, :, k], axis=1) / np.maximum(np.linalg.norm(L[:, :, k], axis=1), 1e-3)
        worst = max(worst, err.max())
    assert worst < 1e-4, worst


def test_xi0_equals_classic_perspective(rng):
    cam = UnifiedCamera(**{**ONE_X2, "xi": 0.0})
    x, y = rng.uniform(-1, 1, 50), rng.uniform(-1, 1, 50)
    Z = rng.uniform(0.5, 3, 50)
    rho = Z * np.sqrt(1 + x**2 + y**2)
    L = cam.point_interaction_matrix(np.stack([x, y], 1), rho)
    ref_x = np.stack([-1 / Z, 0 * Z, x / Z, x * y, -(1 + x**2), y], 1)
    ref_y = np.stack([0 * Z, -1 / Z, y / Z, 1 + y**2, -x * y, -x], 1)
    np.testing.assert_allclose(L[:, 0], ref_x, atol=1e-12)
    np.testing.assert_allclose(L[:, 1], ref_y, atol=1e-12)


def test_mask_is_fov_circle_minus_border():
    cam = UnifiedCamera(**ONE_X2).scaled(200)
    m0, m3 = cam.mask(0), cam.mask(3)
    assert m3.sum() < m0.sum()
    assert not m3[:3].any() and not m3[:, -3:].any()
    u, v = cam.pixel_grid()
    Xs = cam.unproject(np.stack([u[m0], v[m0]], 1))
    assert np.degrees(np.arccos(Xs[:, 2])).max() <= 95.5 + 1e-9
    assert 0.70 < m3.mean() < 0.80  # the disk holds ~pi/4 of the square


def test_scaling_is_exact():
    rig = load_rig()
    c = rig.cameras[0]
    s = c.scaled(200)
    assert s.width == s.height == 200 and s.xi == c.xi
    assert s.au == pytest.approx(c.au * 200 / 1152)
    assert s.u0 == pytest.approx((c.u0 + 0.5) * 200 / 1152 - 0.5)
    # the same ray hits the same relative position of the image
    X = np.array([[0.3, -0.2, 1.0], [2.0, 0.5, -0.05]])
    uv, uvs = c.project(X), s.project(X)
    np.testing.assert_allclose((uvs + 0.5) / 200, (uv + 0.5) / 1152, atol=1e-12)
    with pytest.raises(ValueError, match="width"):
        c.scaled(0)
