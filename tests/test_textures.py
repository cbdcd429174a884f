"""Procedural textures: deterministic from the seed, tileable, natural-image-like spectrum, cached
atomically."""

import multiprocessing as mp

import cv2
import numpy as np
import pytest

from twin.world.textures import KINDS, make_texture, radial_power_spectrum, texture_file

SIZE = 256


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TWIN_CACHE_DIR", str(tmp_path))
    return tmp_path


def test_deterministic_from_seed():
    a = make_texture(7, SIZE, "wall")
    b = make_texture(7, SIZE, "wall")
    c = make_texture(8, SIZE, "wall")
    assert a.dtype == np.uint8 and a.shape == (SIZE, SIZE, 3)
    assert np.array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 5.0
    # kinds are independent streams too
    assert not np.array_equal(make_texture(7, SIZE, "floor"), a)


@pytest.mark.parametrize("kind", sorted(k for k in KINDS if k != "lamp"))
def test_power_spectrum_is_low_frequency_dominated(kind):
    """Radially averaged power falls with frequency, in the band below the 8-texel pre-blur
    cut-off (power halves near 8.5 cycles per 512 texels), with a log-log slope steeper than
    natural images' -2: surfaces are smooth (amplitude slope ~2 -> power ~f^-4) and the scene's
    structure comes from its objects (twin-tex-2; see textures.py)."""
    img = make_texture(3, 512, kind)
    f, P = radial_power_spectrum(img)
    band = (f >= 2) & (f <= 8)
    slope = np.polyfit(np.log(f[band]), np.log(P[band]), 1)[0]
    assert -6.0 < slope < -2.5, f"{kind}: spectral slope {slope:.2f}"
    # low frequencies dominate: octave powers decrease (down to 32-64 cycles, where the blurred
    # texture reaches the 8-bit quantisation floor)
    octaves = [P[(f >= lo) & (f < 2 * lo)].mean() for lo in (2, 4, 8, 16, 32)]
    assert all(a > b for a, b in zip(octaves, octaves[1:])), octaves
    # enough contrast to servo on
    grey = img.astype(float) @ np.array([0.299, 0.587, 0.114])
    assert grey.std() > 12.0


def test_tileable():
    """Wrap-around differences are no larger than interior neighbour differences."""
    img = make_texture(5, SIZE, "floor").astype(float)
    inner = np.abs(np.diff(img, axis=1)).mean()
    wrap = np.abs(img[:, 0] - img[:, -1]).mean()
    assert wrap < 2.0 * inner + 0.5
    inner_v = np.abs(np.diff(img, axis=0)).mean()
    wrap_v = np.abs(img[0] - img[-1]).mean()
    assert wrap_v < 2.0 * inner_v + 0.5


def test_unknown_kind():
    with pytest.raises(ValueError, match="unknown texture kind"):
        make_texture(0, SIZE, "marble")


def test_texture_file_cached_and_lossless(cache):
    path = texture_file(11, "poster", SIZE)
    assert path.parent == cache / "textures" and path.suffix == ".png"
    mtime = path.stat().st_mtime_ns
    again = texture_file(11, "poster", SIZE)
    assert again == path and path.stat().st_mtime_ns == mtime
    png = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    assert np.array_equal(png, make_texture(11, SIZE, "poster"))
    assert texture_file(12, "poster", SIZE) != path


def _make(args):
    seed, kind = args
    return str(texture_file(seed, kind, SIZE))


def test_texture_file_concurrent_writers(cache):
    """Two processes generating the same texture at once both get the same complete file."""
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        paths = pool.map(_make, [(21, "wood"), (21, "wood")])
    assert paths[0] == paths[1]
    leftovers = [p for p in (cache / "textures").iterdir() if p.name.startswith(".")]
    assert leftovers == []
    png = cv2.cvtColor(cv2.imread(paths[0]), cv2.COLOR_BGR2RGB)
    assert np.array_equal(png, make_texture(21, SIZE, "wood"))
