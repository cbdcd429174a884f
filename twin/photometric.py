"""Dual-hemispherical photometric feature and interaction matrix (paper Sec. III, eqs. 7-19).

Feature (eqs. 7-9): s = stacked masked intensities of lens c1 then c2, e = s - s*.
Interaction matrix (eqs. 12-19), per lens i and pixel:
    L_I = -[dI/du * au, dI/dv * av] @ L_x(x, y, rho)        (eqs. 12-15)
    rows in the rig frame: L_I @ ^{ci}V_Theta              (eqs. 17-19, full lever arm)
HPVS_c1 / HPVS_c2 use one lens's rows only, still expressed in the rig frame.

Layout: the interaction matrix is kept transposed, ``LT`` of shape (6, N) float32, so that the
6x6 normal equations are two contiguous BLAS calls (5-9x faster than a least-squares solve on N x 6).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from twin.camera import DEFAULT_BORDER_PX, UnifiedCamera, point_interaction_rows
from twin.geometry import invert, twist_transform
from twin.validate import boolean, number

#: ViSP's 7-tap derivative filter (used by the paper's code): correlation kernel for I[-3..+3].
DERIVATIVE_7TAP = np.array([-112.0, -913.0, -2047.0, 0.0, 2047.0, 913.0, 112.0]) / 8418.0

METHODS = ("dhpvs", "hpvs-c1", "hpvs-c2")

#: Largest pre-blur (px): beyond it an image has no structure left at the working widths.
BLUR_MAX_PX = 20.0
#: Largest mask border (px).
BORDER_MAX_PX = 64


def lenses_of(method: str) -> tuple[int, ...]:
    """Indices of the lenses a method uses: DHPVS both, HPVS_c1 lens 0, HPVS_c2 lens 1."""
    try:
        return {"dhpvs": (0, 1), "hpvs-c1": (0,), "hpvs-c2": (1,)}[method]
    except KeyError:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}") from None


#: Smallest constant range: the renderer's default near plane (2 cm); nothing nearer is seen, and
#: L_x's translation columns grow as 1/rho (rho = 1e-320 overflows them at the first iteration).
RHO_MIN_M = 0.02


@dataclass(frozen=True)
class FeatureConfig:
    """How images become the photometric feature.

    Attributes:
        blur_sigma_px: Gaussian pre-blur sigma (px) applied to every image before s and its
            gradients (0 = off). TinyRenderer samples textures nearest-neighbour; 1 px helps.
        border_px: border removed from each lens's validity mask (camera.mask).
        rho_m: the constant range used in L_x when no range map is given (paper: 1 m).
        self_mask: leave out of s and L the pixels where the robot's own links are seen, in the
            current or the desired acquisition, with the margin the pre-blur and the gradient
            filter reach (:meth:`exclusion_radius_px`); only arm runs have such pixels. The
            static-scene L of eqs. 12-15 does not model the arm's image motion.
    """

    blur_sigma_px: float = 1.0
    border_px: int = DEFAULT_BORDER_PX
    rho_m: float = 1.0
    self_mask: bool = True

    def __post_init__(self):
        object.__setattr__(self, "blur_sigma_px", number(self.blur_sigma_px, "blur_sigma_px", lo=0.0, hi=BLUR_MAX_PX,
                                                         unit="px"))
        object.__setattr__(self, "border_px", number(self.border_px, "border_px", lo=0, hi=BORDER_MAX_PX, integer=True,
                                                     unit="px"))
        object.__setattr__(self, "rho_m", number(self.rho_m, "rho_m", lo=RHO_MIN_M, hi=100.0, unit="m"))
        object.__setattr__(self, "self_mask", boolean(self.self_mask, "self_mask"))

    def exclusion_radius_px(self) -> int:
        """How far (px) an excluded pixel reaches into its neighbours' s and L: half the 7-tap
        derivative filter plus the radius of the pre-blur kernel, the one OpenCV's GaussianBlur
        picks for a float image when given sigma alone: size round(8 sigma + 1) | 1."""
        return 3 + (blur_kernel_radius_px(self.blur_sigma_px) if self.blur_sigma_px > 0 else 0)

    def to_dict(self) -> dict:
        return asdict(self)


def blur_kernel_radius_px(sigma_px: float) -> int:
    """Radius of the Gaussian kernel cv2.GaussianBlur uses on a float32 image for ``ksize=(0, 0)``
    (OpenCV's createGaussianKernels: ksize = cvRound(sigma * 4 * 2 + 1) | 1; cvRound rounds half
    to even, as Python's round)."""
    return (int(round(8.0 * float(sigma_px) + 1.0)) | 1) // 2


def preprocess(image: np.ndarray, blur_sigma_px: float) -> np.ndarray:
    """float32 copy of an image, Gaussian pre-blurred when sigma > 0 (edges reflected)."""
    img = np.asarray(image, dtype=np.float32)
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=blur_sigma_px, sigmaY=blur_sigma_px, borderType=cv2.BORDER_REFLECT)
    return img


