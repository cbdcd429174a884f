"""Sensor realism for the twin's dual-fisheye images.

The renderer and the analytic world give *ideal* images: grey levels 0-255 (float32) that are
the scene radiance seen through a perfect lens at a fixed exposure. The real Insta360 ONE X2 adds
what :class:`SensorModel` models, each effect a documented, seeded option of
:class:`SensorConfig`, all off by default (the ``ideal`` preset, which is the identity):

Pipeline, in physical order, for lens i and frame k (``R`` the input image, DN at unit exposure)::

    exposure    E  = g_k * lens_gain[i] * 2**lens_exposure_offset_ev[i] * R
    vignetting  E *= V_i(theta)                  V = max(0, 1 - s * (theta / theta_max)**2)
    defocus     E  = G_sigma * E                 Gaussian PSF, sigma in px at the working width
                                                 (kernel: see defocus_kernel)
    noise       Y  = E + sqrt(k * max(E, 0) + r**2) * n,   n ~ N(0, 1) per pixel
    8 bits      Y  = clip(rint(Y), 0, 255)

The defocus spreads every pixel over the kernel's square: a LensImage's ``robot_mask`` (where the
arm's own links are seen) comes back grown by that radius (:meth:`SensorModel.spread_mask`), so
that the self-mask leaves out every pixel the arm's light reaches.

g_k is the global auto-exposure gain shared by both lenses (one exposure for the rig, as the
camera keeps its two hemispheres consistent for stitching). The first three stages are linear
and commute; they are computed as ``g_k * B_i`` with ``B_i = G * (V_i * e_i * R)``.

Noise: Poisson-Gaussian on the 8-bit scale. A pixel at mean E DN holds E / k photo-electrons
(k in DN per electron), so the shot-noise variance is k * E DN^2; the read noise adds r^2. The
Poisson part is drawn with its heteroscedastic Gaussian approximation (Foi et al., "Practical
Poissonian-Gaussian noise modeling", IEEE TIP 2008), exact in mean and variance and accurate at
the hundreds-to-thousands of electrons per pixel of an indoor image; an exact Poisson draw costs
~10x more per frame. The N(0, 1) deviates n come from the Box-Muller transform of float32
uniforms (:func:`standard_normal_f32`), ~3x faster than numpy's float32 ziggurat here; float32
uniforms cut the tails at 5.8 sigma (probability 8e-9 per pixel).

Vignetting: the relative illumination of a fisheye falls smoothly with the field angle theta of
the pixel's ray (theta from the camera model, ``UnifiedCamera.unproject``); the cos^4 law of a
rectilinear lens does not apply to a 191 deg fisheye (it would reach 0 at 90 deg). We use the
parabolic law V(theta) = 1 - s (theta / theta_max)^2, theta_max = fov / 2 (95.5 deg for the ONE
X2): V = 1 on the optical axis and 1 - s on the image circle; s is the fractional loss at the
circle ("vignetting_strength"). Beyond the circle the same law continues (clamped at 0); pixels
whose ray the model cannot unproject get 0.

Auto-exposure (AE): a first-order lag in the log-exposure (EV) domain, as a camera's AE steps in
EV. After frame k the camera meters m_k = mean of clip(g_k B, 0, 255) over both image circles
(the noise-free statistics: the mean of ~10^4 pixels carries < 0.02 DN of noise; the clip is the
8-bit stage's, so without ``quantize_8bit`` nothing saturates) and the gain for the next frame,
dt later, is

    log g_{k+1} = log g_k + a * log(ae_target_dn / m_k),   a = 1 - exp(-dt / ae_time_constant_s)

clamped to [ae_min_gain, ae_max_gain]. This is the exact discretisation of
d(log g)/dt = -(log g - log g*)/tau for a scene that stays still over dt (the camera runs its
AE on every sensor frame, so dt may span several camera frames). After a brightness step the
output mean's EV error decays as exp(-t / tau): 63 % recovered after tau. The first frame after
:meth:`SensorModel.reset` is taken with the AE settled on it (the camera was running before the
run started): g_0 solves m(g_0) = ae_target_dn.

Determinism: one ``numpy.random.Generator(PCG64)`` per stream: lens i's run frames draw from
``SeedSequence(seed, spawn_key=(0, i))`` (one stream per lens, so that a lens's noise is the same
whether the other lens is drawn in this process, in a render worker, or not at all), every
:meth:`SensorModel.desired` call from ``SeedSequence(seed).spawn(2)[1]``.

Per lens, a frame is :meth:`SensorModel.lens_linear` then :meth:`SensorModel.lens_finish` at the
frame's gain (:meth:`SensorModel.frame_gain`); :meth:`SensorModel.apply` is exactly that for both
lenses, so a render worker holding a copy of the model computes the same image for its lens.

This module imports no PyBullet (numeric core).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Sequence

import cv2
import numpy as np

from twin.camera import UnifiedCamera
from twin.validate import FieldError, boolean, choice, number, vector

#: Full scale of the 8-bit encoding (DN).
FULL_SCALE_DN = 255.0


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class SensorConfig:
    """Sensor effects applied to the ideal images; every default is "off" (the identity).

    Units: DN = grey level of the 8-bit image (0-255); EV = a factor of 2 in exposure.

    Attributes:
        shot_noise_dn_per_e: k, DN per photo-electron: shot-noise variance = k * I (DN^2) at a
            mean level of I DN (0 = no shot noise).
        read_noise_dn: read-noise standard deviation (DN), signal-independent (0 = off).
        quantize_8bit: round to integers and clip to 0..255 as the 8-bit stream does (off: the
            output stays float and unclipped).
        lens_gain: per-lens multiplicative response (c1, c2): sensor and lens transmission
            differences (1 = nominal).
        lens_exposure_offset_ev: per-lens exposure offsets (EV, c1, c2): a factor 2**ev.
        auto_exposure: global AE with a first-order lag in log exposure (module docstring).
        ae_target_dn: mean brightness (DN) the AE drives the image circles to.
        ae_time_constant_s: the AE's time constant tau (s); 0 = instantaneous.
        ae_min_gain, ae_max_gain: range of the AE gain (relative to the nominal exposure).
        vignetting_strength: s, fractional illumination loss at the image circle (theta =
            fov/2) of the law V = 1 - s (theta/theta_max)^2; 0 = off, must be in [0, 1).
        defocus_sigma_px: sigma (px, at the working resolution) of the Gaussian defocus PSF.
        seed: seed of the noise streams.
    """

    shot_noise_dn_per_e: float = 0.0
    read_noise_dn: float = 0.0
    quantize_8bit: bool = False
    lens_gain: tuple = (1.0, 1.0)
    lens_exposure_offset_ev: tuple = (0.0, 0.0)
    auto_exposure: bool = False
    ae_target_dn: float = 118.0
    ae_time_constant_s: float = 0.4
    ae_min_gain: float = 0.25
    ae_max_gain: float = 4.0
    vignetting_strength: float = 0.0
    defocus_sigma_px: float = 0.0
    seed: int = 0

    def __post_init__(self):
        def put(name, v):
            object.__setattr__(self, name, v)

        put("shot_noise_dn_per_e", number(self.shot_noise_dn_per_e, "shot_noise_dn_per_e", lo=0.0, hi=100.0,
                                          unit="DN per photo-electron"))
        put("read_noise_dn", number(self.read_noise_dn, "read_noise_dn", lo=0.0, hi=FULL_SCALE_DN,
                                    unit="DN, a standard deviation"))
        put("ae_target_dn", number(self.ae_target_dn, "ae_target_dn", lo=0.0, lo_open=True, hi=FULL_SCALE_DN,
                                   hi_open=True, unit="DN"))
        put("ae_time_constant_s", number(self.ae_time_constant_s, "ae_time_constant_s", lo=0.0, hi=100.0, unit="s"))
        put("ae_min_gain", number(self.ae_min_gain, "ae_min_gain", lo=0.0, lo_open=True, hi=1e3))
        put("ae_max_gain", number(self.ae_max_gain, "ae_max_gain", lo=0.0, lo_open=True, hi=1e3))
        put("vignetting_strength", number(self.vignetting_strength, "vignetting_strength", lo=0.0, hi=1.0,
                                          hi_open=True, unit="fractional loss at the image circle"))
        put("defocus_sigma_px", number(self.defocus_sigma_px, "defocus_sigma_px", lo=0.0, hi=20.0, unit="px"))
        if self.ae_min_gain > self.ae_max_gain:
            raise FieldError("ae_min_gain", f"<= ae_max_gain ({self.ae_max_gain:g})", self.ae_min_gain)
        put("quantize_8bit", boolean(self.quantize_8bit, "quantize_8bit"))
        put("auto_exposure", boolean(self.auto_exposure, "auto_exposure"))
        put("lens_gain", vector(self.lens_gain, "lens_gain", 2, lo=0.0, lo_open=True, hi=100.0))
        put("lens_exposure_offset_ev", vector(self.lens_exposure_offset_ev, "lens_exposure_offset_ev", 2, lo=-10.0,
                                              hi=10.0, unit="EV"))
        put("seed", number(self.seed, "seed", lo=0, hi=2**63 - 1, integer=True))

    # --- which stages act --------------------------------------------------------------------

    @property
    def is_ideal(self) -> bool:
        """True when every effect is off: :meth:`SensorModel.apply` is then the identity."""
        return not (self.has_exposure or self.vignetting_strength > 0 or self.defocus_sigma_px > 0
                    or self.has_noise or self.quantize_8bit)

    @property
    def has_noise(self) -> bool:
        return self.shot_noise_dn_per_e > 0 or self.read_noise_dn > 0

    @property
    def has_exposure(self) -> bool:
        return (self.auto_exposure or any(g != 1.0 for g in self.lens_gain)
                or any(e != 0.0 for e in self.lens_exposure_offset_ev))

    def lens_factor(self, i: int) -> float:
        """Fixed exposure factor of lens i: lens_gain[i] * 2**lens_exposure_offset_ev[i]."""
        return self.lens_gain[i] * 2.0 ** self.lens_exposure_offset_ev[i]

    # --- serialisation ------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """Every field, JSON-able (tuples as lists), for run summaries."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: Any) -> "SensorConfig":
        """A config from a mapping of fields; an optional ``preset`` key (a name of
        :data:`PRESETS`) gives the base values the other keys override.

        Raises:
            ValueError: naming the field and what was expected.
        """
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise FieldError("sensor", "a mapping of fields", d)
        d = dict(d)
        base = cls()
        if "preset" in d:
            name = d.pop("preset")
            base = PRESETS[choice(name, "preset", tuple(PRESETS))]
        names = [f.name for f in fields(cls)]
        for k in d:
            if k not in names:
                raise FieldError(k, f"preset or one of the fields {', '.join(names)} (unknown field)")
        for k in ("lens_gain", "lens_exposure_offset_ev"):
            if k in d and isinstance(d[k], list):
                d[k] = tuple(d[k])
        return dataclasses.replace(base, **d)


