"""Dual-fisheye rendering with PyBullet's TinyRenderer: cube faces -> UCM images.

For each lens the scene is rendered from the lens centre into perspective tiles, each a part of
one of the six cube faces around the lens frame, through off-axis frusta covering only the rays
that the fisheye image needs (out to ``render_fov_deg``). The tiles are converted to grey levels
into one float32 atlas, and one ``cv2.remap`` with maps precomputed from the UCM model
(``UnifiedCamera.unproject``) produces the fisheye image.

Facts this relies on (``facts/toolchain.md`` and the TinyRenderer sources):

* TinyRenderer samples pixel column ``i`` of a ``w``-wide image at NDC ``x = 2 i / w - 1`` and
  row ``j`` at NDC ``y = 2 (h - 1 - j) / h - 1`` (integer sample positions, rows top-down), so
  the frusta are placed to put sample ``i`` exactly on the planned face-plane coordinate.
* Its lighting is ``c = ambient * t + (diffuse * max(0, n.l) + specular * max(0, r_z)^2) * t *
  light_color`` (t the texel colour, r the reflected light direction's *world* z): every term
  is view-independent, so a static scene keeps its brightness when the camera moves, and cube
  faces join without seams. Light settings persist inside a client: every call passes them all.
* The depth buffer is the OpenGL one, d = (1/n - 1/z) / (1/n - 1/f), z along the tile's axis.
* TinyRenderer's output is not always a pure function of its inputs: it also depends on the parity
  of the number of getCameraImage calls made before in the same client (measured: identical calls
  in a row alternate between two images; a call in another client changes nothing; a pair of calls
  in between changes nothing). It shows rarely: in 3 of 4,460 (state, tile) renders of a
  446-iteration exp5 run in the lab, as 1 px differing by 1 DN -- enough to make a 1-process run
  and a 2-worker run part after 220 iterations. ``history_guard`` (default on) pins the parity:
  every lens render starts at an even count of calls in its client (a 1 x 1 call that sees
  nothing when the count is odd, ~0.5 ms, about once per lens), so tile k of a lens is always
  rendered at parity k mod 2. The count is kept by :func:`twin.world.client.camera_image`, which
  every call here goes through; a client must be opened with
  :func:`twin.world.client.connect_direct` (count 0) and get no other getCameraImage calls.

Grey levels: ITU-R BT.601 luma weights :data:`GREY_WEIGHTS` applied to R, G, B in float32 (no
gamma handling), 0-255.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from dataclasses import asdict, dataclass

import cv2
import numpy as np
import pybullet as p

from twin.world.client import camera_calls, camera_image, connect_direct, disconnect

#: ITU-R BT.601 luma weights for R, G, B.
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114], dtype=np.float32)

#: Cost of one getCameraImage call in rendered-pixel equivalents, used to decide whether splitting
#: a partial side face into several tiles pays. Measured: ~0.2 ms per call in a bare room, ~0.5 ms
#: in the lab, +0.6 ms with the arm (TinyRenderer transforms every triangle of the world on every
#: call), at ~0.3-0.5 us per rendered pixel. With these costs one tile per face is always best.
CALL_OVERHEAD_PX = 1500

# Cube faces around a lens frame (z optical axis, x along +u, y along +v):
# name -> (forward, right, down) unit vectors in the lens frame; right x down = forward.
_FACES = (
    ("front", (0, 0, 1), (1, 0, 0), (0, 1, 0)),
    ("right", (1, 0, 0), (0, 0, -1), (0, 1, 0)),
    ("left", (-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    ("down", (0, 1, 0), (1, 0, 0), (0, 0, -1)),
    ("up", (0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ("back", (0, 0, -1), (-1, 0, 0), (0, 1, 0)),
)


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LightSettings:
    """TinyRenderer's single directional light plus ambient term (all passed on every call).

    Attributes:
        direction: direction *towards* the light in the world frame (normalised by TinyRenderer).
        color: RGB multiplier of the diffuse and specular terms (not of the ambient term).
        ambient, diffuse, specular: coefficients (see the module docstring for the formula).
        shadow: shadow mapping (2.5x slower and shadow acne: off by default).
        distance: light distance, used only by the shadow map.
    """

    direction: tuple = (0.35, 0.25, 0.9)
    color: tuple = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.5
    specular: float = 0.0
    shadow: bool = False
    distance: float = 10.0

    def __post_init__(self):
        object.__setattr__(self, "direction", tuple(float(x) for x in self.direction))
        object.__setattr__(self, "color", tuple(float(x) for x in self.color))
        if len(self.direction) != 3 or not np.any(self.direction):
            raise ValueError(f"light direction must be a non-zero 3-vector, got {self.direction}")
        if len(self.color) != 3:
            raise ValueError(f"light color must be an RGB triple, got {self.color}")
        for k in ("ambient", "diffuse", "specular"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"light {k} must be >= 0, got {getattr(self, k)}")

    def pybullet_kwargs(self) -> dict:
        """Every light argument of ``getCameraImage``."""
        return dict(
            lightDirection=list(self.direction),
            lightColor=list(self.color),
            lightDistance=float(self.distance),
            lightAmbientCoeff=float(self.ambient),
            lightDiffuseCoeff=float(self.diffuse),
            lightSpecularCoeff=float(self.specular),
            shadow=int(bool(self.shadow)),
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["direction"], d["color"] = list(self.direction), list(self.color)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "LightSettings":
        return cls(**d)


@dataclass(frozen=True)
class RenderSettings:
    """Renderer configuration (record :meth:`to_dict` with every run).

    Attributes:
        renderer: 'tiny' (PyBullet ER_TINY_RENDERER, CPU, deterministic; the default) or 'gl' (the
            same world drawn with OpenGL through moderngl on EGL, :mod:`twin.world.gl_renderer`;
            needs ``pip install 'twin[gl]'`` and an EGL driver; shadows unsupported).
        light: the default :class:`LightSettings` (used when ``render(light=None)``); a mapping
            of its fields is accepted.
        near_m, far_m: clipping planes of every tile (near >= 5 mm; the camera body must stay
            behind the lens planes or nearer than near_m).
        render_fov_deg: full angle around the optical axis out to which the cube tiles are rendered
            (>= the lens fov, so that blur and gradients near the image circle see content). The
            default 202 deg renders 5.5 deg (~6 px at W = 200, ~9 px at W = 300) past the 191 deg
            circle: the 3 px mask border, a 7-tap derivative and a 5x5 pre-blur need ~5 px.
        face_scale: cube-face resolution relative to the fisheye centre, face px across 90 deg
            F = round(face_scale * 2 * max(au, av) / (1 + xi)). Default 0.9: a cube face already
            samples its edges up to 2x denser than its centre, and the image error against a 2x
            supersampled render (face_scale 2) is set by TinyRenderer's un-antialiased texture
            lookups, not by F -- measured in the lab with the arm at W = 200 (rms over the 191 deg
            masks, after the 1 px pre-blur): 2.43 DN at 1.0, 2.16 at 0.9, 2.33 at 0.85, 2.51 at
            0.8, 2.80 at 0.7 (image gradient rms 6.6 DN/px), for 49.6 / 41.8 / 38.3 / 35.0 / 28.8
            ms per pair. 0.9 is the most faithful of these and 16 % cheaper than 1.0; 0.85 and
            below fail the 1 px corner-geometry test (tests/test_renderer.py: 1.01-1.14 px).
        history_guard: start every lens render at an even count of camera calls in the client,
            so that an image depends only on the state and not on the calls made before it
            (module doc). Off only to measure the effect.
    """

    renderer: str = "tiny"
    light: LightSettings = LightSettings()
    near_m: float = 0.02
    far_m: float = 60.0
    render_fov_deg: float = 202.0
    face_scale: float = 0.9
    history_guard: bool = True

    def __post_init__(self):
        if isinstance(self.light, dict):
            object.__setattr__(self, "light", LightSettings(**self.light))
        if not isinstance(self.light, LightSettings):
            raise ValueError(f"light must be LightSettings or a mapping of its fields, got {self.light!r}")
        if self.renderer not in ("tiny", "gl"):
            raise ValueError(f"renderer must be 'tiny' (ER_TINY_RENDERER) or 'gl' (OpenGL), got {self.renderer!r}")
        if self.renderer == "gl" and self.light.shadow:
            raise ValueError("renderer 'gl' draws no shadows: light.shadow must be false")
        if not 0.005 <= self.near_m < self.far_m:
            raise ValueError(f"need 0.005 <= near_m < far_m, got near {self.near_m}, far {self.far_m}")
        if not 0.0 < self.render_fov_deg < 360.0:
            raise ValueError(f"render_fov_deg must be in (0, 360), got {self.render_fov_deg}")
        if not 0.1 <= self.face_scale <= 8.0:
            raise ValueError(f"face_scale must be in [0.1, 8], got {self.face_scale}")
        if not isinstance(self.history_guard, bool):
            raise ValueError(f"history_guard must be true or false, got {self.history_guard!r}")

    def with_light(self, light: LightSettings) -> "RenderSettings":
        """A copy whose default light is ``light``."""
        from dataclasses import replace

        return replace(self, light=light)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["light"] = self.light.to_dict()
        d["pybullet_renderer"] = "ER_TINY_RENDERER" if self.renderer == "tiny" else None
        d["grey_weights"] = GREY_WEIGHTS.tolist()
        d["pybullet_version"] = p.getAPIVersion()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RenderSettings":
        keys = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in keys})


@dataclass
class LensImage:
    """One rendered fisheye acquisition.

    Attributes:
        image: (H, W) float32 grey levels 0-255 (0 where there is no content).
        mask: (H, W) bool, the camera's validity mask (191 deg circle minus border) where the maps
            have content.
        range_m: (H, W) float32 distance from the lens centre to the surface along each pixel's ray
            (m), NaN where no surface was hit; None unless requested.
    """

    image: np.ndarray
    mask: np.ndarray
    range_m: np.ndarray | None = None


# --------------------------------------------------------------------------------------------
# Planning: which tiles to render for one camera, and the remap tables
# --------------------------------------------------------------------------------------------


@dataclass
class _Tile:
    face: str
    R_lens_eye: np.ndarray  # columns: eye x (right), eye y (up), eye z (backwards) in the lens frame
    width: int
    height: int
    proj: list  # column-major OpenGL projection matrix
    x0: int  # atlas offset
    y0: int
    norm: np.ndarray  # (h, w) float32 sqrt(1 + a^2 + b^2): range = eye depth * norm


@dataclass
class _LensPlan:
    tiles: list
    atlas_shape: tuple
    map1: np.ndarray
    map2: np.ndarray
    content: np.ndarray  # (H, W) bool
    face_px: int
    pixels: int  # rendered pixels per lens


def _frustum(l, r, b, t, n, f) -> list:
    P = np.array(
        [
            [2 * n / (r - l), 0, (r + l) / (r - l), 0],
            [0, 2 * n / (t - b), (t + b) / (t - b), 0],
            [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
            [0, 0, -1, 0],
        ]
    )
    return P.T.ravel().tolist()


def _partition(lo: np.ndarray, hi: np.ndarray, pad_rows: int, pad_cols: int, overhead: float):
    """Split consecutive rows (each needing columns lo[j]..hi[j], or none if lo > hi) into strips
    minimising sum(rendered px) + overhead * strips (dynamic programming over the strip ends).
    Returns ([(j0, j1)] inclusive base rows of the non-empty strips, total cost)."""
    n = len(lo)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    empty = lo > hi
    lo_f = np.where(empty, np.inf, lo)
    hi_f = np.where(empty, -np.inf, hi)
    best = np.full(n + 1, np.inf)
    best[0] = 0.0
    arg = np.zeros(n + 1, dtype=int)
    for j1 in range(n):
        # strips j0..j1 for every j0 <= j1 at once: running min/max from j1 down to j0
        cmin = np.minimum.accumulate(lo_f[j1::-1])[::-1]
        cmax = np.maximum.accumulate(hi_f[j1::-1])[::-1]
        rows = j1 - np.arange(j1 + 1) + 1 + pad_rows
        width = cmax - cmin + 1 + pad_cols
        cost = np.where(cmax < cmin, best[: j1 + 1], best[: j1 + 1] + rows * width + overhead)
        k = int(np.argmin(cost))
        best[j1 + 1], arg[j1 + 1] = cost[k], k
    strips, j = [], n
    while j > 0:
        j0 = arg[j]
        if np.any(~empty[j0:j]):
            strips.append((j0, j - 1))
        j = j0
    return strips[::-1], best[n]


def plan_lens(camera, settings: RenderSettings, overhead_px: float = CALL_OVERHEAD_PX, faces=None) -> _LensPlan:
    """Tiles and remap tables for one camera (pure function of the camera and the settings).

    Every fisheye pixel within ``render_fov_deg / 2`` of the optical axis is assigned to the cube
    face with the largest forward component of its ray; each face is rendered as one or more
    off-axis tiles covering just its assigned rays (plus the bilinear neighbourhood), sampled on
    the face's grid of pitch 2 / F so that the tiles of a face agree with each other.

    Args:
        camera: the UnifiedCamera.
        settings: RenderSettings (render_fov_deg, face_scale, near_m, far_m).
        overhead_px: per-call cost in pixel equivalents for the tile-splitting decision.
        faces: tile directions ``[(name, forward, right, down)]`` in the lens frame (default: the
            six cube faces).
    """
    faces = _FACES if faces is None else faces
    H, W = camera.height, camera.width
    u, v = camera.pixel_grid()
    X = camera.unproject(np.stack([u.ravel(), v.ravel()], axis=1))
    cos_lim = math.cos(math.radians(settings.render_fov_deg / 2.0))
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(X[:, 0]) & (X[:, 2] >= cos_lim)
    F = max(4, int(round(settings.face_scale * 2.0 * max(camera.au, camera.av) / (1.0 + camera.xi))))
    pitch = 2.0 / F
    n, f = settings.near_m, settings.far_m
    axes = np.array([[fw, rt, dn] for _, fw, rt, dn in faces], dtype=float)  # (6, 3, 3)
    fwd = np.where(valid[:, None], np.nan_to_num(X) @ axes[:, 0, :].T, -np.inf)
    face_of = np.argmax(fwd, axis=1)

    map_x = np.full(H * W, -1000.0, dtype=np.float32)
    map_y = np.full(H * W, -1000.0, dtype=np.float32)
    tiles: list[_Tile] = []
    y_cursor = 0
    atlas_w = 0
    for fi, (name, fw, rt, dn) in enumerate(faces):
        idx = np.nonzero(valid & (face_of == fi))[0]
        if idx.size == 0:
            continue
        Xf = X[idx]
        zf = Xf @ np.asarray(fw, float)
        a = (Xf @ np.asarray(rt, float)) / zf
        b = (Xf @ np.asarray(dn, float)) / zf
        c = (a + 1.0) / pitch - 0.5  # fractional grid column (sample k at a = -1 + (k + 0.5) pitch)
        r = (b + 1.0) / pitch - 0.5
        cb = np.floor(c).astype(int)
        rb = np.floor(r).astype(int)
        # Each sample needs grid pixels floor..floor+1 in both axes; the 1/32 px fixed-point rounding
        # of cv2.remap may move it to floor+1..floor+2 (with weight 0 on floor+2): render floor..floor+2.
        best = None
        for transpose in (False, True):
            prim, sec = (cb, rb) if transpose else (rb, cb)
            p0 = prim.min()
            nrow = prim.max() - p0 + 1
            lo = np.full(nrow, np.iinfo(np.int64).max)
            hi = np.full(nrow, np.iinfo(np.int64).min)
            np.minimum.at(lo, prim - p0, sec)
            np.maximum.at(hi, prim - p0, sec)
            strips, cost = _partition(lo, hi, 2, 2, overhead_px)
            if best is None or cost < best[0]:
                best = (cost, transpose, p0, strips)
        _, transpose, p0, strips = best
        for j0, j1 in strips:
            prim, sec = (cb, rb) if transpose else (rb, cb)
            sel = (prim >= j0 + p0) & (prim <= j1 + p0)
            s_lo, s_hi = sec[sel].min(), sec[sel].max() + 2
            p_lo, p_hi = j0 + p0, j1 + p0 + 2
            if transpose:
                col0, col1, row0, row1 = p_lo, p_hi, s_lo, s_hi
            else:
                col0, col1, row0, row1 = s_lo, s_hi, p_lo, p_hi
            w, h = col1 - col0 + 1, row1 - row0 + 1
            a0 = -1.0 + (col0 + 0.5) * pitch
            b_top = -1.0 + (row0 + 0.5) * pitch
            left, right = a0 * n, (a0 + w * pitch) * n
            bottom = (-b_top - pitch * (h - 1)) * n
            top = bottom + h * pitch * n
            ak = a0 + pitch * np.arange(w)
            bj = b_top + pitch * np.arange(h)
            norm = np.sqrt(1.0 + ak[None, :] ** 2 + bj[:, None] ** 2).astype(np.float32)
            R = np.stack([np.asarray(rt, float), -np.asarray(dn, float), -np.asarray(fw, float)], axis=1)
            tiles.append(_Tile(name, R, int(w), int(h), _frustum(left, right, bottom, top, n, f), 0, y_cursor, norm))
            ii = idx[sel]
            map_x[ii] = (c[sel] - col0).astype(np.float32)
            map_y[ii] = (r[sel] - row0 + y_cursor).astype(np.float32)
            y_cursor += h
            atlas_w = max(atlas_w, w)
    mx, my = map_x.reshape(H, W), map_y.reshape(H, W)
    m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2, nninterpolation=False)
    content = valid.reshape(H, W)
    content.setflags(write=False)
    return _LensPlan(tiles, (y_cursor, atlas_w), m1, m2, content, F, int(sum(t.width * t.height for t in tiles)))


# --------------------------------------------------------------------------------------------
# Single-process renderer
# --------------------------------------------------------------------------------------------


#: View of the history guard's call: 500 m below the floor looking down, every surface behind it.
_GUARD_VIEW = p.computeViewMatrix([0.0, 0.0, -500.0], [0.0, 0.0, -600.0], [0.0, 1.0, 0.0])


def _view_matrix(T_world_lens: np.ndarray, R_lens_eye: np.ndarray) -> list:
    R_world_eye = T_world_lens[:3, :3] @ R_lens_eye
    V = np.eye(4)
    V[:3, :3] = R_world_eye.T
    V[:3, 3] = -R_world_eye.T @ T_world_lens[:3, 3]
    return V.T.ravel().tolist()


class DHRenderer:
    """Renders fisheye images of the current state of one PyBullet client.

    Args:
        client_id: a PyBullet client (DIRECT is fine: TinyRenderer needs no display).
        cameras: UnifiedCamera per lens (maps are built once per camera, here).
        settings: :class:`RenderSettings`.

    Attributes:
        stats: cumulative timing, ``{'calls', 'guard_calls', 'renders', 't_total_s', 't_getcam_s', 'pixels'}``.
    """

    def __init__(self, client_id: int, cameras, settings: RenderSettings | None = None):
        self.client_id = int(client_id)
        self.cameras = list(cameras)
        self.settings = settings if settings is not None else RenderSettings()
        for cam in self.cameras:
            if self.settings.render_fov_deg < cam.fov_deg:
                raise ValueError(f"render_fov_deg {self.settings.render_fov_deg} < lens fov {cam.fov_deg}")
        self.plans = [plan_lens(cam, self.settings) for cam in self.cameras]
        self.masks = []
        for cam, plan in zip(self.cameras, self.plans):
            m = cam.mask() & plan.content
            m.setflags(write=False)
            self.masks.append(m)
        self._gl = None
        if self.settings.renderer == "gl":
            from twin.world.gl_renderer import GLTiles

            self._gl = GLTiles(self.client_id)
        self._atlas = [np.zeros(pl.atlas_shape, np.float32) for pl in self.plans]
        self._ratlas = [np.full(pl.atlas_shape, np.nan, np.float32) for pl in self.plans]
        self.reset_stats()

    def close(self) -> None:
        """Release the OpenGL resources of renderer 'gl' (nothing to do for 'tiny')."""
        if getattr(self, "_gl", None) is not None:
            self._gl.close()
            self._gl = None

    def reset_stats(self) -> None:
        self.stats = {"calls": 0, "guard_calls": 0, "renders": 0, "t_total_s": 0.0, "t_getcam_s": 0.0, "pixels": 0}

    def render(self, T_world_lenses, light: LightSettings | None = None, with_range: bool = False) -> list:
        """Render every lens at its pose.

        Args:
            T_world_lenses: one 4x4 pose per camera (lens frame in the world).
            light: light for this acquisition (default: the settings' light). Passed in full.
            with_range: also return the per-pixel range (m) from the depth buffer.

        Returns:
            list of :class:`LensImage`, one per camera.
        """
        if len(T_world_lenses) != len(self.cameras):
            raise ValueError(f"expected {len(self.cameras)} lens poses, got {len(T_world_lenses)}")
        return [self.render_lens(i, T, light, with_range) for i, T in enumerate(T_world_lenses)]

    def render_lens(self, i: int, T_world_lens, light: LightSettings | None = None, with_range: bool = False) -> LensImage:
        t_start = time.perf_counter()
        light = self.settings.light if light is None else light
        kw = light.pybullet_kwargs()
        T = np.asarray(T_world_lens, dtype=float)
        plan = self.plans[i]
        atlas = self._atlas[i]
        ratlas = self._ratlas[i]
        n, f = self.settings.near_m, self.settings.far_m
        t_gc = 0.0
        cid = self.client_id
        pads = 0
        if self._gl is not None:
            self._gl.sync()
        elif self.settings.history_guard and camera_calls(cid) % 2:
            t0 = time.perf_counter()
            camera_image(cid, 1, 1, _GUARD_VIEW, plan.tiles[0].proj, kw)
            t_gc += time.perf_counter() - t0
            pads = 1
        for tile in plan.tiles:
            view = _view_matrix(T, tile.R_lens_eye)
            t0 = time.perf_counter()
            sl = atlas[tile.y0 : tile.y0 + tile.height, tile.x0 : tile.x0 + tile.width]
            if self._gl is not None:
                rgb, depth = self._gl.tile(tile.width, tile.height, view, tile.proj, light, with_range)
                t_gc += time.perf_counter() - t0
                np.matmul(rgb, GREY_WEIGHTS, out=sl)
            else:
                _, _, rgba, depth, _ = camera_image(cid, tile.width, tile.height, view, tile.proj, kw)
                t_gc += time.perf_counter() - t0
                rgba = np.asarray(rgba, dtype=np.uint8).reshape(tile.height, tile.width, 4)
                np.matmul(rgba[..., :3], GREY_WEIGHTS, out=sl, casting="unsafe")
            if with_range:
                d = np.asarray(depth, dtype=np.float32).reshape(tile.height, tile.width)
                z = (n * f) / (f - (f - n) * d.astype(np.float64))
                rg = (z * tile.norm).astype(np.float32)
                rg[d >= 1.0] = np.nan
                ratlas[tile.y0 : tile.y0 + tile.height, tile.x0 : tile.x0 + tile.width] = rg
        image = cv2.remap(atlas, plan.map1, plan.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        rng = None
        if with_range:
            rng = cv2.remap(ratlas, plan.map1, plan.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=float("nan"))
            rng[~plan.content] = np.nan
        st = self.stats
        st["renders"] += 1
        st["calls"] += len(plan.tiles) + pads
        st["guard_calls"] += pads
        st["pixels"] += plan.pixels
        st["t_getcam_s"] += t_gc
        st["t_total_s"] += time.perf_counter() - t_start
        return LensImage(image, self.masks[i], rng)

    def describe(self) -> dict:
        """Planned work per lens (for run summaries and the bench)."""
        gl = None
        if self._gl is not None:
            gl = {k: self._gl.renderer_info.get(k) for k in ("GL_RENDERER", "GL_VERSION", "GL_VENDOR")}
        return {
            "settings": self.settings.to_dict(),
            "opengl": gl,
            "lenses": [
                {"width": cam.width, "height": cam.height, "face_px": pl.face_px, "tiles": len(pl.tiles),
                 "rendered_px": pl.pixels, "face_equivalents": round(pl.pixels / pl.face_px**2, 3)}
                for cam, pl in zip(self.cameras, self.plans)
            ],
        }


# --------------------------------------------------------------------------------------------
# Two-process renderer (one worker per lens)
# --------------------------------------------------------------------------------------------


def _worker_main(conn, spec: dict) -> None:  # pragma: no cover - runs in a child process
    try:
        cv2.setNumThreads(1)
        os.environ.setdefault("LP_NUM_THREADS", "1")  # renderer 'gl' on llvmpipe: one thread per worker
        from twin.world.scenes import build_scene

        cid = connect_direct()
        name, seed, overrides = spec["scene"]
        scene = build_scene(cid, name, seed=seed, **(overrides or {}))
        robot = None
        if spec["robot"]:
            from twin.world.robot import A0509

            T_wb = spec["T_world_base"]
            robot = A0509.load(cid, T_world_base=np.eye(4) if T_wb is None else np.asarray(T_wb))
        renderer = DHRenderer(cid, [spec["camera"]], spec["settings"])
        conn.send(("ready", renderer.masks[0], renderer.describe()))
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                break
            if msg[0] == "stats":
                conn.send(("stats", dict(renderer.stats)))
                continue
            _, q, t_s, light, T, with_range = msg
            if robot is not None and q is not None:
                robot.set_joint_positions(np.asarray(q, dtype=float))
            if t_s is not None:
                scene.set_time(t_s)
            li = renderer.render([T], light, with_range)[0]
            conn.send(("image", li.image, li.range_m))
        disconnect(cid)
    except Exception:
        try:
            conn.send(("error", traceback.format_exc()))
        except Exception:
            pass
    finally:
        conn.close()


class ParallelDHRenderer:
    """One spawn-started worker process per lens, each with its own DIRECT client rebuilt from the
    replicable description of the world: the scene (name, seed, overrides) and the robot.

    Per call the main process sends the replicable state -- robot joint positions (or None),
    scene time, light and lens pose -- and the workers render in parallel. The images are
    bit-identical to :class:`DHRenderer` rendering the same state (same code per lens) when the
    main world was built the way the workers build theirs: ``build_scene`` then ``A0509.load``
    at the scene's ``T_world_base`` (TinyRenderer draws in creation order, which can decide
    exact depth ties).

    Args:
        cameras: UnifiedCamera per lens.
        settings: :class:`RenderSettings`.
        scene: a :class:`twin.world.scenes.Scene` (its name, seed, overrides and current time are
            used) or a scene name.
        seed, overrides: when ``scene`` is a name.
        robot: an A0509 object (its joint positions are read on every call unless passed), True to
            load one at ``T_world_base`` (default: the scene's), or False/None for no robot.
        T_world_base: robot base pose in the worker worlds.
        start_timeout_s: how long to wait for the workers to build their worlds.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, cameras, settings: RenderSettings | None = None, *, scene, seed: int = 0,
                 overrides: dict | None = None, robot=None, T_world_base=None, start_timeout_s: float = 120.0):
        import multiprocessing as mp

        self.cameras = list(cameras)
        self.settings = settings if settings is not None else RenderSettings()
        if isinstance(scene, str):
            self._scene_obj = None
            spec_scene = (scene, int(seed), dict(overrides or {}))
        else:
            self._scene_obj = scene
            spec_scene = scene.spec
        self._robot_obj = robot if (robot is not None and robot is not False and robot is not True) else None
        with_robot = bool(robot)
        if with_robot and T_world_base is None:
            # Prefer the scene's exact base pose (what the main world was loaded with) over the
            # pose read back from PyBullet, which went through a quaternion.
            T_scene = None if self._scene_obj is None else self._scene_obj.T_world_base
            T_robot = None
            if self._robot_obj is not None and hasattr(self._robot_obj, "base_pose"):
                T_robot = np.asarray(self._robot_obj.base_pose(), dtype=float)
            if T_scene is not None and (T_robot is None or np.allclose(T_scene, T_robot, atol=1e-6)):
                T_world_base = T_scene
            else:
                T_world_base = T_robot
            if T_world_base is None:
                from twin.world.scenes import scene_params, base_pose_from_params

                T_world_base = base_pose_from_params(scene_params(spec_scene[0], **spec_scene[2]))
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        ctx = mp.get_context("spawn")
        self._procs, self._conns = [], []
        self.masks = []
        self.worker_describe = []  # each worker's DHRenderer.describe()
        self._closed = False
        try:
            for cam in self.cameras:
                parent, child = ctx.Pipe()
                spec = {"scene": spec_scene, "robot": with_robot,
                        "T_world_base": None if T_world_base is None else np.asarray(T_world_base).tolist(),
                        "camera": cam, "settings": self.settings}
                proc = ctx.Process(target=_worker_main, args=(child, spec), daemon=True)
                proc.start()
                child.close()
                self._procs.append(proc)
                self._conns.append(parent)
            for conn in self._conns:
                if not conn.poll(start_timeout_s):
                    raise RuntimeError("render worker did not start in time")
                try:
                    msg = conn.recv()
                except EOFError:
                    raise RuntimeError("a render worker died while building its world") from None
                if msg[0] == "error":
                    raise RuntimeError(f"render worker failed:\n{msg[1]}")
                self.masks.append(msg[1])
                self.worker_describe.append(msg[2])
        except BaseException:
            self.close()
            raise

    def render(self, T_world_lenses, light: LightSettings | None = None, with_range: bool = False, *,
               joint_positions=None, time_s: float | None = None) -> list:
        """Like :meth:`DHRenderer.render`; the world state is ``joint_positions`` (default: the robot
        object's current ones) and ``time_s`` (default: the scene object's current time)."""
        if self._closed:
            raise RuntimeError("ParallelDHRenderer is closed")
        if len(T_world_lenses) != len(self.cameras):
            raise ValueError(f"expected {len(self.cameras)} lens poses, got {len(T_world_lenses)}")
        if joint_positions is None and self._robot_obj is not None:
            joint_positions = self._robot_obj.joint_positions()
        if time_s is None and self._scene_obj is not None:
            time_s = self._scene_obj.time_s
        q = None if joint_positions is None else np.asarray(joint_positions, dtype=float)
        light = self.settings.light if light is None else light
        for conn, T in zip(self._conns, T_world_lenses):
            conn.send(("render", q, time_s, light, np.asarray(T, dtype=float), bool(with_range)))
        out = []
        for conn, mask in zip(self._conns, self.masks):
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                self.close()
                raise RuntimeError("a render worker died") from None
            if msg[0] == "error":
                self.close()
                raise RuntimeError(f"render worker failed:\n{msg[1]}")
            out.append(LensImage(msg[1], mask, msg[2]))
        return out

    def worker_stats(self) -> list:
        """Each worker's :attr:`DHRenderer.stats`."""
        out = []
        for conn in self._conns:
            conn.send(("stats",))
            out.append(conn.recv()[1])
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close",))
            except Exception:
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
        for conn in self._conns:
            conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


