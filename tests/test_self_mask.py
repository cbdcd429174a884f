"""The arm's own links in the lenses: the renderer marks them, every method leaves them out when
asked, and small arm displacements near 'ready' converge with the default self-mask. Without it
the same start converges too with Doosan's meshes as the arm's shape; with the earlier cylinder
model it stopped at a false minimum ~8 mm away (the static-scene L of eqs. 12-15 does not model
how the arm moves in its own images, so whether that costs a run depends on what the arm looks like)."""

import numpy as np
import pytest

import twin.methods as tm
from twin.analytic import AnalyticBoxWorld, lens_poses
from twin.apps.run import execute
from twin.calib import load_rig
from twin.control import ControlConfig
from twin.geometry import make_pose, pose_from_tu
from twin.photometric import FeatureConfig
from twin.runfile import parse_run
from twin.world.assembly import open_world
from twin.world.gl_renderer import gl_available
from twin.world.settings import RenderSettings


RENDERERS = ["tiny"] + (["gl"] if gl_available() else [])


@pytest.mark.parametrize("renderer", RENDERERS)
def test_renderer_marks_the_arm_and_leaves_the_image_unchanged(renderer):
    rig = load_rig(width=96)
    st = RenderSettings(renderer=renderer)
    with open_world("lab", 0, robot=True, cameras=rig.cameras, T_flange_lens=rig.T_flange_camera, settings=st) as arm, \
            open_world("lab", 0, cameras=rig.cameras, T_flange_lens=rig.T_flange_camera, settings=st) as bare:
        arm.robot.set_joint_positions(arm.robot.named_configuration("ready"))
        T = arm.robot.flange_pose()
        plain, marked, without = arm.render(T), arm.render(T, robot_mask=True), bare.render(T)
    for a, b, c in zip(plain, marked, without):
        assert np.array_equal(a.image, b.image) and a.robot_mask is None
        m = b.robot_mask
        assert 0.02 < m[a.mask].mean() < 0.5                  # the arm is seen, not everywhere
        differs = np.abs(a.image - c.image) > 1.0            # where the arm changes the image
        assert not (differs & a.mask & ~m).any()             # ... it is marked
        assert differs[m & a.mask].mean() > 0.5


@pytest.mark.skipif(not gl_available(), reason="renderer 'gl' is not available")
def test_both_renderers_mark_the_same_pixels():
    """gl's mask is the tiny path's (cv2.remap of the segmentation's 0/1 atlas > 0) but at the few
    edge pixels where the two rasterisers differ."""
    rig = load_rig(width=160)
    masks = {}
    for r in ("tiny", "gl"):
        with open_world("lab", 0, robot=True, cameras=rig.cameras, T_flange_lens=rig.T_flange_camera,
                        settings=RenderSettings(renderer=r)) as w:
            w.robot.set_joint_positions(w.robot.named_configuration("ready"))
            masks[r] = [a.robot_mask for a in w.render(w.robot.flange_pose(), robot_mask=True)]
    for a, b in zip(masks["tiny"], masks["gl"]):
        assert a.sum() > 1000 and (a != b).sum() <= 0.002 * a.sum() + 2


def _twist_pair(name, feature, sensor=None):
    """One step's twists from the same images but for random values in the excluded regions, and
    from those images without exclusion (through ``sensor`` when given: the excluded region is
    then the robot mask it passes on)."""
    from twin.records import LensImage

    rig = load_rig(width=80)
    world = AnalyticBoxWorld(seed=3)
    Td = make_pose(t=[0.3, 0.2, 1.3])
    T = Td @ pose_from_tu([0.05, -0.03, 0.02], [2.0, -1.0, 3.0])
    des = [a.image for a in world.render(rig.cameras, lens_poses(Td, rig.T_flange_camera))]
    acq = world.render(rig.cameras, lens_poses(T, rig.T_flange_camera))
    exclude = [np.zeros((80, 80), bool) for _ in range(2)]
    exclude[0][10:30, 20:45] = True
    exclude[1][50:70, 5:25] = True
    m = tm.get(name)
    steps = []
    for noisy, masked in ((False, True), (True, True), (True, False)):
        imgs = [np.where(x, np.random.default_rng(i).uniform(0, 255, a.image.shape), a.image).astype(np.float32)
                if noisy else a.image for i, (x, a) in enumerate(zip(exclude, acq))]
        ex = exclude
        if sensor is not None:
            out = sensor.apply([LensImage(im, a.mask, robot_mask=x) for im, a, x in zip(imgs, acq, exclude)])
            imgs, ex = [a.image for a in out], [a.robot_mask for a in out]
        servo = m.build(rig.cameras, rig.T_flange_camera, des, feature, ControlConfig(gain=1.0))
        steps.append(servo.step(imgs, [a.range_m for a in acq] if m.needs_ranges else None,
                                exclude=ex if masked else None))
    return steps


