"""Calibration loading and validation: every bad input names the file and the field."""

import copy

import numpy as np
import pytest
import yaml

from tests.helpers import mutate
from twin.calib import CalibrationError, default_calib_path, load_rig


@pytest.fixture
def doc():
    return yaml.safe_load(default_calib_path().read_text())


def write(tmp_path, doc, name="rig.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc) if not isinstance(doc, str) else doc)
    return p


def test_loads_real_one_x2():
    rig = load_rig()
    assert [c.width for c in rig.cameras] == [1152, 1152]
    assert rig.cameras[0].xi == pytest.approx(1.6023)
    z1 = rig.T_flange_camera[0][:3, 2]
    z2 = rig.T_flange_camera[1][:3, 2]
    # back to back along -y / +y of the flange (facts file), 16 cm out along x
    assert z1[1] < -0.99 and z2[1] > 0.99
    assert np.degrees(np.arccos(np.dot(z1, z2))) == pytest.approx(179.4, abs=0.5)
    assert rig.T_flange_camera[0][0, 3] == pytest.approx(0.162, abs=1e-3)


def test_width_rescales(tmp_path):
    rig = load_rig(width=200)
    assert rig.cameras[1].width == 200 and rig.cameras[1].au == pytest.approx(922.516889 * 200 / 1152)



BAD = [
    ("missing field", ("lenses", 0, "intrinsics", "au"), KeyError, r"lenses\[0\]\.intrinsics\.au.*missing"),
    ("extra field", ("lenses", 1, "intrinsics", "k1"), 0.1, r"lenses\[1\]\.intrinsics\.k1.*unknown"),
    ("wrong type", ("lenses", 0, "intrinsics", "av"), "nine hundred", r"lenses\[0\]\.intrinsics\.av.*number"),
    ("alpha <= 0", ("lenses", 0, "intrinsics", "au"), -5.0, r"lenses\[0\]\.intrinsics\.au.*\(0, "),
    ("xi < 0", ("lenses", 1, "intrinsics", "xi"), -0.2, r"lenses\[1\]\.intrinsics\.xi"),
    ("xi too large", ("lenses", 1, "intrinsics", "xi"), 42.0, r"lenses\[1\]\.intrinsics\.xi"),
    ("principal point outside", ("lenses", 0, "intrinsics", "v0"), 2000.0, r"lenses\[0\]\.intrinsics\.v0.*inside the image"),
    ("non-positive width", ("lenses", 0, "intrinsics", "width"), 0, r"lenses\[0\]\.intrinsics\.width"),
    ("non-integer height", ("lenses", 0, "intrinsics", "height"), 11.5, r"lenses\[0\]\.intrinsics\.height.*integer"),
    ("short translation", ("lenses", 0, "T_flange_lens", "translation_m"), [0.1, 0.2], r"T_flange_lens\.translation_m.*3 numbers"),
    ("non-unit quaternion", ("lenses", 1, "T_flange_lens", "quaternion_xyzw"), [1, 1, 0, 0], r"quaternion_xyzw.*unit"),
    ("nan", ("lenses", 0, "intrinsics", "u0"), float("nan"), r"lenses\[0\]\.intrinsics\.u0.*finite"),
    ("one lens only", ("lenses",), "__one__", r"'lenses'.*exactly 2"),
    ("wrong format", ("format",), "other/2", r"'format'"),
]


@pytest.mark.parametrize("what,path,value,pattern", BAD, ids=[b[0] for b in BAD])
def test_bad_calibration_names_file_and_field(tmp_path, doc, what, path, value, pattern):
    d = mutate(doc, path, value) if value != "__one__" else {**doc, "lenses": doc["lenses"][:1]}
    p = write(tmp_path, d)
    with pytest.raises(CalibrationError, match=pattern) as ei:
        load_rig(p)
    assert str(p) in str(ei.value)


def test_both_or_no_rotation_rejected(tmp_path, doc):
    d = copy.deepcopy(doc)
    d["lenses"][0]["T_flange_lens"]["thetau_deg"] = [1, 2, 3]
    with pytest.raises(CalibrationError, match="exactly one"):
        load_rig(write(tmp_path, d))


def test_thetau_form_equals_quaternion_form(tmp_path, doc):
    from scipy.spatial.transform import Rotation

    d = copy.deepcopy(doc)
    q = d["lenses"][0]["T_flange_lens"].pop("quaternion_xyzw")
    d["lenses"][0]["T_flange_lens"]["thetau_deg"] = np.degrees(Rotation.from_quat(q).as_rotvec()).tolist()
    np.testing.assert_allclose(load_rig(write(tmp_path, d)).T_flange_camera[0], load_rig().T_flange_camera[0], atol=1e-12)


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read"):
        load_rig(tmp_path / "nope.yaml")
    with pytest.raises(CalibrationError, match="not valid YAML"):
        load_rig(write(tmp_path, "lenses: [unclosed"))


@pytest.mark.parametrize("width", [0, -3, 2.5, "200"])
def test_bad_width(width):
    with pytest.raises(CalibrationError, match="width"):
        load_rig(width=width)
