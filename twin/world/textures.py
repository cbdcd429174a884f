"""Procedural, deterministic, tileable textures with natural-image-like statistics.

Why: photometric visual servoing converged in the feasibility study only on low-frequency-dominated,
multi-scale content (docs/scenes.md), and TinyRenderer samples textures nearest-neighbour
without mip-mapping, so every texture here is

* **low-frequency dominated**: a Gaussian random field synthesised in the Fourier domain with
  amplitude ``|F(f)| ~ f**-slope`` (slope ~ 1.8-2.3), plus a few large soft-edged shapes
  (blotches, panels, stripes). Surfaces are smooth, as painted walls and floors are: the image's
  multi-scale structure comes from the objects and their edges, not from surface grain. Version 1
  (slope 1.0-1.5, 1/f surface detail down to the texel) narrowed the convergence domain: measured
  on real experiment 6 in the hall (free-flying DHPVS: 468 mm / 59 deg left after 600 iterations
  against 1.3 mm / 0.02 deg with these spectra; see README, "Scene content");
* **pre-blurred** with a Gaussian of ``blur_px`` texels (8 by default; done in the Fourier domain);
* **tileable**: everything is periodic on the texture torus (FFT synthesis, shapes drawn with
  wrapped coordinates, periodic blur), so a texture repeats without seams through UVs > 1;
* **deterministic**: a pure function of ``(seed, kind, size, blur_px, detail)`` and
  :data:`TEXTURE_VERSION` (one ``numpy.random.Generator`` seeded from those; no global state).

Surface detail (``detail``, a scene's ``texture_detail``): 0 is the spectra above; 1 is version 1's
natural-image statistics, every kind with its version-1 luminance slope and pre-blur
(:data:`V1_SLOPE`, :data:`V1_BLUR_PX`: slopes 0.8 lower, blurs of 2-8 texels); values between
interpolate both linearly. The generator is otherwise the same, so ``detail = 1`` gives version
1's textures and ``detail = 0`` takes the code path of before: the same textures bit for bit,
under the same cache keys.

Textures are cached as PNG files (lossless) under ``$TWIN_CACHE_DIR/textures`` or
``~/.cache/twin/textures``, keyed by a hash of the parameters and the version string, written
atomically (temporary file + ``os.replace``) so that concurrent processes can race safely.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

#: Bump when the generator changes: it is part of every cache key.
TEXTURE_VERSION = "twin-tex-2"
@dataclass(frozen=True)
class TextureKind:
    """Parameters of one texture family.

    Attributes:
        colors: two base RGB colours mixed by a low-frequency field.
        slope: amplitude spectrum exponent of the luminance field (|F| ~ f^-slope).
        lum_std: standard deviation of the luminance modulation (relative, ~ grey levels / 128).
        aniso: > 1 stretches features along the texture u axis (grain, brushed metal).
        n_shapes: number of large soft shapes; shape_size: their size range (fraction of the tile).
        shape_contrast: relative brightness change of a shape (+/-).
        shape_colors: if True shapes take random saturated colours (posters).
        stripes: if > 0, that many vertical stripes of random colour (book spines).
        blur_px: default Gaussian pre-blur (texels).
        highlights: number of bright soft blobs baked in (fake view-independent specular).
    """

    colors: tuple
    slope: float = 2.0
    lum_std: float = 0.22
    aniso: float = 1.0
    n_shapes: int = 6
    shape_size: tuple = (0.12, 0.45)
    shape_contrast: float = 0.25
    shape_colors: bool = False
    stripes: int = 0
    blur_px: float = 8.0
    highlights: int = 0


#: The texture families. Colours are sRGB 0-255.
KINDS: dict[str, TextureKind] = {
    "wall": TextureKind(colors=((196, 190, 178), (166, 170, 174)), slope=2.05, lum_std=0.20, n_shapes=7,
                        shape_contrast=0.22),
    "ceiling": TextureKind(colors=((210, 208, 202), (186, 186, 182)), slope=2.10, lum_std=0.15, n_shapes=5,
                           shape_contrast=0.15),
    "floor": TextureKind(colors=((132, 126, 116), (98, 102, 108)), slope=1.95, lum_std=0.28, n_shapes=8,
                         shape_contrast=0.3),
    "concrete": TextureKind(colors=((150, 148, 142), (120, 122, 124)), slope=1.90, lum_std=0.25, n_shapes=6,
                            shape_contrast=0.25),
    "wood": TextureKind(colors=((160, 112, 70), (112, 74, 44)), slope=2.00, lum_std=0.25, aniso=6.0, n_shapes=3,
                        shape_contrast=0.2),
    "fabric": TextureKind(colors=((96, 112, 150), (140, 90, 80)), slope=1.90, lum_std=0.25, n_shapes=6,
                          shape_contrast=0.3),
    "poster": TextureKind(colors=((220, 210, 190), (60, 90, 140)), slope=1.80, lum_std=0.25, n_shapes=14,
                          shape_size=(0.1, 0.5), shape_contrast=0.5, shape_colors=True),
    "books": TextureKind(colors=((150, 60, 50), (50, 80, 130)), slope=2.00, lum_std=0.12, n_shapes=0,
                         stripes=28),
    "metal": TextureKind(colors=((150, 156, 166), (96, 102, 112)), slope=2.00, lum_std=0.22, aniso=10.0, n_shapes=4,
                         shape_contrast=0.2, highlights=5),
    "glass": TextureKind(colors=((176, 196, 206), (140, 160, 176)), slope=2.15, lum_std=0.12, aniso=3.0, n_shapes=5,
                         shape_size=(0.05, 0.2), shape_contrast=0.15, highlights=3),
    "foliage": TextureKind(colors=((60, 110, 50), (30, 70, 35)), slope=1.80, lum_std=0.35, n_shapes=12,
                           shape_size=(0.06, 0.25), shape_contrast=0.4),
    "lamp": TextureKind(colors=((248, 248, 244), (238, 238, 236)), slope=2.30, lum_std=0.03, n_shapes=0),
    "skin": TextureKind(colors=((204, 164, 134), (176, 134, 110)), slope=2.10, lum_std=0.12, n_shapes=3,
                        shape_contrast=0.15),
    "dark": TextureKind(colors=((70, 72, 78), (46, 48, 54)), slope=2.00, lum_std=0.25, n_shapes=4,
                        shape_contrast=0.25),
}


#: Version 1's luminance slope and pre-blur (texels) per kind: ``detail = 1``.
V1_SLOPE = {"wall": 1.25, "ceiling": 1.3, "floor": 1.15, "concrete": 1.1, "wood": 1.2, "fabric": 1.1, "poster": 1.0,
            "books": 1.2, "metal": 1.2, "glass": 1.35, "foliage": 1.0, "lamp": 1.5, "skin": 1.3, "dark": 1.2}
V1_BLUR_PX = {"wall": 5.0, "ceiling": 6.0, "floor": 4.0, "concrete": 4.0, "wood": 3.0, "fabric": 3.0, "poster": 3.0,
              "books": 2.0, "metal": 3.0, "glass": 6.0, "foliage": 2.0, "lamp": 8.0, "skin": 4.0, "dark": 4.0}


def detail_params(kind: str, detail: float, blur_px: float | None = None) -> tuple[float, float]:
    """(luminance slope, pre-blur in texels) of ``kind`` at surface detail ``detail`` in [0, 1]:
    linear from the kind's own (0) to version 1's (1); an explicit ``blur_px`` is scaled by the
    same factor as the kind's blur."""
    d = float(detail)
    if not (0.0 <= d <= 1.0):
        raise ValueError(f"detail: expected a number in [0, 1], got {detail!r}")
    k = KINDS[kind]
    slope = (1.0 - d) * k.slope + d * V1_SLOPE[kind]
    blur = (1.0 - d) * k.blur_px + d * V1_BLUR_PX[kind]
    if blur_px is not None:
        blur = float(blur_px) * blur / k.blur_px if k.blur_px > 0 else float(blur_px)
    return slope, blur


