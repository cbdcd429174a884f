"""The OpenGL tile renderer against TinyRenderer: same world, same tiles, same images."""

import cv2
import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from twin.calib import load_rig
from twin.geometry import make_pose
from twin.world.client import add_box_obstacle, connect_direct, disconnect
from twin.world.gl_renderer import gl_available
from twin.world.renderer import DHRenderer
from twin.world.robot import robots_dir
from twin.world.settings import LightSettings, RenderSettings
from twin.world.scenes import add_textured_body, build_scene


pytestmark = pytest.mark.skipif(not gl_available(), reason="moderngl with an EGL driver is not available")


@pytest.fixture()
def client():
    cid = connect_direct()
    yield cid
    disconnect(cid)


def _compare(a, b, mask):
    d = np.abs(a - b)[mask]
    return float(d.mean()), float((d > 1.0).mean())


@pytest.mark.parametrize("scene", ["lab_people", "hall"])
def test_gl_renders_what_tinyrenderer_renders(client, scene):
    from twin.world.robot import A0509

    rig = load_rig(width=160)
    sc = build_scene(client, scene, seed=0)
    robot = A0509.load(client, T_world_base=sc.T_world_base)
    tiny = DHRenderer(client, rig.cameras, RenderSettings(light=sc.base_light))
    gl = DHRenderer(client, rig.cameras, RenderSettings(light=sc.base_light, renderer="gl"))
    q0 = robot.named_configuration("ready")
    for k, t_s in enumerate((0.0, 7.5)):  # people (lab_people) walk between the two states
        sc.set_time(t_s)
        robot.set_joint_positions(q0 + np.array([0.3, -0.2, 0.25, 0.4, -0.3, 0.5]) * k)
        poses = robot.lens_pose_list()
        light = sc.light_at(300 * k)  # the hall's lights are off at iteration 300
        a = tiny.render(poses, light=light, with_range=True)
        b = gl.render(poses, light=light, with_range=True)
        for i in range(2):
            m = tiny.masks[i]
            assert np.array_equal(m, gl.masks[i])
            mean, frac = _compare(a[i].image, b[i].image, m)
            assert mean < 0.05 and frac < 0.002, (k, i, mean, frac)  # differences only at a few edge pixels
            dr = np.abs(a[i].range_m - b[i].range_m)[m & np.isfinite(a[i].range_m)]
            assert np.median(dr) < 1e-3 and np.mean(dr < 0.01) > 0.995
            assert a[i].image[m].std() > 5  # not blank
    if scene == "lab_people":
        assert gl._gl._moving_bodies  # the people were detected as moving and drawn where they are


