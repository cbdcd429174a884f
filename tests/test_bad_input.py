"""Bad input a user can write gets one line naming the file (or the flag), the field and what was
expected, and nothing runs. One test per kind of bad input: file encoding and structure, run-file
sections, calibration values, command-line flags (checked at the edge), and values a loader used to
accept although they mean nothing. (Faults -- kills, full disks, corrupt stores -- are in
test_faults.py; generated mutants are in test_fuzz.py.)"""

import os
import shutil

import pytest
import yaml
from click.testing import CliRunner

from tests.helpers import mutate
from twin.calib import load_rig
from twin.cli import cli
from twin.runfile import load_run, runs_dir
from twin.validate import InputError

EXP1 = runs_dir() / "real" / "exp1.yaml"
CALIB = EXP1.parent.parent.parent / "calib" / "insta360_one_x2.yaml"


def one_line(exc: InputError, *needles) -> str:
    msg = str(exc)
    assert "\n" not in msg and len(msg) <= 500, msg
    for n in needles:
        assert n in msg, (n, msg)
    return msg


def write_run(tmp_path, path, value, name="bad.yaml"):
    d = mutate(yaml.safe_load(EXP1.read_text()), path, value)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    shutil.copy(EXP1.parent / "cell.yaml", tmp_path / "cell.yaml")   # the cell file the run file names
    return p


# ------------------------------------------------------------------ file encoding and structure


def test_non_utf8_bytes(tmp_path):
    p = tmp_path / "b.yaml"
    p.write_bytes(b"experiment: caf\xe9\n")
    with pytest.raises(InputError) as ei:
        load_run(p)
    one_line(ei.value, str(p), "UTF-8")


def test_deep_nesting(tmp_path):
    p = tmp_path / "deep.yaml"
    p.write_text("experiment: " + "[" * 1000 + "]" * 1000 + "\n")
    with pytest.raises(InputError) as ei:
        load_run(p)
    one_line(ei.value, str(p), "deep")


def test_alias_bomb(tmp_path):
    bomb = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    prev = "a"
    for n in "bcdefghi":
        bomb += f"{n}: &{n} [" + ",".join([f"*{prev}"] * 9) + "]\n"
        prev = n
    p = tmp_path / "bomb.yaml"
    p.write_text(bomb)
    with pytest.raises(InputError) as ei:
        load_run(p)
    one_line(ei.value, str(p), "aliases")


def test_huge_file_and_huge_list(tmp_path):
    big = tmp_path / "big.yaml"
    with open(big, "w") as f:
        f.write("experiment: x\n# " + "x" * (60 << 20) + "\n")
    with pytest.raises(InputError) as ei:
        load_run(big)
    one_line(ei.value, str(big), "bytes")
    lst = tmp_path / "list.yaml"
    lst.write_text("experiment: x\nmethods: [" + ",".join(["0"] * 1_000_000) + "]\n")
    with pytest.raises(InputError) as ei:
        load_run(lst)
    one_line(ei.value, str(lst))


def test_syntax_error_is_one_line_with_its_position(tmp_path):
    p = tmp_path / "syn.yaml"
    p.write_text("experiment: x\nscene: {name: lab\n")
    with pytest.raises(InputError) as ei:
        load_run(p)
    one_line(ei.value, str(p), "line ")


