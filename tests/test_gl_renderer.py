"""The OpenGL tile renderer against TinyRenderer: same world, same tiles, same images."""

import numpy as np
import pytest

from twin.calib import load_rig
from twin.world.client import connect_direct, disconnect
from twin.world.gl_renderer import gl_available
from twin.world.renderer import DHRenderer
from twin.world.settings import RenderSettings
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


def test_gl_is_deterministic_and_validates(client):
    rig = load_rig(width=96)
    sc = build_scene(client, "lab", seed=0)
    gl = DHRenderer(client, rig.cameras, RenderSettings(light=sc.base_light, renderer="gl"))
    T = np.eye(4)
    T[:3, 3] = 0.5 * (np.asarray(sc.free_box[0]) + np.asarray(sc.free_box[1]))
    x = gl.render([T, T])
    y = gl.render([T, T])
    assert all(a.image.tobytes() == b.image.tobytes() for a, b in zip(x, y))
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
