"""The DHRenderer's tiles drawn with OpenGL (moderngl on EGL; Mesa's llvmpipe on a CPU-only
machine) instead of PyBullet's TinyRenderer, from the same PyBullet world.

What it reproduces of TinyRenderer (``examples/TinyRenderer`` in bullet3, read to match it):

* geometry: every visual shape of every body at its current PyBullet pose -- in-memory meshes as
  registered by the scene builder (:mod:`twin.world.meshes`), OBJ and binary STL files, and the
  primitives (box, sphere, capsule, cylinder, plane; also the default visual PyBullet gives a
  collision-only body) tessellated as TinyRenderer tessellates them (:mod:`twin.world.tiny_shapes`);
  placed at the URDF link frame times the visual frame (for a base, PyBullet's base pose times the
  inverse local inertial frame), vertices scaled, normals only rotated; back faces culled; bodies
  added or removed are picked up;
* samples: TinyRenderer evaluates pixel ``i`` at NDC ``2 i / w - 1`` (not the pixel centre), so the
  projection is shifted by half a pixel; rows are returned top-down;
* shading, per channel in 0-255: texel ``t = trunc(texel * rgba)``, then ``trunc(ambient t +
  (diffuse max(0, n.l) + specular max(0, r_z)^2) t light_color)`` clipped to 255, with ``n`` the
  interpolated world normal and ``l`` the normalised light direction; nearest texel ``(int(fract(u)
  w), int(fract(v) h))``; the texture's first row is the image's last (TinyRenderer flips textures
  on load); white where nothing is drawn;
* depth: the OpenGL window depth, the same convention PyBullet returns.

It does not reproduce TinyRenderer's rasterisation rule at shared edges, its float rounding, its
call-parity dependence, nor textures named in OBJ material files; images differ from TinyRenderer's at silhouettes and by rare texel
neighbours (measured in ``tests/test_gl_renderer.py`` and the README).
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from twin.geometry import invert, pose_from_quat
from twin.validate import InputError
from twin.world import tiny_shapes
from twin.world.meshes import load_obj, mesh_of, texture_path

_VERTEX = """
#version 330
uniform mat4 mvp;
uniform mat3 rot;
in vec3 in_pos;
in vec3 in_nrm;
in vec2 in_uv;
in vec3 in_tex;
in vec4 in_rgba;
out vec3 nrm;
out vec2 uv;
flat out vec3 tex;
flat out vec4 rgba;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    nrm = rot * in_nrm;
    uv = in_uv;
    tex = in_tex;
    rgba = in_rgba;
}
"""

_FRAGMENT = """
#version 330
uniform sampler2DArray textures;
uniform vec3 light_dir;
uniform vec3 light_color;
uniform float ambient;
uniform float diffuse;
uniform float specular;
in vec3 nrm;
in vec2 uv;
flat in vec3 tex;
flat in vec4 rgba;
out vec4 color;
void main() {
    vec3 texel = vec3(255.0);
    if (tex.x >= 0.0) {  // (layer, width, height)
        ivec2 size = ivec2(tex.yz + 0.5);
        ivec2 ij = ivec2(fract(uv) * vec2(size)) % size;
        texel = floor(texelFetch(textures, ivec3(ij, int(tex.x + 0.5)), 0).rgb * 255.0 + 0.5);
    }
    vec3 t = floor(texel * rgba.rgb);
    vec3 bn = normalize(nrm);
    vec3 r = normalize(bn * (dot(bn, light_dir) * 2.0) - light_dir);
    float spec = pow(max(r.z, 0.0), 2.0);
    float dif = max(0.0, dot(bn, light_dir));
    vec3 c = ambient * t + (diffuse * dif + specular * spec) * t * light_color;
    color = vec4(min(floor(c), vec3(255.0)), 1.0);
}
"""


def _transform(geo, T):
    V, N, UV, L, C = geo
    return V @ T[:3, :3].T + T[:3, 3], N @ T[:3, :3].T, UV, L, C


class GLUnavailable(InputError):
    """Renderer 'gl' cannot run here (moderngl missing or no EGL context): one line, exit 2."""


def gl_available() -> bool:
    """Whether renderer 'gl' can run here (moderngl installed and an EGL context can be made)."""
    try:
        GLTiles.check()
        return True
    except GLUnavailable:
        return False


class GLTiles:
    """Draws perspective tiles of one PyBullet client's world.

    All of a client's textures go into one texture array (smaller ones padded), the bodies
    that have not moved since they were first seen into one vertex buffer in world coordinates, and
    each moving body or link into its own buffer in its frame: about a dozen draws per tile.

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
            return moderngl, moderngl.create_standalone_context(backend="egl")
        except Exception as exc:  # pragma: no cover - depends on the machine
            raise GLUnavailable(f"renderer 'gl': no EGL OpenGL context on this machine ({exc})") from exc

    @classmethod
    def check(cls) -> None:
        """Raise :class:`GLUnavailable` (with the reason) if renderer 'gl' cannot run here."""
        cls._context()[1].release()

    def __init__(self, client_id: int):
        moderngl, self.ctx = self._context()
        self._mgl = moderngl
        self.cid = int(client_id)
        self.prog = self.ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self._fbos = {}
        self._tex = None
        self._load_world()
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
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
        data = np.zeros((len(imgs), h, w, 3), np.uint8)
        for k, im in enumerate(imgs):
            data[k, : im.shape[0], : im.shape[1]] = im
        tex = self.ctx.texture_array((w, h, len(imgs)), 3, data.tobytes())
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

    def _vao(self, geos):
        data = np.hstack([np.concatenate([g[i] for g in geos]) for i in range(5)]).astype("f4")
        vbo = self.ctx.buffer(data.tobytes())
        self._gpu.append(vbo)
        return self.ctx.vertex_array(self.prog, [(vbo, "3f 3f 2f 3f 4f", "in_pos", "in_nrm", "in_uv", "in_tex",
                                                  "in_rgba")])

    def _build_draws(self) -> None:
        for obj in getattr(self, "_gpu", []):
            obj.release()
        self._gpu = []
        static, self._moving = [], []
        for (body, link), geos in self._parts.items():
            if link < 0 and body not in self._moving_bodies and body not in self._multi_link:
                T = pose_from_quat(*self._static_raw[body]) @ self._base_inertial_of(body)
                static += [_transform(g, T) for g in geos]
            else:
                self._moving.append(((body, link), self._vao(geos)))
        self._static = self._vao(static) if static else None
        self._gpu += [vao for _, vao in self._moving] + ([self._static] if self._static is not None else [])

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
        self._model = [self._frame_pose(*key) for key, _ in self._moving]

    # -- drawing ------------------------------------------------------------------------------

    def _fbo(self, w, h):
        if (w, h) not in self._fbos:
            color = self.ctx.renderbuffer((w, h), 4, dtype="f4")
            depth = self.ctx.depth_renderbuffer((w, h))
            self._fbos[(w, h)] = self.ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
        return self._fbos[(w, h)]

    def tile(self, width: int, height: int, view: list, proj: list, light, with_depth: bool = False):
        """One tile: ((height, width, 3) float32 RGB 0-255 rows top-down, (height, width) float32
        OpenGL depth or None). ``view`` and ``proj`` are column-major 4x4 lists as for
        ``getCameraImage``; ``light`` a :class:`twin.world.settings.LightSettings`. Call
        :meth:`sync` after the world moved."""
        V = np.asarray(view, float).reshape(4, 4).T
        P = np.asarray(proj, float).reshape(4, 4).T
        S = np.eye(4)
        S[0, 3], S[1, 3] = 1.0 / width, 1.0 / height  # sample where TinyRenderer does (pixel corners)
        PV = S @ P @ V
        fbo = self._fbo(width, height)
        fbo.use()
        self.ctx.viewport = (0, 0, width, height)
        fbo.clear(255.0, 255.0, 255.0, 1.0, depth=1.0)
        ld = np.asarray(light.direction, float)
        ld = ld / np.linalg.norm(ld)
        pr = self.prog
        pr["light_dir"].value = tuple(ld)
        pr["light_color"].value = tuple(map(float, light.color))
        pr["ambient"].value = float(light.ambient)
        pr["diffuse"].value = float(light.diffuse)
        pr["specular"].value = float(light.specular)
        self._tex.use(0)
        mvp, rot = pr["mvp"], pr["rot"]
        if self._static is not None:
            mvp.write(PV.T.astype("f4").tobytes())
            rot.write(np.eye(3, dtype="f4").tobytes())
            self._static.render()
        for (_, vao), M in zip(self._moving, self._model):
            mvp.write((PV @ M).T.astype("f4").tobytes())
            rot.write(np.ascontiguousarray(M[:3, :3].T).astype("f4").tobytes())
            vao.render()
        rgb = np.frombuffer(fbo.read(components=3, dtype="f4"), dtype=np.float32).reshape(height, width, 3)[::-1]
        depth = None
        if with_depth:
            depth = np.frombuffer(fbo.read(attachment=-1, components=1, dtype="f4"),
                                  dtype=np.float32).reshape(height, width)[::-1]
        return rgb, depth

    def close(self) -> None:
        """Release every GPU object and the context (also at garbage collection)."""
        if getattr(self, "ctx", None) is None:
            return
        objs = list(getattr(self, "_gpu", []))
        if getattr(self, "_tex", None) is not None:
            objs.append(self._tex)
        for fbo in getattr(self, "_fbos", {}).values():
            objs += [fbo] + list(fbo.color_attachments) + [fbo.depth_attachment]
        for obj in objs + [getattr(self, "prog", None)]:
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

    def __del__(self):
        self.close()