#: Named configurations. ``ideal`` is the identity; ``realistic`` is our estimate of the real
#: cell (an Insta360 ONE X2 streaming indoors, images reduced to the working resolution).
PRESETS: dict[str, SensorConfig] = {
    "ideal": SensorConfig(),
    "realistic": SensorConfig(
        # ~10 photo-electrons per DN after the indoor ISO gain of a 1/2.3"-class sensor: shot-noise
        # std sqrt(0.1 * 128) = 3.6 DN at mid-grey, 3.9 DN with the read noise (after ISP denoising).
        shot_noise_dn_per_e=0.1,
        # read noise + residual fixed-pattern of a small sensor at indoor gain: ~1.5 DN in 8 bits.
        read_noise_dn=1.5,
        # the camera streams 8-bit video.
        quantize_8bit=True,
        # two sensors / lenses: ~4 % response difference between the hemispheres.
        lens_gain=(1.0, 0.96),
        # one exposure drives both sensors (the camera keeps the halves consistent for stitching):
        # the lens difference is in the response, not in the exposure.
        lens_exposure_offset_ev=(0.0, 0.0),
        # consumer 360 camera: AE always on, no manual exposure in the live stream.
        auto_exposure=True,
        # 18 % grey in the sRGB encoding: 118 DN, the usual AE target.
        ae_target_dn=118.0,
        # consumer video AE settles in ~1 s: tau ~ 0.4 s (12 frames at 30 fps).
        ae_time_constant_s=0.4,
        # +-2 EV of exposure/gain around the nominal setting before the AE saturates.
        ae_min_gain=0.25,
        ae_max_gain=4.0,
        # consumer fisheyes lose ~0.5-1 EV of relative illumination at the image circle: 40 % ~ 0.74 EV.
        vignetting_strength=0.4,
        # lens MTF + demosaicing + stream compression softness, reduced to 160-200 px per lens.
        defocus_sigma_px=0.5,
        seed=0,
    ),
}


