"""Photometric control laws (paper eq. 10) on the DH feature.

Gauss-Newton:        v = -lambda * L^+ e = -lambda * (L^T L)^-1 L^T e
Levenberg-Marquardt: v = -lambda * (H + mu * diag(H))^-1 L^T e,   H = L^T L
L is evaluated at the current image (the paper's code), at the desired image (computed once,
as ViSP's LM example) or at the mean of both (gradients averaged). The twist is the rig's,
expressed in the rig frame F_Theta, (v, w) linear first.

Sign convention (pinned by tests): e = s - s*, and moving the rig by +v for a short time changes
s by L v, so v = -lambda L^+ e decreases ||e||.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from twin.photometric import DHFeature
from twin.validate import choice, number

LAWS = ("gn", "lm")
L_AT = ("current", "desired", "mean")

#: cond(L) above this (or a non-finite L) makes a step degenerate: no twist is produced.
COND_MAX = 1e6
#: An image without texture: the RMS row norm of L (grey levels per m or rad) below this.
L_RMS_MIN = 1e-3


class DegenerateInteraction(RuntimeError):
    """L is rank-deficient or non-finite: no safe twist can be computed."""


#: Smallest gain lambda (1/s): below it even the longest budget (1e6 iterations at 30 Hz, 3.3e4 s)
#: closes less than 4 % of the error (it decays as exp(-lambda t)): no servoing.
GAIN_MIN = 1e-6


@dataclass(frozen=True)
class ControlConfig:
    """Control law settings.

    Attributes:
        law: 'gn' (Gauss-Newton, eq. 10) or 'lm' (Levenberg-Marquardt).
        gain: lambda > 0.
        mu: LM damping (ignored by GN).
        L_at: where L is evaluated: 'current', 'desired' or 'mean'.
    """

    law: str = "gn"
    gain: float = 1.0
    mu: float = 0.01
    L_at: str = "current"

    def __post_init__(self):
        choice(self.law, "law", LAWS)
        choice(self.L_at, "L_at", L_AT)
        object.__setattr__(self, "gain", number(self.gain, "gain", lo=GAIN_MIN, hi=1e4, unit="1/s"))
        object.__setattr__(self, "mu", number(self.mu, "mu", lo=0.0, hi=1e6))

    def to_dict(self) -> dict:
        return asdict(self)


def normal_equations(LT: np.ndarray, e: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """H = L^T L (6x6) and g = L^T e (6,), accumulated in float64 from a (6, N) float32 L^T.

    With per-row weights ``w`` (N,), the weighted normal equations H = L^T W L, g = L^T W e,
    W = diag(w) (the step of iteratively re-weighted least squares); ``w=None`` is the unweighted
    computation above, unchanged.
    """
    if w is None:
        H = (LT @ LT.T).astype(np.float64)
        g = (LT @ e.astype(np.float32, copy=False)).astype(np.float64)
        return H, g
    r = np.sqrt(np.asarray(w, dtype=np.float32))  # rows scaled by sqrt(w): H stays exactly symmetric
    LTr = LT * r
    H = (LTr @ LTr.T).astype(np.float64)
    g = (LTr @ (r * e.astype(np.float32, copy=False))).astype(np.float64)
    return H, g


def condition_number(H: np.ndarray) -> float:
    """cond(L) = sigma_max / sigma_min = sqrt(cond(H)) from the normal matrix H = L^T L."""
    if not np.all(np.isfinite(H)):
        return float("inf")
    ev = np.linalg.eigvalsh(H)
    return float(np.sqrt(ev[-1] / ev[0])) if ev[0] > 0 else float("inf")


def solve_twist(H: np.ndarray, g: np.ndarray, config: ControlConfig, n_rows: int | None = None) -> np.ndarray:
    """The rig twist of the chosen law from the normal equations (eq. 10).

    Args:
        H, g: normal matrix L^T L and L^T e.
        config: the law.
        n_rows: number of rows of L; with it, an L whose RMS row norm is below L_RMS_MIN (a
            texture-less image) is degenerate too.

    Raises:
        DegenerateInteraction: H non-finite, L (almost) zero, or cond(L) > COND_MAX.
    """
    if not (np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
        raise DegenerateInteraction("interaction matrix or error is not finite")
    if n_rows is not None and np.sqrt(max(np.trace(H), 0.0) / max(n_rows, 1)) < L_RMS_MIN:
        raise DegenerateInteraction("interaction matrix is zero: the images have no texture")
    cond = condition_number(H)
    if not cond <= COND_MAX:
        raise DegenerateInteraction(f"interaction matrix is rank-deficient (cond(L) = {cond:.3g})")
    A = H + config.mu * np.diag(np.diag(H)) if config.law == "lm" else H
    v = -config.gain * np.linalg.solve(A, g)
    if not np.all(np.isfinite(v)):
        raise DegenerateInteraction("twist is not finite")
    return v


@dataclass(frozen=True)
class ControlStep:
    """The control law's output for one acquisition."""

    v_rig: np.ndarray  # (6,) twist in the rig frame (m/s, rad/s per unit of the frame period)
    e: np.ndarray | None  # (N,) photometric error s - s* (None when the lenses' terms came from their workers)
    cost: float  # ||e||^2
    cond: float  # cond(L_Theta)
    timings_ms: dict = None  # {'feature_L': pre-blur, s, e, gradients and L_Theta; 'solve': normal equations, solve}
    extra: dict = field(default_factory=dict)  # method-specific per-step facts (twin.methods); {} here


