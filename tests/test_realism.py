"""Sensor realism (twin.realism): each effect changes the images as specified and is deterministic
under its seed."""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from twin.records import LensImage
from twin.calib import load_rig
from twin.camera import UnifiedCamera
from twin.realism import PRESETS, SensorConfig, SensorModel, defocus_kernel, preset, standard_normal_f32, vignetting_law

W = 160
IDEAL = PRESETS["ideal"]
REAL = PRESETS["realistic"]


@pytest.fixture(scope="module")
def cams():
    return load_rig(width=W).cameras


def flat(level, cams):
    return [np.full((c.height, c.width), level, dtype=np.float32) for c in cams]


def textured(cams, seed=0, lo=0.8, hi=1.2, level=50.0):
    r = np.random.default_rng(seed)
    return [(level * r.uniform(lo, hi, (c.height, c.width))).astype(np.float32) for c in cams]


def circle_mean(model, imgs):
    """Mean over both image circles, pixel-weighted (the AE's metering area)."""
    num = sum(float(im[c.mask(border=0)].sum()) for im, c in zip(imgs, model.cameras))
    return num / sum(int(c.mask(border=0).sum()) for c in model.cameras)


# --- configuration ------------------------------------------------------------------------------


def test_defaults_are_ideal_and_presets_round_trip():
    assert SensorConfig() == IDEAL and IDEAL.is_ideal and not REAL.is_ideal
    for cfg in PRESETS.values():
        d = json.loads(json.dumps(cfg.to_dict()))
        assert SensorConfig.from_dict(d) == cfg
    c = SensorConfig.from_dict({"preset": "realistic", "seed": 3, "lens_gain": [1.0, 0.9]})
    assert c == dataclasses.replace(REAL, seed=3, lens_gain=(1.0, 0.9))
    assert preset("realistic", seed=3) == dataclasses.replace(REAL, seed=3)
    assert SensorConfig.from_dict(None) == IDEAL


@pytest.mark.parametrize(
    "d, field",
    [
        ({"read_noise_dn": -1}, "read_noise_dn"),
        ({"shot_noise_dn_per_e": float("nan")}, "shot_noise_dn_per_e"),
        ({"vignetting_strength": 1.0}, "vignetting_strength"),
        ({"lens_gain": [1.0, 0.0]}, "lens_gain"),
        ({"lens_exposure_offset_ev": [0.0, 0.1, 0.2]}, "lens_exposure_offset_ev"),
        ({"quantize_8bit": "yes"}, "quantize_8bit"),
        ({"ae_target_dn": 300}, "ae_target_dn"),
        ({"ae_min_gain": 5.0}, "ae_min_gain"),
        ({"defocus_sigma_px": True}, "defocus_sigma_px"),
        ({"seed": -1}, "seed"),
        ({"exposure": 1}, "exposure"),
        ({"preset": "foo"}, "preset"),
    ],
)
def test_from_dict_errors_name_the_field(d, field):
    with pytest.raises(ValueError, match=rf"^{field}(\[\d\])?: "):
        SensorConfig.from_dict(d)


def test_ideal_is_the_identity(cams):
    r = np.random.default_rng(1)
    imgs = [r.uniform(-10, 300, (c.height, c.width)).astype(np.float32) for c in cams]
    m = SensorModel(IDEAL, cams)
    for out in (m.apply(imgs), m.apply(imgs, time_s=5.0), m.desired(imgs)):
        for a, b in zip(out, imgs):
            assert a.dtype == np.float32 and a is not b and np.array_equal(a, b)
    # LensImage objects come back as LensImage with the new image
    acq = [LensImage(im, c.mask()) for im, c in zip(imgs, cams)]
    out = SensorModel(REAL, cams).apply(acq)
    assert all(isinstance(o, LensImage) and o.mask is a.mask and o.image is not a.image for o, a in zip(out, acq))


# --- noise and quantisation -----------------------------------------------------------------------