def preset(name: str, **overrides) -> SensorConfig:
    """The named preset of :data:`PRESETS`, with optional field overrides (e.g. ``seed=3``)."""
    if name not in PRESETS:
        raise ValueError(f"preset: expected one of {', '.join(PRESETS)}, got {name!r}")
    return dataclasses.replace(PRESETS[name], **overrides)


def vignetting_law(theta_rad, strength: float, theta_max_rad: float) -> np.ndarray:
    """Relative illumination V(theta) = max(0, 1 - s (theta / theta_max)^2)."""
    th = np.asarray(theta_rad, dtype=float)
    return np.maximum(0.0, 1.0 - strength * (th / theta_max_rad) ** 2)


def vignetting_map(camera: UnifiedCamera, strength: float) -> np.ndarray:
    """(H, W) float32 relative illumination of every pixel of ``camera`` (0 where the pixel's ray
    cannot be unprojected); theta is the angle of the pixel's ray from the optical axis."""
    u, v = camera.pixel_grid()
    Xs = camera.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
    theta = np.arccos(np.clip(Xs[:, 2], -1.0, 1.0))
    V = vignetting_law(theta, strength, math.radians(camera.fov_deg / 2.0))
    V[~np.isfinite(V)] = 0.0
    return V.reshape(u.shape).astype(np.float32)


