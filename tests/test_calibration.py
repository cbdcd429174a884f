"""Calibration (`twin calibrate`): the label-noise likelihood against its closed form, the scores
against hand-computed values, and a problem with a known answer -- one shared unknown whose true
value decides the outcomes: the posterior lands near the truth and its leave-one-experiment-out
scores beat the prior ensemble's. The default test writes the store from a deterministic toy
outcome model (milliseconds per run); the slow one runs real analytic-world ensembles."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from scipy import integrate

from twin import calibration as cal
from twin.apps.calibrate import CalibrationError, calibrate, load
from twin.apps.ensemble import experiment_seed, replay_design
from twin.campaign_store import CampaignStore
from twin.cli import cli
from twin.records import PoseError, RunSummary
from twin.uncertainty import parse_unknowns


# ------------------------------------------------------------------------------ the math
def test_label_noise_marginal_is_the_integral_over_eps():
    classes = np.array([[0, 0, 1], [1, 2, 1], [2, 2, 2], [0, -1, 0]])   # 4 cells x 3 samples; -1: no run
    y = np.array([0, 1, 2, 0])
    a, b = 1.5, 3.0
    got = cal.label_noise_loglik(classes, y, None, C=3, eps_prior=(a, b))
    from scipy.stats import beta

    for k in range(3):
        scored = classes[:, k] >= 0
        m = int((classes[scored, k] != y[scored]).sum())
        n = int(scored.sum())
        val, _ = integrate.quad(lambda e: (1 - e) ** (n - m) * (e / 2) ** m * beta.pdf(e, a, b), 0, 1)
        assert got[k] == pytest.approx(math.log(val), rel=1e-9)
    # more mismatches, lower likelihood; a cell subset scores only its cells
    assert got[0] > got[1]
    # one cell, one mismatch: E[eps] / (C - 1)
    assert cal.label_noise_loglik(classes, y, [0], 3, (a, b))[2] == pytest.approx(math.log(a / (a + b) / 2))


def test_scores_weights_and_intervals():
    assert cal.brier([1.0, 0.0, 0.0], 0) == 0.0 and cal.brier([0.0, 1.0, 0.0], 0) == 2.0
    assert cal.brier([0.5, 0.25, 0.25], 1) == pytest.approx(0.25 + 0.5625 + 0.0625)
    assert cal.log_score([0.25, 0.5, 0.25], 1) == pytest.approx(math.log(2))
    assert cal.smooth([1.0, 0.0, 0.0], 10).tolist() == pytest.approx([10.5 / 11.5, 0.5 / 11.5, 0.5 / 11.5])
    assert cal.climatology([0, 0, 1, -1], 3).tolist() == pytest.approx([2.5 / 4.5, 1.5 / 4.5, 0.5 / 4.5])
    w = cal.normalise(np.log([1.0, 1.0, 2.0]))
    assert w.tolist() == pytest.approx([0.25, 0.25, 0.5]) and cal.kish_ess(w) == pytest.approx(1 / 0.375)
    assert cal.kish_ess(np.full(7, 1 / 7)) == pytest.approx(7.0)
    assert cal.normalise([-np.inf, -np.inf]).tolist() == [0.5, 0.5]
    assert cal.predictive([0, 2, -1], [0.2, 0.3, 0.5], 3).tolist() == pytest.approx([0.4, 0.0, 0.6])
    from twin.uncertainty import wilson

    assert cal.weighted_wilson(3 / 10, 10) == pytest.approx(wilson(3, 10))
    assert cal.kl_binned([0, 0, 1, 1], [0.5, 0.5, 0.0, 0.0], 2) == pytest.approx(math.log(2))
    rng = np.random.Generator(np.random.PCG64(0))
    idx = cal.systematic_resample([0.0, 0.75, 0.25], 8, rng)
    assert sorted(idx.tolist()) == [1] * 6 + [2] * 2


# ------------------------------------------------------------------------------ a toy ensemble store
TRUTH = 15.0
#: per experiment: (dhpvs threshold, hpvs-c1 threshold) on the shared unknown: a run converges iff
#: gain < threshold + its own nuisance; else dhpvs hits a limit and hpvs-c1 stalls.
THRESHOLDS = {"e1": (9.0, 6.0), "e2": (13.0, 10.0), "e3": (17.0, 14.0), "e4": (21.0, 18.0)}
SHARED = {"control.gain": {"uniform": [5.0, 25.0]}, "feature.self_mask": {"choice": [True, False]}}
OWN = {"displacement.t_m.0": {"uniform": [0.0, 1.0]}, "seed": "seed"}


def toy_outcome(method: str, experiment: str, gain: float, t0: float) -> tuple[str, float, int]:
    """(outcome, final error mm, iterations): deterministic in the unknowns."""
    thr = THRESHOLDS[experiment][0 if method == "dhpvs" else 1] + 2.0 * (t0 - 0.5)
    if gain < thr:
        return "converged", 0.2 + 0.1 * abs(gain - 10.0), int(400 - 10 * gain)
    return ("violation" if method == "dhpvs" else "local_minimum"), 50.0, 80


def summary(experiment, method, outcome, final_mm, iters) -> RunSummary:
    from twin.records import Violation

    conv = outcome == "converged"
    return RunSummary(experiment=experiment, method=method, plant="free", scene="analytic", outcome=outcome,
                      reason="toy", converged=conv, iterations=iters,
                      final_error=PoseError((final_mm, 0.0, 0.0), (0.0, 0.0, 0.0), final_mm, 0.0),
                      trajectory_length_m=0.1, trajectory_area_m2=0.01, max_deviation_m=0.05, wall_time_s=0.0,
                      violation=Violation("workspace", iters, 1.0, {}, None, None) if outcome == "violation" else None)


def paper_of(truth=TRUTH) -> dict:
    out = {}
    for e in THRESHOLDS:
        out[e] = {}
        for m in ("dhpvs", "hpvs-c1"):
            o, fe, _ = toy_outcome(m, e, truth, 0.5)
            out[e][m] = {"outcome": o}
            if o == "converged" and m == "dhpvs":
                out[e][m]["final_error"] = {"t_mm": [fe, 0.0, 0.0], "r_deg": [0.0, 0.0, 0.0]}
    return out


def toy_store(out: Path, K: int = 64, seed: int = 3, truth=TRUTH, with_paper: bool = True) -> Path:
    """A replay-ensemble store as `twin replay --ensemble K` writes one, the outcomes from toy_outcome."""
    from twin.runfile import CellSpec

    from types import SimpleNamespace

    shared = parse_unknowns(SHARED, source="toy")
    own = parse_unknowns(OWN, source="toy")
    cell = CellSpec("cell.yaml", str(out.parent / "cell.yaml"), shared)
    design = replay_design([SimpleNamespace(experiment=e, cell=cell, uncertain=own) for e in THRESHOLDS], K, seed)
    paper = paper_of(truth) if with_paper else {e: {} for e in THRESHOLDS}
    exps = [{"experiment": e, "run_file": f"{e}.yaml", "title": e, "methods": ["dhpvs", "hpvs-c1"], "paper": paper[e],
             "unknowns": {**SHARED, **OWN}, "shared": list(SHARED), "cell": cell.source,
             "design_seed": experiment_seed(seed, "replay")} for e in THRESHOLDS]
    runs = []
    for k in range(K):
        for n, e in enumerate(THRESHOLDS):
            vals = design[k][n]
            for m in ("dhpvs", "hpvs-c1"):
                runs.append((f"{e}-k{k + 1:03d}-{m}", k + 1, e, m, vals))
    ens = {"k": K, "seed": seed, "experiments": exps,
           "cells": [{"file": cell.source, "title": "", "unknowns": SHARED}]}
    meta = {"kind": "replay-ensemble", "name": "toy", "config_json": ens, "ensemble": ens, "config_hash": "0" * 64,
            "n_runs": len(runs), "run_order": [r[0] for r in runs]}
    with CampaignStore.create(out, meta) as st:
        for i, (rid, k, e, m, vals) in enumerate(runs):
            o, fe, it = toy_outcome(m, e, vals["control.gain"], vals["displacement.t_m.0"])
            st.record_done(rid, i, 1, "real", m, summary(e, m, o, fe, it), sample=k, experiment=e, unknowns=vals)
    return out


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return toy_store(tmp_path_factory.mktemp("toy") / "ens")


def test_known_answer_posterior_near_the_truth_and_loo_beats_the_prior(toy, tmp_path):
    res = calibrate(toy, tmp_path / "rep", png=True)
    gain = next(u for u in res["unknowns"] if u["unknown"] == "control.gain")
    prior_sd = 20 / math.sqrt(12)
    assert abs(gain["posterior_mean"] - TRUTH) < 1.5, gain
    assert gain["posterior_sd"] < prior_sd / 2.5 and gain["kl"] > 0.5, gain
    # the outcomes do not depend on the self mask: its posterior stays near its prior
    mask = next(u for u in res["unknowns"] if u["unknown"] == "feature.self_mask")
    assert mask["kl"] < 0.1, mask
    # weights concentrate where the toy model reproduces every paper outcome
    d = load(toy)
    w = np.asarray(res["weights"])
    g = np.array(d.shared_values("control.gain"))
    assert w[(g > 12) & (g < 18)].sum() > 0.9
    assert 3 < res["ess"] < 40
    # in sample the paper's outcome is modal everywhere; out of sample the posterior beats every baseline
    assert res["in_sample"]["modal_is_paper"] == res["in_sample"]["n_paper_cells"] == 8
    loo = res["loo"]
    for score in ("log_score", "brier"):
        for base in ("prior", "climatology", "uniform"):
            assert loo[score]["posterior"] < loo[score][base], (score, base, loo)
    assert loo["mean_p_paper"]["posterior"] > 0.75 > loo["mean_p_paper"]["prior"]
    assert len(loo["cells"]) == 8 and {c["group"] for c in loo["cells"]} == set(THRESHOLDS)
    cells = {c["cell"]: c for c in res["cells"]}
    assert cells["e3 dhpvs"]["posterior"]["converged"] > 0.8 and cells["e3 dhpvs"]["paper"] == "converged"
    lo, hi = cells["e3 dhpvs"]["posterior_interval"]["converged"]
    assert lo <= cells["e3 dhpvs"]["posterior"]["converged"] <= hi
    for f in ("calibration.md", "calibration.json", "posterior.png"):
        assert (tmp_path / "rep" / f).is_file()
    on_disk = json.loads((tmp_path / "rep" / "calibration.json").read_text())
    assert {"ess", "cells", "loo"} <= set(on_disk) and set(on_disk["loo"]["log_score"]) == {
        "posterior", "prior", "climatology", "uniform"}


def test_another_truth_moves_the_posterior(tmp_path):
    res = calibrate(toy_store(tmp_path / "ens", truth=7.0), tmp_path / "rep", png=False)
    gain = next(u for u in res["unknowns"] if u["unknown"] == "control.gain")
    assert abs(gain["posterior_mean"] - 7.0) < 1.5, gain


def test_same_store_and_seed_same_calibration_json(toy, tmp_path):
    a = calibrate(toy, tmp_path / "a", png=False, seed=4, write_priors=tmp_path / "a.yaml")
    b = calibrate(toy, tmp_path / "b", png=False, seed=4, write_priors=tmp_path / "b.yaml")
    assert (tmp_path / "a" / "calibration.json").read_bytes() == (tmp_path / "b" / "calibration.json").read_bytes()
    assert (tmp_path / "a.yaml").read_bytes() == (tmp_path / "b.yaml").read_bytes()
    assert a == b


def test_priors_out_are_a_cell_file_the_ensemble_reads(toy, tmp_path):
    """--write-priors: the posterior as a cell file: named by a run file, an ensemble samples it."""
    from twin.apps.ensemble import expand_replay
    from twin.runfile import load_run

    calibrate(toy, tmp_path / "rep", png=False, write_priors=tmp_path / "posterior.yaml")
    doc = yaml.safe_load((tmp_path / "posterior.yaml").read_text())
    g = doc["uncertain"]["control.gain"]["normal"]
    assert abs(g["mean"] - TRUTH) < 1.5 and g["clip"] == [5.0, 25.0] and g["std"] < 3
    assert len(doc["uncertain"]["feature.self_mask"]["choice"]) == 20
    run = {"experiment": "new", "scene": {"name": "analytic", "seed": 1},
           "plant": {"kind": "free", "desired_pose": {"t_m": [0.0, 0.0, 1.5], "thetau_deg": [0.0, 90.0, 0.0]}},
           "displacement": {"t_m": [0.15, -0.1, 0.05], "thetau_deg": [5.0, -4.0, 8.0]}, "methods": ["dhpvs"],
           "camera": {"width": 32}, "cell": "posterior.yaml", "uncertain": {"seed": "seed"}}
    (tmp_path / "new.yaml").write_text(yaml.safe_dump(run))
    runs = expand_replay([load_run(tmp_path / "new.yaml")], 16, seed=0)
    gains = np.array([r.spec.control.gain for r in runs])
    assert abs(gains.mean() - TRUTH) < 2.0 and gains.std() < 4


def test_bad_input_is_one_line(toy, tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli, ["calibrate", str(tmp_path / "nowhere")])
    assert res.exit_code == 2 and "no results database" in res.output and "Traceback" not in res.output
    res = runner.invoke(cli, ["calibrate", str(toy), "--rounds", "-1"])
    assert res.exit_code == 2 and "--rounds" in res.output
    res = runner.invoke(cli, ["calibrate", str(toy), "--out", str(tmp_path / "r"), "--no-png"])
    assert res.exit_code == 0 and "ESS" in res.output and (tmp_path / "r" / "calibration.json").is_file()
    # a toy store has no resolved run files: rounds are refused in one line, nothing is lost
    res = runner.invoke(cli, ["calibrate", str(toy), "--rounds", "1", "--out", str(tmp_path / "r2")])
    assert res.exit_code == 2 and "no resolved run files" in res.output
    with CampaignStore.open_read(toy) as st:
        assert st.count() == 64 * 8 and "calibration_rounds" not in st.meta()
    with pytest.raises(CalibrationError, match="no cell has a paper outcome"):
        calibrate(toy_store(tmp_path / "nopaper", K=4, with_paper=False), tmp_path / "r3", png=False)


# ------------------------------------------------------------------------------ real analytic ensembles
ANALYTIC = {
    "scene": {"name": "analytic", "seed": 1},
    "plant": {"kind": "free", "desired_pose": {"t_m": [0.0, 0.0, 1.5], "thetau_deg": [0.0, 90.0, 0.0]}},
    "methods": ["dhpvs"],
    "camera": {"width": 24},
    "loop": {"max_iterations": 20},
    "cell": "cell.yaml",
    "uncertain": {"seed": "seed"},
}


@pytest.mark.slow
def test_known_answer_with_real_analytic_ensembles_and_a_round(tmp_path):
    """Four analytic experiments of one cell whose shared unknown, the gain, decides whether DHPVS
    reaches the CS criterion within 20 iterations (a larger start needs a larger gain); the paper is
    the twin at the true gain. The posterior moves to the truth, the leave-one-out log score beats
    the prior's, and a round appends resampled samples to the same store."""
    from twin import api
    from twin.apps.ensemble import replay_ensemble
    from twin.runfile import load_run

    (tmp_path / "cell.yaml").write_text(yaml.safe_dump({"uncertain": {"control.gain": {"uniform": [2.0, 14.0]}}}))
    truth = 7.0
    specs, paper = [], {}
    for name, tx in (("a", 0.03), ("b", 0.06), ("c", 0.12), ("d", 0.24)):
        doc = copy.deepcopy(ANALYTIC)
        doc["experiment"] = name
        doc["displacement"] = {"t_m": [tx, 0.0, 0.02], "thetau_deg": [2.0, 0.0, 3.0]}
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(doc))
        s = api.run(load_run(tmp_path / f"{name}.yaml").with_fields({"control.gain": truth}), "dhpvs",
                    out=tmp_path / "truth" / name, record=False)
        doc["paper"] = {"dhpvs": {"outcome": "converged" if s.converged else
                                  ("violation" if s.outcome == "violation" else "local_minimum")}}
        paper[name] = doc["paper"]["dhpvs"]["outcome"]
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(doc))
        specs.append(load_run(tmp_path / f"{name}.yaml"))
    assert len(set(paper.values())) == 2, paper   # the truth separates the experiments
    replay_ensemble(specs, 16, tmp_path / "ens", seed=1, workers=2, progress=False)
    res = calibrate(tmp_path / "ens", tmp_path / "rep", png=False)
    g = next(u for u in res["unknowns"] if u["unknown"] == "control.gain")
    assert abs(g["posterior_mean"] - truth) < 1.5 and g["posterior_sd"] < 0.5 * 12 / math.sqrt(12), g
    assert res["loo"]["log_score"]["posterior"] < res["loo"]["log_score"]["prior"], res["loo"]
    res2 = calibrate(tmp_path / "ens", tmp_path / "rep2", png=False, rounds=1, round_size=4, workers=2)
    with CampaignStore.open_read(tmp_path / "ens") as st:
        meta = st.meta()
        assert len(meta["calibration_rounds"]) == 1 and st.count() == 16 * 4 + 4 * 4
        new = [r for r in st.rows() if "r1-" in r["run_id"]]
    assert sorted({r["sample"] for r in new}) == [17, 18, 19, 20] and new[0]["run_id"] == "a-k017r1-dhpvs"
    # the round's gains were drawn near the posterior, inside the prior's support
    gains = [json.loads(r["unknowns_json"])["control.gain"] for r in new]
    assert all(2.0 <= x <= 14.0 for x in gains) and abs(np.mean(gains) - truth) < 2.5, gains
    assert res2["n_samples"] == 20 and res2["model"]["rounds"] == 1
    g2 = next(u for u in res2["unknowns"] if u["unknown"] == "control.gain")
    assert abs(g2["posterior_mean"] - truth) < 1.5, g2
    # a store grown by rounds is not resumed as a plain ensemble
    res3 = CliRunner().invoke(cli, ["replay", str(tmp_path / "a.yaml"), "--ensemble", "16", "--resume", "--out",
                                    str(tmp_path / "ens")])
    assert res3.exit_code == 2 and "calibration round" in res3.output


