"""``dhpvs-authors``: DHPVS as the paper's public code computes it, beside the paper's equations.

What differs from ``dhpvs`` (which follows the paper, eqs. 7-19):

* pixels: the whole image rectangle minus a ``border_px`` border (10 px), with no circular
  fisheye mask: the black area outside the image circle and the circle's edge are part of s;
  pixels where the inverse UCM (eq. 4) is undefined keep their intensity in s and get a zero row
  of L. The real lens delivers black beyond its 191 deg circle, so the image is zeroed there (the
  twin renders content out to ``render.render_fov_deg``);
* depth: a constant depth Z along each lens's optical axis (1 m), turned into the range of each
  pixel's ray, rho = Z / Z_s (Z_s the ray's z on the unit sphere, eq. 3): 1/rho = Z_s / Z, which is
  negative for rays more than 90 deg off axis (their translation columns change sign);
* gradients: ViSP's 7-tap derivative filter on the raw pixel grid, no pre-blur
  (``blur_sigma_px`` 0; the run's ``feature.blur_sigma_px`` is not used by this method).

Two defects of that code are options, off by default (each a separate choice, so that which code
ran the real experiments can be an unknown):

* ``y_gradient_scale: au``: the v gradient scaled by alpha_u instead of alpha_v (eq. 14);
* ``lever_arm: false``: the lens-to-rig twist transform keeps only the rotation, [R 0; 0 R],
  instead of eq. 17's full [R [t]x R; 0 R].

The control law is eq. 10 through :func:`twin.methods.base.solve_step` (ControlConfig: GN or LM,
L at the current, desired or mean image).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from twin.camera import point_interaction_rows
from twin.control import ControlConfig, normal_equations
from twin.geometry import invert, twist_transform
from twin.methods.base import Linearization, make_options, solve_step
from twin.photometric import BLUR_MAX_PX, BORDER_MAX_PX, FeatureConfig, image_gradients, keep_images, preprocess
from twin.validate import boolean, choice, number

Y_SCALES = ("av", "au")


@dataclass(frozen=True)
class AuthorsOptions:
    """Options of ``dhpvs-authors``.

    Attributes:
        border_px: image border left out (px; the authors' 10).
        depth_z_m: constant depth along the optical axis (m; the authors' 1.0).
        blur_sigma_px: Gaussian pre-blur (px; the authors' code has none).
        y_gradient_scale: 'av' (eq. 14) or 'au' (the code's defect).
        lever_arm: eq. 17's full twist transform (True) or rotation only (the code's defect).
    """

    border_px: int = 10
    depth_z_m: float = 1.0
    blur_sigma_px: float = 0.0
    y_gradient_scale: str = "av"
    lever_arm: bool = True

    def __post_init__(self):
        object.__setattr__(self, "border_px", number(self.border_px, "border_px", lo=0, hi=BORDER_MAX_PX,
                                                     integer=True, unit="px"))
        object.__setattr__(self, "depth_z_m", number(self.depth_z_m, "depth_z_m", lo=1e-3, hi=100.0, unit="m"))
        object.__setattr__(self, "blur_sigma_px", number(self.blur_sigma_px, "blur_sigma_px", lo=0.0, hi=BLUR_MAX_PX,
                                                         unit="px"))
        choice(self.y_gradient_scale, "y_gradient_scale", Y_SCALES)
        object.__setattr__(self, "lever_arm", boolean(self.lever_arm, "lever_arm"))


def rig_twist_transform(T_rig_lens, lever_arm: bool = True) -> np.ndarray:
    """^{ci}V_Theta (eq. 17), the rig twist -> lens twist; with ``lever_arm=False`` the code's
    rotation-only [R 0; 0 R]."""
    V = twist_transform(invert(T_rig_lens))
    if not lever_arm:
        V = V.copy()
        V[:3, 3:] = 0.0
    return V


class AuthorsLens:
    """One lens of ``dhpvs-authors``: its pixels (rectangle minus border), their normalised
    coordinates, inverse ranges 1/rho = Z_s / Z, and the rows -alpha L_x moved into the rig frame.

    Args:
        camera: the lens (twin.camera.UnifiedCamera).
        T_rig_lens: the lens pose in the rig frame.
        options: :class:`AuthorsOptions`.
    """

    def __init__(self, camera, T_rig_lens, options: AuthorsOptions):
        self.camera = camera
        b = options.border_px
        m = np.zeros((camera.height, camera.width), bool)
        m[b:camera.height - b, b:camera.width - b] = True
        self.mask = m
        self.flat_index = np.flatnonzero(m.ravel())
        self.circle = camera.mask(border=0)
        u, v = camera.pixel_grid()
        uv = np.stack([u.ravel()[self.flat_index], v.ravel()[self.flat_index]], axis=1)
        xn = camera.pixel_to_normalized(uv)
        Xs = camera.normalized_to_sphere(xn)
        self.valid = np.isfinite(Xs[:, 2])           # the inverse UCM is defined: a row of L
        x = np.where(self.valid, xn[:, 0], 0.0)
        y = np.where(self.valid, xn[:, 1], 0.0)
        self.inv_rho = np.where(self.valid, Xs[:, 2], 0.0) / options.depth_z_m
        self.V_lens_rig = rig_twist_transform(T_rig_lens, options.lever_arm)
        ay = camera.au if options.y_gradient_scale == "au" else camera.av
        self.alpha = (camera.au, ay)
        Lx1, Ly1 = point_interaction_rows(x, y, camera.xi, 1.0)     # rho = 1: translation part scaled below
        self._lens_rows = tuple(np.where(self.valid[:, None], L, 0.0) for L in (Lx1, Ly1))
        self._A = self.rows(self.inv_rho)

    @property
    def n_pixels(self) -> int:
        return int(self.flat_index.size)

    def rows(self, inv_rho) -> tuple[np.ndarray, np.ndarray]:
        """(A_u, A_v), each (6, N) float32: -alpha L_x in the rig frame at inverse ranges ``inv_rho``
        (N,), so that L = gu * A_u + gv * A_v (eqs. 12-18, the minus sign of eq. 12 folded in)."""
        inv = np.asarray(inv_rho, float)[:, None]
        out = []
        for a, L in zip(self.alpha, self._lens_rows):
            L = np.concatenate([L[:, :3] * inv, L[:, 3:]], axis=1)
            out.append(np.ascontiguousarray(-(a * L @ self.V_lens_rig).T, dtype=np.float32))
        return tuple(out)

    def black_outside(self, image) -> np.ndarray:
        """The image as the real lens delivers it: black beyond its image circle."""
        return np.where(self.circle, np.asarray(image, np.float32), np.float32(0.0))

    def intensities(self, pre) -> np.ndarray:
        return pre.reshape(-1)[self.flat_index]

    def interaction_T(self, pre, rows=None) -> np.ndarray:
        """(6, N) rows of L in the rig frame at a preprocessed image (``rows``: other (A_u, A_v))."""
        gu, gv = image_gradients(pre)
        Au, Av = self._A if rows is None else rows
        return Au * gu.reshape(-1)[self.flat_index] + Av * gv.reshape(-1)[self.flat_index]


class AuthorsServo:
    """The authors' DHPVS: both lenses, c1 first (eq. 7 over their pixels), eq. 10's law."""

    lenses_used = (0, 1)

    def __init__(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
                 options: AuthorsOptions):
        self.options, self.control = options, control
        self.lenses = [AuthorsLens(cameras[i], T_rig_lenses[i], options) for i in self.lenses_used]
        # the self-mask's reach: this method's own pre-blur and the 7-tap filter
        self._keep_config = replace(feature, blur_sigma_px=options.blur_sigma_px)
        self._pre_star = self.preprocess(desired_images)
        self.s_star = np.concatenate([lf.intensities(p) for lf, p in zip(self.lenses, self._pre_star)])
        self._LT_star = None
        if control.L_at == "desired":
            self._LT_star = np.concatenate([lf.interaction_T(p) for lf, p in zip(self.lenses, self._pre_star)], axis=1)

    @property
    def n_pixels(self) -> int:
        return sum(lf.n_pixels for lf in self.lenses)

    def preprocess(self, images) -> list:
        return [preprocess(lf.black_outside(images[i]), self.options.blur_sigma_px)
                for lf, i in zip(self.lenses, self.lenses_used)]

    def _LT(self, pre) -> np.ndarray:
        if self.control.L_at == "desired":
            return self._LT_star
        at = pre if self.control.L_at == "current" else [0.5 * (a + b) for a, b in zip(pre, self._pre_star)]
        return np.concatenate([lf.interaction_T(p) for lf, p in zip(self.lenses, at)], axis=1)

    def _keep(self, exclude):
        keeps = keep_images(exclude, self.lenses_used, self._keep_config)
        if keeps is None:
            return None
        return np.concatenate([np.ones(lf.n_pixels, np.float32) if k is None else k.reshape(-1)[lf.flat_index]
                               for lf, k in zip(self.lenses, keeps)])

    def linearize(self, images, ranges=None) -> Linearization:
        pre = self.preprocess(images)
        return Linearization(s=np.concatenate([lf.intensities(p) for lf, p in zip(self.lenses, pre)]),
                             LT=self._LT(pre).copy())

    def step(self, images, ranges=None, exclude=None):
        """One iteration of eq. 10 on the authors' feature and L; ``exclude`` as
        :meth:`twin.control.PhotometricServo.step`.

        Raises:
            twin.control.DegenerateInteraction: see twin.control.solve_twist.
        """
        t0 = time.perf_counter()
        pre = self.preprocess(images)
        e = np.concatenate([lf.intensities(p) for lf, p in zip(self.lenses, pre)]) - self.s_star
        LT = self._LT(pre)
        t1 = time.perf_counter()
        keep = self._keep(exclude)
        H, g = normal_equations(LT, e, keep)
        if keep is None:
            return solve_step(H, g, e, self.control, e.size, t0, t1)
        cost = float(np.dot(keep.astype(np.float64), e.astype(np.float64) ** 2))
        return solve_step(H, g, e, self.control, float(keep.sum()), t0, t1,
                          {"excluded_fraction": 1.0 - float(keep.sum()) / max(e.size, 1)}, cost=cost)


@dataclass(frozen=True)
class AuthorsMethod:
    name: str = "dhpvs-authors"
    lenses: tuple = (0, 1)
    needs_ranges: bool = False
    Options: type = AuthorsOptions
    summary: str = ("DHPVS as the paper's public code computes it: rectangle minus 10 px, no fisheye mask, "
                    "rho = Z/Z_s with Z = 1 m, no pre-blur; its two defects as options")

    def build(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
              options=None, desired_ranges=None) -> AuthorsServo:
        return AuthorsServo(cameras, T_rig_lenses, desired_images, feature, control, make_options(self, options))


BUILTINS = (AuthorsMethod(),)
