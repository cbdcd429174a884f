"""Dual-fisheye renderer: geometry against the UCM model, seams, rotation, overlap, range,
lights, determinism (also across processes and with two render workers), snapshot CLI. The
geometry and determinism tests run with both renderers ('gl' only where EGL is available)."""

import json
import multiprocessing as mp
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from twin.calib import load_rig
from twin.geometry import make_pose, pose_from_tu
from twin.world.assembly import ParallelDHRenderer
from twin.world.gl_renderer import gl_available
from twin.world.meshes import MeshVisual, register_mesh, register_texture
from twin.world.renderer import DHRenderer, _view_matrix, plan_lens
from twin.world.settings import LightSettings, RenderSettings
from twin.world.client import camera_image, connect_direct, disconnect
from twin.world.scenes import add_textured_body, build_scene

W = 160
FLAT = LightSettings(ambient=1.0, diffuse=0.0)  # unlit colours: black markers on the white background
RENDERERS = ["tiny", pytest.param("gl", marks=pytest.mark.skipif(not gl_available(), reason="no EGL OpenGL"))]


def _robot_available():
    try:
        from twin.world.robot import robots_dir

        robots_dir()
        return True
    except Exception:
        return False


@pytest.fixture()
def client():
    cid = connect_direct()
    yield cid
    disconnect(cid)


def _lens_pose(R=(20.0, -30.0, 10.0), t=(0.1, 0.2, 1.0)):
    return make_pose(Rotation.from_euler("xyz", R, degrees=True), t)


def _fibonacci(n):
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)


def _facing_pose(T_world_lens, d_lens, dist):
    """A frame at dist along d_lens whose z axis points back at the lens centre."""
    c = T_world_lens[:3, :3] @ (dist * d_lens) + T_world_lens[:3, 3]
    z = -(T_world_lens[:3, :3] @ d_lens)
    x = np.cross([0.3, 0.5, 0.8], z)
    x /= np.linalg.norm(x)
    return make_pose(np.stack([x, np.cross(z, x), z], 1), c)


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("renderer", RENDERERS)
@pytest.mark.parametrize("lens", [0, 1])
def test_box_corners_project_onto_rendered_corners(client, lens, renderer):
    """X-corners (two black boxes touching at a corner) spread over the whole field of view, so
    that every cube tile is exercised: the corner located in the rendered image (cv2.cornerSubPix)
    is where UnifiedCamera.project puts the 3D corner, within 1 px, without bias."""
    cam = load_rig(width=W).cameras[lens]
    T = _lens_pose()
    s = 0.09
    corners = []
    for d in _fibonacci(70):
        if d[2] < np.cos(np.radians(94)):
            continue
        Tm = _facing_pose(T, d, 1.0)
        add_textured_body(client, [((s / 2, s / 2, 0.001), (s / 2, s / 2, 0)), ((s / 2, s / 2, 0.001), (-s / 2, -s / 2, 0))],
                          None, Tm, rgba=(0, 0, 0, 1), collision=False)
        corners.append(Tm[:3, 3])
    r = DHRenderer(client, [cam], RenderSettings(renderer=renderer))
    li = r.render([T], light=FLAT)[0]
    img = np.where(li.mask, li.image, 255.0).astype(np.float32)
    C = (np.c_[np.array(corners), np.ones(len(corners))] @ np.linalg.inv(T).T)[:, :3]
    uv = cam.project(C)
    errs, thetas = [], []
    for q, X in zip(uv, C):
        iu, iv = int(round(q[0])), int(round(q[1]))
        if not (6 <= q[0] < W - 6 and 6 <= q[1] < W - 6) or not li.mask[iv - 3 : iv + 4, iu - 3 : iu + 4].all():
            continue
        pt = np.array([[q + [0.6, -0.4]]], np.float32)  # start off the true corner
        cv2.cornerSubPix(img, pt, (3, 3), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4))
        errs.append(pt[0, 0] - q)
        thetas.append(np.degrees(np.arccos(X[2] / np.linalg.norm(X))))
    errs = np.array(errs)
    norms = np.linalg.norm(errs, axis=1)
    assert len(errs) >= 30 and max(thetas) > 85.0
    assert norms.max() < 1.0, f"max corner error {norms.max():.2f} px"
    assert norms.mean() < 0.4, f"mean corner error {norms.mean():.2f} px"
    assert np.all(np.abs(errs.mean(axis=0)) < 0.15), f"biased: {errs.mean(axis=0)}"


