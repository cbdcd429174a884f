"""The regression gates (`--expect paper|FILE`, `--junit`): a replay and a campaign that pass and
that fail, the exit codes (0 agree, 1 a cell differs, 2 bad input), the JUnit XML parsed back.

Replays run an analytic-scene run file (a free rig, W = 32, 40 iterations, ~1 s a cell); the
campaign is 2 analytic poses x 1 difficulty x 3 methods at W = 32 (~3 s)."""

from __future__ import annotations

import copy
import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from twin.apps import gate
from twin.apps.table import campaign_checks
from twin.cli import cli

RUN = {
    "experiment": "ana",
    "scene": {"name": "analytic", "seed": 1},
    "plant": {"kind": "free"},
    "displacement": {"t_m": [0.05, 0.02, 0.0], "thetau_deg": [2.0, 0.0, 1.0]},
    "methods": ["dhpvs", "hpvs-c1"],
    "camera": {"width": 32},
    "control": {"gain": 15.0},
    "loop": {"max_iterations": 40},
    "paper": {"dhpvs": {"outcome": "converged"}, "hpvs-c1": {"outcome": "converged"}},
}
CAMPAIGN = {
    "campaign": "gate",
    "scene": {"name": "analytic", "seed": 1},
    "n_poses": 2,
    "seed": 7,
    "poses": {"height_m": [1.0, 2.0], "clearance_m": 0.8, "start_clearance_m": 0.3, "min_separation_m": 0.5},
    "difficulties": {"d1": {"t_range_m": [0.0, 0.1], "r_range_deg": [0.0, 3.0]}},
    "methods": ["dhpvs", "hpvs-c1", "hpvs-c2"],
    "run": {"camera": {"width": 32}, "control": {"gain": 15.0}, "loop": {"max_iterations": 20}},
    "paper": {"dhpvs": {"d1": {"cs": 100, "tl": 0.41, "ta": 1.12, "cn": 2.92}},
              "hpvs-c1": {"d1": {"cs": 88, "tl": 0.64, "ta": 1.37, "cn": 5.12}},
              "hpvs-c2": {"d1": {"cs": 100, "tl": 0.66, "ta": 1.71, "cn": 5.34}}},
}


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def write_yaml(path: Path, doc) -> Path:
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def junit(path) -> dict:
    """{testcase name: ('passed' | 'failure' | 'skipped', text)} of a JUnit file."""
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    out = {}
    for tc in root.iter("testcase"):
        f, s = tc.find("failure"), tc.find("skipped")
        out[tc.get("name")] = ("failure", f.text) if f is not None else ("skipped", s.get("message")) if s is not None \
            else ("passed", "")
    assert int(root.get("tests")) == len(out)
    assert int(root.get("failures")) == sum(v[0] == "failure" for v in out.values())
    return out


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """A replay of the analytic run file: (run file, out dir, its rows)."""
    d = tmp_path_factory.mktemp("replay")
    run = write_yaml(d / "ana.yaml", RUN)
    res = invoke("replay", run, "--out", d / "base", "--no-record")
    assert res.exit_code == 0, res.output
    return run, d / "base", json.loads((d / "base" / "replay.json").read_text())


def test_replay_rows_hold_what_the_gate_reads(replayed):
    _, _, rows = replayed
    for r in rows:  # the table's fields stay, the gate's are added
        assert {"experiment", "method", "paper", "twin", "twin_error", "iterations", "agreement"} <= set(r)
        assert r["class"] == ("converged" if r["converged"] else r["outcome"])
        assert r["final_t_mm"] >= 0 and r["final_r_deg"] >= 0
    assert [r["class"] for r in rows] == ["converged", "converged"]


def test_replay_gate_on_the_paper_passes_and_fails(replayed, tmp_path):
    run, _, _ = replayed
    res = invoke("replay", run, "--out", tmp_path / "a", "--no-record", "--expect", "paper", "--junit", tmp_path / "a.xml")
    assert res.exit_code == 0, res.output
    assert "gate (--expect paper): 2 agree, 0 differ" in res.output and "DIFFERS" not in res.output
    assert junit(tmp_path / "a.xml") == {"ana dhpvs": ("passed", ""), "ana hpvs-c1": ("passed", "")}

    doc = copy.deepcopy(RUN)
    doc["paper"]["hpvs-c1"] = {"outcome": "violation"}
    doc["methods"].append("hpvs-c2")  # the paper does not report it: not compared
    other = write_yaml(tmp_path / "ana.yaml", doc)
    res = invoke("replay", other, "--out", tmp_path / "b", "--no-record", "--expect", "paper", "--junit",
                 tmp_path / "ci" / "b.xml")
    assert res.exit_code == 1, res.output
    differs = [ln for ln in res.output.splitlines() if ln.startswith("DIFFERS")]
    assert differs == ["DIFFERS replay ana hpvs-c1: paper violation, twin converged"]
    cases = junit(tmp_path / "ci" / "b.xml")
    assert cases["ana hpvs-c1"] == ("failure", "paper violation, twin converged")
    assert cases["ana dhpvs"][0] == "passed" and cases["ana hpvs-c2"][0] == "skipped"
    assert (tmp_path / "b" / "replay.json").is_file()  # the replay's outputs are written whatever the gate says


