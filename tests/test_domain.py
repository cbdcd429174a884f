"""`twin domain`: deterministic starts per bin within the campaign's start rules, the report agrees
with the store, and an interrupted domain resumes. The analytic scene, W = 32, 12 iterations:
2 x 2 bins x 2 starts x 2 methods = 16 runs, ~4 s a domain on 2 cores."""

from __future__ import annotations

import csv
import sqlite3

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from twin.apps.campaign import free_space, sample_poses, start_ok
from twin.apps.domain import build_domain, expand_domain, run_domain
from twin.campaign_store import METRIC_COLUMNS, CampaignStoreError
from twin.campaignfile import CampaignError, parse_campaign
from twin.cli import cli
from twin.geometry import pose_from_tu

DOC = {
    "campaign": "dom",
    "scene": {"name": "analytic", "seed": 1},
    "n_poses": 2,
    "seed": 7,
    "poses": {"height_m": [1.0, 2.0], "clearance_m": 0.8, "start_clearance_m": 0.3, "min_separation_m": 0.5,
              "path_clearance_m": 0.25},
    "difficulties": {"d1": {"t_range_m": [0.0, 0.1], "r_range_deg": [0.0, 3.0]}},
    "methods": ["dhpvs", "hpvs-c1", "hpvs-c2"],
    "run": {"camera": {"width": 32}, "control": {"gain": 15.0}, "loop": {"max_iterations": 12}},
}
T_EDGES, R_EDGES = (0.0, 0.15, 0.6), (0.0, 5.0, 20.0)
METHODS = ("dhpvs", "hpvs-c1")


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    p = tmp_path_factory.mktemp("dom") / "dom.yaml"
    p.write_text(yaml.safe_dump(DOC, sort_keys=False))
    return p


def test_starts_are_deterministic_in_their_bins_and_obey_the_start_rules():
    spec = parse_campaign(DOC, "dom.yaml")
    a = expand_domain(spec, METHODS, T_EDGES, R_EDGES, 3, seed=5)
    b = expand_domain(spec, METHODS, T_EDGES, R_EDGES, 3, seed=5)
    key = [(r.run_id, r.spec.displacement, r.spec.plant.desired_pose) for r in a]
    assert key == [(r.run_id, r.spec.displacement, r.spec.plant.desired_pose) for r in b]
    assert len(a) == 4 * 3 * 2 and a[0].run_id == "t1r1-n001-dhpvs" and a[-1].run_id == "t2r2-n003-hpvs-c1"
    other = expand_domain(spec, METHODS, T_EDGES, R_EDGES, 3, seed=6)
    assert [r.spec.displacement for r in other] != [r.spec.displacement for r in a]
    more = expand_domain(spec, METHODS, T_EDGES, R_EDGES, 5, seed=5)  # a bin's first starts stay
    by_id = {r.run_id: r.spec.displacement for r in more}
    assert all(by_id[r.run_id] == r.spec.displacement for r in a)

    space = free_space(spec)
    desired = [d for d, _ in sample_poses(spec, space)]  # the campaign's desired poses
    for r in a:
        d = r.spec.displacement
        t, u = np.asarray(d.t_m), np.asarray(d.thetau_deg)
        i, j = int(r.difficulty[1]) - 1, int(r.difficulty[3]) - 1
        assert T_EDGES[i] <= np.linalg.norm(t) < T_EDGES[i + 1] and R_EDGES[j] <= np.linalg.norm(u) < R_EDGES[j + 1]
        dp = r.spec.plant.desired_pose
        assert tuple((*dp.t_m, *dp.thetau_deg)) == pytest.approx(desired[r.pose - 1])
        assert start_ok(space, spec.poses, pose_from_tu(dp.t_m, dp.thetau_deg), t, u)
        assert r.pose == (int(r.run_id.split("-n")[1][:3]) - 1) % 2 + 1  # the starts go round the desired poses