def image_gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dI/du and dI/dv (grey levels per px) with the 7-tap derivative filter (eq. 13)."""
    img = np.asarray(image, dtype=np.float32)
    k = DERIVATIVE_7TAP.astype(np.float32)
    gu = cv2.filter2D(img, cv2.CV_32F, k.reshape(1, 7), borderType=cv2.BORDER_REFLECT)
    gv = cv2.filter2D(img, cv2.CV_32F, k.reshape(7, 1), borderType=cv2.BORDER_REFLECT)
    return gu, gv


def keep_images(exclude, used, config: FeatureConfig):
    """Per lens of ``used``: the (H, W) float32 0/1 image of the pixels left in when ``exclude``
    (per lens of the full pair, (H, W) bool or None) marks pixels to leave out, grown by
    ``config.exclusion_radius_px()``; None for a lens without exclusion, None for all when nothing
    is excluded."""
    if exclude is None or all(exclude[i] is None for i in used):
        return None
    return [None if exclude[i] is None else keep_image(exclude[i], config) for i in used]


def keep_image(exclude, config: FeatureConfig) -> np.ndarray:
    """One lens's (H, W) float32 0/1 image of the pixels left in when ``exclude`` ((H, W) bool)
    marks pixels to leave out, grown by ``config.exclusion_radius_px()``."""
    r = config.exclusion_radius_px()
    kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)  # the blur and the gradients reach a square
    return 1.0 - cv2.dilate(np.asarray(exclude, np.uint8), kernel).astype(np.float32)


class LensFeature:
    """Precomputed per-lens part of the DH feature: the masked pixels, their normalised
    coordinates and the (ρ-scaled) point interaction rows already moved into the rig frame
    and multiplied by alpha_u / alpha_v (eq. 14), so that one iteration is L = -(gu*A_u + gv*A_v).
    """

    def __init__(self, camera: UnifiedCamera, T_rig_lens: np.ndarray, config: FeatureConfig, mask=None):
        self.camera = camera
        self.config = config
        m = camera.mask(config.border_px) if mask is None else np.asarray(mask, bool) & camera.mask(config.border_px)
        self.mask = m
        self.flat_index = np.flatnonzero(m.ravel())
        u, v = camera.pixel_grid()
        uv = np.stack([u.ravel()[self.flat_index], v.ravel()[self.flat_index]], axis=1)
        xn = camera.pixel_to_normalized(uv)
        self.x = xn[:, 0]
        self.y = xn[:, 1]
        #: ^{ci}V_Theta: rig twist -> lens twist (eq. 17).
        self.V_lens_rig = twist_transform(invert(T_rig_lens))
        # Split L_x = T/rho + W (translation / rotation columns) to support range maps cheaply.
        Lx1, Ly1 = point_interaction_rows(self.x, self.y, camera.xi, 1.0)
        self._Lt = (camera.au * Lx1[:, :3], camera.av * Ly1[:, :3])
        self._Lw = (camera.au * Lx1[:, 3:], camera.av * Ly1[:, 3:])
        self._A_const = self._rig_rows(config.rho_m)
        self._tmp = np.empty((6, self.n_pixels), np.float32)

    @property
    def n_pixels(self) -> int:
        return int(self.flat_index.size)

    def _rig_rows(self, rho):
        """(A_u, A_v), each (6, N) float32: -alpha * L_x row, in the rig frame, at range rho
        (the minus sign of eq. 12 folded in)."""
        rho = np.asarray(rho, dtype=float)
        rho = rho[:, None] if rho.ndim == 1 else rho
        out = []
        for Lt, Lw in zip(self._Lt, self._Lw):
            L = np.concatenate([Lt / rho, Lw], axis=1)  # (N, 6) in the lens frame
            out.append(np.ascontiguousarray(-(L @ self.V_lens_rig).T, dtype=np.float32))
        return tuple(out)

    def intensities(self, image: np.ndarray) -> np.ndarray:
        """The lens's part of s (eq. 7) from a preprocessed image."""
        return image.reshape(-1)[self.flat_index]

    def interaction_T(self, image: np.ndarray, range_m=None, out=None, row_scale=None) -> np.ndarray:
        """(6, N) transposed rows of L_Ici @ ^{ci}V_Theta (eqs. 12-18) at a preprocessed image.

        Args:
            image: preprocessed float32 image.
            range_m: optional (H, W) range map (m); default the constant config.rho_m.
            out: optional (6, N) float32 buffer to write into.
            row_scale: optional (N,) factors on the rows (e.g. robust weights), applied to the
                gradients so that scaled rows cost no extra pass over L.
        """
        gu, gv = image_gradients(image)
        gu = gu.reshape(-1)[self.flat_index]
        gv = gv.reshape(-1)[self.flat_index]
        if row_scale is not None:
            gu = gu * row_scale
            gv = gv * row_scale
        if range_m is None:
            Au, Av = self._A_const
        else:
            Au, Av = self._rig_rows(np.asarray(range_m, dtype=float).reshape(-1)[self.flat_index])
        LT = np.multiply(Au, gu, out=out)
        np.multiply(Av, gv, out=self._tmp)
        LT += self._tmp
        return LT