# --------------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------------


def bench_render(widths=(200, 300, 400), n: int = 30, scene: str = "lab", seed: int = 0, calib=None,
                 settings: RenderSettings | None = None, parallel: bool = True, robot: bool = True,
                 repeats: int = 3, overrides: dict | None = None) -> dict:
    """Pair rates of the dual-fisheye renderer (not a timed test; ``twin bench`` writes it out).

    For each width: ``repeats`` rounds of ``n`` DH pairs rendered in one process (DHRenderer) and
    with two render workers (ParallelDHRenderer), at lens poses around the arm's ready
    configuration (or a free rig in the scene's free box without the arm), and the share of the
    single-process render time spent outside ``getCameraImage``. The machine is shared: the best
    round approximates the unloaded rate, the median shows the spread; load averages are recorded.

    Args:
        widths: image widths per lens (px).
        n: pairs per round.
        scene, seed: the scene.
        calib: rig calibration (default calibration if None).
        settings: RenderSettings (defaults if None).
        parallel: also measure ParallelDHRenderer.
        robot: load the A0509 (when the scene has a mount and the model is available).
        repeats: rounds per measurement.
        overrides: scene parameter overrides (e.g. ``{'objects': []}`` for a bare room).

    Returns:
        ``{'scene', 'seed', 'n', 'repeats', 'robot', 'cpu_count', 'loadavg_start', 'loadavg_end',
        'settings', 'results': [{'width', 'pairs_per_s_1proc', 'pairs_per_s_1proc_median',
        'ms_per_pair_1proc', 'share_outside_getcam', 'pairs_per_s_2workers',
        'pairs_per_s_2workers_median', 'ms_per_pair_2workers', 'tiles_per_lens', 'face_px',
        'face_equivalents', 'rendered_px_per_lens'}]}``
    """
    from twin.calib import load_rig
    from twin.world.scenes import build_scene

    settings = settings if settings is not None else RenderSettings()
    load_start = os.getloadavg()
    cid = connect_direct()
    try:
        sc = build_scene(cid, scene, seed=seed, **(overrides or {}))
        arm = None
        if robot and sc.T_world_base is not None:
            try:
                from twin.world.robot import A0509

                arm = A0509.load(cid, T_world_base=sc.T_world_base)
            except (ImportError, FileNotFoundError):
                arm = None
        results = []
        for width in widths:
            rig = load_rig(calib, width=int(width))
            poses = _bench_poses(sc, arm, rig, n)
            r = DHRenderer(cid, rig.cameras, settings)
            for _, T in poses[:2]:
                r.render(T)
            rates, shares = [], []
            for _ in range(max(1, repeats)):
                r.reset_stats()
                t0 = time.perf_counter()
                for q, T in poses:
                    if arm is not None:
                        arm.set_joint_positions(q)
                    r.render(T)
                dt = time.perf_counter() - t0
                rates.append(n / dt)
                shares.append(1.0 - r.stats["t_getcam_s"] / r.stats["t_total_s"])
            best = int(np.argmax(rates))
            res = {
                "width": int(width),
                "pairs_per_s_1proc": rates[best],
                "pairs_per_s_1proc_median": float(np.median(rates)),
                "ms_per_pair_1proc": 1e3 / rates[best],
                "share_outside_getcam": shares[best],
                "tiles_per_lens": [len(pl.tiles) for pl in r.plans],
                "face_px": [pl.face_px for pl in r.plans],
                "face_equivalents": [round(pl.pixels / pl.face_px**2, 3) for pl in r.plans],
                "rendered_px_per_lens": [pl.pixels for pl in r.plans],
            }
            if parallel:
                with ParallelDHRenderer(rig.cameras, settings, scene=sc, robot=arm) as pr:
                    for q, T in poses[:2]:
                        pr.render(T, joint_positions=q)
                    prates = []
                    for _ in range(max(1, repeats)):
                        t0 = time.perf_counter()
                        for q, T in poses:
                            pr.render(T, joint_positions=q)
                        prates.append(n / (time.perf_counter() - t0))
                res["pairs_per_s_2workers"] = max(prates)
                res["pairs_per_s_2workers_median"] = float(np.median(prates))
                res["ms_per_pair_2workers"] = 1e3 / max(prates)
            results.append(res)
            r.close()
            if arm is not None:
                arm.set_joint_positions(poses[0][0])
        return {"scene": scene, "seed": seed, "overrides": overrides or {}, "n": n, "repeats": repeats,
                "robot": arm is not None,
                "cpu_count": os.cpu_count(), "loadavg_start": list(load_start), "loadavg_end": list(os.getloadavg()),
                "settings": settings.to_dict(), "results": results}
    finally:
        disconnect(cid)


