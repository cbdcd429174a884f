"""``dhpvs-lm``: DHPVS with Levenberg-Marquardt at a fixed damping, as a twin method plug-in.

v_rig = -lambda (H + mu diag(H))^-1 L^T e, H = L^T L, with L_Theta and e of the paper (eqs. 7-19)
from twin's DHFeature. A complete method: its options, its servo (step and linearize) and the
Method object the entry point names.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from twin.control import ControlConfig, ControlStep, condition_number, normal_equations, solve_twist
from twin.methods import Linearization
from twin.photometric import DHFeature, FeatureConfig


@dataclass(frozen=True)
class Options:
    """mu: the fixed LM damping (> 0; 0 would be Gauss-Newton)."""

    mu: float = 0.01

    def __post_init__(self):
        if isinstance(self.mu, bool) or not isinstance(self.mu, (int, float)) or not (0 < self.mu < 1e6):
            raise ValueError(f"mu: expected a finite number in (0, 1e6), got {self.mu!r}")


class LMServo:
    """The control law: L at the current images, LM step with the method's mu."""

    def __init__(self, feature: DHFeature, desired_images, control: ControlConfig, options: Options):
        self.feature = feature
        self.control = dataclasses.replace(control, law="lm", mu=options.mu, L_at="current")
        self.s_star = feature.features(feature.preprocess(desired_images))

    def linearize(self, images, ranges=None) -> Linearization:
        pre = self.feature.preprocess(images)
        return Linearization(s=self.feature.features(pre), LT=self.feature.interaction_T(pre, ranges))

    def step(self, images, ranges=None, exclude=None) -> ControlStep:
        """One LM step; ``exclude`` (per lens (H, W) bool or None): pixels left out, e.g. the arm's
        own links (twin's feature.self_mask)."""
        t0 = time.perf_counter()
        lin = self.linearize(images, ranges)
        e = lin.s - self.s_star
        keep = self.feature.keep_rows(exclude)  # None: nothing excluded
        t1 = time.perf_counter()
        H, g = normal_equations(lin.LT, e, keep)
        cond = condition_number(H)
        v = solve_twist(H, g, self.control, n_rows=e.size if keep is None else float(keep.sum()))
        t2 = time.perf_counter()
        return ControlStep(v_rig=v, e=e, cost=float(np.dot(e.astype(np.float64), e)), cond=cond,
                           timings_ms={"feature_L": 1e3 * (t1 - t0), "solve": 1e3 * (t2 - t1)},
                           extra={"mu": self.control.mu})


@dataclass(frozen=True)
class DhpvsLM:
    """The Method object: name, lenses, needs_ranges, Options, summary and build()."""

    name: str = "dhpvs-lm"
    lenses: tuple = (0, 1)
    needs_ranges: bool = False
    Options: type = Options
    summary: str = "DHPVS solved by Levenberg-Marquardt at a fixed damping mu (example plug-in)"

    def build(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
              options=None, desired_ranges=None) -> LMServo:
        from twin.methods import make_options

        return LMServo(DHFeature(cameras, T_rig_lenses, feature, "dhpvs"), desired_images, control,
                       make_options(self, options))


METHOD = DhpvsLM()