def standard_normal_f32(rng: np.random.Generator, out: np.ndarray) -> np.ndarray:
    """Fill the float32 array ``out`` with independent N(0, 1) deviates from ``rng``.

    Box-Muller on ``out.size`` float32 uniforms u (one ``rng.random`` call, so the stream advances
    by the same amount for the same size): the first half gives the radii sqrt(-2 ln(1 - u)), the
    second the angles 2 pi u, and the deviates are r cos(theta) (first half of ``out``) and
    r sin(theta) (second half; an odd size drops the last sine). OpenCV's float32 log and
    polar-to-Cartesian are accurate to ~3e-7 relative; the deviates' tails stop at
    sqrt(48 ln 2) = 5.77 (float32 uniforms in steps of 2^-24).
    """
    flat = out.reshape(-1)
    n = flat.size
    h = (n + 1) // 2
    u = rng.random(2 * h, dtype=np.float32)
    r = np.subtract(np.float32(1.0), u[:h], out=u[:h])                 # (0, 1]
    cv2.log(r, dst=r)
    r *= np.float32(-2.0)
    cv2.sqrt(r, dst=r)
    theta = np.multiply(u[h:], np.float32(2.0 * math.pi), out=u[h:])
    if n % 2 == 0:
        cv2.polarToCart(r, theta, x=flat[:h], y=flat[h:])
    else:
        x, y = cv2.polarToCart(r, theta)
        flat[:h], flat[h:] = x.ravel(), y.ravel()[:n - h]
    return out


