"""Property-based tests of every input the twin reads (hypothesis drives tests/fuzz/mutate.py):
a mutant of a shipped run, campaign, calibration or scene file, or a command line with a bad flag,
is either refused with one line naming the file (or the flag) or accepted as a valid spec -- never
another exception, never longer than a bound, and never accepted when no loader may accept it.
The large run behind docs/reliability.md is ``python -m tests.fuzz.run_fuzz``."""

import random
import shutil
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from tests.fuzz.mutate import structural, textual
from tests.fuzz.run_fuzz import CLI_BASE, CLI_POISON, ROOT, classify

RUNS = sorted((ROOT / "runs" / "real").glob("exp*.yaml"))
CELL = ROOT / "runs" / "real" / "cell.yaml"
CAMPAIGNS = sorted((ROOT / "runs" / "sim").glob("*.yaml"))
CALIB = ROOT / "calib" / "insta360_one_x2.yaml"
SCENES = sorted((ROOT / "twin" / "data" / "scenes").glob("*.yaml"))
def fast(n: int):
    """Deterministic examples (the same in every CI run), no per-example deadline (the bound is
    classify's)."""
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    phases=[Phase.explicit, Phase.generate],   # an example is a seed: nothing to shrink
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def mutant(src: Path, seed: int) -> tuple[bytes, bool]:
    rng = random.Random(seed)
    text = src.read_text()
    if seed % 4 == 3:
        data, sure, _ = textual(text, rng)
        return data, sure
    doc, sure, _ = structural(yaml.safe_load(text), rng, big=(1000, 5000))
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True).encode(), sure


def check(load, path: Path, data: bytes, sure: bool, where: str | None = None, bound_s: float = 10.0):
    path.write_bytes(data)
    cls, msg = classify(lambda: load(path), sure, where or str(path), bound_s)
    assert cls in ("refused", "ran"), (cls, msg)


@fast(320)
@given(st.integers(0, 10**9), st.sampled_from(RUNS))
def test_run_files(work, seed, src):
    from twin.runfile import load_run

    check(load_run, work / src.name, *mutant(src, seed))


@fast(80)
@given(st.integers(0, 10**9))
def test_cell_files(cell_work, seed):
    """A mutated cell file, read through the run file that names it."""
    from twin.runfile import load_run

    check(lambda p: load_run(p.parent / RUNS[0].name), cell_work / CELL.name, *mutant(CELL, seed))


@fast(160)
@given(st.integers(0, 10**9), st.sampled_from(CAMPAIGNS))
def test_campaign_files(work, seed, src):
    from twin.campaignfile import load_campaign

    check(load_campaign, work / src.name, *mutant(src, seed))


@fast(260)
@given(st.integers(0, 10**9))
def test_calibration_files(work, seed):
    from twin.calib import load_rig

    check(load_rig, work / CALIB.name, *mutant(CALIB, seed))


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """One directory for a test's mutants (each example overwrites its file)."""
    d = tmp_path_factory.mktemp("mutants")
    shutil.copy(CELL, d / CELL.name)   # the cell file the run files name
    return d


@pytest.fixture(scope="module")
def cell_work(tmp_path_factory):
    """A run file beside the mutated cell file it names."""
    d = tmp_path_factory.mktemp("cell-mutants")
    shutil.copy(RUNS[0], d / RUNS[0].name)
    return d


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    for p in SCENES:
        shutil.copy(p, d / p.name)
    return d


@fast(260)
@given(st.integers(0, 10**9), st.sampled_from(SCENES))
def test_scene_files(scene_dir, monkeypatch, seed, src):
    from twin.world import catalog

    monkeypatch.setattr(catalog, "scenes_dir", lambda: scene_dir)
    target = scene_dir / src.name
    try:
        check(lambda p: catalog.scene_params(p.stem), target, *mutant(src, seed), where=str(target))
    finally:
        shutil.copy(src, target)


@fast(60)
@given(st.sampled_from(sorted(CLI_BASE)), st.integers(0, 10**6), st.sampled_from([v for v, sure in CLI_POISON if sure]))
def test_command_lines_with_a_bad_flag(work, verb, k, bad):
    """A flag no command accepts in that place: one line, exit 2, nothing runs."""
    from click.testing import CliRunner

    from twin.cli import cli

    base, flags = CLI_BASE[verb]
    names = sorted(flags)
    flag = names[k % len(names)]
    if flag in ("--plant", "--renderer", "--preset", "--render-workers") and bad in ("nan", "inf"):
        bad = "bogus"
    args = list(base)
    if flag in args:
        i = args.index(flag)
        del args[i: i + 1 + flags[flag]]
    args += [flag] + [bad] * flags[flag]
    if verb != "plan-desired" and verb != "campaign":
        args += ["--out", str(work / "out" / ("x.png" if verb == "snapshot" else "o"))]
    r = CliRunner().invoke(cli, args)
    lines = [ln for ln in r.output.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("twin: error:"), (args, r.output)
    assert flag in lines[0] or "field '" in lines[0], (args, lines)   # it names the flag, or the field it fills
