"""Dual-hemispherical photometric Gaussian mixtures (``dhpgm``).

Feature (Crombez, Mouaddib, Caron, Chaumette, "Visual Servoing with Photometric Gaussian Mixtures
as Dense Feature", IEEE T-RO 35(1), 2019), per lens and at every pixel u_g of the lens image:

    G(u_g) = sum_{u in M} I(u) k(u_g - u),      k(d) = exp(-|d|^2 / (2 lambda_g^2))

over the lens's validity mask M (camera.mask), unnormalised and cut to the square |d_u|, |d_v| <=
round(kernel_cut * lambda_g) (libPeR cuts at round(3 lambda_g)); s stacks G of c1 then c2.

Interaction matrix. M and the grid u_g are fixed in the image, so G changes only through I:

    dG(u_g)/dt = sum_{u in M} dI(u)/dt k(u_g - u),   dI(u)/dt = L_I(u) v_lens  (brightness constancy, eq. 12)
    =>  L_G(u_g) = sum_{u in M} k(u_g - u) L_I(u)                 (the same filter on each column)

and in the rig frame L_G V (eq. 17; V is constant, so it commutes with the filter). Nothing is
added at the mask border: the sum runs over a fixed set, and L_I(u) at a border pixel already
holds the flux of intensity across it (its gradient sees the pixels just outside, which lie in the
image circle, camera.mask's 3 px border). A derivation that moves each Gaussian with its pixel at
constant weight, dG/dt = sum_u I(u) k(u_g - u) (u_g - u) / lambda_g^2 . du/dt, differs from this
by sum_u I(u) div(du/dt) k (the flow's area change, large since I has a mean of ~128 DN) and by
the flux across the mask border: it is not the derivative of the G computed here (the tests
measure both against finite differences of G).

Cost. Per lens: the masked image and six columns of L_I (lens frame) in image layout, filtered
by one separable kernel (cv2.sepFilter2D, zero outside the image), then H_i = L_G^T L_G and
g_i = L_G^T e_i over all pixels (6x6) and H = sum V_i^T H_i V_i, g = sum V_i^T g_i: the rig
frame costs a 6x6 product, not a (N, 6) one.

Schedule (PerceptionRobotique/VisualServoing's PGM levels): lambda_g starts at lambda_start_px and
is multiplied by ``shrink`` (floored at lambda_min_px) when the cost stalls,
|cost_prev - cost| <= switch_rel * gain * cost_prev, or (an addition: with ideal images the cost
falls geometrically and never stalls) when it fell below switch_drop times the level's first
cost. The desired mixture is recomputed per level; the level is the servo's state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from twin.camera import UnifiedCamera, point_interaction_rows
from twin.control import ControlConfig
from twin.geometry import invert, twist_transform
from twin.methods.base import Linearization, make_options, solve_step
from twin.validate import FieldError, number
from twin.photometric import FeatureConfig, image_gradients, keep_images, preprocess


def gaussian_kernel(lambda_px: float, cut: float = 3.0) -> np.ndarray:
    """1D unnormalised kernel exp(-t^2 / (2 lambda^2)), t = -r..r, r = max(1, round(cut * lambda))."""
    r = max(1, int(round(cut * lambda_px)))
    t = np.arange(-r, r + 1, dtype=np.float64)
    return np.exp(-0.5 * (t / lambda_px) ** 2).astype(np.float32)


def mixture_filter(img: np.ndarray, k: np.ndarray) -> np.ndarray:
    """sum_u img(u) k(u_g - u) at every pixel (separable, zero beyond the image); any channels."""
    return cv2.sepFilter2D(img, cv2.CV_32F, k, k, borderType=cv2.BORDER_CONSTANT)


@dataclass(frozen=True)
class PGMOptions:
    """Options of ``dhpgm`` (lengths in px at the working resolution).

    Attributes:
        lambda_start_px: lambda_g of the first level (wide: a larger convergence domain).
        lambda_min_px: the last level's lambda_g (~1 px: the accuracy of the photometric feature).
        shrink: lambda_g factor from one level to the next (the published code halves).
        switch_rel: next level when |cost_prev - cost| <= switch_rel * gain * cost_prev (stalled).
        switch_drop: ... or when cost <= switch_drop * the level's first cost (0 = off).
        kernel_cut: kernel half-width round(kernel_cut * lambda_g) px (libPeR: 3).
    """

    lambda_start_px: float = 3.0
    lambda_min_px: float = 1.0
    shrink: float = 0.5
    switch_rel: float = 5e-4
    switch_drop: float = 1e-3
    kernel_cut: float = 3.0

    def __post_init__(self):
        number(self.lambda_min_px, "lambda_min_px", lo=0.25, hi=50.0)
        number(self.lambda_start_px, "lambda_start_px", lo=0.25, hi=50.0)
        if self.lambda_start_px < self.lambda_min_px:
            raise FieldError("lambda_start_px", f"a number >= lambda_min_px ({self.lambda_min_px:g})",
                             self.lambda_start_px)
        number(self.shrink, "shrink", lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        number(self.switch_rel, "switch_rel", lo=0.0, hi=1.0)
        number(self.switch_drop, "switch_drop", lo=0.0, hi=1.0, hi_open=True)
        number(self.kernel_cut, "kernel_cut", lo=1.0, hi=6.0)

    def levels(self) -> tuple[float, ...]:
        """lambda_g of every level, widest first."""
        lam, out = float(self.lambda_start_px), []
        while lam > self.lambda_min_px * (1 + 1e-9):
            out.append(lam)
            lam *= self.shrink
        out.append(float(self.lambda_min_px))
        return tuple(out)


class PGMLens:
    """One lens's mixture: the mask, the lens-frame rows -alpha L_x as six (H, W) planes, ^{ci}V_Theta."""

    def __init__(self, camera: UnifiedCamera, T_rig_lens: np.ndarray, config: FeatureConfig):
        self.camera = camera
        self.config = config
        m = camera.mask(config.border_px)
        self.mask = m.astype(np.float32)
        self.mask_index = np.flatnonzero(m.ravel())
        u, v = camera.pixel_grid()
        x = (u - camera.u0) / camera.au
        y = (v - camera.v0) / camera.av
        with np.errstate(invalid="ignore"):  # off the UCM's domain: NaN rows, masked out below
            Lx, Ly = point_interaction_rows(x.ravel(), y.ravel(), camera.xi, config.rho_m)
        shape = (6, camera.height, camera.width)
        mk = m.reshape(-1, 1)
        # (6, H, W) lens-frame rows with eq. 12's minus sign and eq. 14's alpha, zero off the mask.
        self.A_u = np.ascontiguousarray(np.where(mk, -camera.au * Lx, 0.0).T.reshape(shape), dtype=np.float32)
        self.A_v = np.ascontiguousarray(np.where(mk, -camera.av * Ly, 0.0).T.reshape(shape), dtype=np.float32)
        #: ^{ci}V_Theta: rig twist -> lens twist (eq. 17).
        self.V_lens_rig = twist_transform(invert(T_rig_lens))
        self._LI = np.empty(shape, np.float32)
        self._tmp = np.empty(shape, np.float32)

    @property
    def n_rows(self) -> int:
        return self.camera.width * self.camera.height

    def mixture(self, pre: np.ndarray, k: np.ndarray, keep=None) -> np.ndarray:
        """G (H, W) float32 of a preprocessed image, over the mask (times ``keep``, an (H, W) 0/1
        image of the pixels left in, when some are excluded)."""
        return mixture_filter(pre * (self.mask if keep is None else self.mask * keep), k)

    def interaction_lens(self, pre: np.ndarray, k: np.ndarray, range_m=None, keep=None) -> np.ndarray:
        """L_G in the lens frame, (6, H, W) float32: the mixture filter on each column of L_I.

        Args:
            range_m: optional (H, W) range map (m) for L_I's translation columns instead of
                rho_m (non-finite or non-positive ranges keep rho_m).
            keep: optional (H, W) 0/1 image of the pixels in the mixture (see :meth:`mixture`).
        """
        gu, gv = image_gradients(pre)
        LI = np.multiply(self.A_u, gu, out=self._LI)
        LI += np.multiply(self.A_v, gv, out=self._tmp)
        if keep is not None:
            LI *= keep
        if range_m is not None:
            r = np.asarray(range_m, dtype=np.float32)
            ok = np.isfinite(r) & (r > 0)
            LI[:3] *= np.where(ok, np.float32(self.config.rho_m) / np.where(ok, r, 1), 1).astype(np.float32)
        out = np.empty_like(LI)
        for c in range(6):
            cv2.sepFilter2D(LI[c], cv2.CV_32F, k, k, dst=out[c], borderType=cv2.BORDER_CONSTANT)
        return out

    def normal_lens(self, LG: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """H_i = L_G^T L_G and g_i = L_G^T e in the rig frame (V^T H V, V^T g), float64."""
        LT = LG.reshape(6, -1)
        H = (LT @ LT.T).astype(np.float64)
        g = (LT @ e).astype(np.float64)
        V = self.V_lens_rig
        return V.T @ H @ V, V.T @ g

    def rig_rows(self, LG: np.ndarray) -> np.ndarray:
        """(6, H*W) float32 rows of L_G in the rig frame."""
        return np.ascontiguousarray(self.V_lens_rig.T @ LG.reshape(6, -1).astype(np.float64), dtype=np.float32)


class PGMServo:
    """DH-PGM control law with its lambda_g schedule (state: ``level``; reported in step.extra)."""

    def __init__(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
                 options: PGMOptions, lenses=(0, 1)):
        self.config = feature
        self.control = control
        self.options = options
        self.used = tuple(lenses)
        self.lenses = [PGMLens(cameras[i], T_rig_lenses[i], feature) for i in self.used]
        self.levels = options.levels()
        self.level = 0
        self._prev_cost = None
        self._level_cost = None
        self._pre_star = self._preprocess(desired_images)
        self._star = {}  # lambda -> (G* per lens, L_G* per lens or None)
        self._s_star_I = np.concatenate([p.reshape(-1)[lf.mask_index] for p, lf in zip(self._pre_star, self.lenses)])

    @property
    def lambda_g_px(self) -> float:
        """lambda_g (px) of the current level."""
        return self.levels[self.level]

    def reset(self, level: int = 0) -> None:
        """Restart the schedule at ``level`` (0 = the widest)."""
        if not (isinstance(level, int) and 0 <= level < len(self.levels)):
            raise ValueError(f"level: expected an integer in [0, {len(self.levels) - 1}], got {level!r}")
        self.level = level
        self._prev_cost = self._level_cost = None

    def _preprocess(self, images):
        return [preprocess(images[i], self.config.blur_sigma_px) for i in self.used]

    def _kernel(self, lam):
        return gaussian_kernel(lam, self.options.kernel_cut)

    def _desired(self, lam):
        if lam not in self._star:
            k = self._kernel(lam)
            G = [lf.mixture(p, k) for lf, p in zip(self.lenses, self._pre_star)]
            LG = None
            if self.control.L_at == "desired":
                LG = [lf.interaction_lens(p, k) for lf, p in zip(self.lenses, self._pre_star)]
            self._star[lam] = (G, LG)
        return self._star[lam]

    def _photometric_cost(self, pre, keeps=None) -> float:
        s = np.concatenate([p.reshape(-1)[lf.mask_index] for p, lf in zip(pre, self.lenses)])
        d = (s - self._s_star_I).astype(np.float64)
        if keeps is not None:
            d *= np.concatenate([kp.reshape(-1)[lf.mask_index] for kp, lf in zip(keeps, self.lenses)])
        return float(np.dot(d, d))

    def _keeps(self, exclude):
        """Per used lens, the (H, W) float32 0/1 image of the pixels left in, or None."""
        keeps = keep_images(exclude, self.used, self.config)
        if keeps is None:
            return None
        return [np.ones(lf.mask.shape, np.float32) if kp is None else kp for lf, kp in zip(self.lenses, keeps)]

    def linearize(self, images, ranges=None) -> Linearization:
        """s = G and L_G (rig frame) at the current lambda_g, at these images."""
        k = self._kernel(self.lambda_g_px)
        pre = self._preprocess(images)
        s = np.concatenate([lf.mixture(p, k).reshape(-1) for lf, p in zip(self.lenses, pre)])
        LT = np.concatenate([lf.rig_rows(lf.interaction_lens(p, k)) for lf, p in zip(self.lenses, pre)], axis=1)
        return Linearization(s=s, LT=LT)

    def step(self, images, ranges=None, exclude=None):
        """One iteration of eq. 10 on (G, L_G) at the current level, then the schedule update.
        ``exclude`` (per lens (H, W) bool, or None): pixels left out of both mixtures, G and G*, and
        of L_G.

        Raises:
            DegenerateInteraction: see twin.control.solve_twist.
        """
        t0 = time.perf_counter()
        lam = self.lambda_g_px
        k = self._kernel(lam)
        keeps = self._keeps(exclude)
        if keeps is None:
            G_star, LG_star = self._desired(lam)
        else:  # the mixtures over the pixels left in, both of them
            G_star = [lf.mixture(p, k, kp) for lf, p, kp in zip(self.lenses, self._pre_star, keeps)]
            LG_star = None if self.control.L_at != "desired" else [
                lf.interaction_lens(p, k, keep=kp) for lf, p, kp in zip(self.lenses, self._pre_star, keeps)]
        pre = self._preprocess(images)
        at = pre
        if self.control.L_at == "mean":
            at = [0.5 * (a + b) for a, b in zip(pre, self._pre_star)]
        es, LGs = [], []
        for i, (lf, p) in enumerate(zip(self.lenses, pre)):
            kp = None if keeps is None else keeps[i]
            es.append((lf.mixture(p, k, kp) - G_star[i]).reshape(-1))
            LGs.append(LG_star[i] if LG_star is not None else lf.interaction_lens(at[i], k, keep=kp))
        t1 = time.perf_counter()
        H = np.zeros((6, 6))
        g = np.zeros(6)
        for lf, LG, e_i in zip(self.lenses, LGs, es):
            Hi, gi = lf.normal_lens(LG, e_i)
            H += Hi
            g += gi
        e = np.concatenate(es) if len(es) > 1 else es[0]
        cost = float(np.dot(e.astype(np.float64), e))
        extra = {"lambda_g_px": lam, "pgm_level": self.level, "pgm_levels": len(self.levels),
                 "photometric_cost": self._photometric_cost(pre, keeps)}
        # texture-less test of solve_twist on the normalised mixture (L_G / kernel mass, in DN per m or rad)
        mass = float(np.sum(k, dtype=np.float64)) ** 2
        st = solve_step(H, g, e, self.control, e.size * mass * mass, t0, t1, extra, cost=cost)
        self._update_schedule(cost)
        return st

    def _update_schedule(self, cost: float) -> bool:
        """Record this step's cost at the current level; move to the next level when it stalled
        or dropped enough (see the module docstring). Returns True on a switch."""
        prev, self._prev_cost = self._prev_cost, cost
        if prev is None:
            self._level_cost = cost
        if self.level == len(self.levels) - 1:
            return False
        stalled = prev is not None and abs(prev - cost) <= self.options.switch_rel * self.control.gain * prev
        dropped = cost <= self.options.switch_drop * self._level_cost
        if stalled or dropped:
            self.level += 1
            self._prev_cost = self._level_cost = None
            return True
        return False


@dataclass(frozen=True)
class PGMMethod:
    name: str = "dhpgm"
    lenses: tuple = (0, 1)
    needs_ranges: bool = False
    Options: type = PGMOptions
    summary: str = "DH photometric Gaussian mixtures (Crombez et al. T-RO 2019) with a shrinking lambda_g schedule"

    def build(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
              options=None, desired_ranges=None) -> PGMServo:
        return PGMServo(cameras, T_rig_lenses, desired_images, feature, control, make_options(self, options),
                        self.lenses)


BUILTINS = (PGMMethod(),)