@pytest.mark.parametrize("renderer", RENDERERS)
def test_box_silhouette_matches_projection(client, renderer):
    """A black box: rendered silhouette vs the model's (ray-box intersection through
    UnifiedCamera.unproject); pixels that disagree all touch the predicted boundary (< 1 px)."""
    cam = load_rig(width=W).cameras[0]
    T = _lens_pose()
    boxes = []
    for d, dist, he in (((0.0, 0.0, 1.0), 1.2, 0.25), ((0.7, 0.0, 0.71), 1.0, 0.2), ((-0.6, 0.6, 0.1), 1.1, 0.2),
                        ((0.1, -0.99, 0.1), 1.0, 0.15), ((-0.9, -0.4, -0.05), 1.3, 0.2)):
        d = np.asarray(d) / np.linalg.norm(d)
        Tb = _facing_pose(T, d, dist)
        add_textured_body(client, [((he, he, he), (0, 0, 0))], None, Tb, rgba=(0, 0, 0, 1), collision=False)
        boxes.append((np.linalg.inv(Tb) @ T, he))  # T_box_lens
    li = DHRenderer(client, [cam], RenderSettings(renderer=renderer)).render([T], light=FLAT)[0]
    u, v = cam.pixel_grid()
    X = cam.unproject(np.stack([u.ravel(), v.ravel()], 1))
    ok = np.isfinite(X[:, 0])
    hit = np.zeros(len(X), bool)
    for T_bl, he in boxes:  # slab test in the box frame
        o, dd = T_bl[:3, 3], X[ok] @ T_bl[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-he - o) / dd, (he - o) / dd
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit[ok] |= tmax >= np.maximum(tmin, 0)
    pred = hit.reshape(W, W)
    rend = li.image < 127.5
    m = li.mask
    bad = (pred != rend) & m
    edge = (pred ^ cv2.erode(pred.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)) | \
           (pred ^ cv2.dilate(pred.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool))
    dist = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)
    assert pred[m].sum() > 500 and bad.sum() < 0.2 * edge[m].sum()
    assert dist[bad].max(initial=0.0) <= 1.0, "a silhouette pixel disagrees away from the predicted edge"


def _smooth_sphere(client, radius=3.0):
    """An inward-facing sphere around the origin with a smooth, pole-free texture."""
    nlat, nlon = 48, 96
    V, UV, N, I = [], [], [], []
    for i in range(nlat + 1):
        th = np.pi * i / nlat
        for j in range(nlon + 1):
            ph = 2 * np.pi * j / nlon
            d = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
            V.append(radius * d)
            N.append(-d)
            UV.append([0.5 + 0.45 * d[0], 0.5 + 0.45 * d[1]])
    for i in range(nlat):
        for j in range(nlon):
            a = i * (nlon + 1) + j
            b = a + nlon + 1
            I += [a, a + 1, b, a + 1, b + 1, b]
    n = 1024
    g = (np.arange(n) + 0.5) / n
    U, Vv = np.meshgrid(g, g)
    tex = 128 + 70 * np.sin(2 * np.pi * 10 * U) + 50 * np.sin(2 * np.pi * 8 * Vv + 0.7)
    tex = np.clip(np.rint(np.stack([tex] * 3, -1)), 0, 255).astype(np.uint8)
    import tempfile

    path = tempfile.mktemp(suffix=".png")
    cv2.imwrite(path, tex)
    vis = p.createVisualShape(p.GEOM_MESH, vertices=np.array(V).tolist(), indices=I, uvs=UV,
                              normals=np.array(N).tolist(), physicsClientId=client)
    body = p.createMultiBody(0, -1, vis, physicsClientId=client)
    tex = p.loadTexture(path, physicsClientId=client)
    p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=client)
    # what renderer 'gl' reads back (PyBullet cannot return an in-memory mesh)
    register_texture(client, tex, path)
    register_mesh(client, body, MeshVisual(np.array(V), np.array(I), np.array(UV), np.array(N), tex, (1.0, 1.0, 1.0, 1.0)))