def defocus_kernel(sigma_px: float) -> np.ndarray:
    """1D float32 kernel of the Gaussian defocus PSF of standard deviation ``sigma_px`` (px).

    A Gaussian sampled at the pixel centres and normalised has a smaller variance than sigma^2
    when sigma < 1 px (0.46^2 instead of 0.5^2 at sigma = 0.5). The kernel here is the sampled,
    normalised Gaussian whose *discrete* variance is exactly sigma^2 (its own width found by
    bisection), radius ceil(4 sigma) + 1: its transfer function matches the continuous
    exp(-2 pi^2 sigma^2 f^2) within 0.6 % up to f = 0.15 cycles/px, for every sigma.
    """
    s = float(sigma_px)
    if not (math.isfinite(s) and s > 0):
        raise ValueError(f"sigma_px: expected a positive sigma (px), got {sigma_px!r}")
    R = int(math.ceil(4.0 * s)) + 1
    n = np.arange(-R, R + 1, dtype=float)

    def kern(width):
        k = np.exp(-0.5 * (n / width) ** 2)
        return k / k.sum()

    lo, hi = 1e-3, 2.0 * s + 1.0  # discrete variance rises monotonically with the width
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if float(kern(mid) @ (n * n)) < s * s:
            lo = mid
        else:
            hi = mid
    return kern(0.5 * (lo + hi)).astype(np.float32)