class DHFeature:
    """The DH photometric feature of eq. 7 for one method (which lenses it stacks).

    Args:
        cameras: (c1, c2) lenses.
        T_rig_lenses: (T_rig_c1, T_rig_c2), each lens's pose in the rig frame F_Theta.
        config: :class:`FeatureConfig`.
        method: 'dhpvs' (both), 'hpvs-c1' or 'hpvs-c2' (one lens, rig frame kept).
    """

    def __init__(self, cameras, T_rig_lenses, config: FeatureConfig = FeatureConfig(), method: str = "dhpvs", masks=None):
        self.config = config
        self.method = method
        self.used = lenses_of(method)
        masks = masks or (None, None)
        self.lenses = [LensFeature(cameras[i], T_rig_lenses[i], config, masks[i]) for i in self.used]

    @property
    def n_pixels(self) -> int:
        return sum(lf.n_pixels for lf in self.lenses)

    def preprocess(self, images) -> list[np.ndarray]:
        """Preprocess the images of the used lenses (images is the full (c1, c2) pair)."""
        return [preprocess(images[i], self.config.blur_sigma_px) for i in self.used]

    def features(self, pre) -> np.ndarray:
        """s (eq. 7): stacked masked intensities of the used lenses, c1 first."""
        return np.concatenate([lf.intensities(img) for lf, img in zip(self.lenses, pre)])

    def keep_rows(self, exclude) -> np.ndarray | None:
        """(N,) float32 row weights, 0 for the pixels ``exclude`` marks (per lens of the full pair,
        (H, W) bool or None), dilated by the config's exclusion radius, else 1; None when nothing is
        excluded."""
        keeps = keep_images(exclude, self.used, self.config)
        if keeps is None:
            return None
        return np.concatenate([np.ones(lf.n_pixels, np.float32) if k is None else k.reshape(-1)[lf.flat_index]
                               for lf, k in zip(self.lenses, keeps)])

    def interaction_T(self, pre, ranges=None, out=None, row_scale=None) -> np.ndarray:
        """L_Theta transposed, (6, N) float32 (eq. 19); ``ranges`` is None or the full
        (c1, c2) pair of range maps; ``out`` an optional (6, N) float32 buffer; ``row_scale``
        optional (N,) factors on the rows (see LensFeature.interaction_T)."""
        rs = [None] * len(self.lenses) if ranges is None else [ranges[i] for i in self.used]
        if out is None:
            out = np.empty((6, self.n_pixels), np.float32)
        i = 0
        for lf, img, r in zip(self.lenses, pre, rs):
            n = lf.n_pixels
            lf.interaction_T(img, r, out=out[:, i : i + n], row_scale=None if row_scale is None else row_scale[i : i + n])
            i += n
        return out
