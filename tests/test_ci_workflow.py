"""examples/ci/github-workflow.yml runs here as it would on a CI runner: its install step is the
README's, its register, gate and upload steps run verbatim in bash on the example plug-in (real
experiment 1, W = 32, 3 iterations), and the gate passes against a baseline made as docs/ci.md says
and fails against a changed one. The default test registers the plug-in through a dist-info
directory on PYTHONPATH (pip is a stub that only records its call); the slow one pip-installs the
twin and the plug-in into a fresh venv, as the workflow's steps do."""

from __future__ import annotations

import glob
import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
WORKFLOW = ROOT / "examples" / "ci" / "github-workflow.yml"
EXAMPLE = ROOT / "examples" / "twin-method-example"
SMALL = {"EXPERIMENTS": "1", "WIDTH": "32", "MAX_ITER": "3"}


def workflow():
    """(job env, {step name: step})."""
    job = yaml.safe_load(WORKFLOW.read_text())["jobs"]["gate"]
    return job["env"], {s.get("name", s.get("uses")): s for s in job["steps"]}


def step(name) -> str:
    return workflow()[1][name]["run"]


def baseline_command() -> str:
    """docs/ci.md's command that makes the baseline."""
    blocks = [b.split("```")[0].strip() for b in (ROOT / "docs" / "ci.md").read_text().split("```bash")[1:]]
    (cmd,) = [b for b in blocks if '"$BASELINE"' in b]
    return cmd


def bash(script: str, env: dict, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-euo", "pipefail", "-c", script], env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=900)


def artifact_paths(env: dict) -> list[str]:
    """The upload step's paths, ${{ env.X }} resolved."""
    paths = workflow()[1]["Upload the JUnit file and the recordings"]["with"]["path"].split("\n")
    return [re.sub(r"\$\{\{ *env\.(\w+) *\}\}", lambda m: env[m.group(1)], p.strip()) for p in paths if p.strip()]


def junit_cases(path) -> dict:
    root = ET.parse(path).getroot()
    return {tc.get("name"): "failure" if tc.find("failure") is not None else "passed" for tc in root.iter("testcase")}


def test_workflow_installs_as_the_readme_says_and_uploads_after_a_failure():
    readme = (ROOT / "README.md").read_text()
    install = step("Install the twin (README quick start)").splitlines()[0]
    quick = [b.split("```")[0].strip() for b in readme.split("```bash")[1:]][0]
    assert quick.startswith(install + " && twin replay"), (install, quick)
    env, steps = workflow()
    upload = steps["Upload the JUnit file and the recordings"]
    assert upload["uses"].startswith("actions/upload-artifact@") and upload["if"] == "always()"
    assert any(p.endswith("junit.xml") for p in artifact_paths(env))
    assert any(p.endswith("recording.rrd") for p in artifact_paths(env))
    assert (ROOT / env["PLUGIN"] / "pyproject.toml").is_file() and (ROOT / env["BASELINE"]).is_file()
    rows = json.loads((ROOT / env["BASELINE"]).read_text())  # the committed baseline is the workflow's
    assert sorted({r["experiment"] for r in rows}) == [f"exp{e}" for e in env["EXPERIMENTS"].split(",")]
    assert {r["method"] for r in rows} == {env["METHOD"]}


def _run_steps(tmp_path, env):
    """The register, gate and upload steps of the workflow with ``env``; returns the gate's result."""
    reg = bash(step("Register the method plug-in"), env, ROOT)
    assert reg.returncode == 0, reg.stderr
    bl = bash(baseline_command(), env, tmp_path)
    assert bl.returncode == 0, bl.stderr
    gate = bash(step("Gate the method against its baseline"), env, tmp_path)
    assert gate.returncode == 0, gate.stdout + gate.stderr
    assert "gate (--expect" in gate.stdout and "1 agree, 0 differ" in gate.stdout
    assert junit_cases(tmp_path / env["OUT"] / "junit.xml") == {f"exp1 {env['METHOD']}": "passed"}
    for p in artifact_paths(env):
        assert glob.glob(str(tmp_path / p)), p
    rows = json.loads((tmp_path / env["BASELINE"]).read_text())
    rows[0]["class"] = "violation" if rows[0]["class"] != "violation" else "converged"
    (tmp_path / env["BASELINE"]).write_text(json.dumps(rows))
    gate = bash(step("Gate the method against its baseline"), env, tmp_path)
    assert gate.returncode == 1, gate.stdout + gate.stderr
    assert [ln for ln in gate.stdout.splitlines() if ln.startswith("DIFFERS")][0].startswith(
        f"DIFFERS replay exp1 {env['METHOD']}: expected {rows[0]['class']}")
    assert junit_cases(tmp_path / env["OUT"] / "junit.xml") == {f"exp1 {env['METHOD']}": "failure"}


def _env(tmp_path, path_dirs) -> dict:
    job_env, _ = workflow()
    env = {**os.environ, **{k: str(v) for k, v in job_env.items()}, **SMALL}
    env.update(BASELINE="baseline.json", GITHUB_PATH=str(tmp_path / "github_path"),
               PATH=os.pathsep.join([*map(str, path_dirs), env["PATH"]]))
    env.pop("VIRTUAL_ENV", None)
    return env


def test_workflow_steps_on_the_example_plugin(tmp_path):
    from tests.test_methods_plugins import EXAMPLE_SRC, example_entry_point_value

    site = tmp_path / "site" / "twin_method_example-0.1.0.dist-info"
    site.mkdir(parents=True)
    (site / "METADATA").write_text("Metadata-Version: 2.1\nName: twin-method-example\nVersion: 0.1.0\n")
    (site / "entry_points.txt").write_text(f"[twin.methods]\ndhpvs-lm = {example_entry_point_value()}\n")
    stub = tmp_path / "stub"
    stub.mkdir()
    (stub / "pip").write_text(f"#!/bin/sh\necho \"$@\" >> {tmp_path / 'pip-calls'}\n")
    (stub / "pip").chmod(0o755)
    env = _env(tmp_path, [stub, Path(sys.executable).parent])
    env["PYTHONPATH"] = os.pathsep.join([str(site.parent), str(EXAMPLE_SRC)])
    _run_steps(tmp_path, env)
    assert (tmp_path / "pip-calls").read_text().split() == ["install", "-q", "-e", env["PLUGIN"]]


@pytest.mark.slow
def test_workflow_steps_in_a_fresh_venv(tmp_path):
    """Step 2 and 3 for real: the README's install into a new venv (minutes), pip install of the plug-in."""
    venv = tmp_path / "repo"
    install = step("Install the twin (README quick start)")
    env = _env(tmp_path, [])
    r = bash(install.replace("pip install -q -e .", f"pip install -q -e {ROOT}").replace(".venv", str(venv / ".venv")),
             env, tmp_path)
    assert r.returncode == 0, r.stderr
    env = _env(tmp_path, [venv / ".venv" / "bin"])
    env["PLUGIN"] = str(EXAMPLE)
    _run_steps(tmp_path, env)