@pytest.mark.parametrize("level", [20.0, 128.0, 220.0])
def test_noise_variance_is_poisson_gaussian(cams, level):
    k, r = 0.1, 1.5
    m = SensorModel(SensorConfig(shot_noise_dn_per_e=k, read_noise_dn=r, seed=4), cams)
    y = np.concatenate([o.ravel() for o in m.apply(flat(level, cams))]).astype(float)  # 51,200 px
    assert y.var() == pytest.approx(k * level + r * r, rel=0.03)
    assert abs(y.mean() - level) < 0.1  # mean preserved (std of the mean ~0.02 DN)
    # with 8-bit rounding the variance gains ~1/12 DN^2 (uniform rounding error)
    mq = SensorModel(SensorConfig(shot_noise_dn_per_e=k, read_noise_dn=r, quantize_8bit=True, seed=4), cams)
    yq = np.concatenate([o.ravel() for o in mq.apply(flat(level, cams))]).astype(float)
    assert yq.var() == pytest.approx(k * level + r * r + 1 / 12, rel=0.03) and abs(yq.mean() - level) < 0.1


def test_standard_normal_deviates():
    """The Box-Muller deviates: N(0, 1) moments, tail masses and a KS test on 2e6 samples,
    uncorrelated halves (cosines vs sines) and frames, seeded, any size."""
    from scipy import stats

    g = np.random.Generator(np.random.PCG64(11))
    out = np.empty((200, 200), np.float32)
    frames = np.stack([standard_normal_f32(g, out).astype(float).ravel() for _ in range(50)])
    z = frames.ravel()
    assert abs(z.mean()) < 5 * (1 / math.sqrt(z.size)) and abs(z.var() - 1) < 5 * math.sqrt(2 / z.size)
    assert abs(stats.skew(z)) < 0.01 and abs(stats.kurtosis(z)) < 0.02
    for t in (1.0, 2.0, 3.0, 4.0):
        p = 2 * stats.norm.sf(t)
        assert abs(np.mean(np.abs(z) > t) - p) < 5 * math.sqrt(p / z.size), t
    assert stats.kstest(z[::10], "norm").pvalue > 1e-3
    assert abs(np.corrcoef(frames[:, :20000].ravel(), frames[:, 20000:].ravel())[0, 1]) < 0.005
    assert abs(np.corrcoef(frames[:-1].ravel() ** 2, frames[1:].ravel() ** 2)[0, 1]) < 0.005
    assert np.abs(z).max() < 5.8
    for shape in [(161, 160), (7,), (1,)]:
        a = standard_normal_f32(np.random.Generator(np.random.PCG64(3)), np.full(shape, np.nan, np.float32))
        b = standard_normal_f32(np.random.Generator(np.random.PCG64(3)), np.empty(shape, np.float32))
        assert np.isfinite(a).all() and np.array_equal(a, b)


def test_quantisation_gives_integers_in_0_255(cams):
    r = np.random.default_rng(2)
    imgs = [r.uniform(-40, 300, (c.height, c.width)).astype(np.float32) for c in cams]
    out = SensorModel(SensorConfig(quantize_8bit=True), cams).apply(imgs)
    for o, im in zip(out, imgs):
        assert o.dtype == np.float32 and o.min() == 0 and o.max() == 255
        assert np.array_equal(o, np.clip(np.rint(im), 0, 255))
    noisy = SensorModel(dataclasses.replace(REAL, auto_exposure=False), cams).apply(imgs)
    assert all(np.array_equal(o, np.rint(o)) and o.min() >= 0 and o.max() <= 255 for o in noisy)


# --- exposure -------------------------------------------------------------------------------------


@pytest.mark.parametrize("ae", [False, True])
def test_per_lens_gain_ratio(cams, ae):
    cfg = SensorConfig(lens_gain=(1.02, 0.96), lens_exposure_offset_ev=(0.0, 0.1), auto_exposure=ae, read_noise_dn=1.0)
    out = SensorModel(cfg, cams).apply(flat(90.0, cams))
    ratio = out[1].mean() / out[0].mean()
    assert ratio == pytest.approx(0.96 * 2**0.1 / 1.02, rel=1e-3)
    if not ae:
        assert out[0].mean() == pytest.approx(90.0 * 1.02, abs=0.05)