def _rng(seed: int, kind: str, size: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(kind.encode()), int(size)]))


def _spectral_field(rng: np.random.Generator, size: int, slope: float, aniso: float = 1.0, fmin: float = 1.0) -> np.ndarray:
    """Periodic Gaussian random field with amplitude spectrum ~ f^-slope (unit std, float64)."""
    fy = np.fft.fftfreq(size) * size  # rows (v)
    fx = np.fft.rfftfreq(size) * size  # columns (u)
    f = np.hypot(fx[None, :] * aniso, fy[:, None])
    amp = np.where(f >= fmin, 1.0 / np.maximum(f, fmin) ** slope, 0.0)
    z = (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape)) * amp
    x = np.fft.irfft2(z, s=(size, size))
    s = x.std()
    return x / s if s > 0 else x


def _periodic_blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur on the torus (H, W, C) by multiplication in the Fourier domain."""
    if sigma_px <= 0:
        return img
    h, w = img.shape[:2]
    fy = np.fft.fftfreq(h)
    fx = np.fft.rfftfreq(w)
    g = np.exp(-2.0 * np.pi**2 * sigma_px**2 * (fy[:, None] ** 2 + fx[None, :] ** 2))
    out = np.empty_like(img)
    for c in range(img.shape[2]):
        out[..., c] = np.fft.irfft2(np.fft.rfft2(img[..., c]) * g, s=(h, w))
    return out


def _wrapped(coord: np.ndarray, centre: float) -> np.ndarray:
    """Signed distance on the unit circle (periodic coordinate in [0, 1))."""
    return (coord - centre + 0.5) % 1.0 - 0.5


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _random_color(rng: np.random.Generator) -> np.ndarray:
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(90, 220), rng.uniform(90, 235)]]], dtype=np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(float)


def make_texture(seed: int, size: int = 512, kind: str = "wall", blur_px: float | None = None,
                 detail: float = 0.0, gain: float = 1.0) -> np.ndarray:
    """A tileable natural-image-like texture.

    Args:
        seed: any integer; the texture is a pure function of (seed, kind, size, blur_px, detail).
        size: texture side (texels).
        kind: one of :data:`KINDS` (wall, ceiling, floor, concrete, wood, fabric, poster, books,
            metal, glass, foliage, lamp, skin, dark).
        blur_px: Gaussian pre-blur in texels (default: the kind's ``blur_px``).
        detail: surface detail in [0, 1] (module docstring): 0 the kind's spectrum and blur.
        gain: brightness factor on the whole texture (a scene's bright or dark wall panels).

    Returns:
        (size, size, 3) uint8 RGB array; row 0 is the top of the image (texture v = 0 in PyBullet
        after its vertical flip on upload -- irrelevant for tiling).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown texture kind {kind!r}; known: {', '.join(sorted(KINDS))}")
    if not (isinstance(size, (int, np.integer)) and size >= 8):
        raise ValueError(f"size must be an integer >= 8, got {size!r}")
    k = KINDS[kind]
    blur = k.blur_px if blur_px is None else float(blur_px)
    slope = k.slope
    if detail:
        slope, blur = detail_params(kind, detail, blur_px)
    rng = _rng(seed, kind, size)
    n = int(size)
    yy, xx = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")

    # Base colour: two palette colours (jittered per seed) mixed by a very low-frequency field.
    c1 = np.asarray(k.colors[0], float) * rng.uniform(0.9, 1.1) * rng.uniform(0.97, 1.03, 3)
    c2 = np.asarray(k.colors[1], float) * rng.uniform(0.9, 1.1) * rng.uniform(0.97, 1.03, 3)
    mix = _smoothstep(0.5 + 0.35 * _spectral_field(rng, n, 2.0, k.aniso))
    rgb = c1[None, None, :] * (1.0 - mix[..., None]) + c2[None, None, :] * mix[..., None]

    if k.stripes > 0:
        # Book spines: vertical bands of random colour and width (periodic in u).
        edges = np.sort(rng.uniform(0.0, 1.0, k.stripes))
        cols = np.array([_random_color(rng) for _ in range(k.stripes)])
        idx = np.searchsorted(edges, xx[0], side="right") % k.stripes
        band = cols[idx][None, :, :]
        # Shelf-height variation of the spines: some bands end below the top.
        tops = rng.uniform(0.0, 0.25, k.stripes)[idx][None, :]
        rgb = np.where((yy >= tops)[..., None], band, rgb * 0.45)

    # Multi-scale luminance modulation (1/f field).
    lum = k.lum_std * _spectral_field(rng, n, slope, k.aniso)

    # Large soft shapes on the torus: ellipses and rotated rectangles.
    for _ in range(k.n_shapes):
        cx, cy = rng.uniform(0, 1, 2)
        sx, sy = rng.uniform(*k.shape_size, 2) / 2.0
        ang = rng.uniform(0, np.pi)
        dx, dy = _wrapped(xx, cx), _wrapped(yy, cy)
        ca, sa = np.cos(ang), np.sin(ang)
        ux, uy = ca * dx + sa * dy, -sa * dx + ca * dy
        soft = rng.uniform(0.05, 0.3)
        if rng.uniform() < 0.5:
            d = np.sqrt((ux / sx) ** 2 + (uy / sy) ** 2)  # ellipse: 1 on the boundary
        else:
            d = np.maximum(np.abs(ux) / sx, np.abs(uy) / sy)  # rectangle
        alpha = 1.0 - _smoothstep((d - (1.0 - soft)) / (2 * soft))
        if k.shape_colors:
            col = _random_color(rng)
            rgb = rgb * (1.0 - alpha[..., None]) + col[None, None, :] * alpha[..., None]
        else:
            lum = lum + alpha * k.shape_contrast * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)

    for _ in range(k.highlights):
        cx, cy = rng.uniform(0, 1, 2)
        sx, sy = rng.uniform(0.03, 0.12, 2)
        d2 = (_wrapped(xx, cx) / sx) ** 2 + (_wrapped(yy, cy) / sy) ** 2
        lum = lum + rng.uniform(0.4, 0.8) * np.exp(-0.5 * d2)

    img = rgb * (1.0 + lum[..., None])
    if gain != 1.0:
        img = img * float(gain)
    img = _periodic_blur(img, blur)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def cache_dir(what: str = "textures") -> Path:
    """``$TWIN_CACHE_DIR/<what>`` or ``~/.cache/twin/<what>`` (created if missing)."""
    root = os.environ.get("TWIN_CACHE_DIR")
    d = Path(root) / what if root else Path.home() / ".cache" / "twin" / what
    d.mkdir(parents=True, exist_ok=True)
    return d


def write_shared(path: Path, write) -> Path:
    """Create ``path`` (in a cache directory) by ``write(tmp_path)`` on a private temporary file
    renamed into place atomically: concurrent writers of identical contents race harmlessly."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def texture_key(seed: int, kind: str, size: int = 512, blur_px: float | None = None, detail: float = 0.0,
                gain: float = 1.0) -> str:
    """Hash of the generator parameters and :data:`TEXTURE_VERSION` (the cache key; ``detail`` 0
    and ``gain`` 1 keep the keys textures had before they existed)."""
    params = {"v": TEXTURE_VERSION, "seed": int(seed), "kind": kind, "size": int(size),
              "blur_px": None if blur_px is None else float(blur_px), "kind_params": repr(KINDS.get(kind))}
    if detail:
        params["detail"] = float(detail)
    if gain != 1.0:
        params["gain"] = float(gain)
    return hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


def texture_file(seed: int, kind: str = "wall", size: int = 512, blur_px: float | None = None,
                 detail: float = 0.0, gain: float = 1.0) -> Path:
    """Path of the cached PNG of :func:`make_texture` (generated on first use).

    Safe under concurrency: each writer writes a private temporary file in the cache directory and
    renames it into place atomically; identical contents make the race harmless.
    """
    d = cache_dir()
    path = d / f"{kind}-s{int(seed)}-{int(size)}-{texture_key(seed, kind, size, blur_px, detail, gain)}.png"
    if path.exists():
        return path
    img = make_texture(seed, size, kind, blur_px, detail, gain)

    def write(tmp):
        if not cv2.imwrite(tmp, cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
            raise OSError(f"cannot write texture {tmp}")
    return write_shared(path, write)


def radial_power_spectrum(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radially averaged power spectrum of a (H, W[, 3]) image's grey levels (ITU-R 601).

    Returns:
        (f, P): integer frequencies 1 .. min(H, W)//2 (cycles per image) and the mean power there.
    """
    g = np.asarray(img, float)
    if g.ndim == 3:
        g = g[..., :3] @ np.array([0.299, 0.587, 0.114])
    g = g - g.mean()
    F = np.abs(np.fft.fft2(g)) ** 2
    h, w = g.shape
    fy = np.fft.fftfreq(h) * h
    fx = np.fft.fftfreq(w) * w
    r = np.rint(np.hypot(fy[:, None], fx[None, :])).astype(int)
    nmax = min(h, w) // 2
    sums = np.bincount(r.ravel(), F.ravel(), minlength=nmax + 1)
    cnt = np.bincount(r.ravel(), minlength=nmax + 1)
    f = np.arange(1, nmax + 1)
    return f, sums[1 : nmax + 1] / np.maximum(cnt[1 : nmax + 1], 1)