def _seam_stats(img, mask, tile):
    out = []
    for axis in (0, 1):
        n = img.shape[axis]
        d2 = np.abs(np.diff(img, 2, axis=axis))
        t0, t1, t2 = (np.take(tile, range(k, n - 2 + k), axis=axis) for k in range(3))
        ok = np.take(mask, range(0, n - 2), axis=axis) & np.take(mask, range(2, n), axis=axis)
        seam = ok & ~((t0 == t1) & (t1 == t2))
        rest = ok & (t0 == t1) & (t1 == t2)
        out.append((d2[seam].mean() / d2[rest].mean(), np.percentile(d2[seam], 99) / np.percentile(d2[rest], 99)))
    return out


@pytest.mark.parametrize("renderer", RENDERERS)
def test_no_seam_between_cube_tiles(client, renderer):
    """A smooth texture stays smooth across tile seams: second differences across a seam are no
    larger than elsewhere (and the statistic does flag a 1 px misregistration of one tile)."""
    cam = load_rig(width=W).cameras[0]
    _smooth_sphere(client)
    r = DHRenderer(client, [cam], RenderSettings(renderer=renderer))
    T = make_pose(Rotation.from_euler("xyz", [20, -30, 10], degrees=True), [0, 0, 0])
    li = r.render([T], light=LightSettings(direction=(0.3, 0.5, 0.8), ambient=0.7, diffuse=0.3))[0]
    plan = r.plans[0]
    mx, my = cv2.convertMaps(plan.map1, plan.map2, cv2.CV_32FC1)
    tile = np.full((W, W), -1)
    for k, t in enumerate(plan.tiles):
        tile[(my >= t.y0) & (my < t.y0 + t.height)] = k
    assert len(np.unique(tile[li.mask])) == len(plan.tiles) == 5
    for mean_ratio, p99_ratio in _seam_stats(li.image, li.mask, tile):
        assert mean_ratio < 1.3 and p99_ratio < 1.25, (mean_ratio, p99_ratio)
    # negative control: the same statistic on an image with one tile shifted by 1 px
    mx2 = mx.copy()
    mx2[tile == 1] += 1.0
    broken = cv2.remap(r.atlas(0), mx2, my, cv2.INTER_LINEAR)
    stats = _seam_stats(broken, li.mask, tile)
    assert any(m >= 1.3 or q >= 1.25 for m, q in stats), stats


@pytest.mark.parametrize("renderer", RENDERERS)
@pytest.mark.parametrize("angle_deg", [90.0, 30.0])
def test_rotation_about_optical_axis_rotates_image(client, angle_deg, renderer):
    """Rendering with the lens rotated about its optical axis = resampling the first rendering
    through the camera model (residual only at un-antialiased edges)."""
    cam = load_rig(width=128).cameras[0]
    build_scene(client, "lab", seed=0)
    r = DHRenderer(client, [cam], RenderSettings(renderer=renderer))
    T = make_pose(Rotation.from_euler("xyz", [80, 10, 30], degrees=True), [0.3, 0.0, 1.3])
    Rz = make_pose(Rotation.from_euler("z", angle_deg, degrees=True))
    A = r.render([T])[0]
    B = r.render([T @ Rz])[0]
    u, v = cam.pixel_grid()
    uvA = cam.project(cam.unproject(np.stack([u.ravel(), v.ravel()], 1)) @ Rz[:3, :3].T)
    mx = np.nan_to_num(uvA[:, 0], nan=-100).reshape(u.shape).astype(np.float32)
    my = np.nan_to_num(uvA[:, 1], nan=-100).reshape(u.shape).astype(np.float32)
    pred = cv2.remap(A.image, mx, my, cv2.INTER_LINEAR)
    inA = cv2.remap(A.mask.astype(np.uint8), mx, my, cv2.INTER_NEAREST).astype(bool)
    m = B.mask & inA
    d = np.abs(B.image - pred)[m]
    null = np.abs(B.image - A.image)[B.mask & A.mask].mean()
    assert m.sum() > 0.9 * B.mask.sum()
    assert d.mean() < 4.0 and d.mean() < 0.15 * null, (d.mean(), null)
    assert np.median(d) < 2.5


