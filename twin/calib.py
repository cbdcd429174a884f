"""Dual-hemispherical rig calibration: two UCM lenses and their poses in the rig (flange) frame.

The rig frame F_Theta of the paper is the robot flange (link6), Sec. V. A calibration file is
YAML (see ``calib/insta360_one_x2.yaml`` for the format, units and rotation convention).
Every error names the file and the field and says what was expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from twin.camera import UnifiedCamera
from twin.geometry import invert, make_pose, twist_transform
from twin.yamlio import read_yaml

_INTRINSIC_FIELDS = ("au", "av", "u0", "v0", "xi", "width", "height")
_INTRINSIC_OPTIONAL = ("fov_deg",)
#: xi above this is not a physical fisheye/catadioptric lens (the ONE X2 has 1.6).
XI_MAX = 10.0


class CalibrationError(ValueError):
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
    return Path(__file__).resolve().parent.parent / "calib" / "insta360_one_x2.yaml"


def _err(path, field, msg) -> CalibrationError:
    return CalibrationError(f"{path}: field '{field}': {msg}")


def _number(path, field, value, *, integer=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a number"
        raise _err(path, field, f"expected {kind}, got {type(value).__name__} {value!r}")
    if integer and not float(value).is_integer():
        raise _err(path, field, f"expected an integer, got {value!r}")
    if not math.isfinite(float(value)):
        raise _err(path, field, f"expected a finite number, got {value!r}")
    return int(value) if integer else float(value)


def _vector(path, field, value, n) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise _err(path, field, f"expected a list of {n} numbers, got {value!r}")
    return np.array([_number(path, f"{field}[{i}]", v) for i, v in enumerate(value)])


def _check_keys(path, field, d, required, optional=()) -> None:
    if not isinstance(d, dict):
        raise _err(path, field, f"expected a mapping, got {type(d).__name__}")
    missing = [k for k in required if k not in d]
    if missing:
        raise _err(path, f"{field}.{missing[0]}" if field else missing[0], "missing")
    extra = [k for k in d if k not in required and k not in optional]
    if extra:
        allowed = ", ".join((*required, *optional))
        raise _err(path, f"{field}.{extra[0]}" if field else extra[0], f"unknown field (allowed: {allowed})")


def _parse_camera(path, field, d) -> UnifiedCamera:
    _check_keys(path, field, d, _INTRINSIC_FIELDS, _INTRINSIC_OPTIONAL)
    vals = {k: _number(path, f"{field}.{k}", d[k], integer=k in ("width", "height")) for k in _INTRINSIC_FIELDS}
    for k in ("au", "av"):
        if vals[k] <= 0:
            raise _err(path, f"{field}.{k}", f"expected > 0 (px), got {vals[k]}")
    for k in ("width", "height"):
        if vals[k] <= 0:
            raise _err(path, f"{field}.{k}", f"expected a positive image size (px), got {vals[k]}")
    if not 0.0 <= vals["xi"] <= XI_MAX:
        raise _err(path, f"{field}.xi", f"expected 0 <= xi <= {XI_MAX}, got {vals['xi']}")
    for k, size in (("u0", "width"), ("v0", "height")):
        if not -0.5 <= vals[k] <= vals[size] - 0.5:
            raise _err(path, f"{field}.{k}", f"principal point outside the image [-0.5, {vals[size] - 0.5}], got {vals[k]}")
    fov = _number(path, f"{field}.fov_deg", d.get("fov_deg", 191.0))
    if not 0.0 < fov < 360.0:
        raise _err(path, f"{field}.fov_deg", f"expected 0 < fov_deg < 360, got {fov}")
    return UnifiedCamera(**vals, fov_deg=fov)


def _parse_pose(path, field, d) -> np.ndarray:
    _check_keys(path, field, d, ("translation_m",), ("quaternion_xyzw", "thetau_deg"))
    t = _vector(path, f"{field}.translation_m", d["translation_m"], 3)
    has_q, has_tu = "quaternion_xyzw" in d, "thetau_deg" in d
    if has_q == has_tu:
        raise _err(path, field, "expected exactly one of 'quaternion_xyzw' and 'thetau_deg'")
    if has_q:
        q = _vector(path, f"{field}.quaternion_xyzw", d["quaternion_xyzw"], 4)
        n = np.linalg.norm(q)
        if abs(n - 1.0) > 1e-6:
            raise _err(path, f"{field}.quaternion_xyzw", f"expected a unit quaternion (x, y, z, w), norm is {n:.9f}")
        R = Rotation.from_quat(q / n)
    else:
        R = Rotation.from_rotvec(np.radians(_vector(path, f"{field}.thetau_deg", d["thetau_deg"], 3)))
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
    path = Path(path) if path is not None else default_calib_path()
    doc = read_yaml(path, "calibration file", CalibrationError)
    _check_keys(path, "", doc, ("format", "lenses"), ("name", "rig_frame"))
    if doc["format"] != "twin-dh-rig/1":
        raise _err(path, "format", f"expected 'twin-dh-rig/1', got {doc['format']!r}")
    if doc.get("rig_frame", "flange") != "flange":
        raise _err(path, "rig_frame", f"expected 'flange', got {doc['rig_frame']!r}")
    lenses = doc["lenses"]
    if not isinstance(lenses, list) or len(lenses) != 2:
        raise _err(path, "lenses", f"expected a list of exactly 2 lenses (c1, c2), got {lenses!r:.80}")
    cams, poses, names = [], [], []
    for i, lens in enumerate(lenses):
        f = f"lenses[{i}]"
        _check_keys(path, f, lens, ("intrinsics", "T_flange_lens"), ("name",))
        names.append(str(lens.get("name", f"c{i + 1}")))
        cams.append(_parse_camera(path, f"{f}.intrinsics", lens["intrinsics"]))
        poses.append(_parse_pose(path, f"{f}.T_flange_lens", lens["T_flange_lens"]))
    rig = DHRig(tuple(cams), tuple(poses), tuple(names), str(path))
    if width is not None:
        if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or width <= 0:
            raise CalibrationError(f"{path}: width: expected a positive integer (px per lens), got {width!r}")
        rig = rig.scaled(int(width))
    return rig
