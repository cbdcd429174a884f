"""An analytic test world that needs no PyBullet: the rig inside a box room whose walls carry a
smooth solid texture, imaged exactly by ray casting in numpy.

The texture is a sum of 3D sinusoids with a falling (≈ 1/f) amplitude spectrum, so images are
smooth at the pixel scale (gradients well defined) yet rich at several scales. Because every pixel
is computed exactly, finite differences of images under small rig motions test the interaction
matrix without renderer artefacts, and the world doubles as a fast free-flying plant's camera.
"""

from __future__ import annotations

import numpy as np

from twin.camera import UnifiedCamera
from twin.geometry import transform_points
from twin.records import LensImage


class AnalyticBoxWorld:
    """An axis-aligned box room [lo, hi] (m) with a seeded solid texture on its walls.

    Args:
        lo, hi: opposite corners of the room (m).
        seed: texture seed.
        n_waves: number of sinusoids.
        wavelengths_m: (shortest, longest) wavelength (m); amplitudes fall as 1/f.
    """

    def __init__(self, lo=(-3.0, -2.5, 0.0), hi=(3.0, 2.5, 3.0), seed: int = 0, n_waves: int = 48,
                 wavelengths_m=(0.25, 4.0)):
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        rng = np.random.default_rng(seed)
        lam = np.exp(rng.uniform(np.log(wavelengths_m[0]), np.log(wavelengths_m[1]), n_waves))
        dirs = rng.normal(size=(n_waves, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        self.k = dirs * (2 * np.pi / lam)[:, None]  # wave vectors (rad/m)
        self.phase = rng.uniform(0, 2 * np.pi, n_waves)
        amp = lam / lam.max()  # 1/f amplitude spectrum
        self.amp = 70.0 * amp / np.sqrt(np.sum(amp**2) / 2)  # ~70 grey levels std

    def texture(self, X_world: np.ndarray) -> np.ndarray:
        """Grey level (0-255) of the solid texture at world points (N, 3)."""
        return np.clip(128.0 + np.sin(X_world @ self.k.T + self.phase) @ self.amp, 0.0, 255.0)

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Distance along unit rays (N, 3) from an origin inside the box to its walls."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t_hi = (self.hi - origin) / dirs
            t_lo = (self.lo - origin) / dirs
        t = np.where(dirs > 0, t_hi, np.where(dirs < 0, t_lo, np.inf))
        return np.min(t, axis=1)

    def render_lens(self, camera: UnifiedCamera, T_world_lens: np.ndarray, border: int = 0) -> LensImage:
        """Exact UCM image of the room from a lens pose (pixels outside the model's domain are 0)."""
        u, v = camera.pixel_grid()
        Xs = camera.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
        ok = np.isfinite(Xs[:, 0])
        img = np.zeros(u.size)
        rng_m = np.zeros(u.size)
        o = np.asarray(T_world_lens, dtype=float)[:3, 3]
        if np.any(np.asarray(o) <= self.lo) or np.any(np.asarray(o) >= self.hi):
            raise ValueError(f"lens centre {o} is outside the analytic room [{self.lo}, {self.hi}]")
        d = Xs[ok] @ np.asarray(T_world_lens)[:3, :3].T
        t = self.cast(o, d)
        img[ok] = self.texture(o + t[:, None] * d)
        rng_m[ok] = t
        shape = u.shape
        return LensImage(img.reshape(shape).astype(np.float32), camera.mask(border), rng_m.reshape(shape).astype(np.float32))

    def render(self, cameras, T_world_lenses) -> list[LensImage]:
        """Both lenses' images (the DH acquisition of eq. 2)."""
        return [self.render_lens(c, T) for c, T in zip(cameras, T_world_lenses)]

    def acquire(self, rig, T_world_rig: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The DH acquisition of a rig (``twin.calib`` rig: cameras, T_flange_camera) at a rig
        pose: ([image_c1, image_c2], [range_c1, range_c2])."""
        lens = self.render(rig.cameras, lens_poses(T_world_rig, rig.T_flange_camera))
        return [x.image for x in lens], [x.range_m for x in lens]

    def contains(self, p_world, clearance: float = 0.0) -> bool:
        p = np.asarray(p_world, dtype=float)
        return bool(np.all(p > self.lo + clearance) and np.all(p < self.hi - clearance))


def lens_poses(T_world_rig: np.ndarray, T_rig_lenses) -> list[np.ndarray]:
    """T_world_lens for each lens from the rig pose."""
    return [np.asarray(T_world_rig) @ T for T in T_rig_lenses]


__all__ = ["AnalyticBoxWorld", "lens_poses", "transform_points"]
