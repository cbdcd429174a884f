"""The twin as an installed package: the wheel carries robots/, calib/ and runs/; twin.resources finds
them in a checkout and in an installed layout; BLAS thread limits hold in runs and pool workers
without an environment variable."""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from twin import resources
from twin.calib import default_calib_path
from twin.runfile import runs_dir

REPO = Path(__file__).resolve().parent.parent
#: What a wheel build reads: the project files and the package and data trees.
BUILD_INPUTS = ("pyproject.toml", "setup.py", "README.md", "twin", *resources.SHIPPED)


def _data_files() -> list[str]:
    """Every file of the repository's robots/, calib/ and runs/, relative to the repository."""
    return sorted(p.relative_to(REPO).as_posix() for top in resources.SHIPPED for p in (REPO / top).rglob("*")
                  if p.is_file() and "__pycache__" not in p.parts)


def _copy_tree(dst: Path, names=BUILD_INPUTS) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in names:
        src = REPO / name
        (shutil.copytree(src, dst / name, ignore=ignore) if src.is_dir() else shutil.copy2(src, dst / name))
    return dst


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("TWIN_CALIB", "TWIN_RUNS_DIR", "TWIN_ROBOTS_DIR",
                                                             "PYTHONPATH", "OPENBLAS_NUM_THREADS")}
    return dict(env, **extra)


def test_the_wheel_carries_every_shipped_file(tmp_path):
    """pip wheel of a clean copy of the sources: every file of robots/, calib/ and runs/ is in it at
    twin/_shipped/<path>, and so are the package's scenes and every module."""
    src = _copy_tree(tmp_path / "src")
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(tmp_path / "dist")],
                   check=True, capture_output=True, text=True)
    (wheel,) = (tmp_path / "dist").glob("twin-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    data = _data_files()
    assert any(f.endswith("a0509.urdf") for f in data) and any(f.startswith("calib/") for f in data)
    assert [f for f in data if f"twin/_shipped/{f}" not in names] == []
    modules = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "twin").rglob("*.py"))
    scenes = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "twin" / "data").rglob("*.yaml"))
    assert [f for f in modules + scenes if f not in names] == []
    assert not [n for n in names if "__pycache__" in n or n.startswith(("robots/", "calib/", "runs/"))]


def test_the_shipped_data_has_a_packaging_pattern():
    """Every file under robots/, calib/ and runs/ matches a pattern setup.py packages (a new kind of
    file, a texture say, cannot be left out of the wheel unnoticed)."""
    import ast
    import fnmatch

    tree = ast.parse((REPO / "setup.py").read_text())
    (patterns,) = [ast.literal_eval(n.value) for n in tree.body
                   if isinstance(n, ast.Assign) and [t.id for t in n.targets] == ["DATA"]]
    missing = [f for f in _data_files() if not any(fnmatch.fnmatch(Path(f).name, p) for p in patterns)]
    assert missing == []


def test_a_checkout_reads_the_top_level_directories():
    assert resources.source_root() == REPO
    for name in resources.SHIPPED:
        assert resources.shipped_dir(name) == REPO / name
    assert resources.robots_dir() == REPO / "robots"
    assert runs_dir() == REPO / "runs" or "TWIN_RUNS_DIR" in os.environ
    assert default_calib_path() == REPO / "calib" / "insta360_one_x2.yaml" or "TWIN_CALIB" in os.environ
    with pytest.raises(ValueError, match="expected one of robots, calib, runs"):
        resources.shipped_dir("docs")


def test_locate_finds_a_shipped_file_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resources.locate("runs/real/exp1.yaml") == REPO / "runs" / "real" / "exp1.yaml"
    assert resources.locate("calib/insta360_one_x2.yaml") == REPO / "calib" / "insta360_one_x2.yaml"
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "mine.yaml").write_text("x: 1\n")
    assert resources.locate("runs/mine.yaml") == Path("runs/mine.yaml")          # the working directory's own
    assert resources.locate("runs/nowhere.yaml") == Path("runs/nowhere.yaml")    # unchanged: the error names it
    assert resources.locate("docs/x.md") == Path("docs/x.md")


INSTALLED_PROBE = r"""
import json, os
from twin import resources
from twin.calib import default_calib_path, load_rig
from twin.runfile import input_digests, load_run, runs_dir
spec = load_run("runs/real/exp1.yaml")
same_calib = input_digests("calib/insta360_one_x2.yaml", "lab", True)["calib"] == input_digests(None, "lab", True)["calib"]
print(json.dumps({"source_root": str(resources.source_root()),
                  "dirs": {n: str(resources.shipped_dir(n)) for n in resources.SHIPPED},
                  "robots": str(resources.robots_dir()), "runs": str(runs_dir()), "calib": str(default_calib_path()),
                  "run_source": spec.source, "rig": len(load_rig("calib/insta360_one_x2.yaml").cameras),
                  "same_calib": same_calib}))
"""


