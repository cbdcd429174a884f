"""Dual-hemispherical rig calibration: two UCM lenses and their poses in the rig (flange) frame.

The rig frame F_Theta of the paper is the robot flange (link6), Sec. V. A calibration file is
YAML (see ``calib/insta360_one_x2.yaml`` for the format, units and rotation convention).
Every error names the file and the field and says what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from twin.camera import UnifiedCamera
from twin.geometry import invert, make_pose, twist_transform
from twin.resources import locate, shipped_dir
from twin.validate import FieldError, InputError, choice, keys, located, number, sequence, text, vector
from twin.yamlio import read_yaml

_INTRINSIC_FIELDS = ("au", "av", "u0", "v0", "xi", "width", "height")
_INTRINSIC_OPTIONAL = ("fov_deg",)
#: xi above this is not a physical fisheye/catadioptric lens (the ONE X2 has 1.6).
XI_MAX = 10.0
#: Largest calibrated image side (px).
SIZE_MAX = 16384
#: Largest generalised focal length relative to the image width (a 191 deg ONE X2 lens: 0.79).
FOCAL_MAX_PER_WIDTH = 20.0
#: Largest lens offset from the flange (m).
LEVER_MAX_M = 2.0


class CalibrationError(InputError):
    """A calibration file is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class DHRig:
    """A dual-hemispherical rig: lens c1 then c2, and each lens frame's pose in the rig frame."""

    cameras: tuple[UnifiedCamera, UnifiedCamera]
    T_flange_camera: tuple[np.ndarray, np.ndarray]
    names: tuple[str, str] = ("c1", "c2")
    source: str = ""

    @property
    def V_camera_rig(self) -> tuple[np.ndarray, np.ndarray]:
        """Twist transforms ^{ci}V_Theta of eq. 17 (rig twist -> lens twist), full lever arm."""
        return tuple(twist_transform(invert(T)) for T in self.T_flange_camera)

    def scaled(self, width: int) -> "DHRig":
        """The rig at a working resolution of ``width`` px per lens (intrinsics scaled exactly)."""
        return DHRig(tuple(c.scaled(width) for c in self.cameras), self.T_flange_camera, self.names, self.source)

    def to_dict(self) -> dict:
        """JSON-able description for run summaries."""
        out = {"source": self.source, "lenses": []}
        for name, cam, T in zip(self.names, self.cameras, self.T_flange_camera):
            out["lenses"].append(
                {
                    "name": name,
                    "intrinsics": {k: getattr(cam, k) for k in (*_INTRINSIC_FIELDS, "fov_deg")},
                    "T_flange_lens": np.asarray(T).tolist(),
                }
            )
        return out


def default_calib_path() -> Path:
    """``$TWIN_CALIB`` or the repository's ``calib/insta360_one_x2.yaml``."""
    import os

    env = os.environ.get("TWIN_CALIB")
    if env:
        return Path(env)
    return shipped_dir("calib") / "insta360_one_x2.yaml"


def _parse_camera(field, d) -> UnifiedCamera:
    keys(d, field, _INTRINSIC_FIELDS, _INTRINSIC_OPTIONAL)
    vals = {}
    for k in ("width", "height"):
        vals[k] = number(d[k], f"{field}.{k}", lo=8, hi=SIZE_MAX, integer=True, unit="px")
    for k in ("au", "av"):
        vals[k] = number(d[k], f"{field}.{k}", lo=0.0, lo_open=True, hi=FOCAL_MAX_PER_WIDTH * vals["width"],
                         unit=f"px, at most {FOCAL_MAX_PER_WIDTH:g} x width")
    vals["xi"] = number(d["xi"], f"{field}.xi", lo=0.0, hi=XI_MAX)
    for k, size in (("u0", "width"), ("v0", "height")):
        vals[k] = number(d[k], f"{field}.{k}", lo=-0.5, hi=vals[size] - 0.5, unit="px, inside the image")
    fov = number(d.get("fov_deg", 191.0), f"{field}.fov_deg", lo=0.0, lo_open=True, hi=360.0, hi_open=True, unit="deg")
    return UnifiedCamera(**vals, fov_deg=fov)


def _parse_pose(field, d) -> np.ndarray:
    keys(d, field, ("translation_m",), ("quaternion_xyzw", "thetau_deg"))
    t = np.array(vector(d["translation_m"], f"{field}.translation_m", 3, lo=-LEVER_MAX_M, hi=LEVER_MAX_M, unit="m"))
    has_q, has_tu = "quaternion_xyzw" in d, "thetau_deg" in d
    if has_q == has_tu:
        raise FieldError(field, "exactly one of 'quaternion_xyzw' and 'thetau_deg'")
    if has_q:
        q = np.array(vector(d["quaternion_xyzw"], f"{field}.quaternion_xyzw", 4, lo=-1.0, hi=1.0))
        n = np.linalg.norm(q)
        if abs(n - 1.0) > 1e-6:
            raise FieldError(f"{field}.quaternion_xyzw", f"a unit quaternion (x, y, z, w); its norm is {n:.9f}")
        R = Rotation.from_quat(q / n)
    else:
        R = Rotation.from_rotvec(np.radians(vector(d["thetau_deg"], f"{field}.thetau_deg", 3, lo=-360.0, hi=360.0,
                                                   unit="deg")))
    return make_pose(R, t)


def load_rig(path=None, width=None) -> DHRig:
    """Read a rig calibration YAML and optionally rescale it to ``width`` px per lens.

    Args:
        path: the YAML file (default :func:`default_calib_path`).
        width: working resolution per lens (px); alpha_u, alpha_v, u0, v0 scale, xi stays.

    Returns:
        A :class:`DHRig` with ``.cameras`` (c1, c2) and ``.T_flange_camera`` (two 4x4).

    Raises:
        CalibrationError: naming the file and the field.
    """
    path = locate(path) if path is not None else default_calib_path()
    doc = read_yaml(path, "calibration file", CalibrationError)
    try:
        keys(doc, "", ("format", "lenses"), ("name", "rig_frame"))
        choice(doc["format"], "format", ("twin-dh-rig/1",))
        choice(doc.get("rig_frame", "flange"), "rig_frame", ("flange",))
        text(doc.get("name", ""), "name", max_len=200)
        lenses = sequence(doc["lenses"], "lenses", min_len=2, max_len=2)
        cams, poses, names = [], [], []
        for i, lens in enumerate(lenses):
            f = f"lenses[{i}]"
            keys(lens, f, ("intrinsics", "T_flange_lens"), ("name",))
            names.append(text(lens.get("name", f"c{i + 1}"), f"{f}.name", max_len=32, allow_empty=False))
            cams.append(_parse_camera(f"{f}.intrinsics", lens["intrinsics"]))
            poses.append(_parse_pose(f"{f}.T_flange_lens", lens["T_flange_lens"]))
    except FieldError as exc:
        raise located(CalibrationError, path, exc.field, exc.detail) from None
    rig = DHRig(tuple(cams), tuple(poses), tuple(names), str(path))
    if width is not None:
        try:
            width = number(width, "width", lo=8, hi=4096, integer=True, unit="px per lens")
        except FieldError as exc:
            raise CalibrationError(f"{path}: working {exc}") from None
        rig = rig.scaled(int(width))
    return rig