def test_shader_lookup_is_the_remap_of_the_tile_atlas(client):
    """The fisheye pass reproduces cv2.remap (1/32 px fixed-point bilinear, border 0) of the tile
    atlas it drew, with the plan's maps: only float rounding may differ."""
    rig = load_rig(width=128)
    sc = build_scene(client, "lab", seed=0)
    gl = DHRenderer(client, rig.cameras, RenderSettings(light=sc.base_light, renderer="gl"))
    T = np.eye(4)
    T[:3, 3] = 0.5 * (np.asarray(sc.free_box[0]) + np.asarray(sc.free_box[1]))
    out = gl.render([T, T @ make_pose(Rotation.from_euler("y", 70, degrees=True))])
    for i, li in enumerate(out):
        plan = gl.plans[i]
        ref = cv2.remap(gl.atlas(i), plan.map1, plan.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        assert li.image.std() > 5 and np.all(li.image[~plan.content] == 0)
        assert np.abs(li.image - ref).max() < 1e-3


def test_gl_is_deterministic_and_validates(client):
    rig = load_rig(width=96)
    sc = build_scene(client, "lab", seed=0)
    gl = DHRenderer(client, rig.cameras, RenderSettings(light=sc.base_light, renderer="gl"))
    T = np.eye(4)
    T[:3, 3] = 0.5 * (np.asarray(sc.free_box[0]) + np.asarray(sc.free_box[1]))
    x = gl.render([T, T])
    y = gl.render([T, T])
    assert all(a.image.tobytes() == b.image.tobytes() for a, b in zip(x, y))
    # another gl renderer in the same process (its own context) changes nothing, also once closed
    other = DHRenderer(client, rig.cameras, RenderSettings(light=sc.base_light, renderer="gl"))
    w = other.render([T, T])
    other.close()
    assert gl_available()  # probes with a context of its own
    y = gl.render([T, T])
    assert all(a.image.tobytes() == b.image.tobytes() == c.image.tobytes() for a, b, c in zip(x, y, w))
    # a body added after the renderer was made is drawn, as TinyRenderer draws it
    tiny = DHRenderer(client, rig.cameras, RenderSettings(light=sc.base_light))
    T_box = np.eye(4)
    T_box[:3, 3] = T[:3, 3] + [0.0, 0.0, 0.6]  # above the rig: in both hemispheres' view
    add_textured_body(client, [((0.3, 0.3, 0.05), (0.0, 0.0, 0.0))], None, T_box, rgba=(0.9, 0.2, 0.2, 1.0))
    z = gl.render([T, T])
    t = tiny.render([T, T])
    assert any(np.abs(a.image - b.image).max() > 20 for a, b in zip(x, z))  # the box shows
    for i in range(2):
        mean, frac = _compare(t[i].image, z[i].image, tiny.masks[i])
        # at W = 96 the box outline is ~1 % of the pixels; the rasterisation rules differ along it
        assert mean < 0.2 and frac < 0.005, (mean, frac)
    with pytest.raises(ValueError, match="shadow"):
        RenderSettings(renderer="gl", light={"shadow": True})
    with pytest.raises(ValueError, match="renderer: expected one of tiny, gl"):
        RenderSettings(renderer="vulkan")


def _binary_stl(path, V, faces):
    """A binary STL file of triangles ``faces`` (index triples into V), facet normals outward."""
    rec = np.zeros(len(faces), np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    for k, f in enumerate(faces):
        tri = np.asarray(V, float)[list(f)]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        rec[k] = (n / np.linalg.norm(n), tri, 0)
    path.write_bytes(b"\0" * 80 + np.int32(len(faces)).tobytes() + rec.tobytes())


def _every_visual_kind(cid, tmp_path):
    """One body of each visual kind getVisualShapeData reports, around the point (0, 0, 1): the
    default visuals of collision-only bodies (sphere, box, capsule, cylinder, plane, OBJ mesh, the
    1 mm probe sphere of Scene.clearance), visual shapes (capsule, cylinder, sphere, box, binary STL)
    and an in-memory mesh. Returns {kind: body}."""
    def pose(x, y, z, rx=0.0, ry=0.0, rz=0.0):
        return dict(basePosition=[x, y, z], baseOrientation=p.getQuaternionFromEuler([rx, ry, rz]),
                    physicsClientId=cid)

    def collision_only(kind, at, **kw):
        return p.createMultiBody(0, p.createCollisionShape(kind, physicsClientId=cid, **kw), -1, **at)

    def visual(kind, at, **kw):
        return p.createMultiBody(0, -1, p.createVisualShape(kind, physicsClientId=cid, **kw), **at)

    tetra = [(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, 0.0, 0.3)]
    _binary_stl(tmp_path / "tetra.stl", tetra, [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)])
    obj = str(robots_dir() / "a0509" / "meshes" / "cylinder12.obj")
    b = {
        "plane": collision_only(p.GEOM_PLANE, pose(0, 0, 0), planeNormal=[0, 0, 1]),
        "sphere": collision_only(p.GEOM_SPHERE, pose(1.1, 0.5, 0.9), radius=0.25),
        "box": add_box_obstacle(cid, (0.2, 0.15, 0.3), (1.2, -0.5, 0.8)),
        "capsule": collision_only(p.GEOM_CAPSULE, pose(-1.1, 0.5, 1.0, 0.4, 0.9, 0.2), radius=0.15, height=0.4),
        "cylinder": collision_only(p.GEOM_CYLINDER, pose(-1.2, -0.6, 0.9, 1.2, 0.3, 0.2), radius=0.2, height=0.3),
        "obj": collision_only(p.GEOM_MESH, pose(0.5, 1.2, 0.8, 0.3, 0.2, 0.0), fileName=obj, meshScale=[0.25, 0.25, 0.4]),
        "probe": collision_only(p.GEOM_SPHERE, pose(0.2, 0.9, 1.0), radius=1e-3),
        "visual_capsule": visual(p.GEOM_CAPSULE, pose(-0.5, -1.2, 1.3, 1.5, 0.0, 0.3), radius=0.12, length=0.35,
                                 rgbaColor=[0.9, 0.3, 0.2, 1]),
        "visual_cylinder": visual(p.GEOM_CYLINDER, pose(0.5, -1.2, 1.2, 0.2, 0.6, 0.0), radius=0.15, length=0.3,
                                  rgbaColor=[0.2, 0.4, 0.9, 1]),
        "visual_sphere": visual(p.GEOM_SPHERE, pose(-0.5, 1.2, 1.4), radius=0.18, rgbaColor=[0.3, 0.8, 0.3, 1]),
        "visual_box": visual(p.GEOM_BOX, pose(1.2, 0.0, 1.6, 0.3, 0.0, 0.7), halfExtents=[0.15, 0.1, 0.2],
                             rgbaColor=[0.5, 0.5, 0.1, 1]),
        "stl": visual(p.GEOM_MESH, pose(-1.3, 0.0, 1.4, 0.5, 0.5, 0.0), fileName=str(tmp_path / "tetra.stl"),
                      meshScale=[1.5, 1.5, 1.5], rgbaColor=[0.6, 0.2, 0.6, 1]),
        "memory": add_textured_body(cid, [((0.25, 0.1, 0.12), (0.0, 0.0, 0.0))], None,
                                    make_pose(Rotation.from_euler("z", 30, degrees=True), [0.0, -1.3, 0.5]),
                                    rgba=(0.1, 0.1, 0.1, 1.0)),
    }
    for k, name in enumerate(("sphere", "box", "capsule", "cylinder", "obj")):  # tell the white bodies apart
        p.changeVisualShape(b[name], -1, rgbaColor=[0.15 + 0.12 * k] * 3 + [1.0], physicsClientId=cid)
    return b


def test_gl_draws_every_visual_kind_as_tinyrenderer(client, tmp_path):
    """Primitives (as TinyRenderer tessellates them), plane, OBJ / STL files, in-memory meshes and
    the default visuals of collision-only bodies: same silhouettes, shading and ranges as
    TinyRenderer, within the scene bounds of test_gl_renderer_what_tinyrenderer_renders."""
    bodies = _every_visual_kind(client, tmp_path)
    kinds = {p.getVisualShapeData(b, physicsClientId=client)[0][2] for b in bodies.values()}
    assert kinds == {p.GEOM_PLANE, p.GEOM_SPHERE, p.GEOM_BOX, p.GEOM_CAPSULE, p.GEOM_CYLINDER, p.GEOM_MESH}
    rig = load_rig(width=160)
    down = Rotation.from_euler("x", -100, degrees=True)  # optical axis nearly horizontal
    T = [make_pose(Rotation.from_euler("z", a, degrees=True) * down, [0.13, 0.21, 1.0]) for a in (0.0, 180.0)]
    flat = LightSettings(ambient=1.0, diffuse=0.0)
    lit = LightSettings(direction=(0.3, -0.5, 0.8), ambient=0.4, diffuse=0.6, specular=0.3)
    images = {}
    for light in (flat, lit):
        tiny = DHRenderer(client, rig.cameras, RenderSettings(light=light))
        gl = DHRenderer(client, rig.cameras, RenderSettings(light=light, renderer="gl"))
        a = tiny.render(T, with_range=True)
        b = gl.render(T, with_range=True)
        images[light] = [li.image for li in a]
        for i in range(2):
            m = tiny.masks[i]
            mean, frac = _compare(a[i].image, b[i].image, m)
            assert mean < 0.05 and frac < 0.002, (light, i, mean, frac)
            ra, rb = a[i].range_m, b[i].range_m
            assert np.array_equal(np.isnan(ra[m]), np.isnan(rb[m]))
            dr = np.abs(ra - rb)[m & np.isfinite(ra)]
            assert np.median(dr) < 1e-3 and np.mean(dr < 0.01) > 0.995
        gl.close()
    # every body is in view (its unlit grey covers pixels in one of the two images), so each was compared
    def covered(rgb):
        grey = float(np.floor(np.asarray(rgb) * 255.0) @ np.array([0.299, 0.587, 0.114]))
        return sum(int((np.abs(img - grey) < 0.05)[m].sum()) for img, m in zip(images[flat], tiny.masks))

    seen = {name: covered(p.getVisualShapeData(body, physicsClientId=client)[0][7][:3])
            for name, body in bodies.items() if name not in ("plane", "probe")}
    assert all(n > 40 for n in seen.values()), seen
    assert covered(np.array([173, 199, 255]) / 255.0 + 1e-6) > 1000  # the plane's checker texture
