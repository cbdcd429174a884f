"""The scene's geometry and content as unknowns: ``room_scale`` (room size and depth range) and
``wall_panels`` (large low-frequency structures and their contrast), with today's scenes unchanged
at their defaults."""

import hashlib
import json

import numpy as np
import pytest

from twin.world import textures
from twin.world.catalog import (SCENE_NAMES, SceneError, WALL_ANCHOR_M, _scene_doc, check_overrides, expand_room,
                                scene_params)
from twin.validate import FieldError


def _sha(p) -> str:
    return hashlib.sha1(json.dumps(p, sort_keys=True, default=str).encode()).hexdigest()


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_defaults_leave_every_scene_as_it_is(name):
    doc, _ = _scene_doc(name)
    doc["name"] = name
    assert _sha(scene_params(name)) == _sha(doc)
    assert textures.texture_key(5, "wall", 64) == textures.texture_key(5, "wall", 64, gain=1.0)


def test_room_scale_moves_the_walls_and_what_stands_against_them():
    base = scene_params("lab")
    big = scene_params("lab", room_scale=2.0)
    lo, hi = np.array(base["shell"]["min_m"]), np.array(base["shell"]["max_m"])
    lo2, hi2 = np.array(big["shell"]["min_m"]), np.array(big["shell"]["max_m"])
    c = 0.5 * (lo + hi)
    np.testing.assert_allclose(lo2[:2], c[:2] + 2 * (lo[:2] - c[:2]))
    np.testing.assert_allclose(hi2[:2], c[:2] + 2 * (hi[:2] - c[:2]))
    assert lo2[2] == lo[2] and hi2[2] == hi[2]                         # the ceiling stays
    objs = {o["name"]: o for o in base["objects"]}
    for o in big["objects"]:
        before = objs[o["name"]]["position_m"]
        if o["name"] == "shelf_1":                                        # against the north wall (y max)
            assert hi2[1] - o["position_m"][1] == pytest.approx(hi[1] - before[1])
        if o["name"].startswith("lamp"):                                  # free-standing: scales about the centre
            assert o["position_m"][0] == pytest.approx(c[0] + 2 * (before[0] - c[0]))
    assert big["robot_mount"] == base["robot_mount"] and big["free_boxes"] == base["free_boxes"]
    items = {i["name"]: i for i in base["wall_items"]}
    for it in big["wall_items"]:
        k = 0 if it["wall"] in ("north", "south") else 1
        assert it["at_m"][0] == pytest.approx(c[k] + 2 * (items[it["name"]]["at_m"][0] - c[k]))
    small = scene_params("lab", room_scale=0.8)
    assert np.all(np.array(small["cell_box"]["max_m"]) <= np.array(small["shell"]["max_m"]) - 0.05 + 1e-12)
    assert WALL_ANCHOR_M > 0


def test_room_scale_is_checked():
    with pytest.raises(SceneError, match=r"room_scale.*expected a number"):
        scene_params("lab", room_scale=10.0)
    with pytest.raises(FieldError, match="inner_walls"):
        check_overrides("house", {"room_scale": 1.5})


def test_wall_panels_are_large_bright_or_dark_structures_on_the_walls():
    p = scene_params("lab", wall_panels={"count": 6, "contrast": 0.4, "seed": 3})
    panels = [i for i in p["wall_items"] if i["name"].startswith("wall_panel_")]
    assert len(panels) == 6
    lo, hi = np.array(p["shell"]["min_m"]), np.array(p["shell"]["max_m"])
    for it in panels:
        assert it["texture"]["gain"] in (pytest.approx(0.6), pytest.approx(1.4))
        w, h = it["size_m"]
        assert 1.0 <= max(w, h) <= 2.5 and it["depth_m"] < 0.005
        k = 0 if it["wall"] in ("north", "south") else 1
        assert lo[k] < it["at_m"][0] - w / 2 and it["at_m"][0] + w / 2 < hi[k]
        assert lo[2] < it["at_m"][1] - h / 2 and it["at_m"][1] + h / 2 < hi[2]
    again = scene_params("lab", wall_panels={"count": 6, "contrast": 0.4, "seed": 3})
    other = scene_params("lab", wall_panels={"count": 6, "contrast": 0.4, "seed": 4})
    assert again["wall_items"] == p["wall_items"] and other["wall_items"] != p["wall_items"]
    with pytest.raises(SceneError, match=r"wall_panels\.contrast"):
        scene_params("lab", wall_panels={"count": 2, "contrast": 2.0})


def test_texture_gain_scales_the_brightness():
    a = textures.make_texture(5, 64, "wall").astype(float)
    b = textures.make_texture(5, 64, "wall", gain=0.6).astype(float)
    assert b.mean() / a.mean() == pytest.approx(0.6, abs=0.01)
    assert textures.texture_key(5, "wall", 64, gain=0.6) != textures.texture_key(5, "wall", 64)


def test_a_scene_with_panels_and_a_larger_room_builds():
    from twin.world.assembly import open_world

    with open_world("lab", 0, overrides={"room_scale": 1.5, "wall_panels": {"count": 3, "contrast": 0.3}}) as w:
        sc = w.scene
        assert {"wall_panel_1", "wall_panel_2", "wall_panel_3"} <= set(sc.obstacles)
        assert sc.describe()["room_scale"] == 1.5
        assert sc.clearance([0.0, 3.0, 1.5]) > 0.2          # beyond the file's north wall (y = 2.5)
    assert expand_room(scene_params("hall")) == scene_params("hall")