def test_bad_bins_are_one_line(config, tmp_path):
    for args, msg in [
        (("--translation-m", "0.5", "--rotation-deg", "0", "5"), "--translation-m: expected at least two bin edges"),
        (("--translation-m", "0", "0.5", "0.2", "--rotation-deg", "0", "5"), "--translation-m: expected increasing"),
        (("--translation-m", "0", "x", "--rotation-deg", "0", "5"), "--translation-m: expected numbers"),
        (("--translation-m", "-0.5", "0.5", "--rotation-deg", "0", "5"), "--translation-m: expected increasing bin edges in [0, 10]"),
        (("--translation-m", "0", "0.5", "--rotation-deg", "0", "200"), "--rotation-deg: expected increasing bin edges in [0, 180]"),
    ]:
        res = CliRunner().invoke(cli, ["domain", str(config), "--method", "dhpvs", "--per-bin", "1", "--out",
                                       str(tmp_path / "x"), *args])
        assert res.exit_code == 2 and msg in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert not (tmp_path / "x").exists()
    spec = parse_campaign(dict(DOC, poses=dict(DOC["poses"], max_tries=20)), "dom.yaml")
    with pytest.raises(CampaignError, match=r"bin t1r1 .* no start for desired pose 1"):
        expand_domain(spec, METHODS, (5.0, 6.0), (0.0, 1.0), 1, seed=0)  # 5 m leaves the 6 x 5 x 3 m room


def _store(out):
    with sqlite3.connect(out / "results.sqlite") as c:
        return {r[0]: r for r in c.execute(f"SELECT {', '.join(METRIC_COLUMNS)} FROM runs ORDER BY seq")}


@pytest.fixture(scope="module")
def reference(config, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "out"
    res = CliRunner().invoke(cli, ["domain", str(config), "--method", "dhpvs", "--method", "hpvs-c1",
                                   "--translation-m", *map(str, T_EDGES), "--rotation-deg", *map(str, R_EDGES),
                                   "--per-bin", "2", "--workers", "2", "--seed", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_report_agrees_with_the_store(reference):
    out, output = reference
    assert "16/16 runs done" in output and (out / "domain.png").stat().st_size > 1000
    with sqlite3.connect(out / "results.sqlite") as c:
        counts = {(m, b): (n, k) for m, b, n, k in c.execute(
            "SELECT method, difficulty, COUNT(*), SUM(cs) FROM runs WHERE status = 'done' GROUP BY method, difficulty")}
    rows = list(csv.DictReader((out / "domain.csv").read_text().splitlines()))
    assert len(rows) == 2 * 4 and {r["method"] for r in rows} == set(METHODS)
    for r in rows:
        n, k = counts[(r["method"], r["bin"])]
        assert (int(r["n"]), int(r["n_converged"])) == (n, k) == (2, k)
        assert float(r["rate"]) == pytest.approx(k / n)
        assert 0 <= float(r["ci_lo"]) <= float(r["rate"]) <= float(r["ci_hi"]) <= 1
    md = (out / "domain.md").read_text()
    assert md.count("| [0, 0.15) |") == 2 and md.count("/2)") == 8
    assert md == build_domain(out, png=False)  # the report is a function of the store
    with pytest.raises(CampaignStoreError, match="not a campaign but a convergence domain"):
        from twin.apps.table import build_table

        build_table(out, png=False)


def test_domain_is_deterministic_and_resumes(config, reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "out"
    kw = dict(seed=3, workers=2, progress=False)
    run_domain(config, METHODS, T_EDGES, R_EDGES, 2, out, **kw)
    assert _store(out) == _store(ref)  # same seed, same runs, same numbers
    with sqlite3.connect(out / "results.sqlite") as c:  # a domain killed after its first 6 runs
        c.execute("DELETE FROM runs WHERE seq >= 6")
    rep = run_domain(config, METHODS, T_EDGES, R_EDGES, 2, out, resume=True, **kw)
    assert (rep.n_done_before, rep.n_done_now) == (6, 10)
    assert _store(out) == _store(ref)
    with pytest.raises(CampaignStoreError, match="different campaign configuration"):
        run_domain(config, METHODS, T_EDGES, R_EDGES, 3, out, resume=True, **kw)