@pytest.mark.parametrize("renderer", RENDERERS)
def test_overlap_point_seen_by_both_lenses(client, renderer):
    """A marker ~93 deg from both optical axes (behind both lens planes, between the lenses)
    appears in both images where each lens model projects it."""
    rig = load_rig(width=W)
    T_wf = pose_from_tu([0.0, 0.0, 1.0], [10.0, -20.0, 5.0])
    T_wl = [T_wf @ T for T in rig.T_flange_camera]
    c1, c2 = (T[:3, 3] for T in T_wl)
    z1, z2 = (T[:3, 2] for T in T_wl)
    axis = (z1 - z2) / np.linalg.norm(z1 - z2)
    # along an image diagonal of c1 (and so of c2, turned by ~180 deg about its v axis): the
    # W x W image clips the 191 deg circle along u and v, not along the diagonals
    e = T_wl[0][:3, 0] + T_wl[0][:3, 1]
    e -= np.dot(e, axis) * axis
    e /= np.linalg.norm(e)
    mid = 0.5 * (c1 + c2)
    half_sep = abs(np.dot(c1 - mid, axis))
    target = 93.0
    dist = half_sep / np.tan(np.radians(target - 90.0))
    P = mid + dist * e
    angles = [np.degrees(np.arccos(np.dot(P - c, z) / np.linalg.norm(P - c))) for c, z in ((c1, z1), (c2, z2))]
    assert all(91.5 < a < 95.0 for a in angles), angles
    s = 0.012
    add_textured_body(client, [((s, s, s), (0, 0, 0))], None, make_pose(None, P), rgba=(0, 0, 0, 1), collision=False)
    out = DHRenderer(client, rig.cameras, RenderSettings(renderer=renderer)).render(T_wl, light=FLAT)
    for cam, T, li in zip(rig.cameras, T_wl, out):
        q = cam.project((np.linalg.inv(T) @ np.append(P, 1.0))[None, :3])[0]
        iu, iv = int(round(q[0])), int(round(q[1]))
        # inside the 191 deg circle (the default mask also drops a 3 px border: ~92 deg at W = 160)
        assert cam.mask(border=0)[iv, iu]
        win = 255.0 - li.image[iv - 4 : iv + 5, iu - 4 : iu + 5]
        assert win.max() > 128, "marker not rendered"
        vv, uu = np.mgrid[iv - 4 : iv + 5, iu - 4 : iu + 5]
        cu, cv_ = (win * uu).sum() / win.sum(), (win * vv).sum() / win.sum()
        assert np.hypot(cu - q[0], cv_ - q[1]) < 1.0