@dataclass(frozen=True)
class LensTerms:
    """One lens's share of the normal equations of eq. 10: what a lens contributes to the twist.

    Attributes:
        H: (6, 6) float64, L_i^T W_i L_i (rig frame).
        g: (6,) float64, L_i^T W_i e_i.
        cost: sum of w e^2 over the lens's rows (float64).
        n_rows: sum of the row weights (the rows left in).
        n_pixels: the lens's rows before exclusion.
        e: (n_pixels,) the lens's error s_i - s*_i, or None when it stayed where it was computed (a
            render worker hands back only H, g and the cost).
        feature_ms: time spent on the lens's pre-blur, s, e, gradients, L and normal equations.
        masked: pixels were left out (``exclude`` was given), even if none fell in the mask.
    """

    H: np.ndarray
    g: np.ndarray
    cost: float
    n_rows: float
    n_pixels: int
    e: np.ndarray | None = None
    feature_ms: float = 0.0
    masked: bool = False


class LensServo:
    """One lens's part of :class:`PhotometricServo`: its desired image (s*_i, and L_i at it when
    L is at the desired image) and the computation of its :class:`LensTerms` from a current image.

    It holds only numpy arrays and configs, so that it can be sent to the process that renders the
    lens: the same code on the same image gives the same terms, bit for bit, in either process.
    """

    def __init__(self, lens, desired_image, feature_config, control: ControlConfig, desired_range=None):
        from twin.photometric import preprocess

        self.lens = lens                    # a twin.photometric.LensFeature
        self.feature_config = feature_config
        self.L_at = control.L_at
        self._pre_star = preprocess(desired_image, feature_config.blur_sigma_px)
        self.s_star = lens.intensities(self._pre_star)
        self._LT_buf = np.empty((6, lens.n_pixels), np.float32)
        self._LT_star = self._H_star = None
        if control.L_at == "desired":
            self._LT_star = lens.interaction_T(self._pre_star, desired_range)
            self._H_star = (self._LT_star @ self._LT_star.T).astype(np.float64)

    def terms(self, image, range_m=None, exclude=None, keep_e: bool = True) -> LensTerms:
        """The lens's H, g and cost at the current ``image`` (eqs. 7-19), leaving out the pixels
        ``exclude`` marks ((H, W) bool, grown by the filters' reach) when it is given."""
        from twin.photometric import keep_image, preprocess

        t0 = time.perf_counter()
        pre = preprocess(image, self.feature_config.blur_sigma_px)
        e = self.lens.intensities(pre) - self.s_star
        keep = None
        if exclude is not None:
            keep = keep_image(exclude, self.feature_config).reshape(-1)[self.lens.flat_index]
        # 0/1 row weights: applied to the gradients while L is built (multiplying by 0 or 1 is
        # exact, so this is the weighted normal equations' sqrt(w) L bit for bit, without a pass)
        if self.L_at == "current":
            LT = self.lens.interaction_T(pre, range_m, out=self._LT_buf, row_scale=keep)
        elif self.L_at == "desired":
            LT = self._LT_star if keep is None else np.multiply(self._LT_star, keep, out=self._LT_buf)
        else:
            LT = self.lens.interaction_T(0.5 * (pre + self._pre_star), range_m, out=self._LT_buf, row_scale=keep)
        if keep is not None:
            H = (LT @ LT.T).astype(np.float64)
            g = (LT @ (keep * e.astype(np.float32, copy=False))).astype(np.float64)
            n_rows = float(keep.sum())
            cost = float(np.dot(keep.astype(np.float64), e.astype(np.float64) ** 2))
        else:
            if self._H_star is not None:
                H, g = self._H_star, (LT @ e.astype(np.float32, copy=False)).astype(np.float64)
            else:
                H, g = normal_equations(LT, e)
            n_rows, cost = float(e.size), float(np.dot(e.astype(np.float64), e))
        return LensTerms(H=H, g=g, cost=cost, n_rows=n_rows, n_pixels=int(e.size), e=e if keep_e else None,
                         feature_ms=1e3 * (time.perf_counter() - t0), masked=keep is not None)