class SensorModel:
    """Turns ideal per-lens images into what the ONE X2 would deliver (module docstring).

    Args:
        config: the effects (:class:`SensorConfig`).
        cameras: the two lenses (c1, c2) at the working resolution; images must have their size.
        frame_period_s: time between frames when :meth:`apply` is given no time (s).

    Attributes:
        vignetting: per-lens (H, W) float32 relative-illumination maps, None when off.
        psf_kernel: the 1D defocus kernel (:func:`defocus_kernel`), None when off.
        frame: frames taken since the last :meth:`reset`.
    """

    def __init__(self, config: SensorConfig, cameras: Sequence[UnifiedCamera], frame_period_s: float = 1.0 / 30.0):
        if not isinstance(config, SensorConfig):
            raise ValueError(f"config: expected a SensorConfig, got {type(config).__name__}")
        cameras = tuple(cameras)
        if len(cameras) != len(config.lens_gain):
            raise ValueError(f"cameras: expected {len(config.lens_gain)} lenses (c1, c2), got {len(cameras)}")
        if not (_is_number(frame_period_s) and math.isfinite(frame_period_s) and frame_period_s > 0):
            raise ValueError(f"frame_period_s: expected a positive period (s), got {frame_period_s!r}")
        self.config = config
        self.cameras = cameras
        self.frame_period_s = float(frame_period_s)
        self.shapes = tuple((c.height, c.width) for c in cameras)
        self.vignetting = (tuple(vignetting_map(c, config.vignetting_strength) for c in cameras)
                           if config.vignetting_strength > 0 else None)
        self.psf_kernel = defocus_kernel(config.defocus_sigma_px) if config.defocus_sigma_px > 0 else None
        self._full_scale = FULL_SCALE_DN if config.quantize_8bit else np.inf  # where the output saturates
        # Metering weights over both image circles (border 0): m = sum_i <B_i, w_i>.
        circles = [c.mask(border=0) for c in cameras]
        n = sum(int(m.sum()) for m in circles)
        self._meter_w = tuple((m.astype(np.float32) / max(n, 1)).ravel() for m in circles)
        self._seeds = np.random.SeedSequence(config.seed).spawn(2)
        self._lens_seeds = tuple(np.random.SeedSequence(config.seed, spawn_key=(0, i)) for i in range(len(cameras)))
        self._buffers: dict = {}
        self.reset()

    # --- state ----------------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the start: run noise streams at their first draw, AE unsettled, frame count 0."""
        self._rngs = [np.random.Generator(np.random.PCG64(sq)) for sq in self._lens_seeds]
        self._gain = None  # AE gain of the last frame
        self._metered = None  # metered mean of the last frame (DN)
        self._t_last = None
        self.frame = 0

    @property
    def ae_gain(self) -> float:
        """The AE gain of the last frame (1.0 before the first frame or with AE off)."""
        return 1.0 if self._gain is None else self._gain

    def state(self) -> dict:
        """JSON-able state for step records: frame count, AE gain and metered mean (DN)."""
        return {"frame": self.frame, "ae_gain": self.ae_gain,
                "ae_metered_dn": None if self._metered is None else float(self._metered)}

    def describe(self) -> dict:
        """JSON-able description for run summaries."""
        return {"config": self.config.to_dict(), "frame_period_s": self.frame_period_s,
                "pipeline": "exposure > vignetting > defocus > shot+read noise > 8-bit"}

    # --- pipeline -------------------------------------------------------------------------------

    def _inputs(self, images) -> tuple[list, list]:
        if len(images) != len(self.cameras):
            raise ValueError(f"images: expected {len(self.cameras)} lens images, got {len(images)}")
        return list(images), [self._input_one(i, im) for i, im in enumerate(images)]

    def _input_one(self, i: int, image) -> np.ndarray:
        """Lens i's image (a LensImage or an array) as float32, checked against its shape."""
        a = np.asarray(getattr(image, "image", image), dtype=np.float32)
        if a.shape != self.shapes[i]:
            raise ValueError(f"images[{i}]: expected shape {self.shapes[i]}, got {a.shape}")
        return a

    def _outputs(self, originals, outs):
        """The output images in the inputs' form; a LensImage's robot mask grown by :meth:`spread_mask`."""
        return [dataclasses.replace(o, image=y, **({"robot_mask": self.spread_mask(o.robot_mask)}
                                                   if hasattr(o, "robot_mask") else {}))
                if dataclasses.is_dataclass(o) and hasattr(o, "image") else y
                for o, y in zip(originals, outs)]

    def spread_mask(self, mask):
        """The pixels that a marked region of the ideal image ((H, W) bool, e.g. the robot's own
        links) reaches in the sensor's image: ``mask`` grown by the defocus kernel's radius (the
        separable PSF reaches a square); ``mask`` itself without defocus, None for None."""
        if mask is None or self.psf_kernel is None:
            return mask
        r = len(self.psf_kernel) // 2
        return cv2.dilate(np.asarray(mask, np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool)

    def _scratch(self, name: str, i: int) -> np.ndarray:
        """A float32 work buffer of lens i's image shape (made once, reused by every frame)."""
        key = (name, i)
        buf = self._buffers.get(key)
        if buf is None:
            buf = self._buffers[key] = np.empty(self.shapes[i], np.float32)
        return buf

    def _linear(self, arrays) -> list[np.ndarray]:
        """B_i = G * (V_i * e_i * R_i): the linear optics at AE gain 1 (work buffers, valid until
        the next call)."""
        return [self._linear_one(i, a) for i, a in enumerate(arrays)]

    def _linear_one(self, i: int, a) -> np.ndarray:
        cfg = self.config
        f = np.float32(cfg.lens_factor(i))
        b = self._scratch("lin", i)
        if self.vignetting is not None:
            np.multiply(a, self.vignetting[i], out=b)
        else:
            np.copyto(b, a)
        if f != 1.0:
            b *= f
        if self.psf_kernel is not None:
            k = self.psf_kernel
            b = cv2.sepFilter2D(b, cv2.CV_32F, k, k, dst=self._scratch("psf", i), borderType=cv2.BORDER_REFLECT)
        return b

    def _meter_one(self, y, i) -> float:
        """Lens i's share of the AE metering: <clip(y, 0, 255), w_i> for its exposed image y (no
        upper clip without 8 bits); the two shares sum to the mean over both image circles (DN)."""
        c = self._scratch("clip", i).reshape(-1)
        np.clip(y.reshape(-1), 0.0, self._full_scale, out=c)
        return float(np.dot(c, self._meter_w[i]))

    def _settle(self, B) -> float:
        """Steady-state AE gain for the linear images B: the g with m(g) = ae_target_dn, clamped
        to [ae_min_gain, ae_max_gain].

        Newton's method from the unclipped solution: m(g) is increasing and concave (clipping at
        255), so the iterates rise monotonically to the root; dm/dg = the metered mean of B over
        the pixels not clipped at g."""
        cfg = self.config
        lo, hi, target = cfg.ae_min_gain, cfg.ae_max_gain, cfg.ae_target_dn
        flat = [(b.ravel(), w) for b, w in zip(B, self._meter_w)]
        m1 = sum(float(np.dot(np.maximum(b, 0.0), w)) for b, w in flat)  # unclipped mean at g = 1
        if m1 <= 0:
            return hi
        g = target / m1
        for _ in range(30):
            if g >= hi:
                return hi
            m = dm = 0.0
            for b, w in flat:
                y = b * np.float32(g)
                live = (y > 0.0) & (y < self._full_scale)
                m += float(np.dot(np.clip(y, 0.0, self._full_scale), w))
                dm += float(np.dot(np.where(live, b, 0.0), w))
            if dm <= 0 or abs(m - target) <= 1e-6 * target:
                break
            g += (target - m) / dm
        return min(max(g, lo), hi)

    def steady_state_gain(self, images) -> float:
        """The AE gain the camera settles to when it looks at ``images`` (1.0 with AE off)."""
        if not self.config.auto_exposure:
            return 1.0
        _, arrays = self._inputs(images)
        return self._settle(self._linear(arrays))

    def _finish(self, B, g: float, rngs) -> list[np.ndarray]:
        """Exposure g, noise and 8 bits on the linear images B (lens i drawing from ``rngs[i]``):
        new float32 arrays."""
        return [self._finish_one(i, b, g, rngs[i], meter=False)[0] for i, b in enumerate(B)]

    def _finish_one(self, i: int, b, g: float, rng, meter: bool) -> tuple[np.ndarray, float]:
        cfg = self.config
        y = np.multiply(b, np.float32(g)) if g != 1.0 else b.copy()
        share = self._meter_one(y, i) if meter else 0.0
        if cfg.has_noise:
            var = cv2.max(y, 0.0, dst=self._scratch("var", i))     # np.maximum(y, 0), exactly
            var *= np.float32(cfg.shot_noise_dn_per_e)
            var += np.float32(cfg.read_noise_dn ** 2)
            cv2.sqrt(var, dst=var)                                   # IEEE sqrt, as np.sqrt
            var *= standard_normal_f32(rng, self._scratch("noise", i))
            y += var
        if cfg.quantize_8bit:
            np.rint(y, out=y)
            np.clip(y, 0.0, FULL_SCALE_DN, out=y)
        return y, share

    def apply(self, images, time_s: float | None = None) -> list:
        """One acquisition of both lenses.

        Args:
            images: the ideal images (c1, c2): (H, W) arrays of grey levels 0-255, or objects with
                an ``image`` field (twin LensImage), which come back as copies with the new image.
            time_s: acquisition time (s), for the AE lag; None = one ``frame_period_s`` after the
                previous frame. Must not decrease.

        Returns:
            The sensor's images, float32 (integers 0..255 when ``quantize_8bit``). With every
            effect off (``ideal``), a bit-exact float32 copy of the input.
        """
        originals, arrays = self._inputs(images)
        t = self.frame_time(time_s)
        if self.config.is_ideal:
            self.end_frame(t)
            return self._outputs(originals, [a.copy() for a in arrays])
        B = self._linear(arrays)
        g = self.frame_gain(t, B)
        outs, m = [], 0.0
        for i, b in enumerate(B):
            y, share = self.lens_finish(i, b, g)
            outs.append(y)
            m += share
        self.end_frame(t, m)
        return self._outputs(originals, outs)

    # --- one lens of a frame (what a render worker runs for its lens) ---------------------------

    def frame_time(self, time_s: float | None = None) -> float:
        """The next frame's time (s): ``time_s``, or one frame period after the last frame.

        Raises:
            ValueError: ``time_s`` earlier than the previous frame's.
        """
        if time_s is None:
            return 0.0 if self._t_last is None else self._t_last + self.frame_period_s
        t = float(time_s)
        if self._t_last is not None and not (t >= self._t_last):
            raise ValueError(f"time_s: expected >= the previous frame's time {self._t_last}, got {time_s!r}")
        return t

    def needs_linear_for_gain(self) -> bool:
        """True when the next frame's gain depends on its own images (the AE settles on the first
        frame): :meth:`frame_gain` then needs both lenses' :meth:`lens_linear` images."""
        return self.config.auto_exposure and self._gain is None and not self.config.is_ideal

    def frame_gain(self, t: float, B=None) -> float:
        """The exposure gain g_k of the frame at time ``t`` (1.0 without AE): the AE lag from the
        last frame's metered mean, or, on the first frame, the gain that settles on ``B`` (both
        lenses' :meth:`lens_linear` images). Records it as the current AE gain."""
        cfg = self.config
        if not cfg.auto_exposure or cfg.is_ideal:
            return 1.0
        if self._gain is None:
            if B is None:
                raise ValueError("the first frame's AE gain settles on its images: pass both lenses' linear images")
            g = self._settle(B)
        else:
            dt = t - self._t_last
            tau = cfg.ae_time_constant_s
            a = 1.0 if tau == 0 else -math.expm1(-dt / tau)
            m = max(self._metered, 1e-6)
            g = self._gain * math.exp(a * math.log(cfg.ae_target_dn / m))
            g = min(max(g, cfg.ae_min_gain), cfg.ae_max_gain)
        self._gain = g
        return g

    def lens_linear(self, i: int, image) -> np.ndarray:
        """B_i of lens i's ideal image (a work buffer, valid until the lens's next call)."""
        a = self._input_one(i, image)
        if self.config.is_ideal:
            return a
        return self._linear_one(i, a)

    def lens_finish(self, i: int, B_i, g: float) -> tuple[np.ndarray, float]:
        """Lens i's image at gain g from its linear image (noise from lens i's stream): a new
        float32 array and its share of the AE metering (0 without AE; the frame's metered mean is
        the sum of the lenses' shares, c1 first)."""
        if self.config.is_ideal:
            return np.array(B_i, dtype=np.float32, copy=True), 0.0
        return self._finish_one(i, B_i, g, self._rngs[i], self.config.auto_exposure)

    def end_frame(self, t: float, metered: float = 0.0) -> None:
        """Close the frame at time ``t``: its metered mean (the sum of the lenses' shares) feeds
        the next frame's AE gain."""
        if self.config.auto_exposure and not self.config.is_ideal:
            self._metered = metered
        self._t_last, self.frame = t, self.frame + 1

    def desired(self, images) -> list:
        """The desired acquisition, as the real system took it: once, with the camera settled on
        that view (AE at its steady state for ``images``), with its own noise realisation.

        Deterministic from the seed (every call draws the same noise from the ``desired`` stream)
        and without touching the run's state (noise stream, AE, frame count).
        """
        originals, arrays = self._inputs(images)
        cfg = self.config
        if cfg.is_ideal:
            return self._outputs(originals, [a.copy() for a in arrays])
        B = self._linear(arrays)
        g = self._settle(B) if cfg.auto_exposure else 1.0
        rng = np.random.Generator(np.random.PCG64(self._seeds[1]))
        return self._outputs(originals, self._finish(B, g, [rng] * len(B)))