@pytest.mark.parametrize("renderer", RENDERERS)
def test_range_matches_true_distance(client, renderer):
    """Per-pixel range from the depth buffer vs the exact distance to the walls of a box room."""
    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([3.0, 2.5, 2.8])
    c, he = (lo + hi) / 2, (hi - lo) / 2
    t = 0.1
    for axis in range(3):
        for sgn in (-1, 1):
            h = he.copy()
            h[axis] = t / 2
            ce = c.copy()
            ce[axis] = (hi if sgn > 0 else lo)[axis] + sgn * t / 2
            add_textured_body(client, [(h + (0.2 * (np.arange(3) != axis)), ce)], None, np.eye(4), rgba=(0.7, 0.7, 0.7, 1))
    cam = load_rig(width=W).cameras[1]
    T = _lens_pose(t=(0.4, 0.3, 1.1))
    li = DHRenderer(client, [cam], RenderSettings(renderer=renderer)).render([T], with_range=True)[0]
    u, v = cam.pixel_grid()
    X = cam.unproject(np.stack([u.ravel(), v.ravel()], 1)) @ T[:3, :3].T  # world directions
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        tt = np.where(X > 0, (hi - o) / X, (lo - o) / X)
    true = np.nanmin(np.where(tt > 0, tt, np.inf), axis=1).reshape(W, W)
    m = li.mask
    assert np.all(np.isfinite(li.range_m[m]))
    rel = np.abs(li.range_m[m] / true[m] - 1.0)
    assert np.median(rel) < 0.002 and np.percentile(rel, 99) < 0.01 and rel.max() < 0.03, \
        (np.median(rel), np.percentile(rel, 99), rel.max())
    assert li.range_m.dtype == np.float32 and li.image.dtype == np.float32


# --------------------------------------------------------------------------------------------
# Lights, settings, masks
# --------------------------------------------------------------------------------------------


def test_every_light_setting_is_passed_on_every_call(client):
    build_scene(client, "lab", seed=0, objects=[], wall_items=[])
    cam = load_rig(width=96).cameras[0]
    r = DHRenderer(client, [cam])
    T = _lens_pose(t=(0.3, 0.0, 1.2))
    a = r.render([T])[0].image
    dark = LightSettings(direction=(-0.5, 0.2, 0.3), color=(0.8, 0.9, 1.0), ambient=0.2, diffuse=0.9, specular=0.3)
    b = r.render([T], light=dark)[0].image
    assert np.abs(a - b).mean() > 5
    # someone else's call with other light settings does not leak into ours
    p.getCameraImage(8, 8, renderer=p.ER_TINY_RENDERER, lightAmbientCoeff=0.05, lightDiffuseCoeff=1.0,
                     lightSpecularCoeff=0.9, shadow=1, lightDirection=[0, 0, -1], physicsClientId=client)
    assert np.array_equal(r.render([T])[0].image, a)
    assert np.array_equal(r.render([T], light=dark)[0].image, b)


def test_settings_recorded_and_validated():
    s = RenderSettings()
    d = s.to_dict()
    json.dumps(d)
    assert d["renderer"] == "tiny" and d["light"]["shadow"] is False and d["light"]["specular"] == 0.0
    assert RenderSettings.from_dict(d) == s
    assert s.with_light(LightSettings(ambient=0.3)).light.ambient == 0.3
    assert RenderSettings(light={"ambient": 0.3}).light == LightSettings(ambient=0.3)
    for bad in ({"renderer": "egl"}, {"near_m": 0.001}, {"render_fov_deg": 400.0}, {"light": {"ambient": -1.0}},
                {"light": 0.5}):
        with pytest.raises(ValueError):
            RenderSettings(**bad)
    with pytest.raises(ValueError):
        DHRenderer(0, [load_rig(width=64).cameras[0]], RenderSettings(render_fov_deg=180.0))


def test_mask_and_plan():
    rig = load_rig(width=W)
    for cam in rig.cameras:
        plan = plan_lens(cam, RenderSettings())
        assert np.all(plan.content[cam.mask()])  # content reaches beyond the 191 deg mask
        assert len(plan.tiles) == 5  # front + four partial side faces
        assert plan.pixels < 4.1 * plan.face_px**2
        # the validity mask is the camera's mask (content everywhere inside it)
    cid = connect_direct()
    try:
        r = DHRenderer(cid, rig.cameras)
        out = r.render([np.eye(4), np.eye(4)])
        for cam, li in zip(rig.cameras, out):
            assert np.array_equal(li.mask, cam.mask()) and li.range_m is None
            assert li.image.shape == (cam.height, cam.width)
    finally:
        p.disconnect(cid)