@pytest.mark.parametrize("name", ["dhpvs", "hpvs-c1", "dhpvs-robust", "dhpvs-depth", "dhpgm", "dhpvs-authors"])
def test_excluded_pixels_do_not_touch_the_twist(name):
    """Whatever the images hold inside the excluded region, every method's twist is the same."""
    clean, noisy, unmasked = _twist_pair(name, FeatureConfig())
    assert np.array_equal(clean.v_rig, noisy.v_rig)
    assert clean.extra["excluded_fraction"] > 0.02 if "excluded_fraction" in clean.extra else True
    assert not np.array_equal(unmasked.v_rig, clean.v_rig)


@pytest.mark.parametrize("sigma", [0.3, 0.6, 1.0, 1.1, 1.5, 2.1, 3.3])
def test_exclusion_radius_is_the_reach_of_the_blur_and_the_gradient(sigma):
    """exclusion_radius_px = 3 (half the 7-tap filter) + the radius of the kernel OpenCV picks
    for the float pre-blur, measured on an impulse."""
    from twin.photometric import image_gradients, preprocess

    img = np.zeros((81, 81), np.float32)
    img[40, 40] = 1.0
    out = np.abs(np.stack(image_gradients(preprocess(img, sigma)))).max(0) + preprocess(img, sigma)
    reach = int(np.abs(np.argwhere(out > 0) - 40).max())
    assert FeatureConfig(blur_sigma_px=sigma).exclusion_radius_px() == reach


@pytest.mark.parametrize("name", ["dhpvs", "dhpgm"])
@pytest.mark.parametrize("sigma", [0.6, 1.1, 2.1])
def test_excluded_pixels_do_not_touch_the_twist_at_any_blur(name, sigma):
    clean, noisy, _ = _twist_pair(name, FeatureConfig(blur_sigma_px=sigma))
    assert np.array_equal(clean.v_rig, noisy.v_rig)


@pytest.mark.parametrize("psf", [0.5, 1.3])
def test_robot_pixels_spread_by_the_sensor_psf_do_not_touch_the_twist(psf):
    """The sensor's defocus blurs the robot's pixels into their neighbours before the servo sees
    them: the robot mask it passes on covers them, so the twist still ignores the robot's values."""
    from twin.calib import load_rig as rig_of
    from twin.realism import SensorConfig, SensorModel

    cams = rig_of(width=80).cameras
    clean, noisy, _ = _twist_pair("dhpvs", FeatureConfig(blur_sigma_px=1.0),
                                  SensorModel(SensorConfig(defocus_sigma_px=psf), cams))
    assert np.array_equal(clean.v_rig, noisy.v_rig)


def _near_ready(self_mask: bool):
    doc = {"experiment": "self-mask", "scene": {"name": "lab"}, "plant": {"kind": "arm", "mode": "kinematic"},
           "displacement": {"t_m": [0.03, 0.02, 0.02], "thetau_deg": [2, -2, 2]}, "methods": ["dhpvs"],
           "camera": {"width": 160}, "feature": {"self_mask": self_mask}, "control": {"gain": 15.0},
           "loop": {"max_iterations": 300}}
    return parse_run(doc, "self-mask test")


def test_small_arm_displacement_near_ready_converges_with_and_without_the_self_mask(tmp_path):
    s = execute(_near_ready(True), "dhpvs", tmp_path / "mask", record=False, progress=False)
    assert s.outcome == "converged" and s.final_error.t_norm_mm <= 2.5 and s.final_error.r_norm_deg <= 0.25
    assert 0.05 < s.extra_final["excluded_fraction"] < 0.6
    s = execute(_near_ready(False), "dhpvs", tmp_path / "plain", record=False, progress=False)
    # measured 0.45 mm / 0.010 deg (the cylinder arm stopped 7.9 mm away)
    assert s.outcome == "converged" and s.final_error.t_norm_mm <= 2.5 and s.final_error.r_norm_deg <= 0.25, s.final_error
