"""Dual-fisheye rendering with PyBullet's TinyRenderer: cube faces -> UCM images.

For each lens the scene is rendered from the lens centre into perspective tiles, each a part of
one of the six cube faces around the lens frame, through off-axis frusta covering only the rays
that the fisheye image needs (out to ``render_fov_deg``). The tiles are converted to grey levels
into one float32 atlas, and one ``cv2.remap`` with maps precomputed from the UCM model
(``UnifiedCamera.unproject``) produces the fisheye image.

What this relies on (measured here, and read in the TinyRenderer sources of bullet3):

* TinyRenderer samples pixel column ``i`` of a ``w``-wide image at NDC ``x = 2 i / w - 1`` and
  row ``j`` at NDC ``y = 2 (h - 1 - j) / h - 1`` (integer sample positions, rows top-down), so
  the frusta are placed to put sample ``i`` exactly on the planned face-plane coordinate.
* Its lighting is ``c = ambient * t + (diffuse * max(0, n.l) + specular * max(0, r_z)^2) * t *
  light_color`` (t the texel colour, r the reflected light direction's *world* z): every term
  is view-independent, so a static scene keeps its brightness when the camera moves, and cube
  faces join without seams. Light settings persist inside a client: every call passes them all.
* The depth buffer is the OpenGL one, d = (1/n - 1/z) / (1/n - 1/f), z along the tile's axis.
* TinyRenderer's output is not always a pure function of its inputs: it also depends on the parity
  of the number of getCameraImage calls made before in the same client (identical calls in a row
  alternate between two images; a call in another client or a pair of calls in between changes
  nothing). It shows rarely, as single pixels 1 DN apart (docs/renderer.md), but enough to make a
  1-process run and a 2-worker run part. ``history_guard`` (default on) pins the parity:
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
import time
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet as p

from twin.records import LensImage
from twin.validate import InputError
from twin.world.client import camera_calls, camera_image
from twin.world.settings import GREY_WEIGHTS, LightSettings, RenderSettings

#: Cost of one getCameraImage call in rendered-pixel equivalents, used to decide whether splitting
#: a partial side face into several tiles pays (TinyRenderer transforms every triangle of the
#: world on every call; docs/renderer.md has the measured costs): with them one tile per face is
#: always best.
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
# Planning: which tiles to render for one camera, and the remap tables
# --------------------------------------------------------------------------------------------
#: Largest atlas side: cv2.remap's CV_16SC2 maps hold integer coordinates as int16 (SHRT_MAX).
ATLAS_MAX_PX = 32767
#: Largest width per lens whose atlas fits (measured on the shipped calibration: W = 3700 gives
#: 30,167 px, W = 3800 already 33,588; docs/performance.md).
WIDTH_MAX_PX = 3700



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
    if y_cursor > ATLAS_MAX_PX or atlas_w > ATLAS_MAX_PX:
        raise InputError(f"width: {W} px per lens needs a lens atlas of {y_cursor} x {atlas_w} px, more than the "
                         f"{ATLAS_MAX_PX} px cv2.remap's fixed-point maps address: use a width of at most "
                         f"{WIDTH_MAX_PX} px")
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
        if self.settings.light is None:
            self.settings = self.settings.with_light(LightSettings())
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
        self._atlas, self._ratlas = [], []
        if self.settings.renderer == "gl":
            from twin.world.gl_renderer import GLTiles

            self._gl = GLTiles(self.client_id)
            self._gl_lenses = [self._gl.lens(pl) for pl in self.plans]
        else:
            self._atlas = [np.zeros(pl.atlas_shape, np.float32) for pl in self.plans]
            self._ratlas = [np.full(pl.atlas_shape, np.nan, np.float32) for pl in self.plans]
            self._matlas = [np.zeros(pl.atlas_shape, np.float32) for pl in self.plans]
        self.reset_stats()

    def close(self) -> None:
        """Release the OpenGL resources of renderer 'gl' (nothing to do for 'tiny')."""
        if getattr(self, "_gl", None) is not None:
            self._gl.close()
            self._gl = None

    def reset_stats(self) -> None:
        self.stats = {"calls": 0, "guard_calls": 0, "renders": 0, "t_total_s": 0.0, "t_getcam_s": 0.0, "pixels": 0}

    def render(self, T_world_lenses, light: LightSettings | None = None, with_range: bool = False,
               mask_bodies=()) -> list:
        """Render every lens at its pose.

        Args:
            T_world_lenses: one 4x4 pose per camera (lens frame in the world).
            light: light for this acquisition (default: the settings' light). Passed in full.
            with_range: also return the per-pixel range (m) from the depth buffer.
            mask_bodies: body ids (the robot's) whose pixels the images' ``robot_mask`` marks.

        Returns:
            list of :class:`LensImage`, one per camera.
        """
        if len(T_world_lenses) != len(self.cameras):
            raise ValueError(f"expected {len(self.cameras)} lens poses, got {len(T_world_lenses)}")
        if self._gl is not None:
            return self._render_gl(range(len(self.cameras)), T_world_lenses, light, with_range, mask_bodies)
        return [self.render_lens(i, T, light, with_range, mask_bodies) for i, T in enumerate(T_world_lenses)]

    def _render_gl(self, lenses, poses, light, with_range: bool, mask_bodies=()) -> list:
        """Renderer 'gl': the lenses in one batch (the same images as one at a time)."""
        t_start = time.perf_counter()
        light = self.settings.light if light is None else light
        self._gl.sync()
        out = self._gl.fisheye([self._gl_lenses[i] for i in lenses], poses, light, with_range, mask_bodies)
        dt = (time.perf_counter() - t_start) / len(out)
        for i in lenses:
            self._count(self.plans[i], 0, dt, dt)
        return [LensImage(img, self.masks[i], rng, None if mk is None else mk > 0)
                for i, (img, rng, mk) in zip(lenses, out)]

    def render_lens(self, i: int, T_world_lens, light: LightSettings | None = None, with_range: bool = False,
                    mask_bodies=()) -> LensImage:
        """One lens (see :meth:`render`); ``mask_bodies``: body ids whose pixels come back as the
        image's ``robot_mask`` (True where one of them is seen, also partly)."""
        t_start = time.perf_counter()
        if self._gl is not None:
            return self._render_gl([i], [T_world_lens], light, with_range, mask_bodies)[0]
        light = self.settings.light if light is None else light
        T = np.asarray(T_world_lens, dtype=float)
        plan = self.plans[i]
        kw = light.pybullet_kwargs()
        atlas = self._atlas[i]
        ratlas = self._ratlas[i]
        n, f = self.settings.near_m, self.settings.far_m
        t_gc = 0.0
        cid = self.client_id
        pads = 0
        seg = bool(mask_bodies)
        matlas = self._matlas[i] if seg else None
        bodies = np.asarray(sorted(mask_bodies), dtype=np.int32)
        if self.settings.history_guard and camera_calls(cid) % 2:
            t0 = time.perf_counter()
            camera_image(cid, 1, 1, _GUARD_VIEW, plan.tiles[0].proj, kw)
            t_gc += time.perf_counter() - t0
            pads = 1
        for tile in plan.tiles:
            view = _view_matrix(T, tile.R_lens_eye)
            t0 = time.perf_counter()
            sl = atlas[tile.y0 : tile.y0 + tile.height, tile.x0 : tile.x0 + tile.width]
            _, _, rgba, depth, ids = camera_image(cid, tile.width, tile.height, view, tile.proj, kw, seg)
            t_gc += time.perf_counter() - t0
            rgba = np.asarray(rgba, dtype=np.uint8).reshape(tile.height, tile.width, 4)
            np.matmul(rgba[..., :3], GREY_WEIGHTS, out=sl, casting="unsafe")
            if seg:
                ids = np.asarray(ids, dtype=np.int32).reshape(tile.height, tile.width)
                matlas[tile.y0 : tile.y0 + tile.height, tile.x0 : tile.x0 + tile.width] = np.isin(ids, bodies)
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
        robot = None
        if seg:
            robot = cv2.remap(matlas, plan.map1, plan.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=0) > 0
        self._count(plan, pads, t_gc, time.perf_counter() - t_start)
        return LensImage(image, self.masks[i], rng, robot)

    def _count(self, plan, pads: int, t_gc: float, t_total: float) -> None:
        st = self.stats
        st["renders"] += 1
        st["calls"] += len(plan.tiles) + pads
        st["guard_calls"] += pads
        st["pixels"] += plan.pixels
        st["t_getcam_s"] += t_gc
        st["t_total_s"] += t_total

    def atlas(self, i: int) -> np.ndarray:
        """Lens ``i``'s grey tile atlas of its last render (the layout of its plan's remap tables)."""
        return self._gl.atlas(self._gl_lenses[i]) if self._gl is not None else self._atlas[i]

    def describe(self) -> dict:
        """Planned work per lens (for run summaries and the bench)."""
        gl = None
        if self._gl is not None:
            gl = {k: self._gl.renderer_info.get(k) for k in ("GL_RENDERER", "GL_VERSION", "GL_VENDOR")}
        return {
            "settings": settings_record(self.settings),
            "opengl": gl,
            "lenses": [
                {"width": cam.width, "height": cam.height, "face_px": pl.face_px, "tiles": len(pl.tiles),
                 "rendered_px": pl.pixels, "face_equivalents": round(pl.pixels / pl.face_px**2, 3)}
                for cam, pl in zip(self.cameras, self.plans)
            ],
        }




def settings_record(settings: RenderSettings) -> dict:
    """The settings as run summaries record them, with PyBullet's API version."""
    return dict(settings.to_dict(), pybullet_version=p.getAPIVersion())