def test_replay_gate_on_an_earlier_replay(replayed, tmp_path):
    run, base, rows = replayed
    res = invoke("replay", run, "--out", tmp_path / "same", "--no-record", "--expect", base / "replay.json")
    assert res.exit_code == 0, res.output  # deterministic: the same cells, the same errors

    worse = copy.deepcopy(rows)
    worse[1].update({"class": "violation", "violation_kind": "workspace"})
    (tmp_path / "worse.json").write_text(json.dumps(worse))
    res = invoke("replay", run, "--out", tmp_path / "w", "--no-record", "--expect", tmp_path / "worse.json",
                 "--junit", tmp_path / "w.xml")
    assert res.exit_code == 1
    assert "DIFFERS replay ana hpvs-c1: expected violation (workspace), twin converged" in res.output
    assert junit(tmp_path / "w.xml")["ana dhpvs"][0] == "passed"


def test_replay_gate_final_error_tolerance(replayed):
    _, _, rows = replayed
    expect = {(r["experiment"], r["method"]): dict(r) for r in rows}
    expect[("ana", "dhpvs")]["final_t_mm"] = rows[0]["final_t_mm"] + 2.0
    checks = gate.replay_checks(rows, expect, tolerance_mm=1.0)
    assert [c.ok for c in checks] == [False, True] and "tolerance 1 mm" in checks[0].detail
    assert [c.ok for c in gate.replay_checks(rows, expect, tolerance_mm=2.5)] == [True, True]
    del expect[("ana", "hpvs-c1")]
    expect[("exp9", "dhpvs")] = dict(rows[0], experiment="exp9")
    checks = gate.replay_checks(rows, expect)
    assert [(c.name, c.ok) for c in checks] == [("ana dhpvs", False), ("ana hpvs-c1", None), ("exp9 dhpvs", None)]
    stopped = [dict(rows[0], outcome="interrupted", converged=False, **{"class": "degenerate"})]
    assert [(c.ok, c.detail) for c in gate.replay_checks(stopped, expect)][0] == (
        None, "interrupted before it ended: not compared")


def test_replay_gate_bad_input_is_one_line_and_runs_nothing(replayed, tmp_path):
    run, _, rows = replayed
    old = [{k: v for k, v in r.items() if k not in ("class", "converged", "final_t_mm")} for r in rows]
    (tmp_path / "old.json").write_text(json.dumps(old))
    (tmp_path / "nojson.json").write_text("{")
    for args, msg in [
        (("--expect", tmp_path / "missing.json"), "missing.json: cannot read the expectation file"),
        (("--expect", tmp_path / "nojson.json"), "nojson.json: not JSON"),
        (("--expect", tmp_path / "old.json"), "old.json: row 0: field 'class': expected a string"),
        (("--junit", tmp_path / "j.xml"), "--junit: only with --expect"),
        (("--tolerance-mm", "2"), "--tolerance-mm: only with --expect"),
        (("--expect", "paper", "--tolerance-mm", "nan"), "expected a finite number"),
        (("--expect", "paper", "--ensemble", "2"), "--expect: not with --ensemble"),
    ]:
        no_record = () if "--ensemble" in args else ("--no-record",)
        res = invoke("replay", run, "--out", tmp_path / "x", *no_record, *args)
        assert res.exit_code == 2, (args, res.output)
        assert msg in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign")
    cfg = write_yaml(d / "gate.yaml", CAMPAIGN)
    res = invoke("campaign", cfg, "--out", d / "out", "--workers", "1", "--expect", "paper", "--junit", d / "c.xml")
    return cfg, d / "out", res, d / "c.xml"