# ------------------------------------------------------------------------------ a toy campaign ensemble
CAMPAIGN_THRESHOLDS = {("dhpvs", "d1"): 6.0, ("dhpvs", "d2"): 10.0, ("dhpvs", "d3"): 14.0,
                       ("hpvs-c1", "d1"): 8.0, ("hpvs-c1", "d2"): 12.0, ("hpvs-c1", "d3"): 18.0}


def toy_campaign_store(out: Path, K: int = 16, truth: float = 12.0, n_poses: int = 17) -> Path:
    """A campaign-ensemble store: each sample a pose set of n_poses poses; pose p converges iff the
    shared gain exceeds its cell's threshold plus the pose's own offset (-4..4 over the poses)."""
    unk = parse_unknowns({"campaign.seed": "seed", "control.gain": {"uniform": [2.0, 22.0]}}, source="toy")
    design = unk.design(K, 0)
    offs = np.linspace(-4.0, 4.0, n_poses)
    paper = {m: {} for m, _ in CAMPAIGN_THRESHOLDS}
    for (m, dd), thr in CAMPAIGN_THRESHOLDS.items():
        paper[m][dd] = {"cs": 100.0 * float((truth > thr + offs).sum()) / n_poses}
    cfg = {"methods": ["dhpvs", "hpvs-c1"], "difficulties": {"d1": {}, "d2": {}, "d3": {}}, "paper": paper,
           "n_poses": n_poses}
    ens = {"k": K, "seed": 0, "unknowns": unk.to_doc()}
    from twin.campaign_store import campaign_run_id, sample_run_id

    runs = []
    for k in range(K):   # the expansion's order: sample, pose, difficulty, method
        for p in range(n_poses):
            for dd in ("d1", "d2", "d3"):
                for m in ("dhpvs", "hpvs-c1"):
                    runs.append((sample_run_id(k + 1, campaign_run_id(p + 1, dd, m)), k + 1, p + 1, dd, m,
                                 design[k].values, CAMPAIGN_THRESHOLDS[m, dd] + offs[p]))
    meta = {"kind": "campaign-ensemble", "name": "toy", "config_json": cfg, "ensemble": ens, "config_hash": "0" * 64,
            "n_runs": len(runs), "run_order": [r[0] for r in runs]}
    with CampaignStore.create(out, meta) as st:
        for i, (rid, k, p, dd, m, vals, thr) in enumerate(runs):
            o = "converged" if vals["control.gain"] > thr else "local_minimum"
            st.record_done(rid, i, p, dd, m, summary("sim", m, o, 1.0, 100), sample=k, unknowns=vals)
    return out


