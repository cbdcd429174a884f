"""The paper's three methods behind the method protocol: DHPVS, HPVS_c1, HPVS_c2 (eqs. 7-19, 10).

They are today's :class:`~twin.photometric.DHFeature` and :class:`~twin.control.PhotometricServo`
unchanged: :class:`PaperServo` only adds :meth:`linearize`, so their twists are bit-identical to
a PhotometricServo built by hand (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

from twin.control import ControlConfig, PhotometricServo
from twin.methods.base import Linearization, NoOptions, make_options
from twin.photometric import DHFeature, FeatureConfig, lenses_of


class PaperServo(PhotometricServo):
    """PhotometricServo with the protocol's :meth:`linearize` (step() is inherited as is)."""

    def linearize(self, images, ranges=None) -> Linearization:
        pre = self.feature.preprocess(images)
        return Linearization(s=self.feature.features(pre), LT=self.feature.interaction_T(pre, ranges))


@dataclass(frozen=True)
class PaperMethod:
    """One of the paper's methods: s = stacked intensities of its lenses (eq. 7), L_Theta of eq. 19
    at the constant range rho_m (or the range maps, if the caller passes them), eq. 10's law."""

    name: str
    summary: str
    needs_ranges: bool = False
    Options: type = NoOptions

    @property
    def lenses(self) -> tuple:
        return lenses_of(self.name)

    def build(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
              options=None, desired_ranges=None) -> PaperServo:
        make_options(self, options)
        return PaperServo(DHFeature(cameras, T_rig_lenses, feature, self.name), desired_images, control, desired_ranges)


DHPVS = PaperMethod("dhpvs", "DHPVS: both lenses' intensities, full rig twist (paper eqs. 7-19)")
HPVS_C1 = PaperMethod("hpvs-c1", "HPVS with lens c1 only, twist still in the rig frame (paper Sec. IV)")
HPVS_C2 = PaperMethod("hpvs-c2", "HPVS with lens c2 only, twist still in the rig frame (paper Sec. IV)")
BUILTINS = (DHPVS, HPVS_C1, HPVS_C2)