def test_campaign_gate_on_the_paper(campaign_dir, tmp_path):
    _, out, res, xml = campaign_dir
    # every analytic d1 start converges: HPVS_c1's 100 % is 12 pp above the paper's 88 %
    assert res.exit_code == 1, res.output
    assert [ln for ln in res.output.splitlines() if ln.startswith("DIFFERS")] == [
        "DIFFERS gate HPVS_c1 d1 CS: CS 100 % (2/2), expected 88 % (difference +12 pp, tolerance 10 pp)"]
    cases = junit(xml)
    assert set(cases) == {"DHPVS d1 CS", "HPVS_c1 d1 CS", "HPVS_c2 d1 CS", "ordering CS d1", "ordering TL d1",
                          "ordering TA d1", "ordering CN d1"}
    assert cases["HPVS_c1 d1 CS"][0] == "failure" and cases["ordering CS d1"][0] == "passed"
    res = invoke("table", out, "--no-png", "--expect", "paper", "--tolerance-pp", "12")
    assert res.exit_code == 0 and "HPVS_c1 d1 CS" not in res.output, res.output


def test_table_gate_on_an_earlier_table(campaign_dir, tmp_path):
    _, out, _, _ = campaign_dir
    assert invoke("table", out, "--no-png").exit_code == 0
    good = tmp_path / "good.csv"
    good.write_text((out / "table.csv").read_text())
    res = invoke("table", out, "--no-png", "--expect", good, "--tolerance-pp", "0", "--junit", tmp_path / "t.xml")
    assert res.exit_code == 0, res.output
    assert all(v[0] == "passed" for v in junit(tmp_path / "t.xml").values())

    rows = list(csv.DictReader(good.read_text().splitlines()))
    for r in rows:  # a reference in which DHPVS converged more often than the twin now does
        if r["method"] == "dhpvs":
            r["cs_pct"] = "100"
        else:
            r["cs_pct"] = "50"
    with open(tmp_path / "other.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    res = invoke("table", out, "--no-png", "--expect", tmp_path / "other.csv", "--junit", tmp_path / "o.xml")
    assert res.exit_code == 1
    cases = junit(tmp_path / "o.xml")
    assert cases["HPVS_c1 d1 CS"][0] == cases["HPVS_c2 d1 CS"][0] == "failure"
    assert "+50 pp" in cases["HPVS_c2 d1 CS"][1]


def test_campaign_gate_orderings():
    methods, ds = ["dhpvs", "hpvs-c1", "hpvs-c2"], ["d1"]

    def cell(cs, tl):
        return {"cs_pct": cs, "tl_m": tl, "ta_m2": 1.0, "cn": 2.0, "n": 10, "n_cs": cs // 10}

    ref = {("dhpvs", "d1"): cell(90, 0.4), ("hpvs-c1", "d1"): cell(80, 0.6), ("hpvs-c2", "d1"): cell(70, 0.6)}
    twin = dict(ref)
    twin[("dhpvs", "d1")] = cell(80, 0.7)  # CS within 10 pp; TL now worse than both HPVS
    checks = {c.name: c for c in campaign_checks(twin, methods, ds, ref)}
    assert checks["DHPVS d1 CS"].ok and checks["ordering CS d1"].ok  # 80 >= 80: a tie holds
    assert checks["ordering TL d1"].ok is False and "not better than" in checks["ordering TL d1"].detail
    assert checks["ordering TA d1"].ok is None  # the reference does not hold it (a tie at 1.0)
    twin[("hpvs-c2", "d1")] = {"cs_pct": None}  # no run of the cell done
    checks = {c.name: c for c in campaign_checks(twin, methods, ds, ref)}
    assert checks["HPVS_c2 d1 CS"].ok is False and "no run" in checks["HPVS_c2 d1 CS"].detail


def test_campaign_gate_bad_input(campaign_dir, tmp_path):
    cfg, out, _, _ = campaign_dir
    (tmp_path / "bad.csv").write_text("method,difficulty\ndhpvs,d1\n")
    for cmd, msg in [
        (("table", out, "--expect", tmp_path / "bad.csv"), "bad.csv: expected the table.csv of an earlier `twin table`"),
        (("table", out, "--junit", tmp_path / "j.xml"), "--junit: only with --expect"),
        (("campaign", cfg, "--out", tmp_path / "n", "--expect", tmp_path / "none.csv"), "none.csv: cannot read"),
        (("campaign", cfg, "--ensemble", "2", "--expect", "paper"), "--expect: not with --ensemble"),
    ]:
        res = invoke(*cmd)
        assert res.exit_code == 2 and msg in res.output, res.output
    assert not (tmp_path / "n").exists()