def lens_pose_list(robot) -> list:
    """[T_world_c1, T_world_c2] from ``robot.lens_poses()`` (a dict keyed c1, c2 or a list)."""
    lp = robot.lens_poses()
    if isinstance(lp, dict):
        return [np.asarray(lp["c1"], float), np.asarray(lp["c2"], float)]
    return [np.asarray(T, float) for T in lp]


def _bench_poses(sc, robot, rig, n):
    """n (q, [T_world_c1, T_world_c2]) states: small deterministic motions around a nominal pose."""
    from twin.geometry import pose_from_tu

    rng = np.random.default_rng(1234)
    out = []
    if robot is not None:
        q0 = np.asarray(robot.named_configuration("ready"), dtype=float)
        for _ in range(n):
            q = q0 + rng.uniform(-0.05, 0.05, q0.shape)
            robot.set_joint_positions(q)
            out.append((q, lens_pose_list(robot)))
        robot.set_joint_positions(q0)
    else:
        c = 0.5 * (np.asarray(sc.free_box[0]) + np.asarray(sc.free_box[1]))
        for _ in range(n):
            T_wf = pose_from_tu(c + rng.uniform(-0.05, 0.05, 3), rng.uniform(-5, 5, 3))
            out.append((None, [T_wf @ T for T in rig.T_flange_camera]))
    return out