# --------------------------------------------------------------------------------------------
# Determinism
# --------------------------------------------------------------------------------------------


def _render_lab(args):
    """Build the lab (and the arm when asked) in a fresh client and render one pair."""
    width, with_robot, time_s, renderer = args
    import pybullet as pb

    from twin.calib import load_rig as _load
    from twin.world.renderer import DHRenderer as _R
    from twin.world.scenes import build_scene as _build
    from twin.world.settings import RenderSettings as _S

    from twin.world.client import connect_direct as _connect

    cid = _connect()
    try:
        sc = _build(cid, "lab_people", seed=0)
        sc.set_time(time_s)
        rig = _load(width=width)
        if with_robot:
            from twin.world.robot import A0509

            rb = A0509.load(cid, T_world_base=sc.T_world_base)
            rb.set_joint_positions(rb.named_configuration("ready"))
            poses = rb.lens_pose_list()
        else:
            T_wf = pose_from_tu(0.5 * (sc.free_box[0] + sc.free_box[1]), [0, 90, 0])
            poses = [T_wf @ T for T in rig.T_flange_camera]
        r = _R(cid, rig.cameras, _S(renderer=renderer))
        out = [(li.image, li.range_m) for li in r.render(poses, with_range=True)]
        r.close()
        return out
    finally:
        pb.disconnect(cid)


@pytest.mark.parametrize("renderer", RENDERERS)
def test_deterministic_same_pose_and_across_processes(renderer):
    args = (96, _robot_available(), 7.25, renderer)
    a = _render_lab(args)
    b = _render_lab(args)
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        c = pool.map(_render_lab, [args])[0]
    for x, y, z in zip(a, b, c):
        assert x[0].tobytes() == y[0].tobytes() == z[0].tobytes()
        assert x[1].tobytes() == y[1].tobytes() == z[1].tobytes()
    assert a[0][0].std() > 10  # not a blank image


@pytest.mark.parametrize("renderer", RENDERERS)
def test_parallel_workers_bit_identical_to_single_process(client, renderer):
    width = 96
    rig = load_rig(width=width)
    sc = build_scene(client, "lab_people", seed=0)
    robot = None
    if _robot_available():
        from twin.world.robot import A0509

        robot = A0509.load(client, T_world_base=sc.T_world_base)
    settings = RenderSettings(renderer=renderer)
    single = DHRenderer(client, rig.cameras, settings)
    with ParallelDHRenderer(rig.cameras, settings, scene=sc, robot=robot) as par:
        for k, t_s in enumerate((0.0, 4.5)):
            sc.set_time(t_s)
            if robot is not None:
                robot.set_joint_positions(robot.named_configuration("ready") + 0.05 * k)
                poses = robot.lens_pose_list()
            else:
                T_wf = pose_from_tu(0.5 * (sc.free_box[0] + sc.free_box[1]) + [0.0, 0.05 * k, 0.0], [0, 90, 0])
                poses = [T_wf @ T for T in rig.T_flange_camera]
            light = sc.light_at(k)
            ref = single.render(poses, light=light, with_range=True)
            got = par.render(poses, light=light, with_range=True)
            for x, y in zip(ref, got):
                assert x.image.tobytes() == y.image.tobytes()
                assert x.range_m.tobytes() == y.range_m.tobytes()
                assert np.array_equal(x.mask, y.mask)
        assert all(s["renders"] == 2 for s in par.worker_stats())
    assert par._closed and not any(pr.is_alive() for pr in par._procs)


# A state of a real run (exp5 desired pose in the lab without people, 1-process DHPVS, ideal sensor,
# W = 160, iteration 220) at which TinyRenderer renders lens 0's second tile as one of two images
# depending on the calls before it: where 1-process and 2-worker runs parted before history_guard.
# The arm of that run was drawn with primitives (tests/data/a0509_cylinders: the URDF of then, the
# same kinematics); with the arm's meshes no state of the six replays' first 100-190 iterations was
# found to trigger the defect, so the test keeps the world that does.
_HISTORY_URDF = Path(__file__).resolve().parent / "data" / "a0509_cylinders" / "a0509.urdf"
_HISTORY_Q = [1.6407067238088975, -0.07462925970979016, 1.758507742406682, -0.19495489448958053,
              1.7452772673184964, 2.7425945662018973]
