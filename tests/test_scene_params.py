"""Scene parameters a run file reaches (``scene.params``): the surface-detail family of the textures
(bit-identical at its default, texture version 1 at detail 1), the people's phase seed, and their
validation."""

import dataclasses
import hashlib

import numpy as np
import pytest

from twin.world import textures
from twin.world.catalog import check_overrides, scene_params
from twin.validate import FieldError

#: Pinned: sha1 of make_texture(5, 64, kind).tobytes() and texture_key(5, kind, 64) at detail 0 (today's
#: textures and cache keys, which detail must not change), and the sha1 texture version 1's generator
#: (TEXTURE_VERSION twin-tex-1) gives, which detail 1 must reproduce.
BEFORE = {"wall": ("7a8d80474b506add906d84e39926a1d9c9cf7e39", "bdd129af1d4c16b8"),
          "poster": ("635554e35ea94e782abc2c06eff24ee8cfede281", "6e95aadc4d66a33d"),
          "metal": ("b166fc46f739130aa808f48d0d8f22f085abdfdb", "a1eb535d4f8f11f7")}
VERSION1 = {"wall": "01b089240c50be87ffdd0ebf00de7cc00e43cf5d", "poster": "f8112cb55a4cf93092d230d1d4a2026ba4b4983a",
            "metal": "986f5d3a01c9bca9763b800dfe79911b22b86008"}


def sha(img) -> str:
    return hashlib.sha1(np.ascontiguousarray(img).tobytes()).hexdigest()


@pytest.mark.parametrize("kind", sorted(BEFORE))
def test_detail_0_is_the_texture_of_before_and_1_that_of_version_1(kind):
    assert sha(textures.make_texture(5, 64, kind)) == BEFORE[kind][0]
    assert sha(textures.make_texture(5, 64, kind, detail=0.0)) == BEFORE[kind][0]
    assert textures.texture_key(5, kind, 64) == BEFORE[kind][1] == textures.texture_key(5, kind, 64, detail=0.0)
    assert sha(textures.make_texture(5, 64, kind, detail=1.0)) == VERSION1[kind]
    assert textures.texture_key(5, kind, 64, detail=1.0) != BEFORE[kind][1]


def test_detail_interpolates_slope_and_blur(monkeypatch):
    k = textures.KINDS["floor"]
    assert textures.detail_params("floor", 0.0) == (k.slope, k.blur_px)
    assert textures.detail_params("floor", 1.0) == (textures.V1_SLOPE["floor"], textures.V1_BLUR_PX["floor"])
    s, b = textures.detail_params("floor", 0.5)
    assert s == pytest.approx((k.slope + textures.V1_SLOPE["floor"]) / 2) and b == pytest.approx(6.0)
    assert textures.detail_params("floor", 1.0, blur_px=4.0)[1] == pytest.approx(2.0)  # same factor as the kind's
    # detail d is the generator with the kind's slope and blur moved to d: nothing else changes
    monkeypatch.setitem(textures.KINDS, "floor", dataclasses.replace(k, slope=s, blur_px=b))
    half = textures.make_texture(2, 64, "floor")
    monkeypatch.setitem(textures.KINDS, "floor", k)
    assert np.array_equal(half, textures.make_texture(2, 64, "floor", detail=0.5))
    with pytest.raises(ValueError, match="detail"):
        textures.detail_params("floor", 1.5)
    # finer detail: more power at high frequencies
    f, p0 = textures.radial_power_spectrum(textures.make_texture(2, 128, "wall"))
    _, p1 = textures.radial_power_spectrum(textures.make_texture(2, 128, "wall", detail=1.0))
    hi = f > 8
    assert p1[hi].sum() / p1.sum() > 5 * p0[hi].sum() / p0.sum()


def test_people_phase_seed_draws_phases_over_one_cycle():
    from twin.world.scenes import PersonPath, people_phases

    base = scene_params("lab_people")
    assert people_phases(base) == [float(p["phase_m"]) for p in base["people"]]
    a = people_phases(scene_params("lab_people", people_phase_seed=7))
    assert a == people_phases(scene_params("lab_people", people_phase_seed=7)) != people_phases(
        scene_params("lab_people", people_phase_seed=8))
    for per, ph in zip(base["people"], a):
        cycle = PersonPath(tuple(map(tuple, per["path_m"])), 1.0, 0.0, per["closed"]).length_m
        assert 0.0 <= ph <= (cycle if per["closed"] else 2 * cycle)


@pytest.mark.parametrize("over, field", [
    ({"texture_detail": 1.5}, "texture_detail"),
    ({"texture_scale": 0}, "texture_scale"),
    ({"people_phase_seed": -1}, "people_phase_seed"),
    ({"name": "hall"}, "name"),
    ({"wobble": 1}, "wobble"),
])
def test_scene_overrides_are_checked(over, field):
    with pytest.raises(FieldError) as ei:
        check_overrides("lab_people", over)
    assert ei.value.field == field


def test_run_file_scene_params(tmp_path):
    import yaml

    from twin.runfile import RunFileError, load_run, parse_run, runs_dir

    doc = yaml.safe_load((runs_dir() / "real" / "exp5.yaml").read_text())
    doc.pop("uncertain", None)
    doc.pop("cell", None)   # the cell file sits beside the shipped run files, not beside p.yaml
    doc["scene"]["params"] = {"texture_scale": 2.0, "texture_detail": 0.5, "people_phase_seed": 3}
    spec = parse_run(doc, "p.yaml")
    assert spec.scene.overrides() == {"texture_scale": 2.0, "texture_detail": 0.5, "people_phase_seed": 3}
    assert parse_run(spec.to_doc(), "p.yaml") == spec
    doc["scene"]["params"] = {"texture_detail": "fine"}
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(RunFileError, match=rf"^{p}: field 'scene\.params\.texture_detail': expected a number in \[0, 1\]"):
        load_run(p)
    doc["scene"] = {"name": "analytic", "params": {"texture_scale": 2.0}}
    doc["plant"] = {"kind": "free"}
    with pytest.raises(RunFileError, match=r"field 'scene\.params': expected no params with the 'analytic' scene"):
        parse_run(doc, "p.yaml")
