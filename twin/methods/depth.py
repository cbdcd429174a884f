"""True-range DHPVS (``dhpvs-depth``): L_Theta of eq. 19 with each pixel's range instead of rho.

Eq. 15 splits into a translation part that scales with 1/rho and a rotation part that does not,
L_x = [T(x) / rho, W(x)]. In the lens frame, per pixel,

    L_I = [-(au dI/du T_x + av dI/dv T_y) / rho,  -(au dI/du W_x + av dI/dv W_y)]   (eqs. 12-15)

(3 + 3 columns, so a range map costs a few (3, N) multiply-adds), and the rig frame enters
through the normal equations, H = sum_i V_i^T (L_Ii^T L_Ii) V_i, g = sum_i V_i^T L_Ii^T e_i with
V_i = ^{ci}V_Theta (eqs. 17-19), a 6x6 product per lens instead of an (N, 6) one. Where the range
is not finite or not positive (no surface, a renderer miss) rho falls back to FeatureConfig.rho_m.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from twin.camera import point_interaction_rows
from twin.control import normal_equations, ControlConfig
from twin.methods.base import Linearization, NoOptions, make_options, require_ranges, solve_step
from twin.photometric import DHFeature, FeatureConfig, LensFeature, image_gradients


class RangeRows:
    """One lens's lens-frame rows -alpha T (translation) and -alpha W (rotation), each (3, N) float32."""

    def __init__(self, lens: LensFeature, rho_fallback_m: float):
        cam = lens.camera
        Lx, Ly = point_interaction_rows(lens.x, lens.y, cam.xi, 1.0)
        f32 = lambda a: np.ascontiguousarray(a.T, dtype=np.float32)  # noqa: E731
        self.T_u, self.T_v = f32(-cam.au * Lx[:, :3]), f32(-cam.av * Ly[:, :3])
        self.W_u, self.W_v = f32(-cam.au * Lx[:, 3:]), f32(-cam.av * Ly[:, 3:])
        self.V_lens_rig = lens.V_lens_rig
        self.lens = lens
        self.rho_fallback_m = float(rho_fallback_m)
        self._tmp = np.empty_like(self.T_u)

    def inverse_range(self, range_m) -> tuple[np.ndarray, int]:
        """1/rho (N,) float32 at the lens's pixels, 1/rho_fallback where the range is not finite
        and positive, and how many pixels fell back."""
        r = np.asarray(range_m, dtype=np.float32).reshape(-1)[self.lens.flat_index]
        bad = ~((r > 0) & (r < np.inf))
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.divide(np.float32(1.0), r)
        np.copyto(inv, np.float32(1.0 / self.rho_fallback_m), where=bad)
        return inv, int(np.count_nonzero(bad))

    def interaction_lens(self, image, range_m, out=None) -> tuple[np.ndarray, int]:
        """(6, N) rows of L_I in the lens frame at a preprocessed image and a range map, and the
        number of range fall-backs."""
        gu, gv = image_gradients(image)
        idx = self.lens.flat_index
        gu = gu.reshape(-1)[idx]
        gv = gv.reshape(-1)[idx]
        inv, n_fallback = self.inverse_range(range_m)
        if out is None:
            out = np.empty((6, idx.size), np.float32)
        t, w = out[:3], out[3:]
        np.multiply(self.T_u, gu, out=t)
        t += np.multiply(self.T_v, gv, out=self._tmp)
        t *= inv
        np.multiply(self.W_u, gu, out=w)
        w += np.multiply(self.W_v, gv, out=self._tmp)
        return out, n_fallback

    def rig_rows(self, LT_lens) -> np.ndarray:
        """(6, N) float32 rows in the rig frame, L_I V (eq. 18)."""
        return np.ascontiguousarray(self.V_lens_rig.T @ LT_lens.astype(np.float64), dtype=np.float32)

    def normal(self, LT_lens, e, w=None) -> tuple[np.ndarray, np.ndarray]:
        """V^T (L^T W L) V and V^T L^T W e of this lens, float64 (rig frame; W = diag(w), or I)."""
        V = self.V_lens_rig
        H, g = normal_equations(LT_lens, e, w)
        return V.T @ H @ V, V.T @ g


