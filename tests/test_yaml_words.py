"""YAML numbers and words as a user writes them: 1e1 and 1e-3 are numbers, an unquoted on / off
means the lights' switch, and values that are meaningless physically (a range of 1e-320 m) are
refused with the bound and its unit."""

import pytest

from twin.runfile import RunFileError, load_run
from twin.yamlio import parse_yaml_text

BASE = """experiment: words
scene: {name: analytic}
plant: {kind: free}
displacement: {t_m: [0.05, 0, 0], thetau_deg: [0, 0, 2]}
methods: [dhpvs]
camera: {width: 32}
"""


def test_exponents_without_a_dot_are_numbers():
    doc = parse_yaml_text("a: 1e1\nb: 1e-3\nc: -2E+5\nd: 2.5e-1\ne: '1e1'\nf: 7\n", "t")
    assert doc == {"a": 10.0, "b": 0.001, "c": -200000.0, "d": 0.25, "e": "1e1", "f": 7}


def test_a_run_file_reads_them(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text(BASE + "control: {gain: 5e-1}\nfeature: {rho_m: 1e0}\nevents: [{iteration: 2, lights: off}, "
                        "{iteration: 4, lights: on}]\n")
    spec = load_run(p)
    assert spec.control.gain == 0.5 and spec.feature.rho_m == 1.0
    assert [e.lights for e in spec.events] == ["off", "on"]


@pytest.mark.parametrize("field, value, expected", [
    ("feature: {rho_m: 1e-320}", "rho_m", "a number in [0.02, 100] (m)"),
    ("control: {gain: 1e-9}", "gain", "a number in [1e-06, 10000] (1/s)"),
    ("loop: {frame_period_s: 1e-7}", "frame_period_s", "a number in [0.0001, 10] (s)"),
])
def test_physically_meaningless_values_are_refused_with_the_bound(tmp_path, field, value, expected):
    p = tmp_path / "r.yaml"
    p.write_text(BASE + field + "\n")
    with pytest.raises(RunFileError) as exc:
        load_run(p)
    msg = str(exc.value)
    assert str(p) in msg and value in msg and expected in msg and "\n" not in msg


def test_an_unquoted_word_read_as_a_boolean_says_how_to_write_it(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text(BASE.replace("experiment: words", "experiment: no"))
    with pytest.raises(RunFileError, match="quote the word"):
        load_run(p)
