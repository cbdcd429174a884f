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
    (["camera", "width"], -5, r"camera\.width.*integer in \[8, 4096\]"),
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
