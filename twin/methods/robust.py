"""Robust DHPVS (``dhpvs-robust``): DHPVS (eqs. 7-19) with M-estimator weights on its rows.

Each iteration is one step of iteratively re-weighted least squares (IRLS) on the current
residual r = e = s - s*:

    sigma = max(1.4826 * median|r - median(r)|, scale_floor_dn)     (MAD scale, ViSP vpRobust)
    w_i   = psi(r_i / C) weight of the estimator, C = c * sigma:
        Tukey   c = 4.6851   w = (1 - (r/C)^2)^2 if |r| < C else 0
        Huber   c = 1.2107   w = min(1, C / |r|)
        Cauchy  c = 2.3849   w = 1 / (1 + (r/C)^2)
    v_rig = -lambda (L^T W L [+ mu diag])^-1 L^T W e                 (eq. 10, weighted)

Row weighting (``row_scale``): 'sqrt_w' (default) scales the rows of L and e by sqrt(w_i), so
W = diag(w): the normal equations of IRLS, whose fixed point minimises sum rho(r_i) of the chosen
estimator. 'w' scales them by w_i, as ViSP's vpMbEdgeTracker and libPeR do, so W = diag(w^2): a
harder rejection whose effective weight is w^2 (Huber then redescends), offered for comparison.

Scale floor: vpRobust's floor is for residuals in normalised image coordinates (~1e-3), far below
the 8-bit intensities' resolution. When the twin's ideal images converge, r -> 0 and the MAD
with it, so without a floor every residual becomes an outlier. The default floor, 1 DN, is ~2.5x
the residual std of two 8-bit-quantised images (sqrt(2/12) = 0.41 DN): Tukey keeps full weight
for |r| << 4.7 DN; image noise above the floor sets sigma by itself (docs/methods.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from twin.control import ControlConfig, DegenerateInteraction, normal_equations
from twin.methods.base import Linearization, make_options, solve_step
from twin.validate import choice, number
from twin.photometric import DHFeature, FeatureConfig

ESTIMATORS = ("tukey", "huber", "cauchy")
#: ViSP vpRobust's tuning constants, C = c * sigma (95 % asymptotic efficiency on Gaussian noise).
C_FACTOR = {"tukey": 4.6851, "huber": 1.2107, "cauchy": 2.3849}
#: sigma = MAD_TO_SIGMA * MAD is consistent for Gaussian residuals (1 / Phi^-1(3/4)).
MAD_TO_SIGMA = 1.4826
ROW_SCALES = ("sqrt_w", "w")


def median(a: np.ndarray, overwrite: bool = False) -> float:
    """The median (mean of the two middle values for even sizes, as numpy.median) by one
    partition: the lower middle value is the largest element below the upper one. With
    ``overwrite`` the array is partitioned in place (no copy)."""
    a = np.asarray(a)
    n = a.size
    if n == 0:
        raise ValueError("median of an empty array")
    k = n // 2
    if overwrite:
        a.partition(k)
        p = a
    else:
        p = np.partition(a, k)
    if n % 2:
        return float(p[k])
    return 0.5 * (float(p[:k].max()) + float(p[k]))


def mad_scale(r: np.ndarray, floor: float) -> float:
    """sigma = max(1.4826 median|r - median(r)|, floor)."""
    d = np.subtract(r, np.asarray(median(r), dtype=np.asarray(r).dtype))
    np.abs(d, out=d)
    return max(MAD_TO_SIGMA * median(d, overwrite=True), float(floor))


def m_weights(r: np.ndarray, estimator: str, sigma: float) -> np.ndarray:
    """Weights w(r) in [0, 1] (float32) of an M-estimator at scale sigma (see module docstring)."""
    s = row_scales(r, estimator, sigma)
    return np.multiply(s, s, out=s)


def row_scales(r: np.ndarray, estimator: str, sigma: float) -> np.ndarray:
    """sqrt(w(r)) (float32), computed directly (Tukey: max(0, 1 - (r/C)^2); Huber:
    min(1, C/|r|)^(1/2); Cauchy: (1 + (r/C)^2)^(-1/2)), the factor IRLS applies to rows."""
    choice(estimator, "estimator", ESTIMATORS)
    u = np.multiply(np.asarray(r, dtype=np.float32), np.float32(1.0 / (C_FACTOR[estimator] * sigma)))
    if estimator == "tukey":
        np.multiply(u, u, out=u)
        np.subtract(np.float32(1.0), u, out=u)
        return np.maximum(u, np.float32(0.0), out=u)
    if estimator == "huber":
        np.abs(u, out=u)
        np.maximum(u, np.float32(1.0), out=u)
        np.sqrt(u, out=u)
        return np.divide(np.float32(1.0), u, out=u)
    np.multiply(u, u, out=u)
    u += np.float32(1.0)
    np.sqrt(u, out=u)
    return np.divide(np.float32(1.0), u, out=u)


@dataclass(frozen=True)
class RobustOptions:
    """Options of ``dhpvs-robust``.

    Attributes:
        estimator: 'tukey' (redescending: rejects gross outliers such as occluders), 'huber' or
            'cauchy'.
        scale_floor_dn: lower bound of the MAD scale sigma (DN); see the module docstring.
        row_scale: 'sqrt_w' (IRLS, W = diag(w)) or 'w' (ViSP / libPeR, W = diag(w^2)).
    """

    estimator: str = "tukey"
    scale_floor_dn: float = 1.0
    row_scale: str = "sqrt_w"

    def __post_init__(self):
        choice(self.estimator, "estimator", ESTIMATORS)
        number(self.scale_floor_dn, "scale_floor_dn", lo=0.0, hi=255.0, lo_open=True)
        choice(self.row_scale, "row_scale", ROW_SCALES)


class RobustServo:
    """DHPVS with M-estimator row weights recomputed from the residual at every step."""

    def __init__(self, feature: DHFeature, desired_images, control: ControlConfig, options: RobustOptions,
                 desired_ranges=None):
        self.feature = feature
        self.control = control
        self.options = options
        self._pre_star = feature.preprocess(desired_images)
        self.s_star = feature.features(self._pre_star)
        self._LT_buf = np.empty((6, feature.n_pixels), np.float32)
        self._LT_star = feature.interaction_T(self._pre_star, desired_ranges) if control.L_at == "desired" else None

    def row_scales(self, e: np.ndarray, keep: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """The factors on the rows of L and e (sqrt of W's diagonal) for a residual e, and sigma (DN);
        rows with ``keep`` 0 (excluded pixels) get 0 and take no part in the scale."""
        sigma = mad_scale(e if keep is None else e[keep > 0], self.options.scale_floor_dn)
        r = row_scales(e, self.options.estimator, sigma)
        if self.options.row_scale == "w":
            r *= r
        if keep is not None:
            r *= keep
        return r, sigma

    def _scaled_L(self, pre, ranges, r):
        """diag(r) L at the ControlConfig's L_at, in the servo's buffer (r folded into the
        gradients; the cached desired L is scaled by one pass)."""
        if self.control.L_at == "desired":
            return np.multiply(self._LT_star, r, out=self._LT_buf)
        if self.control.L_at == "mean":
            pre = [0.5 * (a + b) for a, b in zip(pre, self._pre_star)]
        return self.feature.interaction_T(pre, ranges, out=self._LT_buf, row_scale=r)

    def linearize(self, images, ranges=None) -> Linearization:
        pre = self.feature.preprocess(images)
        s = self.feature.features(pre)
        r, _ = self.row_scales(s - self.s_star)
        return Linearization(s=s, LT=self.feature.interaction_T(pre, ranges), weights=r * r)

    def step(self, images, ranges=None, exclude=None):
        """One IRLS-weighted iteration (eq. 10 on W^(1/2) L, W^(1/2) e); ``exclude`` as
        :meth:`twin.control.PhotometricServo.step`.

        Raises:
            DegenerateInteraction: weighted L rank-deficient, or every weight zero.
        """
        t0 = time.perf_counter()
        pre = self.feature.preprocess(images)
        e = self.feature.features(pre) - self.s_star
        keep = self.feature.keep_rows(exclude)
        if keep is not None and not keep.any():
            raise DegenerateInteraction("every pixel is excluded")
        r, sigma = self.row_scales(e, keep)  # the weights depend on e only: known before L
        w_sum = float(np.dot(r, r))
        if not w_sum > 0:
            raise DegenerateInteraction("every row has zero robust weight")
        LTr = self._scaled_L(pre, ranges, r)
        t1 = time.perf_counter()
        er = r * e
        H, g = normal_equations(LTr, er)
        extra = {"scale_dn": sigma, "weight_mean": w_sum / e.size, "weighted_cost": float(np.dot(er, er))}
        if keep is not None:
            extra["excluded_fraction"] = 1.0 - float(keep.sum()) / max(e.size, 1)
        return solve_step(H, g, e, self.control, w_sum, t0, t1, extra)


@dataclass(frozen=True)
class RobustMethod:
    name: str = "dhpvs-robust"
    lenses: tuple = (0, 1)
    needs_ranges: bool = False
    Options: type = RobustOptions
    summary: str = "DHPVS with M-estimator (Tukey/Huber/Cauchy) row weights, MAD scale, one IRLS step per iteration"

    def build(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
              options=None, desired_ranges=None) -> RobustServo:
        opts = make_options(self, options)
        return RobustServo(DHFeature(cameras, T_rig_lenses, feature, "dhpvs"), desired_images, control, opts,
                           desired_ranges)


BUILTINS = (RobustMethod(),)