class DepthServo:
    """DHPVS whose L uses the acquisition's range maps (eqs. 12-19 with rho per pixel)."""

    def __init__(self, feature: DHFeature, desired_images, control: ControlConfig, desired_ranges=None):
        self.feature = feature
        self.control = control
        self.rows = [RangeRows(lf, feature.config.rho_m) for lf in feature.lenses]
        self._pre_star = feature.preprocess(desired_images)
        self.s_star = feature.features(self._pre_star)
        self._bufs = [np.empty((6, lf.n_pixels), np.float32) for lf in feature.lenses]
        self._L_star = None
        if control.L_at == "desired":
            rs = require_ranges("dhpvs-depth (L_at 'desired': desired_ranges)", desired_ranges, feature.used)
            self._L_star = [rr.interaction_lens(p, r)[0] for rr, p, r in zip(self.rows, self._pre_star, rs)]

    def _split(self, e):
        out, i = [], 0
        for rr in self.rows:
            n = rr.lens.n_pixels
            out.append(e[i : i + n])
            i += n
        return out

    def linearize(self, images, ranges=None) -> Linearization:
        rs = require_ranges("dhpvs-depth", ranges, self.feature.used)
        pre = self.feature.preprocess(images)
        LT = np.concatenate([rr.rig_rows(rr.interaction_lens(p, r)[0]) for rr, p, r in zip(self.rows, pre, rs)], axis=1)
        return Linearization(s=self.feature.features(pre), LT=LT)

    def step(self, images, ranges=None, exclude=None):
        """One iteration of eq. 10 with the true-range L (current ranges for L_at current and mean);
        ``exclude`` as :meth:`twin.control.PhotometricServo.step`.

        Raises:
            ValueError: no range maps; DegenerateInteraction: see twin.control.solve_twist.
        """
        t0 = time.perf_counter()
        pre = self.feature.preprocess(images)
        e = self.feature.features(pre) - self.s_star
        keep = self.feature.keep_rows(exclude)
        n_fallback = 0
        if self.control.L_at == "desired":
            Ls = self._L_star
        else:
            rs = require_ranges("dhpvs-depth", ranges, self.feature.used)
            at = pre if self.control.L_at == "current" else [0.5 * (a + b) for a, b in zip(pre, self._pre_star)]
            Ls = []
            for rr, p, r, buf in zip(self.rows, at, rs, self._bufs):
                L, k = rr.interaction_lens(p, r, out=buf)
                Ls.append(L)
                n_fallback += k
        t1 = time.perf_counter()
        H = np.zeros((6, 6))
        g = np.zeros(6)
        ks = [None] * len(self.rows) if keep is None else self._split(keep)
        for rr, L, e_i, k in zip(self.rows, Ls, self._split(e), ks):
            Hi, gi = rr.normal(L, e_i, k)
            H += Hi
            g += gi
        extra = {"range_fallback_fraction": n_fallback / e.size}
        if keep is None:
            return solve_step(H, g, e, self.control, e.size, t0, t1, extra)
        extra["excluded_fraction"] = 1.0 - float(keep.sum()) / max(e.size, 1)
        cost = float(np.dot(keep.astype(np.float64), e.astype(np.float64) ** 2))
        return solve_step(H, g, e, self.control, float(keep.sum()), t0, t1, extra, cost=cost)


@dataclass(frozen=True)
class DepthMethod:
    name: str = "dhpvs-depth"
    lenses: tuple = (0, 1)
    needs_ranges: bool = True
    Options: type = NoOptions
    summary: str = "DHPVS with the true per-pixel range in L (rho_m where the range map has no surface)"

    def build(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
              options=None, desired_ranges=None) -> DepthServo:
        make_options(self, options)
        return DepthServo(DHFeature(cameras, T_rig_lenses, feature, "dhpvs"), desired_images, control, desired_ranges)


BUILTINS = (DepthMethod(),)