def test_exposure_step_response(cams):
    """Scene brightness x2 at frame K: the output mean jumps x2, then its EV error decays as
    exp(-t / tau) (first-order lag in log exposure); 63 % recovered after tau."""
    tau, dt, K = 0.35, 1 / 30, 5
    cfg = preset("realistic", ae_target_dn=80.0, ae_time_constant_s=tau, seed=9)
    m = SensorModel(cfg, cams, frame_period_s=dt)
    scene = textured(cams)
    means, gains = [], []
    for k in range(K + 40):
        imgs = scene if k < K else [2 * s for s in scene]
        means.append(circle_mean(m, m.apply(imgs)))
        gains.append(m.ae_gain)
    means = np.array(means)
    assert np.allclose(means[:K], 80.0, atol=0.1)  # settled on the first frame
    assert means[K] / means[K - 1] == pytest.approx(2.0, rel=2e-3)  # the step passes through at once
    ev = np.log2(means[K:] / 80.0)  # EV error, 1 at the step
    n = np.arange(ev.size)
    assert np.allclose(ev, np.exp(-n * dt / tau), atol=3e-3)
    n63 = int(np.argmax(ev <= math.exp(-1)))
    assert abs(n63 - tau / dt) <= 1
    assert gains[-1] == pytest.approx(gains[0] / 2 * 2 ** math.exp(-n[-1] * dt / tau), rel=1e-3)  # -> half the gain


def test_auto_exposure_uses_elapsed_time_and_clamps(cams):
    tau = 0.4
    cfg = SensorConfig(auto_exposure=True, ae_target_dn=80.0, ae_time_constant_s=tau)
    m = SensorModel(cfg, cams)
    scene = textured(cams)
    m.apply(scene, time_s=0.0)
    out = [circle_mean(m, m.apply([2 * s for s in scene], time_s=t)) for t in (0.1, 0.4, 1.0)]
    # frame at t = 0.1 still at the old gain; later frames have integrated the lag over 0.3, 0.9 s
    assert np.allclose(np.log2(np.array(out) / 80.0), np.exp(-np.array([0.0, 0.3, 0.9]) / tau), atol=1e-3)
    with pytest.raises(ValueError, match="time_s"):
        m.apply(scene, time_s=0.5)
    # lights off: the gain ramps to its maximum and stays; a blinding scene: minimum
    m.reset()
    for _ in range(3):
        m.apply(flat(0.0, cams))
    assert m.ae_gain == cfg.ae_max_gain
    m.reset()
    m.apply(flat(250.0 * 8, cams))
    assert m.ae_gain == cfg.ae_min_gain
    # instantaneous AE (tau = 0): the frame after a step is back at the target
    m0 = SensorModel(dataclasses.replace(cfg, ae_time_constant_s=0.0), cams)
    m0.apply(scene)
    m0.apply([2 * s for s in scene])
    assert circle_mean(m0, m0.apply([2 * s for s in scene])) == pytest.approx(80.0, rel=1e-4)


def test_steady_state_with_saturation(cams):
    """Half the pixels clip: the settled AE gain solves p_lo * 20 g + p_hi * 255 = target."""
    cfg = SensorConfig(auto_exposure=True, ae_target_dn=150.0, quantize_8bit=True)
    m = SensorModel(cfg, cams)
    r = np.random.default_rng(3)
    bright = [r.random((c.height, c.width)) < 0.5 for c in cams]
    imgs = [np.where(b, 200.0, 20.0).astype(np.float32) for b in bright]
    n = sum(int(c.mask(border=0).sum()) for c in cams)
    p_hi = sum(int((b & c.mask(border=0)).sum()) for b, c in zip(bright, cams)) / n
    g_expected = (150.0 - 255.0 * p_hi) / (20.0 * (1 - p_hi))  # ~2.25, bright pixels clipped
    out = m.apply(imgs)
    assert m.ae_gain == pytest.approx(g_expected, rel=1e-5) and m.steady_state_gain(imgs) == m.ae_gain
    assert circle_mean(m, out) == pytest.approx(150.0, abs=0.3) and max(o.max() for o in out) == 255.0
    assert m.ae_gain > 150.0 / circle_mean(m, imgs)  # more gain than the unclipped answer


# --- optics ---------------------------------------------------------------------------------------


def _theta_of_radius(r_norm, xi):
    """Independent inverse of r = sin(theta) / (cos(theta) + xi) by bisection."""
    lo, hi = 0.0, math.acos(-1.0 / xi) - 1e-9 if xi > 1 else math.pi - 1e-9
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if math.sin(mid) / (math.cos(mid) + xi) < r_norm else (lo, mid)
    return 0.5 * (lo + hi)


