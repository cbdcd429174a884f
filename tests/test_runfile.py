"""Run files: every shipped file parses; malformed ones are refused naming file, field, expectation."""

import pytest
import yaml

from tests.helpers import assert_refuses_unreadable_and_invalid_yaml, mutate
from twin.runfile import RunFileError, load_run, runs_dir

REAL = sorted((runs_dir() / "real").glob("exp*.yaml"))


def test_six_real_experiments_parse():
    assert [p.stem for p in REAL] == [f"exp{i}" for i in range(1, 7)]
    specs = [load_run(p) for p in REAL]
    assert specs[0].displacement.t_m == (0.076, 0.019, 0.001)
    assert specs[4].scene.name == "lab_people" and specs[5].scene.name == "hall"
    assert len(specs[5].events) == 4
    assert specs[1].paper["hpvs-c1"]["outcome"] == "violation"


@pytest.fixture
def doc():
    return yaml.safe_load(REAL[0].read_text())


BAD = [
    (["displacement"], None, "'displacement'.*missing"),
    (["displacement", "t_m"], [0.1, 0.2], r"displacement\.t_m.*3 numbers"),
    (["displacement", "thetau_deg"], [1, "x", 3], r"displacement\.thetau_deg\[1\].*number"),
    (["scene", "name"], "moon", r"scene\.name.*lab"),
    (["plant", "kind"], "boat", r"plant\.kind"),
    (["plant", "desired_joints_deg"], [0, 0, 0], r"plant\.desired_joints_deg.*6 numbers"),
    (["methods"], ["dhpvs", "ibvs"], r"methods\[1\]"),
    (["camera", "width"], -5, r"camera\.width.*integer in \[8, 3700\]"),
    (["control", "gain"], 0, r"control.*gain"),
    (["control", "law"], "newton", r"control.*law"),
    (["loop", "max_iterations"], 2.5, r"loop\.max_iterations.*integer"),
    (["feature", "rho_m"], -1.0, r"feature.*rho_m"),
    (["colour"], "blue", r"'colour'.*unknown"),
    (["paper", "dhpvs", "outcome"], "won", r"paper\.dhpvs\.outcome"),
]


@pytest.mark.parametrize("path,value,pattern", BAD, ids=[".".join(b[0]) for b in BAD])
def test_malformed_run_file(tmp_path, doc, path, value, pattern):
    d = mutate(doc, path, value, delete=None)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(RunFileError, match=pattern) as ei:
        load_run(p)
    assert str(p) in str(ei.value)


def test_unreadable_and_not_yaml(tmp_path):
    assert_refuses_unreadable_and_invalid_yaml(load_run, RunFileError, tmp_path, "experiment: [")


def test_unknown_safety_key_is_a_one_line_refusal(tmp_path, doc):
    """An unknown key in the safety section names the file and the field (it used to be a TypeError
    deep inside the world's construction)."""
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(mutate(doc, ["safety"], {"bogus": 1}, delete=None)))
    with pytest.raises(RunFileError, match=r"field 'safety\.bogus': expected one of the fields joint_margin_deg"):
        load_run(p)
    from click.testing import CliRunner

    from twin.cli import cli

    res = CliRunner().invoke(cli, ["replay", str(p), "--no-record", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "safety.bogus" in res.output and "Traceback" not in res.output


def test_round_trip_and_dotted_overrides():
    """to_doc() is the run file of a spec; with_fields() validates exactly as a file."""
    from twin.runfile import parse_run

    for p in REAL:
        s = load_run(p)
        assert parse_run(s.to_doc(), p) == s
    s = load_run(REAL[0]).with_fields({"camera.width": 64, "loop.max_iterations": 7, "sensor.vignetting_strength": 0.3,
                                       "render.ambient": 0.5})
    assert (s.camera.width, s.loop.max_iterations, s.sensor.vignetting_strength) == (64, 7, 0.3)
    assert s.scene.light.ambient == 0.5 and s.sensor.auto_exposure  # the rest of the preset stays
    with pytest.raises(RunFileError, match=r"field 'loop\.max_iterations': expected an integer in \[1, "):
        load_run(REAL[0]).with_fields({"loop.max_iterations": 0})