def test_campaign_ensemble_against_table_i_rates(tmp_path):
    res = calibrate(toy_campaign_store(tmp_path / "camp"), tmp_path / "rep", png=False,
                    write_priors=tmp_path / "post.yaml")
    g = next(u for u in res["unknowns"] if u["unknown"] == "control.gain")
    assert abs(g["posterior_mean"] - 12.0) < 1.0 and g["posterior_sd"] < 20 / math.sqrt(12) / 3, g
    cells = {c["cell"]: c for c in res["cells"]}
    assert set(cells) == {f"{lab} {dd}" for lab in ("DHPVS", "HPVS_c1") for dd in ("d1", "d2", "d3")}
    for c in cells.values():
        assert abs(c["posterior"]["cs_pct"] - c["paper"]) < 15, c
        lo, hi = c["posterior"]["interval_pct"]
        assert lo <= c["posterior"]["cs_pct"] <= hi
    loo = res["loo"]
    assert loo["held_out"] == "difficulty" and len(loo["cells"]) == 6
    for base in ("prior", "climatology", "uniform"):
        assert loo["log_score"]["posterior"] < loo["log_score"][base], loo
    assert "Table I rates" in (tmp_path / "rep" / "calibration.md").read_text()
    doc = yaml.safe_load((tmp_path / "post.yaml").read_text())
    assert doc["uncertain"]["campaign.seed"] == "seed" and "normal" in doc["uncertain"]["control.gain"]
    with pytest.raises(CalibrationError, match="rounds are built for replay ensembles only"):
        calibrate(tmp_path / "camp", tmp_path / "rep2", png=False, rounds=1)