def test_vignetting_profile_follows_the_law():
    s = 0.4
    cam = UnifiedCamera(au=115.0, av=115.3, u0=80.0, v0=80.0, xi=1.6023, width=161, height=161)
    m = SensorModel(SensorConfig(vignetting_strength=s), [cam, cam])
    out = m.apply(flat(200.0, [cam, cam]))[0] / 200.0
    assert out[80, 80] == pytest.approx(1.0, abs=1e-6)  # on the optical axis
    th_max = math.radians(95.5)
    checked = []
    for deg in (15, 30, 45, 60, 75, 90, 95):
        t = math.radians(deg)
        r = math.sin(t) / (math.cos(t) + cam.xi)
        u = 80 + int(round(cam.au * r))  # a pixel along the row through the principal point
        th = _theta_of_radius((u - 80) / cam.au, cam.xi)
        assert out[80, u] == pytest.approx(1 - s * (th / th_max) ** 2, abs=1e-5)
        checked.append(out[80, u])
    assert np.all(np.diff(checked) < 0)  # falls towards the circle
    assert checked[-1] == pytest.approx(1 - s, abs=0.02)  # ~1 - s at the image circle
    assert vignetting_law(th_max, s, th_max) == pytest.approx(1 - s)


@pytest.mark.parametrize("sigma", [0.5, 1.0])
def test_defocus_reduces_gradient_energy_as_a_gaussian(cams, sigma):
    m = SensorModel(SensorConfig(defocus_sigma_px=sigma), cams)
    v, u = np.mgrid[0:W, 0:W].astype(np.float32)
    for f in (0.05, 0.1):
        imgs = [100 + 50 * np.sin(2 * np.pi * f * u), 100 + 50 * np.cos(2 * np.pi * f * v)]
        out = m.apply([im.astype(np.float32) for im in imgs])
        for axis, a, b in zip((1, 0), imgs, out):
            e0 = np.sum(np.diff(a, axis=axis)[20:-20, 20:-20] ** 2)
            e1 = np.sum(np.diff(b, axis=axis)[20:-20, 20:-20] ** 2)
            assert e1 / e0 == pytest.approx(math.exp(-4 * np.pi**2 * sigma**2 * f**2), rel=3e-3)
    flat_out = m.apply(flat(77.0, cams))
    assert all(np.allclose(o, 77.0, atol=1e-3) for o in flat_out)  # the PSF keeps the mean
    k = defocus_kernel(sigma)
    n = np.arange(k.size) - k.size // 2
    assert k.sum() == pytest.approx(1.0, abs=1e-6) and float(k @ n**2) == pytest.approx(sigma**2, rel=1e-4)


# --- determinism ----------------------------------------------------------------------------------


def test_deterministic_under_seed_and_reset(cams):
    frames = [textured(cams, seed=s, level=100.0) for s in range(3)]
    cfg = preset("realistic", seed=7)
    a, b = SensorModel(cfg, cams), SensorModel(cfg, cams)
    run_a = [a.apply(f) for f in frames]
    run_b = [b.apply(f) for f in frames]
    a.reset()
    run_a2 = [a.apply(f) for f in frames]
    for ra, rb, ra2 in zip(run_a, run_b, run_a2):
        assert all(np.array_equal(x, y) and np.array_equal(x, z) for x, y, z in zip(ra, rb, ra2))
    c = SensorModel(preset("realistic", seed=8), cams)
    assert not np.array_equal(c.apply(frames[0])[0], run_a[0][0])
    # frames differ from each other (fresh noise each frame), on the same scene too
    assert not np.array_equal(a.apply(frames[2])[0], run_a[2][0])


def test_desired_is_settled_seeded_and_leaves_the_run_alone(cams):
    cfg = preset("realistic", seed=7)
    scene = textured(cams, level=100.0)
    a, b = SensorModel(cfg, cams), SensorModel(cfg, cams)
    d1 = a.desired([2 * s for s in scene])
    run_a = [a.apply(scene), a.desired(scene), a.apply(scene)]
    run_b = [b.apply(scene), b.apply(scene)]
    assert all(np.array_equal(x, y) for x, y in zip(run_a[0] + run_a[2], run_b[0] + run_b[1]))
    d2 = SensorModel(cfg, cams).desired([2 * s for s in scene])
    assert all(np.array_equal(x, y) for x, y in zip(d1, d2))
    # settled on its own images (AE at steady state), with its own noise realisation
    assert circle_mean(a, d1) == pytest.approx(cfg.ae_target_dn, abs=0.3)
    assert not np.array_equal(run_a[1][0], run_a[0][0])
    assert a.state()["frame"] == 2


def test_core_floor_does_not_import_pybullet():
    code = "import sys, twin.realism\nassert 'pybullet' not in sys.modules\n"
    subprocess.run([sys.executable, "-c", code], check=True)