def _installed_layout(tmp_path) -> Path:
    """site/twin/ with the data under site/twin/_shipped/, as a wheel installs it (no pyproject.toml)."""
    site = tmp_path / "site"
    site.mkdir()
    _copy_tree(site, ("twin",))
    _copy_tree(site / "twin" / resources.INSTALLED, resources.SHIPPED)
    (tmp_path / "elsewhere").mkdir()
    return site


def test_an_installed_layout_reads_its_own_copy(tmp_path):
    site = _installed_layout(tmp_path)
    out = subprocess.run([sys.executable, "-c", INSTALLED_PROBE], cwd=tmp_path / "elsewhere", check=True,
                         capture_output=True, text=True, env=_env(PYTHONPATH=str(site)))
    got = json.loads(out.stdout.strip().splitlines()[-1])
    shipped = site / "twin" / "_shipped"
    assert got["source_root"] == "None"
    assert got["dirs"] == {n: str(shipped / n) for n in resources.SHIPPED}
    assert got["robots"] == str(shipped / "robots") and got["runs"] == str(shipped / "runs")
    assert got["calib"] == str(shipped / "calib" / "insta360_one_x2.yaml")
    assert got["run_source"] == str(shipped / "runs" / "real" / "exp1.yaml") and got["rig"] == 2
    assert got["same_calib"]          # a run file's camera.calib: calib/... digests the file it reads


def test_an_installed_layout_keeps_the_environment_overrides(tmp_path):
    site = _installed_layout(tmp_path)
    mine = tmp_path / "mine"
    _copy_tree(mine, resources.SHIPPED)
    env = _env(PYTHONPATH=str(site), TWIN_RUNS_DIR=str(mine / "runs"), TWIN_ROBOTS_DIR=str(mine / "robots"),
               TWIN_CALIB=str(mine / "calib" / "insta360_one_x2.yaml"))
    out = subprocess.run([sys.executable, "-c", INSTALLED_PROBE], cwd=tmp_path / "elsewhere", check=True,
                         capture_output=True, text=True, env=env)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert (got["runs"], got["robots"], got["calib"]) == (str(mine / "runs"), str(mine / "robots"),
                                                          env["TWIN_CALIB"])


def test_an_installed_layout_replays_from_another_directory(tmp_path):
    """`twin replay 1` on the arm: the run file, the calibration and the URDF all from twin/_shipped."""
    site = _installed_layout(tmp_path)
    out = subprocess.run([sys.executable, "-m", "twin.cli", "replay", "1", "--max-iter", "2", "--width", "32",
                          "--no-record", "--method", "dhpvs", "--out", "out"], cwd=tmp_path / "elsewhere",
                         capture_output=True, text=True, env=_env(PYTHONPATH=str(site)))
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads((tmp_path / "elsewhere" / "out" / "exp1-dhpvs" / "summary.json").read_text())
    shipped = site / "twin" / "_shipped"
    assert summary["iterations"] >= 1 and summary["outcome"] != "error", summary["outcome"]
    assert summary["configuration"]["run_file"] == str(shipped / "runs" / "real" / "exp1.yaml")
    assert summary["configuration"]["calibration"]["source"] == str(shipped / "calib" / "insta360_one_x2.yaml")


THREADS_PROBE = r"""
import json, os
import twin.cli  # noqa: F401
assert os.environ["OPENBLAS_NUM_THREADS"] == "2", "the CLI changed the environment"
from threadpoolctl import threadpool_info
from twin.apps.run import execute
from twin.sinks import Sink
from tests.test_analyze import analytic_spec

def blas():
    return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})

class Probe(Sink):
    seen = set()
    def on_step(self, record):
        Probe.seen.update(blas())

before = blas()
execute(analytic_spec(camera={"width": 24}, loop={"max_iterations": 2}), "dhpvs", "run", record=False,
        progress=False, sinks=[Probe()])
print(json.dumps({"before": before, "during": sorted(Probe.seen), "after": blas()}))
"""


def test_a_run_uses_one_blas_thread_and_restores_the_caller_s(tmp_path):
    env = _env(PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="2")   # a caller that asked for 2 threads
    out = subprocess.run([sys.executable, "-c", THREADS_PROBE], cwd=tmp_path, check=True, capture_output=True,
                         text=True, env=env)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    # every BLAS at one thread during the run; the caller's 2 (a single-threaded build stays at 1) after it
    assert 2 in got["before"] and got["during"] == [1] and got["after"] == got["before"], got


def _worker_blas_threads():
    from threadpoolctl import threadpool_info

    return sorted({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})


def test_a_campaign_pool_worker_uses_one_blas_thread(monkeypatch):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from twin.apps.campaign import _worker_init

    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")     # what a spawned worker inherits
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_worker_init,
                             initargs=(ctx.Event(), os.getpid())) as ex:
        assert ex.submit(_worker_blas_threads).result(timeout=120) == [1]