def test_calibration_path_to_a_device_or_a_fifo(tmp_path):
    """camera.calib pointing at /dev/zero (it used to fill memory) or at a FIFO (it used to wait
    for a writer forever) is refused before it is opened."""
    p = write_run(tmp_path, ["camera", "calib"], "/dev/zero")
    r = CliRunner().invoke(cli, ["replay", str(p), "--method", "dhpvs", "--max-iter", "1", "--width", "16",
                                 "--no-record", "--out", str(tmp_path / "o")])
    lines = [ln for ln in r.output.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert r.exit_code == 2 and len(lines) == 1 and "/dev/zero" in lines[0] and "regular file" in lines[0], r.output
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    with pytest.raises(InputError) as ei:
        load_rig(fifo)
    one_line(ei.value, str(fifo), "regular file")


# ------------------------------------------------------------------ run-file sections

SECTIONS = [
    (["safety"], {"bogus": 1}, "safety.bogus"),
    (["render"], {"ambient": -1}, "render.ambient"),
    (["events"], 3, "events"),
    (["sensor"], {"preset": ["realistic"]}, "sensor.preset"),
    (["experiment"], "x" * 300, "experiment"),
    (["experiment"], "a\x00b", "experiment"),
    (["safety"], {"joint_margin_deg": float("nan")}, "safety.joint_margin_deg"),
    (["render"], {"light_direction": [float("nan"), 0, 1]}, "render.light_direction"),
    (["feature", "border_px"], 100000, "feature.border_px"),
    (["plant", "substeps"], 1_000_000_000, "plant.substeps"),
    (["feature", "blur_sigma_px"], 1.0e6, "feature.blur_sigma_px"),
    (["title"], "y" * 100_000, "title"),
    (["plant", "command"], "jump", "plant.command"),
    (["plant", "step_period_s"], 0.0, "plant.step_period_s"),
    (["plant", "latency_frames"], 2, "plant.latency_frames"),
    (["safety"], {"enforce": "no"}, "safety.enforce"),
]


@pytest.mark.parametrize("path,value,field", SECTIONS, ids=[s[2] + f"-{i}" for i, s in enumerate(SECTIONS)])
def test_run_file_sections_are_checked_where_they_are_read(tmp_path, path, value, field):
    p = write_run(tmp_path, path, value)
    with pytest.raises(InputError) as ei:
        load_run(p)
    one_line(ei.value, str(p), f"'{field}")


def test_plant_substeps_is_used():
    from twin.runfile import RunSpec

    spec = load_run(EXP1).with_fields({"plant.substeps": 3})
    assert isinstance(spec, RunSpec) and spec.plant.substeps == 3
    from twin.cell import open_cell

    with open_cell(spec.with_fields({"camera.width": 16}), lenses=(0,)) as cell:
        assert cell.plant.substeps == 3


# ------------------------------------------------------------------ calibration values


@pytest.mark.parametrize("field,value", [("au", 1e9), ("au", 1e308), ("width", 1_000_000_000), ("xi", float("nan"))])
def test_calibration_values_out_of_range(tmp_path, field, value):
    d = yaml.safe_load(CALIB.read_text())
    d["lenses"][0]["intrinsics"][field] = value
    p = tmp_path / "calib.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError) as ei:
        load_rig(p)
    one_line(ei.value, str(p), f"lenses[0].intrinsics.{field}")


# ------------------------------------------------------------------ command-line flags

FREE = ["servo", "--plant", "free", "--scene", "analytic", "--displacement", "0.05", "0", "0", "0", "0", "2",
        "--max-iter", "1", "--width", "16", "--no-record"]
FLAGS = [
    (["replay", "1", "--max-iter", "0"], "--max-iter"),
    (["replay", "1", "--seed", "-1"], "--seed"),
    (FREE + ["--gain", "0"], "--gain"),
    (FREE + ["--gain", "nan"], "--gain"),
    (FREE + ["--gain", "inf"], "--gain"),
    (FREE[:6] + ["nan", "0", "0", "0", "0", "2"] + FREE[12:], "--displacement"),
    (FREE[:6] + ["1e300", "0", "0", "0", "0", "2"] + FREE[12:], "displacement.t_m[0]"),
    (["servo", "--displacement", "0", "1e9", "0", "0", "0", "0"], "displacement.t_m[1]"),
    (FREE + ["--width", "20000"], "--width"),
    (FREE + ["--width", "0"], "--width"),
    (["servo", "--scene", "analytic", "--displacement", "0.05", "0", "0", "0", "0", "2"], "analytic"),
    (["snapshot", "--out", "x.txt"], "--out"),
    (["snapshot", "--scene", "bogus", "--out", "x.png"], "--scene"),
    (["snapshot", "--joints", "400", "0", "90", "0", "90", "0", "--out", "x.png"], "--joints"),
    (["snapshot", "--joints", "nan", "0", "90", "0", "90", "0", "--out", "x.png"], "--joints"),
    (["snapshot", "--pose", "nan", "0", "1", "0", "0", "0", "--out", "x.png"], "--pose"),
    (["snapshot", "--time", "nan", "--out", "x.png"], "--time"),
    (["servo", "--plant", "free", "--scene", "lab", "--desired-pose", "50", "0", "1.3", "0", "0", "0",
      "--displacement", "0.03", "0", "0.02", "2", "0", "-2", "--no-record"], "outside the cell box"),
    (["plan-desired", str(EXP1), "--tube", "nan"], "--tube"),
]


@pytest.mark.parametrize("args,needle", FLAGS, ids=[" ".join(a[:1] + [n]) for a, n in FLAGS])
def test_flags_are_checked_at_the_edge(tmp_path, args, needle):
    args = list(args)
    if args[0] in ("servo", "replay"):
        args += ["--out", str(tmp_path / "o")]
    else:
        args = [a if a != "x.png" else str(tmp_path / "x.png") for a in args]
    r = CliRunner().invoke(cli, args)
    lines = [ln for ln in r.output.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("twin: error:"), r.output
    assert needle in lines[0], lines[0]
    assert not (tmp_path / "o").exists() and not (tmp_path / "x.png").exists()


def test_long_values_are_cut_in_messages(tmp_path):
    p = write_run(tmp_path, ["scene", "name"], "m" * 100_000)
    with pytest.raises(InputError) as ei:
        load_run(p)
    assert len(one_line(ei.value, str(p), "scene.name")) < 500
