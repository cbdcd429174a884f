"""Method plug-ins through the 'twin.methods' entry-point group: the example package is
discovered without installing it (entry_points is replaced), broken plug-ins give one line."""

import importlib.metadata
import pathlib
import textwrap

import numpy as np
import pytest

import twin.methods as tm
from twin.analytic import AnalyticBoxWorld, lens_poses
from twin.calib import load_rig
from twin.control import ControlConfig
from twin.geometry import make_pose, pose_error, pose_from_tu, se3_exp
from twin.photometric import FeatureConfig

EXAMPLE_SRC = pathlib.Path(__file__).resolve().parent.parent / "examples" / "twin-method-example" / "src"


def example_entry_point_value():
    """The value the example's pyproject.toml declares for dhpvs-lm."""
    text = (EXAMPLE_SRC.parent / "pyproject.toml").read_text()
    block = text.split('[project.entry-points."twin.methods"]')[1]
    line = next(ln for ln in block.splitlines() if ln.startswith("dhpvs-lm"))
    return line.split("=", 1)[1].strip().strip('"')


@pytest.fixture
def plugins(monkeypatch):
    """install(*(name, value)): make entry_points(group='twin.methods') return these."""
    monkeypatch.syspath_prepend(str(EXAMPLE_SRC))
    calls = []

    def install(*pairs):
        eps = [importlib.metadata.EntryPoint(n, v, tm.ENTRY_POINT_GROUP) for n, v in pairs]

        def fake(**kw):
            calls.append(kw)
            return eps if kw.get("group") == tm.ENTRY_POINT_GROUP else []

        monkeypatch.setattr(importlib.metadata, "entry_points", fake)
        tm.reload_plugins()
        return calls

    yield install
    tm.reload_plugins()


def test_example_plugin_is_discovered_lazily_and_servoes(plugins):
    calls = plugins(("dhpvs-lm", example_entry_point_value()))
    assert tm.get("dhpvs").name == "dhpvs" and calls == []  # built-ins need no discovery
    assert tm.names()[-1] == "dhpvs-lm" and len(calls) == 1
    m = tm.get("dhpvs-lm")
    assert len(calls) == 1  # discovered once
    assert m.lenses == (0, 1) and m.Options().mu == 0.01
    with pytest.raises(ValueError, match="field 'options': mu: expected"):
        tm.make_options(m, {"mu": 0})

    rig = load_rig(width=64)
    box = AnalyticBoxWorld(seed=1)
    T_des = make_pose(t=[0.3, 0.2, 1.3])
    acq = lambda T: [a.image for a in box.render(rig.cameras, lens_poses(T, rig.T_flange_camera))]  # noqa: E731
    servo = m.build(rig.cameras, rig.T_flange_camera, acq(T_des), FeatureConfig(), ControlConfig(gain=0.7), {"mu": 0.1})
    T = T_des @ pose_from_tu([0.1, -0.08, 0.06], [3.0, -2.0, 3.0])
    for _ in range(40):
        st = servo.step(acq(T))
        T = T @ se3_exp(st.v_rig)
    te, re = pose_error(T, T_des)
    assert np.linalg.norm(te) < 1e-3 and np.linalg.norm(re) < 0.05 and st.extra == {"mu": 0.1}


def test_broken_plugins_are_reported_in_one_line(plugins, tmp_path, monkeypatch):
    (tmp_path / "bad_twin_plugins.py").write_text(textwrap.dedent("""
        import dataclasses
        import twin_method_example as ex

        NOT_A_METHOD = object()
        STEALS_DHPVS = dataclasses.replace(ex.METHOD, name="dhpvs")
        RENAMED = dataclasses.replace(ex.METHOD, name="other-name")
    """))
    (tmp_path / "crashes_on_import.py").write_text("raise RuntimeError('no GPU\\nfound')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    plugins(("dhpvs-lm", example_entry_point_value()),
            ("missing", "no_such_module:METHOD"),
            ("crashes", "crashes_on_import:METHOD"),
            ("not-a-method", "bad_twin_plugins:NOT_A_METHOD"),
            ("dhpvs", "bad_twin_plugins:STEALS_DHPVS"),
            ("renamed", "bad_twin_plugins:RENAMED"))
    assert "dhpvs-lm" in tm.names()  # a good plug-in survives its broken neighbours
    assert tm.get("dhpvs").summary.startswith("DHPVS: both lenses")  # the built-in is not replaced
    errors = tm.plugin_errors()
    assert set(errors) == {"missing", "crashes", "not-a-method", "dhpvs", "renamed"}
    expect = {"missing": "ModuleNotFoundError", "crashes": "RuntimeError: no GPU found",
              "not-a-method": "missing name", "dhpvs": "already registered", "renamed": "not 'renamed'"}
    for name, msg in errors.items():
        assert "\n" not in msg and f"entry point '{name} = " in msg and expect[name] in msg, msg
    for name in ("missing", "crashes", "not-a-method", "renamed"):
        with pytest.raises(tm.PluginError, match=f"entry point '{name} = "):
            tm.get(name)
        assert name not in tm.names()
    with pytest.raises(tm.UnknownMethodError, match="dhpvs-lm"):
        tm.get("still-unknown")