def _sum_terms(terms) -> tuple:
    """(H, g, cost, n_rows, n_pixels) summed over the lenses' :class:`LensTerms`, c1 first."""
    H, g = terms[0].H, terms[0].g
    cost, n_rows, n_pix = terms[0].cost, terms[0].n_rows, terms[0].n_pixels
    for t in terms[1:]:
        H, g = H + t.H, g + t.g
        cost, n_rows, n_pix = cost + t.cost, n_rows + t.n_rows, n_pix + t.n_pixels
    return H, g, cost, n_rows, n_pix


class PhotometricServo:
    """DHPVS / HPVS control law: the feature, the desired acquisition and the law.

    Each used lens contributes its :class:`LensTerms` (a :class:`LensServo` each); the twist of
    eq. 10 comes from their sums, c1 first -- the same arithmetic whether the lenses' terms were
    computed here or in the processes that render them (:meth:`step_terms`).

    Args:
        feature: a :class:`~twin.photometric.DHFeature` (method and lenses chosen there).
        desired_images: the desired acquisition (I*_c1, I*_c2).
        config: :class:`ControlConfig`.
        desired_ranges: range maps at the desired pose (only used when L is at the desired image
            and true depth is wanted).
    """

    def __init__(self, feature: DHFeature, desired_images, config: ControlConfig = ControlConfig(), desired_ranges=None):
        self.feature = feature
        self.config = config
        self.parts = [LensServo(lf, desired_images[i], feature.config, config,
                                None if desired_ranges is None else desired_ranges[i])
                      for lf, i in zip(feature.lenses, feature.used)]
        self.s_star = np.concatenate([p.s_star for p in self.parts])

    def lens_parts(self) -> dict:
        """{lens index: LensServo}: what a render worker needs to compute that lens's terms."""
        return dict(zip(self.feature.used, self.parts))

    def step(self, images, ranges=None, exclude=None) -> ControlStep:
        """One iteration: s, e = s - s*, L_Theta, v (eq. 10).

        Args:
            images: the current acquisition (c1, c2).
            ranges: range maps (c1, c2) for L, or None (rho_m).
            exclude: per lens (H, W) bool of pixels to leave out (the robot's own links), or None.

        Raises:
            DegenerateInteraction: see :func:`solve_twist`.
        """
        terms = [p.terms(images[i], None if ranges is None else ranges[i], None if exclude is None else exclude[i])
                 for p, i in zip(self.parts, self.feature.used)]
        return self.step_terms(terms, feature_ms=sum(t.feature_ms for t in terms))

    def measure(self, images, ranges=None, exclude=None) -> tuple[float, float]:
        """(cost, cond(L_Theta)) that :meth:`step` reports at this acquisition, without solving
        for the twist (so also where the interaction is degenerate): the same terms, the same sums."""
        terms = [p.terms(images[i], None if ranges is None else ranges[i], None if exclude is None else exclude[i],
                         keep_e=False) for p, i in zip(self.parts, self.feature.used)]
        H, _, cost, _, _ = _sum_terms(terms)
        return cost, condition_number(H)

    def step_terms(self, terms, feature_ms: float = 0.0) -> ControlStep:
        """The twist from the used lenses' :class:`LensTerms` (c1 first): H = sum H_i, g = sum g_i.
        ``feature_ms``: the time this process spent on the terms (0 when render workers computed
        them: their time is the acquisition's).

        Raises:
            DegenerateInteraction: see :func:`solve_twist`.
        """
        t1 = time.perf_counter()
        H, g, cost, n_rows, n_pix = _sum_terms(terms)
        extra = {"excluded_fraction": 1.0 - n_rows / max(n_pix, 1)} if any(t.masked for t in terms) else {}
        e = None if any(t.e is None for t in terms) else np.concatenate([t.e for t in terms])
        cond = condition_number(H)
        v = solve_twist(H, g, self.config, n_rows=n_rows)
        t2 = time.perf_counter()
        return ControlStep(v_rig=v, e=e, cost=cost, cond=cond,
                           timings_ms={"feature_L": feature_ms, "solve": 1e3 * (t2 - t1)},
                           extra=extra)