_HISTORY_T_WORLD_RIG = [[-0.410180334198426, 0.8874194314883326, 0.21033032604404045, -0.3472919728674036],
                        [0.848853765910787, 0.45581179949941, -0.2677366010395005, 0.3001341823008978],
                        [-0.33346570668652376, 0.06871940085619442, -0.9402543626115346, 1.2052781154698982],
                        [0.0, 0.0, 0.0, 1.0]]


@pytest.mark.skipif(not _robot_available(), reason="needs the A0509 model")
def test_history_guard_makes_images_independent_of_earlier_calls(client):
    from twin.world.robot import A0509

    rig = load_rig(width=160)
    sc = build_scene(client, "lab", seed=0)
    robot = A0509.load(client, T_world_base=sc.T_world_base, urdf_path=_HISTORY_URDF)
    robot.set_joint_positions(np.asarray(_HISTORY_Q))
    T = [np.asarray(_HISTORY_T_WORLD_RIG) @ Tf for Tf in rig.T_flange_camera]
    light = sc.base_light
    kw = light.pybullet_kwargs()
    guarded = DHRenderer(client, rig.cameras, RenderSettings(light=light))
    raw = DHRenderer(client, rig.cameras, RenderSettings(light=light, history_guard=False))
    tile = raw.plans[0].tiles[1]

    def tile_call():
        return np.asarray(camera_image(client, tile.width, tile.height, _view_matrix(T[0], tile.R_lens_eye),
                                       tile.proj, kw)[2]).tobytes()

    # the renderer defect itself: identical calls in a row alternate between two images
    raw_out = [tile_call() for _ in range(4)]
    assert len(set(raw_out)) == 2, ("this pinned state no longer triggers TinyRenderer's call-parity dependence (scene, "
                                    "plan or PyBullet changed): pin a new one by rendering each tile of a run's states "
                                    "twice in a row")
    assert raw_out[0] == raw_out[2] != raw_out[1] == raw_out[3]
    # a call in another client does not change it; any even number of calls in between does not either
    other = connect_direct()
    try:
        first = tile_call()
        camera_image(other, 8, 8, _view_matrix(T[0], tile.R_lens_eye), tile.proj, kw)
        assert tile_call() != first
    finally:
        disconnect(other)
    # guarded renders of lens 0 after histories of odd and even lengths: one image
    seen = {True: set(), False: set()}
    for renderer in (guarded, raw):
        for history in ([], [0], [1], [0, 0], [1, 0, 1], ["tile"], ["tile", "tile", 1], ["tile", "tile", "tile"]):
            for h in history:
                if h == "tile":
                    tile_call()
                else:
                    raw.render_lens(h, T[h], light)
            seen[renderer is guarded].add(renderer.render_lens(0, T[0], light).image.tobytes())
    assert len(seen[True]) == 1
    assert len(seen[False]) == 2  # without the guard the same state renders two ways
    assert 0 < guarded.stats["guard_calls"] <= guarded.stats["renders"]


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def test_snapshot_cli(tmp_path):
    from click.testing import CliRunner

    from twin.apps.snapshot import snapshot

    out = tmp_path / "snap.png"
    args = ["--scene", "house", "--width", "64", "--out", str(out)]
    res = CliRunner().invoke(snapshot, args)
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (64, 128) and img.dtype == np.uint8
    assert img[0, 0] == 0 and img[-1, -1] == 0 and img[0, 64] == 0  # blank outside the circles
    assert img[32, 32] > 0 and img[32, 96] > 0
    res = CliRunner().invoke(snapshot, args + ["--pose", "5", "3", "1.5", "0", "90", "0"])
    assert res.exit_code == 0, res.output
