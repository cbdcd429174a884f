"""Renderer and light settings (plain data, no PyBullet): what a run file's ``render`` section and
a scene's ``light`` block hold, validated where they are made.

TinyRenderer's lighting (see :mod:`twin.world.renderer`):
``c = ambient * t + (diffuse * max(0, n.l) + specular * max(0, r_z)^2) * t * light_color``, with t
the texel colour; every term is view-independent.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass

import numpy as np

from twin.validate import FieldError, boolean, choice, number, vector

#: ITU-R BT.601 luma weights for R, G, B (grey levels = weights . RGB, no gamma handling).
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114], dtype=np.float32)

RENDERERS = ("tiny", "gl")

#: Largest light coefficient accepted (TinyRenderer clips at 255 anyway).
_COEF_MAX = 10.0


@dataclass(frozen=True)
class LightSettings:
    """TinyRenderer's single directional light plus ambient term (all passed on every call).

    Attributes:
        direction: direction *towards* the light in the world frame (normalised by the renderer).
        color: RGB multiplier of the diffuse and specular terms (not of the ambient term).
        ambient, diffuse, specular: coefficients of the lighting formula (module docstring).
        shadow: shadow mapping (2.5x slower and shadow acne: off by default; not with 'gl').
        distance: light distance (m), used only by the shadow map.
    """

    direction: tuple[float, float, float] = (0.35, 0.25, 0.9)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.5
    specular: float = 0.0
    shadow: bool = False
    distance: float = 10.0

    def __post_init__(self):
        d = vector(self.direction, "direction", 3, lo=-1e6, hi=1e6)
        if not np.any(d):
            raise FieldError("direction", "a non-zero 3-vector", self.direction)
        object.__setattr__(self, "direction", d)
        object.__setattr__(self, "color", vector(self.color, "color", 3, lo=0.0, hi=_COEF_MAX))
        for k in ("ambient", "diffuse", "specular"):
            object.__setattr__(self, k, number(getattr(self, k), k, lo=0.0, hi=_COEF_MAX))
        object.__setattr__(self, "shadow", boolean(self.shadow, "shadow"))
        object.__setattr__(self, "distance", number(self.distance, "distance", lo=0.0, lo_open=True, hi=1e4, unit="m"))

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
class LightOverrides:
    """Light fields a run file sets over its scene's light (None: the scene's value).

    In a run file they sit in the ``render`` section as ``light_direction``, ``light_color``,
    ``ambient``, ``diffuse``, ``specular``, ``shadow``; they change the scene's light, so its
    lights-off schedule dims the changed light.
    """

    direction: tuple[float, float, float] | None = None
    color: tuple[float, float, float] | None = None
    ambient: float | None = None
    diffuse: float | None = None
    specular: float | None = None
    shadow: bool | None = None

    #: run-file key -> field
    FILE_KEYS = {"light_direction": "direction", "light_color": "color", "ambient": "ambient",
                 "diffuse": "diffuse", "specular": "specular", "shadow": "shadow"}

    def __post_init__(self):
        given = self.given()
        if given:
            try:
                LightSettings(**given)       # the same checks as a full light
            except FieldError as exc:
                raise FieldError(exc.field, exc.expected, exc.value) from None

    def given(self) -> dict:
        """{field: value} of the fields set."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.given().items()}


@dataclass(frozen=True)
class RenderSettings:
    """Renderer configuration (record :meth:`to_dict` with every run).

    Attributes:
        renderer: 'tiny' (PyBullet ER_TINY_RENDERER, CPU, deterministic; the default) or 'gl' (the
            same world drawn with OpenGL through moderngl on EGL, :mod:`twin.world.gl_renderer`;
            needs ``pip install 'twin[gl]'`` and an EGL driver; shadows unsupported).
        light: the default light of :meth:`DHRenderer.render` (None: the scene's light, filled in
            when the run's world is built).
        near_m, far_m: clipping planes of every tile (near >= 5 mm; the camera body must stay
            behind the lens planes or nearer than near_m).
        render_fov_deg: full angle around the optical axis out to which the cube tiles are rendered
            (>= the lens fov, so that blur and gradients near the image circle see content). The
            default 202 deg renders 5.5 deg (~6 px at W = 200) past the 191 deg circle: the 3 px
            mask border, a 7-tap derivative and a 5x5 pre-blur need ~5 px.
        face_scale: cube-face resolution relative to the fisheye centre, face px across 90 deg
            F = round(face_scale * 2 * max(au, av) / (1 + xi)); 0.9 by default (docs/renderer.md:
            the most faithful of the values measured against a supersampled render, and 16 %
            cheaper than 1.0).
        history_guard: start every lens render at an even count of camera calls in the client,
            so that an image depends only on the state and not on the calls made before it
            (:mod:`twin.world.renderer`). Off only to measure the effect.
    """

    renderer: str = "tiny"
    light: LightSettings | None = LightSettings()
    near_m: float = 0.02
    far_m: float = 60.0
    render_fov_deg: float = 202.0
    face_scale: float = 0.9
    history_guard: bool = True

    def __post_init__(self):
        if isinstance(self.light, dict):
            object.__setattr__(self, "light", LightSettings(**self.light))
        if self.light is not None and not isinstance(self.light, LightSettings):
            raise FieldError("light", "light settings (a mapping of their fields)", self.light)
        choice(self.renderer, "renderer", RENDERERS)
        if self.renderer == "gl" and self.light is not None and self.light.shadow:
            raise FieldError("shadow", "false with renderer 'gl' (it draws no shadows)", True)
        object.__setattr__(self, "near_m", number(self.near_m, "near_m", lo=0.005, hi=10.0, unit="m"))
        object.__setattr__(self, "far_m", number(self.far_m, "far_m", lo=0.1, hi=1000.0, unit="m"))
        if not self.near_m < self.far_m:
            raise FieldError("far_m", f"more than near_m ({self.near_m:g} m)", self.far_m)
        object.__setattr__(self, "render_fov_deg", number(self.render_fov_deg, "render_fov_deg", lo=0.0, lo_open=True,
                                                          hi=360.0, hi_open=True, unit="deg"))
        object.__setattr__(self, "face_scale", number(self.face_scale, "face_scale", lo=0.1, hi=8.0))
        object.__setattr__(self, "history_guard", boolean(self.history_guard, "history_guard"))

    def with_light(self, light: LightSettings) -> "RenderSettings":
        """A copy whose default light is ``light``."""
        return dataclasses.replace(self, light=light)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["light"] = None if self.light is None else self.light.to_dict()
        d["pybullet_renderer"] = "ER_TINY_RENDERER" if self.renderer == "tiny" else None
        d["grey_weights"] = GREY_WEIGHTS.tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RenderSettings":
        keys = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in keys})
