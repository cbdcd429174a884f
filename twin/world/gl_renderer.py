"""Renderer 'gl': the DHRenderer's fisheye images drawn with OpenGL (moderngl on EGL; Mesa's
llvmpipe on a CPU-only machine) instead of PyBullet's TinyRenderer, from the same PyBullet world.

Per lens, two passes and one read-back, no CPU resampling:

1. the lens's cube-face tiles (:func:`twin.world.renderer.plan_lens`: the same off-axis frusta,
   sizes and atlas layout TinyRenderer renders) are drawn into one grey float atlas texture, one
   viewport and scissor per tile, each fragment's grey level (BT.601 weights, summed in float32 in
   order) and, when asked, its range (distance from the lens centre to the interpolated surface
   point) written at once;
2. a W x W compute pass applies the UCM lookup: the plan's remap tables (``UnifiedCamera.unproject`` per
   pixel centre -> tile sample coordinates, 1/32 px fixed point as ``cv2.convertMaps`` makes them)
   become one lookup texture (per pixel the point between its four atlas samples and the two
   fractions), and each fisheye pixel is a ``textureGather`` of the four samples blended with the
   weights and summation order of ``cv2.remap`` (``INTER_LINEAR``, ``precise``); pixels without
   content are 0. The range blends the same way, NaN when a neighbour sees nothing (depth 1).

Only the grey image (and, when asked, the range map) is read back, as float32 storage buffers;
several lenses are queued before the first read-back.

What it reproduces of TinyRenderer (``examples/TinyRenderer`` in bullet3, read to match it):

* geometry: every visual shape of every body at its current PyBullet pose -- in-memory meshes as
  registered by the scene builder (:mod:`twin.world.meshes`), OBJ and binary STL files, and the
  primitives (box, sphere, capsule, cylinder, plane; also the default visual PyBullet gives a
  collision-only body) tessellated as TinyRenderer tessellates them (:mod:`twin.world.tiny_shapes`);
  placed at the URDF link frame times the visual frame (for a base, PyBullet's base pose times the
  inverse local inertial frame), vertices scaled, normals only rotated; back faces culled; bodies
  added or removed are picked up;
* samples: TinyRenderer evaluates pixel ``i`` at NDC ``2 i / w - 1`` (not the pixel centre), so each
  tile's projection is shifted by half a pixel; rows are top-down;
* shading, per channel in 0-255: texel ``t = trunc(texel * rgba)``, then ``trunc(ambient t +
  (diffuse max(0, n.l) + specular max(0, r_z)^2) t light_color)`` clipped to 255, with ``n`` the
  interpolated world normal and ``l`` the normalised light direction; nearest texel ``(int(fract(u)
  w), int(fract(v) h))``; the texture's first row is the image's last (TinyRenderer flips textures
  on load); white where nothing is drawn.

It does not reproduce TinyRenderer's rasterisation rule at shared edges, its float rounding, its
call-parity dependence, nor textures named in OBJ material files; images differ from
TinyRenderer's at silhouettes and by rare texel neighbours (measured in
``tests/test_gl_renderer.py`` and ``docs/renderer.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from twin.geometry import invert, pose_from_quat
from twin.validate import InputError
from twin.world import tiny_shapes
from twin.world.meshes import load_obj, mesh_of, texture_path
from twin.world.settings import GREY_WEIGHTS

#: Largest number of parts (the static world + moving bodies and links) one draw call takes.
MAX_PARTS = 120

# Part 0 is the static world (identity model), parts 1... the bodies and links that move; the
# arrays hold the model and clip matrices of the parts of one draw.
_SCENE_VS = """
uniform mat4 model[NP];
uniform mat4 mvp[NP];
in vec3 in_pos;
in vec3 in_nrm;
in vec2 in_uv;
in vec3 in_tex;
in vec4 in_rgba;
in float in_part;
out vec3 nrm;
out vec2 uv;
flat out vec3 tex;
flat out vec4 rgba;
#ifdef WITH_RANGE
out vec3 wpos;
#endif
#ifdef WITH_MASK
uniform float mask_part[NP];
flat out float mk;
#endif
void main() {
    int part = int(in_part + 0.5);
#ifdef WITH_MASK
    mk = mask_part[part];
#endif
    gl_Position = mvp[part] * vec4(in_pos, 1.0);
    nrm = mat3(model[part]) * in_nrm;
#ifdef WITH_RANGE
    wpos = (model[part] * vec4(in_pos, 1.0)).xyz;
#endif
    uv = in_uv;
    tex = in_tex;
    rgba = in_rgba;
}
"""

_SCENE_FS = """
uniform usampler2DArray textures;
uniform vec3 light_dir;
uniform vec3 light_color;
uniform float ambient;
uniform float diffuse;
uniform float specular;
uniform vec3 grey_w;
in vec3 nrm;
in vec2 uv;
flat in vec3 tex;
flat in vec4 rgba;
layout(location = 0) out float grey;
#ifdef WITH_RANGE
uniform vec3 eye;
in vec3 wpos;
layout(location = 1) out float range;
#endif
#ifdef WITH_MASK
flat in float mk;
layout(location = 2) out float mask;
#endif
void main() {
    vec3 texel = vec3(255.0);
    if (tex.x >= 0.0) {  // (layer, width, height)
        ivec2 size = ivec2(tex.yz);
        ivec2 ij = ivec2(fract(uv) * tex.yz);
        ij -= size * ivec2(greaterThanEqual(ij, size));  // wrap fract(u) = 1 (rounding)
        texel = vec3(texelFetch(textures, ivec3(ij, int(tex.x)), 0).rgb);
    }
    vec3 t = floor(texel * rgba.rgb);
    vec3 bn = normalize(nrm);
    float spec = 0.0;
    if (specular > 0.0) {
        vec3 r = normalize(bn * (dot(bn, light_dir) * 2.0) - light_dir);
        float rz = max(r.z, 0.0);
        spec = rz * rz;
    }
    float dif = max(0.0, dot(bn, light_dir));
    vec3 c = min(floor(ambient * t + (diffuse * dif + specular * spec) * t * light_color), vec3(255.0));
    precise float g = c.r * grey_w.r + c.g * grey_w.g + c.b * grey_w.b;
    grey = g;
#ifdef WITH_RANGE
    range = length(wpos - eye);
#endif
#ifdef WITH_MASK
    mask = mk;
#endif
}
"""

# cv2.remap (INTER_LINEAR, float source, BORDER_CONSTANT 0) of the atlas with CV_16SC2 maps, one
# invocation per fisheye pixel (a compute shader: no rasterisation or interpolation to pay for):
# ``lookup`` holds the atlas point between the pixel's four samples (x, y of textureGather, GL
# rows) and the 1/32 px fractions (fx, fy); x < 0 where the pixel has no content. Rows of the
# output buffers are top-down.
_LOOKUP_CS = """
#version 430
layout(local_size_x = 16, local_size_y = 4) in;
uniform sampler2D atlas_grey;
uniform sampler2D atlas_range;
uniform sampler2D atlas_depth;
uniform sampler2D lookup;
uniform sampler2D atlas_mask;
uniform ivec2 out_size;
uniform bool with_range;
uniform bool with_mask;
layout(std430, binding = 0) writeonly buffer Grey { float grey[]; };
layout(std430, binding = 1) writeonly buffer Range { float range[]; };
layout(std430, binding = 2) writeonly buffer Mask { float mask[]; };
void main() {
    ivec2 px = ivec2(gl_GlobalInvocationID.xy);
    if (px.x >= out_size.x || px.y >= out_size.y) return;
    int k = px.y * out_size.x + px.x;
    vec4 q = texelFetch(lookup, px, 0);
    float v = 0.0;
    float rv = uintBitsToFloat(0x7fc00000u);
    float mv = 0.0;
    if (q.x >= 0.0) {
        float fx = q.z, fy = q.w;
        float w0 = (1.0 - fy) * (1.0 - fx);
        float w1 = (1.0 - fy) * fx;
        float w2 = fy * (1.0 - fx);
        float w3 = fy * fx;
        // gather: x (x0, y0), y (x0 + 1, y0), z (x0 + 1, y0 + 1), w (x0, y0 + 1) in top-down atlas rows
        vec4 g = textureGather(atlas_grey, q.xy);
        precise float s = g.x * w0 + g.y * w1 + g.w * w2 + g.z * w3;
        v = s;
        if (with_range && all(lessThan(textureGather(atlas_depth, q.xy), vec4(1.0)))) {
            vec4 r = textureGather(atlas_range, q.xy);
            precise float rr = r.x * w0 + r.y * w1 + r.w * w2 + r.z * w3;
            rv = rr;
        }
        if (with_mask) {
            // where nothing is drawn (depth 1) the attachment holds the clear colour: no mask
            vec4 m = textureGather(atlas_mask, q.xy) * vec4(lessThan(textureGather(atlas_depth, q.xy), vec4(1.0)));
            precise float mm = m.x * w0 + m.y * w1 + m.w * w2 + m.z * w3;
            mv = mm;
        }
    }
    grey[k] = v;
    if (with_range) range[k] = rv;
    if (with_mask) mask[k] = mv;
}
"""


class GLUnavailable(InputError):
    """Renderer 'gl' cannot run here (moderngl missing or no EGL context): one line, exit 2."""


def gl_available() -> bool:
    """Whether renderer 'gl' can run here (moderngl installed and an EGL context can be made)."""
    try:
        GLTiles.check()
        return True
    except GLUnavailable:
        return False


_CURRENT = [None]  # the GLTiles whose context was made current last in this process


def _current(method):
    """Run a GLTiles method with its context current (several renderers may share a process; the
    switch costs a flush, so it is made only when another context was current)."""

    def wrapper(self, *args, **kwargs):
        if _CURRENT[0] is not self:
            self.ctx.__enter__()  # left current: no exit
            _CURRENT[0] = self
        return method(self, *args, **kwargs)

    wrapper.__name__, wrapper.__doc__ = method.__name__, method.__doc__
    return wrapper


def _transform(geo, T):
    V, N, UV, X, C = geo
    return V @ T[:3, :3].T + T[:3, 3], N @ T[:3, :3].T, UV, X, C


def _indexed(rows: np.ndarray):
    """Unindexed vertex rows (3M, k) -> (unique rows, int32 indices), the triangles and their
    vertex order unchanged (rows equal bit for bit are one vertex: the vertex shader runs once)."""
    keys = np.ascontiguousarray(rows).view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return np.ascontiguousarray(rows[first]), inverse.astype(np.int32).ravel()


def _lookup(plan) -> np.ndarray:
    """(H, W, 4) float32 per fisheye pixel: the textureGather point of its four atlas samples in
    GL's bottom-up rows and its 1/32 px fractions, from the plan's cv2 maps (x = -1: no content).

    Raises:
        ValueError: a content pixel whose four samples are not all inside the atlas (the plan
            keeps them inside their tile).
    """
    A_h, A_w = plan.atlas_shape
    sx = plan.map1[..., 0].astype(np.int64)
    sy = plan.map1[..., 1].astype(np.int64)
    f = plan.map2.astype(np.int64)
    out = np.zeros(plan.content.shape + (4,), np.float32)
    inside = (sx >= 0) & (sy >= 0) & (sx + 1 < A_w) & (sy + 1 < A_h)
    if np.any(plan.content & ~inside):
        raise ValueError("a fisheye pixel samples outside the tile atlas")
    out[..., 0] = np.where(plan.content, (sx + 1) / A_w, -1.0)
    out[..., 1] = (A_h - 1 - sy) / A_h
    out[..., 2] = (f & 31) / 32.0
    out[..., 3] = (f >> 5) / 32.0
    return out


def _background_grey() -> float:
    """The grey of white (255, 255, 255) as the scene shader sums it (float32, in order)."""
    w = GREY_WEIGHTS
    c = np.float32(255.0)
    return float(np.float32(np.float32(c * w[0]) + np.float32(c * w[1])) + np.float32(c * w[2]))


@dataclass
class _Lens:
    """GPU resources of one lens plan: the atlas (grey, range, depth), the remap tables and the
    W x W output; tile rectangles in GL window coordinates (rows bottom-up)."""

    rects: list
    clip: np.ndarray  # (T, 4, 4) per tile: half-pixel shift @ projection @ (eye <- lens)
    size: tuple  # (W, H)
    objs: list
    fbo_grey: object
    fbo_both: object
    out_grey: object  # W x H float32 storage buffers
    out_range: object
    atlas: tuple  # (grey, range, depth) textures
    lookup: object  # (H, W) RGBA32F texture: see _LOOKUP_CS
    fbo_mask: object = None  # grey, range and robot mask (1 where a masked body is drawn)
    atlas_mask: object = None
    out_mask: object = None


class GLTiles:
    """Draws the fisheye images of one PyBullet client's world (one :meth:`lens` per camera plan,
    then :meth:`fisheye` per acquisition).

    All of a client's textures go into one texture array, the bodies that have not moved since they
    were first seen into world coordinates and every moving body or link into its own frame, all in
    one vertex buffer drawn once per tile.

    Args:
        client_id: the PyBullet client whose bodies are drawn (poses read at every :meth:`sync`).

    Raises:
        GLUnavailable: no OpenGL context (moderngl missing or no EGL on this machine).
        RuntimeError: a visual shape it cannot draw.
    """

    @staticmethod
    def _context():
        try:
            import moderngl
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise GLUnavailable("renderer 'gl' needs moderngl: pip install 'twin[gl]'") from exc
        try:
            ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as exc:  # pragma: no cover - depends on the machine
            raise GLUnavailable(f"renderer 'gl': no EGL OpenGL context on this machine ({exc})") from exc
        if ctx.version_code < 430:  # pragma: no cover - depends on the machine
            version = ctx.info.get("GL_VERSION")
            ctx.release()
            raise GLUnavailable(f"renderer 'gl' needs OpenGL 4.3, this machine's EGL driver gives {version}")
        return moderngl, ctx

    @classmethod
    def check(cls) -> None:
        """Raise :class:`GLUnavailable` (with the reason) if renderer 'gl' cannot run here."""
        cls._context()[1].release()
        if _CURRENT[0] is not None:  # the probe context was current for a moment
            _CURRENT[0].ctx.__enter__()

    def __init__(self, client_id: int):
        moderngl, self.ctx = self._context()
        _CURRENT[0] = self
        self._mgl = moderngl
        self.cid = int(client_id)
        self._progs = {}
        self.remap = self.ctx.compute_shader(_LOOKUP_CS)
        for k, name in enumerate(("atlas_grey", "atlas_range", "atlas_depth", "lookup", "atlas_mask")):
            self.remap[name].value = 2 + k
        self._lenses = []
        self._tex = None
        self._gpu = []
        self._load_world()
        self.ctx.depth_func = "<="  # TinyRenderer: a later triangle at equal depth wins
        self.renderer_info = dict(self.ctx.info)

    # -- geometry -----------------------------------------------------------------------------

    def _load_world(self) -> None:
        """Read every body's visual shapes (again: bodies were added or removed)."""
        self._base_inertial = {}
        self._layers = {}
        self._images = []
        self._n_bodies = p.getNumBodies(physicsClientId=self.cid)
        parts = self._collect()  # [(body, link, geometry in the link frame)]
        if self._tex is not None:
            self._tex.release()
        self._tex = self._texture_array()
        bodies = sorted({b for b, _, _ in parts})
        self._multi_link = {b for b in bodies if p.getNumJoints(b, physicsClientId=self.cid) > 0}
        self._parts = {}
        for body, link, geo in parts:
            self._parts.setdefault((body, link), []).append(geo)
        # base pose of each one-link body when first seen: static until it changes
        self._static_raw = {b: p.getBasePositionAndOrientation(b, physicsClientId=self.cid)
                            for b in bodies if b not in self._multi_link}
        self._moving_bodies = set()
        self._build_draws()

    def _layer(self, key) -> tuple:
        """(layer, width, height) of a texture: a PyBullet texture id, or 'checker' (the plane's)."""
        if key is None:
            return (-1.0, 0.0, 0.0)
        if key not in self._layers:
            if key == "checker":
                img = tiny_shapes.checker_texture()[::-1]
            else:
                import cv2

                path = texture_path(self.cid, key)
                if path is None:
                    raise RuntimeError(f"renderer 'gl': texture {key} of client {self.cid} was not registered")
                img = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if img is None:
                    raise RuntimeError(f"renderer 'gl': cannot read texture {path}")
                img = img[::-1, :, ::-1]  # first row = the image's last, RGB
            self._layers[key] = (float(len(self._images)), float(img.shape[1]), float(img.shape[0]))
            self._images.append(np.ascontiguousarray(img))
        return self._layers[key]

    def _texture_array(self):
        imgs = self._images or [np.zeros((1, 1, 3), np.uint8)]
        h = max(im.shape[0] for im in imgs)
        w = max(im.shape[1] for im in imgs)
        data = np.zeros((len(imgs), h, w, 4), np.uint8)  # RGBA: whole-word texel loads
        for k, im in enumerate(imgs):
            data[k, : im.shape[0], : im.shape[1], :3] = im
        tex = self.ctx.texture_array((w, h, len(imgs)), 4, data.tobytes(), dtype="u1")
        tex.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
        return tex

    def _shape(self, body, link, gtype, dims, fname):
        """(V, N, UV, texture key) of one visual shape in its visual frame, or None (TinyRenderer
        draws nothing)."""
        dims = np.asarray(dims, float)
        if gtype == p.GEOM_MESH and not fname:
            mv = mesh_of(self.cid, body)
            if mv is not None:
                I = mv.indices
                return mv.vertices[I], mv.normals[I], mv.uvs[I], mv.texture_id
            if any(c[2] == p.GEOM_MESH for c in p.getCollisionShapeData(body, link, physicsClientId=self.cid)):
                return None  # the default visual of an in-memory collision mesh: TinyRenderer draws nothing
            raise RuntimeError(f"renderer 'gl': body {body} has an in-memory mesh that was not registered "
                               "(create it with twin.world.scenes.add_textured_body)")
        if gtype == p.GEOM_MESH:
            name = fname.decode() if isinstance(fname, bytes) else fname
            mesh = tiny_shapes.load_stl(name) if name.lower().endswith(".stl") else load_obj(name)
            if mesh is None:
                return None
            V, N, UV = mesh
            return V * dims, N, UV, None
        if gtype == p.GEOM_BOX:
            return (*tiny_shapes.box(0.5 * dims), None)
        if gtype == p.GEOM_SPHERE:
            return (*tiny_shapes.sphere(float(dims[0])), None)
        if gtype == p.GEOM_CAPSULE:
            return (*tiny_shapes.capsule(float(dims[1]), float(dims[0])), None)
        if gtype == p.GEOM_CYLINDER:
            return (*tiny_shapes.cylinder(float(dims[1]), float(dims[0])), None)
        if gtype == p.GEOM_PLANE:
            return (*tiny_shapes.plane(), "checker")
        raise RuntimeError(f"renderer 'gl': body {body} link {link}: visual geometry type {gtype} is not supported "
                           "(boxes, spheres, capsules, cylinders, planes and meshes are)")

    def _collect(self):
        """[(body, link, (V, N, UV, texture (layer, w, h), rgba) per vertex in the link frame)] of
        every visual."""
        parts = []
        for body in range(p.getNumBodies(physicsClientId=self.cid)):
            body = p.getBodyUniqueId(body, physicsClientId=self.cid)
            for vs in p.getVisualShapeData(body, physicsClientId=self.cid):
                link, gtype, dims, fname = vs[1], vs[2], vs[3], vs[4]
                shape = self._shape(body, link, gtype, dims, fname)
                if shape is None:
                    continue
                V, N, UV, key = shape
                rgba, T_fv = tuple(vs[7]), pose_from_quat(vs[5], vs[6])
                if gtype == p.GEOM_MESH and not fname:  # registered: vertices and colour in the body frame
                    rgba, T_fv = mesh_of(self.cid, body).rgba, np.eye(4)
                n = len(V)
                geo = (V, N, UV, np.tile(self._layer(key), (n, 1)), np.tile(np.asarray(rgba, float), (n, 1)))
                parts.append((body, link, _transform(geo, T_fv)))
        return parts

    def _base_inertial_of(self, body) -> np.ndarray:
        """T_inertial_link of a body's base (PyBullet's base pose is the inertial frame's)."""
        if body not in self._base_inertial:
            info = p.getDynamicsInfo(body, -1, physicsClientId=self.cid)
            self._base_inertial[body] = invert(pose_from_quat(info[3], info[4]))
        return self._base_inertial[body]

    def _frame_pose(self, body, link) -> np.ndarray:
        """World pose of the frame the visual frames are given in: the URDF link frame (for the
        base, PyBullet's base pose is the inertial frame's: undo the local inertial frame)."""
        if link < 0:
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
            return pose_from_quat(pos, orn) @ self._base_inertial_of(body)
        st = p.getLinkState(body, link, physicsClientId=self.cid)
        return pose_from_quat(st[4], st[5])

    def _program(self, n: int, with_range: bool, with_mask: bool = False):
        """The scene program for draws of up to ``n`` parts, writing the range or not, and the
        robot mask or not (a mask implies the range attachment; compiled once per kind)."""
        key = (n, with_range, with_mask)
        if key not in self._progs:
            head = "#version 400\n#define NP %d\n%s%s" % (n, "#define WITH_RANGE\n" if with_range else "",
                                                       "#define WITH_MASK\n" if with_mask else "")
            prog = self.ctx.program(vertex_shader=head + _SCENE_VS, fragment_shader=head + _SCENE_FS)
            prog["textures"].value = 0
            prog["grey_w"].value = tuple(float(w) for w in GREY_WEIGHTS)
            self._progs[key] = prog
        return self._progs[key]

    def _build_draws(self) -> None:
        """Vertex buffers of up to MAX_PARTS parts each: the static bodies in world coordinates
        (part 0), each moving body or link in its frame (parts 1...)."""
        for obj in self._gpu:
            obj.release()
        self._gpu = []
        static, moving = [], []
        for (body, link), geos in self._parts.items():
            if link < 0 and body not in self._moving_bodies and body not in self._multi_link:
                T = pose_from_quat(*self._static_raw[body]) @ self._base_inertial_of(body)
                static += [_transform(g, T) for g in geos]
            else:
                moving.append(((body, link), geos))
        self._moving = [key for key, _ in moving]
        blocks = [static] + [geos for _, geos in moving]
        self._draws = []  # ([(vao, program) without, with range, with range and mask], first part, parts)
        for lo in range(0, len(blocks), MAX_PARTS):
            chunk = blocks[lo : lo + MAX_PARTS]
            rows = [np.hstack([g[0], g[1], g[2], g[3], g[4], np.full((len(g[0]), 1), float(k))])
                    for k, geos in enumerate(chunk) for g in geos]
            if not rows:
                continue
            size = min(MAX_PARTS, -(-len(chunk) // 16) * 16)
            verts, index = _indexed(np.concatenate(rows).astype("f4"))
            vbo, ibo = self.ctx.buffer(verts.tobytes()), self.ctx.buffer(index.tobytes())
            self._gpu += [vbo, ibo]
            draw = []
            for with_range, with_mask in ((False, False), (True, False), (True, True)):
                prog = self._program(size, with_range, with_mask)
                vao = self.ctx.vertex_array(prog, [(vbo, "3f 3f 2f 3f 4f 1f", "in_pos", "in_nrm", "in_uv", "in_tex",
                                                    "in_rgba", "in_part")], ibo, 4)
                self._gpu.append(vao)
                draw.append((vao, prog))
            self._draws.append((draw, lo, len(chunk)))

    @_current
    def sync(self) -> None:
        """Read the current world pose of every body or link that can move; a one-link body
        found away from where it was first seen is drawn on its own from then on. Bodies added or
        removed since the last call are picked up (changed colours or textures are not)."""
        if p.getNumBodies(physicsClientId=self.cid) != self._n_bodies:
            self._load_world()
        moved = {b for b, raw in self._static_raw.items() if b not in self._moving_bodies
                 and p.getBasePositionAndOrientation(b, physicsClientId=self.cid) != raw}
        if moved:
            self._moving_bodies |= moved
            self._build_draws()
        self._model = np.stack([np.eye(4)] + [self._frame_pose(*key) for key in self._moving])

    # -- lenses -------------------------------------------------------------------------------

    @_current
    def lens(self, plan) -> _Lens:
        """The GPU resources for one lens plan (:func:`twin.world.renderer.plan_lens`)."""
        ctx, mgl = self.ctx, self._mgl
        A_h, A_w = plan.atlas_shape
        H, W = plan.content.shape
        rects, clip = [], []
        for t in plan.tiles:
            rects.append((int(t.x0), int(A_h - t.y0 - t.height), int(t.width), int(t.height)))
            S = np.eye(4)
            S[0, 3], S[1, 3] = 1.0 / t.width, 1.0 / t.height  # sample where TinyRenderer does (pixel corners)
            P = np.asarray(t.proj, float).reshape(4, 4).T
            E = np.eye(4)
            E[:3, :3] = np.asarray(t.R_lens_eye, float).T  # eye <- lens
            clip.append(S @ P @ E)
        grey = ctx.texture((A_w, A_h), 1, dtype="f4")
        rng = ctx.texture((A_w, A_h), 1, dtype="f4")
        depth = ctx.depth_texture((A_w, A_h))
        depth.compare_func = ""
        look = ctx.texture((W, H), 4, _lookup(plan).tobytes(), dtype="f4")
        for tex in (grey, rng, depth, look):
            tex.filter = (mgl.NEAREST, mgl.NEAREST)
            tex.repeat_x = tex.repeat_y = False  # the gathers stay inside: clamping is the cheaper address
        mask = ctx.texture((A_w, A_h), 1, dtype="f4")
        mask.filter = (mgl.NEAREST, mgl.NEAREST)
        mask.repeat_x = mask.repeat_y = False
        out_g, out_r, out_m = (ctx.buffer(reserve=4 * W * H) for _ in range(3))
        fbos = (ctx.framebuffer([grey], depth), ctx.framebuffer([grey, rng], depth),
                ctx.framebuffer([grey, rng, mask], depth))
        lens = _Lens(rects, np.stack(clip), (W, H), [*fbos, grey, rng, mask, depth, look, out_g, out_r, out_m],
                     fbos[0], fbos[1], out_g, out_r, (grey, rng, depth), look, fbos[2], mask, out_m)
        self._lenses.append(lens)
        return lens

    @staticmethod
    def _padded(mats, n: int) -> bytes:
        """Column-major float32 bytes of (k, 4, 4) matrices padded to n."""
        out = np.zeros((n, 4, 4), "f4")
        out[: len(mats)] = mats.transpose(0, 2, 1)
        return out.tobytes()

    @_current
    def fisheye(self, lenses, poses, light, with_range: bool = False, mask_bodies=()) -> list:
        """Fisheye images of several lenses in one batch (both passes of every lens are queued
        before the first read-back, so that llvmpipe rasterises a lens while the next is set up;
        each lens's image is the same as alone).

        Args:
            lenses: :meth:`lens` results.
            poses: the lenses' 4x4 poses in the world.
            light: a :class:`twin.world.settings.LightSettings`.
            with_range: also return the range maps.
            mask_bodies: body ids whose pixels the third output marks (the robot's links).

        Returns:
            [((H, W) float32 grey levels 0-255, (H, W) float32 range in m or None, (H, W) float32
            robot mask or None)] per lens, rows top-down; 0 (NaN) where a plan has no content; the
            mask blends the four samples as the grey level does (> 0: a masked body is seen, also
            partly -- cv2.remap of the tiny path's 0/1 atlas). Call :meth:`sync` after the world moved.
        """
        masked = frozenset(int(b) for b in mask_bodies)
        for lens, T in zip(lenses, poses):
            self._atlas_pass(lens, np.asarray(T, float), light, with_range, masked)
        for lens in lenses:
            self._lookup_pass(lens, with_range, bool(masked))
        self.ctx.memory_barrier()
        out = []
        for lens in lenses:
            W, H = lens.size
            image = np.empty((H, W), np.float32)
            lens.out_grey.read_into(image)
            rng = mk = None
            if with_range:
                rng = np.empty((H, W), np.float32)
                lens.out_range.read_into(rng)
            if masked:
                mk = np.empty((H, W), np.float32)
                lens.out_mask.read_into(mk)
            out.append((image, rng, mk))
        return out

    def _atlas_pass(self, lens: _Lens, T, light, with_range: bool, masked=frozenset()) -> None:
        """Queue the lens's tiles into its atlas (and the robot mask of the ``masked`` bodies)."""
        ctx, mgl = self.ctx, self._mgl
        variant = 2 if masked else int(with_range)
        fbo = (lens.fbo_grey, lens.fbo_both, lens.fbo_mask)[variant]
        fbo.use()
        ctx.scissor = None
        ctx.viewport = (0, 0, fbo.width, fbo.height)
        g0 = _background_grey()
        fbo.clear(g0, g0, g0, 1.0, depth=1.0)
        if not self._draws:
            return
        ctx.enable_only(mgl.DEPTH_TEST | mgl.CULL_FACE)
        ld = np.asarray(light.direction, float)
        ld = ld / np.linalg.norm(ld)
        draws = [(d[variant], lo, n) for d, lo, n in self._draws]
        flags = np.array([0.0] + [1.0 if key[0] in masked else 0.0 for key in self._moving], "f4")
        for (_, pr), lo, n in draws:
            if masked:
                f = np.zeros(pr["mask_part"].array_length, "f4")
                f[:n] = flags[lo : lo + n]
                pr["mask_part"].write(f.tobytes())
            pr["light_dir"].value = tuple(ld)
            pr["light_color"].value = tuple(map(float, light.color))
            pr["ambient"].value = float(light.ambient)
            pr["diffuse"].value = float(light.diffuse)
            pr["specular"].value = float(light.specular)
            if with_range or masked:
                pr["eye"].value = tuple(map(float, T[:3, 3]))
        self._tex.use(0)
        M = self._model  # (P, 4, 4)
        clip = (lens.clip @ invert(T))[:, None] @ M[None]  # (tiles, P, 4, 4): tile clip <- part frame
        for t, rect in enumerate(lens.rects):
            ctx.viewport = rect
            ctx.scissor = rect
            for (vao, pr), lo, n in draws:
                size = pr["mvp"].array_length
                if t == 0 or len(draws) > 1:
                    pr["model"].write(self._padded(M[lo : lo + n], size))
                pr["mvp"].write(self._padded(clip[t, lo : lo + n], size))
                vao.render()
        ctx.scissor = None

    def _lookup_pass(self, lens: _Lens, with_range: bool, with_mask: bool = False) -> None:
        """Queue the lens's W x W lookup of its atlas into its output buffers."""
        W, H = lens.size
        for k, tex in enumerate((*lens.atlas, lens.lookup, lens.atlas_mask)):
            tex.use(2 + k)
        lens.out_grey.bind_to_storage_buffer(0)
        lens.out_range.bind_to_storage_buffer(1)
        lens.out_mask.bind_to_storage_buffer(2)
        self.remap["out_size"].value = (W, H)
        self.remap["with_range"].value = bool(with_range)
        self.remap["with_mask"].value = bool(with_mask)
        self.remap.run((W + 15) // 16, (H + 3) // 4)

    @_current
    def atlas(self, lens: _Lens) -> np.ndarray:
        """The grey atlas of the lens's last image as (rows top-down) float32, the
        layout of ``plan_lens``'s tables (for tests)."""
        grey = lens.atlas[0]
        a = np.frombuffer(grey.read(), np.float32).reshape(grey.height, grey.width)
        return a[::-1].copy()

    def close(self) -> None:
        """Release every GPU object and the context (also at garbage collection)."""
        if getattr(self, "ctx", None) is None:
            return
        objs = list(getattr(self, "_gpu", []))
        for lens in getattr(self, "_lenses", []):
            objs += lens.objs
        objs += list(getattr(self, "_progs", {}).values())
        objs += [getattr(self, k, None) for k in ("_tex", "remap")]
        self.ctx.__enter__()
        for obj in objs:
            try:
                if obj is not None:
                    obj.release()
            except Exception:  # noqa: BLE001 - best effort at teardown
                pass
        try:
            self.ctx.release()
        except Exception:  # noqa: BLE001 - best effort at teardown
            pass
        self.ctx = None
        if _CURRENT[0] is self:
            _CURRENT[0] = None
        elif _CURRENT[0] is not None:  # closed (e.g. collected) while another renderer was current
            _CURRENT[0].ctx.__enter__()

    def __del__(self):
        if _CURRENT is not None:  # at interpreter exit the module's globals may be gone already
            self.close()
