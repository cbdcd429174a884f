"""`twin calibrate DIR`: the twin's unknowns calibrated against the paper's real outcomes over a
replay ensemble's store (``twin replay ... --ensemble K``; a campaign ensemble's against Table I's
rates: :func:`fit_campaign`): importance weights per sample, the
posterior predictive per cell, posterior against prior per unknown, leave-one-experiment-out
scores beside three baselines, sequential rounds (resample, jitter, rerun into the same store) and
the posterior as a cell file of priors. The model and every choice: docs/calibration.md; the
math: :mod:`twin.calibration`.

Writes ``REPORT/calibration.md``, ``calibration.json`` and ``posterior.png`` (REPORT: ``--out``,
default DIR).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import click
import numpy as np

from twin import calibration as cal
from twin.apps.ensemble_report import GROUPS, load_cells, outcome_class
from twin.records import OUTCOME_GROUP as GROUP_OF
from twin.records import PAPER_OUTCOME_GROUP as PAPER_GROUP
from twin.rundir import save_figure, write_text
from twin.uncertainty import Unknowns, parse_unknowns
from twin.validate import InputError

C = len(GROUPS)
#: the final-error term: log-normal in the final translation error norm, scale in log units (a factor
#: e ~ 2.7 per sigma), both values floored at the paper's reporting precision (0.1 mm).
FINAL_SIGMA = 1.0
FINAL_FLOOR_MM = 0.1
#: ... and when the twin's run did not converge (the label-noise branch): log-uniform over the CS range.
FINAL_REF_MM = (0.01, 10.0)
#: the duration clue: floor + (1 - floor) Phi((iterations - min_iterations) / scale), when the twin converged;
#: DURATION_REF when it did not.
DURATION_SCALE = 20.0
DURATION_FLOOR = 0.1
DURATION_REF = 0.5
ESS_TARGET = 50.0
#: bins of a continuous unknown for its KL and histogram: equal prior mass.
N_BINS = 8
#: posterior choice lists: values in steps of 1 / CHOICE_SLOTS.
CHOICE_SLOTS = 20


class CalibrationError(InputError):
    """The store cannot be calibrated as asked (not a replay ensemble, no paper outcomes...)."""


@dataclass
class Data:
    """A replay ensemble's store as arrays. ``samples``: sample numbers (columns); cells (rows) in the
    store's order; ``classes`` [cell, sample] an index of GROUPS (-1: no finished run)."""

    meta: dict
    labels: list
    experiments: list           # the experiment of each cell
    methods: list
    paper: list                 # the paper's entry of each cell (or None)
    samples: list
    classes: np.ndarray
    final_mm: np.ndarray
    iterations: np.ndarray
    y: np.ndarray
    shared: Unknowns            # the cell file's unknowns (one value per sample)
    own: dict                   # experiment -> its own Unknowns
    values: dict = field(default_factory=dict)   # (experiment, sample) -> {path: value}

    def shared_values(self, path: str) -> list:
        """The shared unknown's value of every sample (from any experiment's run of it)."""
        out = []
        for s in self.samples:
            v = next((self.values[e, s][path] for e in dict.fromkeys(self.experiments)
                      if (e, s) in self.values and path in self.values[e, s]), None)
            out.append(v)
        return out


def load(out_dir) -> Data:
    """The arrays of a replay ensemble's store (CalibrationError when it is not one)."""
    meta, cells, rows, _ = load_cells(out_dir)
    if meta.get("kind") == "campaign-ensemble":
        return load_campaign(out_dir, meta, cells, rows)
    ens = meta.get("ensemble") or {}
    samples = sorted({r["sample"] for r in rows if r.get("sample") is not None})
    if not samples:
        raise CalibrationError(f"{Path(out_dir) / 'results.sqlite'}: no finished runs to calibrate")
    col = {s: j for j, s in enumerate(samples)}
    n, K = len(cells), len(samples)
    classes = np.full((n, K), -1, int)
    final = np.full((n, K), np.nan)
    iters = np.full((n, K), -1, int)
    values: dict = {}
    for i, c in enumerate(cells):
        for r in c.rows:
            j = col[r["sample"]]
            classes[i, j] = GROUPS.index(GROUP_OF[outcome_class(r)])
            final[i, j] = r["final_t_mm"]
            iters[i, j] = r["iterations"]
            values[c.key[0], r["sample"]] = json.loads(r["unknowns_json"] or "{}")
    shared_doc: dict = {}
    for c in ens.get("cells", []):
        shared_doc.update(c.get("unknowns") or {})
    shared = parse_unknowns(shared_doc, source="ensemble meta")
    own = {}
    papers = []
    for e in ens.get("experiments", []):
        unk = parse_unknowns(e.get("unknowns") or {}, source="ensemble meta")
        own[e["experiment"]] = unk.without(*(e.get("shared") or []))
    for c in cells:
        e = next(x for x in ens.get("experiments", []) if x["experiment"] == c.key[0])
        papers.append((e.get("paper") or {}).get(c.key[1]))
    y = np.array([GROUPS.index(PAPER_GROUP[p["outcome"]]) if p else -1 for p in papers], int)
    if not (y >= 0).any():
        raise CalibrationError(f"{Path(out_dir) / 'results.sqlite'}: no cell has a paper outcome to calibrate against")
    return Data(meta, [c.label for c in cells], [c.key[0] for c in cells], [c.key[1] for c in cells], papers, samples,
                classes, final, iters, y, shared, own, values)


@dataclass
class CampaignData:
    """A campaign ensemble's store as arrays: cells (method, difficulty) x samples; ``conv`` / ``n``
    the converged and finished runs of each sample's pose set; ``y`` the paper's successes of
    PAPER_POSES (-1: the paper gives no rate)."""

    meta: dict
    labels: list
    difficulties: list
    paper_cs: list
    samples: list
    conv: np.ndarray
    n: np.ndarray
    y: np.ndarray
    shared: Unknowns
    values: dict = field(default_factory=dict)   # sample -> {path: value}
    own: dict = field(default_factory=dict)

    def shared_values(self, path: str) -> list:
        return [(self.values.get(s) or {}).get(path) for s in self.samples]


#: Table I's rates are over the paper's 17 desired poses per cell.
PAPER_POSES = 17


def load_campaign(out_dir, meta, cells, rows) -> CampaignData:
    samples = sorted({r["sample"] for r in rows if r.get("sample") is not None})
    if not samples:
        raise CalibrationError(f"{Path(out_dir) / 'results.sqlite'}: no finished runs to calibrate")
    col = {s: j for j, s in enumerate(samples)}
    conv = np.zeros((len(cells), len(samples)), int)
    n = np.zeros((len(cells), len(samples)), int)
    values = {}
    for i, c in enumerate(cells):
        for r in c.rows:
            j = col[r["sample"]]
            n[i, j] += 1
            conv[i, j] += int(outcome_class(r) == "converged")
            values.setdefault(r["sample"], json.loads(r["unknowns_json"] or "{}"))
    y = np.array([-1 if c.paper_cs is None else int(round(c.paper_cs / 100 * PAPER_POSES)) for c in cells], int)
    if not (y >= 0).any():
        raise CalibrationError(f"{Path(out_dir) / 'results.sqlite'}: no cell has a paper rate to calibrate against")
    shared = parse_unknowns((meta.get("ensemble") or {}).get("unknowns") or {}, source="ensemble meta")
    return CampaignData(meta, [c.label for c in cells], [c.key[1] for c in cells], [c.paper_cs for c in cells],
                        samples, conv, n, y, shared, values)


def fit_campaign(d: CampaignData) -> dict:
    """Weights from the binomial likelihood of the paper's rates, the posterior predictive rate per
    cell (the weighted mixture of the samples' binomials over PAPER_POSES poses, with its 95 %
    interval), posterior against prior, leave one difficulty out."""
    loglik = cal.rate_loglik(d.y, PAPER_POSES, d.conv, d.n)
    w = cal.normalise(loglik)
    K = len(d.samples)
    cells = []
    for i, label in enumerate(d.labels):
        pmf = cal.rate_pmf(d.conv[i], d.n[i], PAPER_POSES)
        ks = np.arange(PAPER_POSES + 1)
        entry = {"cell": label, "difficulty": d.difficulties[i], "paper": d.paper_cs[i],
                 "paper_successes": None if d.y[i] < 0 else int(d.y[i])}
        for name, wt in (("prior", np.full(K, 1.0 / K)), ("posterior", w)):
            mix = wt @ pmf
            cdf = np.cumsum(mix)
            entry[name] = {"cs_pct": float(100 * (mix * ks).sum() / PAPER_POSES),
                           "interval_pct": [float(100 * ks[np.searchsorted(cdf, 0.025)] / PAPER_POSES),
                                            float(100 * ks[min(np.searchsorted(cdf, 0.975), PAPER_POSES)] / PAPER_POSES)],
                           "p_paper": None if d.y[i] < 0 else float(mix[d.y[i]])}
        cells.append(entry)
    loo_cells = cal.rate_leave_one_out(d.y, PAPER_POSES, d.conv, d.n, d.difficulties)
    keys = ("posterior", "prior", "climatology", "uniform")
    loo = {"log_score": {k: float(sum(c["log_score"][k] for c in loo_cells)) for k in keys},
           "brier": {k: float(sum(c["brier"][k] for c in loo_cells)) for k in keys},
           "held_out": "difficulty", "cells": [dict(c, cell=d.labels[c["cell"]]) for c in loo_cells]}
    return {"kind": "campaign", "ess": cal.kish_ess(w), "n_samples": K, "samples": d.samples, "weights": w.tolist(),
            "loglik": loglik.tolist(), "cells": cells, "loo": loo, "unknowns": unknown_rows(d, w),
            "model": {"likelihood": f"binomial over {PAPER_POSES} poses per cell, the twin's rate Jeffreys-smoothed",
                      "rounds": 0}}


def campaign_md(res: dict, out_dir) -> str:
    loo = res["loo"]
    md = [f"# Calibration of {out_dir} (Table I rates)", "",
          f"{res['n_samples']} samples (pose sets); Kish ESS {res['ess']:.1f}. Likelihood: {res['model']['likelihood']}; "
          f"docs/calibration.md.", "",
          "| cell | paper CS % | prior CS % [95 % predictive, 17 poses] | posterior CS % [95 %] |", "|---|---|---|---|"]
    for c in res["cells"]:
        pr, po = c["prior"], c["posterior"]
        paper = "–" if c["paper"] is None else f"{c['paper']:.0f}"
        md.append(f"| {c['cell']} | {paper} | {pr['cs_pct']:.0f} "
                  f"[{pr['interval_pct'][0]:.0f}, {pr['interval_pct'][1]:.0f}] | {po['cs_pct']:.0f} "
                  f"[{po['interval_pct'][0]:.0f}, {po['interval_pct'][1]:.0f}] |")
    md += ["", "## Leave one difficulty out", "", "| predictor | summed log score | summed Brier (counts) |",
           "|---|---|---|"]
    for k in ("posterior", "prior", "climatology", "uniform"):
        md.append(f"| {k} | {loo['log_score'][k]:.3f} | {loo['brier'][k]:.3f} |")
    md += ["", "## Posterior against prior (binned KL, nats)", "", "| unknown | prior | KL | KL by chance |",
           "|---|---|---|---|"]
    for u in sorted(res["unknowns"], key=lambda r: -r["kl"]):
        md.append(f"| `{u['unknown']}` | {u['prior']} | {u['kl']:.3f} | {u['kl_chance']:.2f} |")
    return "\n".join(md) + "\n"


# ---------------------------------------------------------------------------------- likelihood
def extra_loglik(d: Data) -> np.ndarray:
    """[cell, sample] log-likelihood of the continuous observations: the final error and the duration
    clue where the paper gives them (module constants; docs/calibration.md)."""
    out = np.zeros(d.classes.shape)
    conv = GROUPS.index("converged")
    lo, hi = FINAL_REF_MM
    for i, p in enumerate(d.paper):
        if not p or p["outcome"] != "converged":
            continue
        ran = d.classes[i] >= 0
        ok = d.classes[i] == conv
        if "final_error" in p:
            t_obs = float(np.linalg.norm(p["final_error"]["t_mm"]))
            to = max(t_obs, FINAL_FLOOR_MM)
            ref = -math.log(to) - math.log(math.log(hi / lo))
            ll = cal.lognormal_loglik(t_obs, np.nan_to_num(d.final_mm[i], nan=1.0), FINAL_SIGMA, FINAL_FLOOR_MM)
            out[i] += np.where(ok, ll, np.where(ran, ref, 0.0))
        if "min_iterations" in p:
            ll = cal.soft_at_least(d.iterations[i], p["min_iterations"], DURATION_SCALE, DURATION_FLOOR)
            out[i] += np.where(ok, ll, np.where(ran, math.log(DURATION_REF), 0.0))
    return out


def prior_logpdf(u, x) -> float:
    """log density (or mass) of one shared unknown's prior at x (0 for seeds: never resampled)."""
    pr = u.prior
    k, a = pr.kind, pr.args
    if k == "uniform":
        return -math.log(a[1] - a[0]) if a[0] <= x <= a[1] else -math.inf
    if k == "integer":
        return -math.log(a[1] - a[0] + 1)
    if k == "normal":
        from scipy.stats import truncnorm

        mean, std, lo, hi = a
        lo = -math.inf if lo is None else lo
        hi = math.inf if hi is None else hi
        return float(truncnorm.logpdf(x, (lo - mean) / std, (hi - mean) / std, loc=mean, scale=std))
    if k == "choice":
        return math.log(sum(1 for v in a if v == x) / len(a)) if any(v == x for v in a) else -math.inf
    return 0.0


def continuous(u) -> bool:
    return u.prior.kind in ("uniform", "normal")


def support(u) -> tuple[float, float]:
    a = u.prior.args
    if u.prior.kind == "uniform":
        return a[0], a[1]
    mean, std, lo, hi = a
    return (mean - 8 * std if lo is None else lo), (mean + 8 * std if hi is None else hi)


def kernel_logpdf(x, centre, sd, lo, hi):
    from scipy.stats import truncnorm

    return truncnorm.logpdf(x, (lo - centre) / sd, (hi - centre) / sd, loc=centre, scale=sd)


def log_importance(d: Data) -> np.ndarray:
    """log(prior / proposal) per sample: 0 for the design's samples; for a round's, the deterministic
    mixture over every population the samples came from (the design's prior and each round's
    kernel proposal, weighted by how many samples each gave: the balance heuristic of multiple
    importance sampling), so that every run counts in one weighted sample of the posterior."""
    rounds = d.meta.get("calibration_rounds") or []
    from scipy.special import logsumexp

    if not rounds:
        return np.zeros(len(d.samples))
    paths = [u for u in d.shared.items if u.prior.has_dimension]
    vals = {u.path: d.shared_values(u.path) for u in paths}
    K = len(d.samples)
    n_design = sum(1 for s in d.samples if s < rounds[0]["first"])
    log_prior = np.array([sum(prior_logpdf(u, vals[u.path][j]) for u in paths) for j in range(K)])
    comps = [(n_design, log_prior)]
    for r in rounds:
        par = r["parents"]
        lw = np.log(np.asarray(par["w"], float))
        terms = np.tile(lw[:, None], (1, K))
        for u in paths:
            x = np.array([vals[u.path][j] for j in range(K)], dtype=object)
            pv = par["values"][u.path]
            if continuous(u):
                lo, hi = support(u)
                sd = r["kernel_sd"][u.path]
                xs = np.array(x, float)
                terms += np.stack([kernel_logpdf(xs, float(c), sd, lo, hi) for c in pv])
            else:
                terms += np.stack([np.array([0.0 if xj == c else -np.inf for xj in x]) for c in pv])
        lq = logsumexp(terms, axis=0)
        comps.append((sum(1 for s in d.samples if r["first"] <= s < r["first"] + r["n"]), lq))
    N = sum(n for n, _ in comps)
    mix = logsumexp(np.stack([math.log(n / N) + lq for n, lq in comps if n > 0]), axis=0)
    return log_prior - mix


# ---------------------------------------------------------------------------------- the fit
def bins_of(u, values) -> tuple[list[str], np.ndarray]:
    """Bins of an unknown for its KL and histograms: a choice by value, an integer range of at most
    12 values by value, else N_BINS bins of equal prior mass."""
    pr = u.prior
    if pr.kind == "choice":
        distinct = []
        for v in pr.args:
            if v not in distinct:
                distinct.append(v)
        labels = [(f"q*{i + 1}" if isinstance(v, list) else json.dumps(v)) for i, v in enumerate(distinct)]
        return labels, np.array([distinct.index(v) if v in distinct else 0 for v in values], int)
    if pr.kind == "integer" and pr.args[1] - pr.args[0] < 12:
        return [str(x) for x in range(pr.args[0], pr.args[1] + 1)], np.array([int(v) - pr.args[0] for v in values])
    edges = [pr.value(j / N_BINS) for j in range(N_BINS + 1)]
    labels = [f"{edges[j]:.3g}–{edges[j + 1]:.3g}" for j in range(N_BINS)]
    return labels, np.array([int(np.searchsorted(edges[1:-1], float(v), side="right")) for v in values], int)


def unknown_rows(d: Data, w) -> list[dict]:
    """Posterior against prior per unknown with a design dimension: the shared ones once, each
    experiment's own ones apart (its runs' values)."""
    out = []
    items = [("shared", u, d.shared_values(u.path)) for u in d.shared.items]
    for e, unk in d.own.items():
        items += [(e, u, [(d.values.get((e, s)) or {}).get(u.path) for s in d.samples]) for u in unk.items]
    for scope, u, vals in items:
        if not u.prior.has_dimension:
            continue
        have = np.array([v is not None for v in vals])
        if not have.any():
            continue
        vv = [v for v, h in zip(vals, have) if h]
        ww = np.asarray(w, float)[have]
        labels, b = bins_of(u, vv)
        row = {"unknown": u.path, "scope": scope, "prior": u.prior.describe(), "bins": labels,
               "prior_p": (np.bincount(b, minlength=len(labels)) / len(b)).tolist(),
               "posterior_p": np.bincount(b, weights=ww / ww.sum(), minlength=len(labels)).tolist(),
               "kl": cal.kl_binned(b, ww, len(labels)),
               # what reweighting alone gives with no effect: about (bins - 1) / (2 ESS) nats
               "kl_chance": (len(labels) - 1) / (2 * cal.kish_ess(ww))}
        if continuous(u) or u.prior.kind == "integer":
            x = np.array(vv, float)
            row["prior_mean"] = float(x.mean())
            row["posterior_mean"], row["posterior_sd"] = cal.weighted_mean_std(x, ww)
        out.append(row)
    return out


def fit(d: Data) -> dict:
    """Weights, ESS, the posterior predictive per cell, posterior against prior and leave-one-out."""
    extra = extra_loglik(d)
    obs = np.flatnonzero(d.y >= 0)
    loglik = cal.label_noise_loglik(d.classes, d.y, obs, C) + extra[obs].sum(axis=0)
    logw = loglik + log_importance(d)
    w = cal.normalise(logw)
    ess = cal.kish_ess(w)
    K = len(d.samples)
    cells = []
    for i, label in enumerate(d.labels):
        post = cal.predictive(d.classes[i], w, C)
        prior = cal.predictive(d.classes[i], np.full(K, 1.0 / K), C)
        p = d.paper[i]
        cells.append({"cell": label, "experiment": d.experiments[i], "method": d.methods[i],
                      "paper": None if not p else p["outcome"], "paper_class": None if not p else GROUPS[d.y[i]],
                      "n_runs": int((d.classes[i] >= 0).sum()),
                      "prior": dict(zip(GROUPS, prior.tolist())), "posterior": dict(zip(GROUPS, post.tolist())),
                      "posterior_interval": {g: list(cal.weighted_wilson(float(post[j]), ess))
                                             for j, g in enumerate(GROUPS)}})
    loo_cells = cal.leave_one_out(d.classes, d.y, d.experiments, extra, C)
    keys = ("posterior", "prior", "climatology", "uniform")
    loo = {"log_score": {k: float(sum(c["log_score"][k] for c in loo_cells)) for k in keys},
           "brier": {k: float(sum(c["brier"][k] for c in loo_cells)) for k in keys},
           "mean_p_paper": {k: float(np.mean([c["p"][k][c["y"]] for c in loo_cells])) for k in keys},
           "cells": [dict(c, cell=d.labels[c["cell"]]) for c in loo_cells]}
    best = int(np.argmax(w))
    return {"ess": ess, "n_samples": K, "samples": d.samples, "weights": w.tolist(), "loglik": loglik.tolist(),
            "cells": cells, "loo": loo, "unknowns": unknown_rows(d, w),
            "best_sample": {"sample": d.samples[best], "weight": float(w[best])},
            "in_sample": {"modal_is_paper": int(sum(1 for c in cells if c["paper_class"] is not None and
                                                    max(c["posterior"], key=c["posterior"].get) == c["paper_class"])),
                          "n_paper_cells": int((d.y >= 0).sum()),
                          "mean_p_paper": float(np.mean([c["posterior"][c["paper_class"]] for c in cells
                                                         if c["paper_class"] is not None]))},
            "model": {"classes": list(GROUPS), "eps_prior_beta": list(cal.EPS_PRIOR), "final_sigma_log": FINAL_SIGMA,
                      "final_floor_mm": FINAL_FLOOR_MM, "final_ref_mm": list(FINAL_REF_MM),
                      "duration_scale_it": DURATION_SCALE, "duration_floor": DURATION_FLOOR,
                      "duration_ref": DURATION_REF, "rounds": len(d.meta.get("calibration_rounds") or [])}}


# ---------------------------------------------------------------------------------- rounds and priors out
def propose(d: Data, w, n: int, seed: int, round_no: int) -> tuple[list[dict], dict]:
    """The next round's shared values: n parents resampled by weight (systematic), each continuous
    shared unknown jittered by a truncated-normal kernel (sd sqrt(2) x its weighted sd, truncated
    to the prior's support), the others kept. Returns (values per new sample, the round's record)."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 7, int(round_no)])))
    idx = cal.systematic_resample(w, n, rng)
    from scipy.stats import truncnorm

    new = [dict() for _ in range(n)]
    kernel_sd, parents = {}, {}
    for u in d.shared.items:
        vals = d.shared_values(u.path)
        if not u.prior.has_dimension:   # seeds: fresh per new sample
            for j in range(n):
                new[j][u.path] = int(rng.integers(0, 2**31 - 1))
            continue
        parents[u.path] = vals
        if continuous(u):
            lo, hi = support(u)
            x = np.array(vals, float)
            _, sd = cal.weighted_mean_std(x, w)
            sd = max(math.sqrt(2.0) * sd, 1e-3 * (hi - lo))
            kernel_sd[u.path] = sd
            for j, i in enumerate(idx):
                c = float(x[i])
                new[j][u.path] = float(truncnorm.rvs((lo - c) / sd, (hi - c) / sd, loc=c, scale=sd, random_state=rng))
        else:
            for j, i in enumerate(idx):
                new[j][u.path] = vals[i]
    record = {"round": round_no, "first": max(d.samples) + 1, "n": n, "kernel_sd": kernel_sd,
              "seq_base": len(d.meta.get("run_order") or []),
              "parents": {"w": [float(x) for x in w], "values": parents}, "values": new}
    return new, record


def posterior_priors(d: Data, w) -> dict:
    """The posterior of the shared unknowns as a cell file's ``uncertain:`` section: a continuous
    unknown as a normal truncated to its prior's support with the weighted mean and sd (sd at least
    1/50 of the support); a choice or integer as a choice whose values repeat in proportion to the
    posterior (CHOICE_SLOTS slots, largest remainders); seeds stay seeds."""
    out = {}
    for u in d.shared.items:
        if not u.prior.has_dimension:
            out[u.path] = "seed"
            continue
        vals = d.shared_values(u.path)
        if continuous(u):
            lo, hi = support(u)
            mean, sd = cal.weighted_mean_std(np.array(vals, float), w)
            out[u.path] = {"normal": {"mean": round(mean, 6), "std": round(max(sd, (hi - lo) / 50), 6),
                                      "clip": [lo, hi]}}
            continue
        distinct, mass = [], []
        for v, wi in zip(vals, w):
            if v in distinct:
                mass[distinct.index(v)] += wi
            else:
                distinct.append(v)
                mass.append(wi)
        m = np.array(mass) / sum(mass) * CHOICE_SLOTS
        slots = np.floor(m).astype(int)
        for j in np.argsort(-(m - slots), kind="stable")[:CHOICE_SLOTS - slots.sum()]:
            slots[j] += 1
        out[u.path] = {"choice": [v for v, s in zip(distinct, slots) for _ in range(int(s))]}
    return out


def round_runs(d: Data, record: dict) -> list:
    """The runs of a round: the run files as the ensemble ran them (the meta's resolved run
    documents and cell files), the round's shared values, each experiment's own unknowns from its
    design at the new sample numbers; run ids ``<experiment>-k<sample>r<round>-<method>``."""
    import dataclasses

    from twin.apps.ensemble import cell_key, expand_replay
    from twin.campaign_store import replay_run_id
    from twin.runfile import CellSpec, parse_run

    ens = d.meta["ensemble"]
    cells = {c["file"]: c for c in ens.get("cells", [])}
    specs = []
    for e in ens["experiments"]:
        if "run_doc" not in e:
            raise CalibrationError("the ensemble's meta holds no resolved run files (made by an older twin): rounds "
                                   "need them; rerun the ensemble")
        spec = parse_run(e["run_doc"], e["run_file"])
        if e.get("cell"):
            c = cells[e["cell"]]
            spec = spec.replace(cell=CellSpec(Path(c["file"]).name, c["file"],
                                              parse_unknowns(c["unknowns"], source=c["file"]), c.get("title", "")))
        specs.append(spec)
    shared = {cell_key(s.cell): record["values"] for s in specs if s.cell is not None}
    runs = expand_replay(specs, record["n"], int(ens["seed"]), shared=shared, first=record["first"])
    return [dataclasses.replace(r, run_id=replay_run_id(r.experiment, r.sample, r.method, int(record["round"])),
                                seq=int(record["seq_base"]) + r.seq) for r in runs]


def run_round(out_dir, d: Data, record: dict, new: bool, workers=None, progress=None):
    """Append (``new``) or finish a round's runs in the store through the ensemble engine: each run
    committed as it finishes, an interrupted round finished by calling again."""
    from twin.apps.campaign import run_runs

    runs = round_runs(d, record)
    meta = d.meta
    upd = {}
    if new:
        upd = {"run_order": list(meta["run_order"]) + [r.run_id for r in runs],
               "n_runs": int(meta["n_runs"]) + len(runs),
               "calibration_rounds": list(meta.get("calibration_rounds") or []) + [record]}
    return run_runs(Path(out_dir), runs, runs, meta["config_hash"], upd, resume=True, workers=workers,
                    progress=progress)


# ---------------------------------------------------------------------------------- outputs
def _pct(p) -> str:
    return f"{p:.2f}"


def report_md(res: dict, out_dir) -> str:
    loo = res["loo"]
    md = [f"# Calibration of {out_dir}", "",
          f"{res['n_samples']} samples; Kish ESS {res['ess']:.1f}; {res['model']['rounds']} round(s). Label noise "
          f"eps ~ Beta{tuple(res['model']['eps_prior_beta'])} integrated out; final error log-normal (sigma "
          f"{res['model']['final_sigma_log']} in log, floor {res['model']['final_floor_mm']} mm); duration clue soft "
          f"(scale {res['model']['duration_scale_it']:g} iterations). Model: docs/calibration.md.", "",
          f"In sample: the paper's outcome is the posterior's most probable in {res['in_sample']['modal_is_paper']} of "
          f"{res['in_sample']['n_paper_cells']} cells; mean P(paper's outcome) {res['in_sample']['mean_p_paper']:.2f}.",
          "", "## Cells: prior and posterior predictive (95 % weighted Wilson, n = ESS)", "",
          "| cell | paper | prior P(conv / viol / failed) | posterior P(conv / viol / failed) | posterior P(paper) [95 %] |",
          "|---|---|---|---|---|"]
    for c in res["cells"]:
        pp = "–"
        if c["paper_class"]:
            lo, hi = c["posterior_interval"][c["paper_class"]]
            pp = f"{c['posterior'][c['paper_class']]:.2f} [{lo:.2f}, {hi:.2f}]"
        md.append(f"| {c['cell']} | {c['paper'] or '–'} | " + " / ".join(_pct(c["prior"][g]) for g in GROUPS) + " | " +
                  " / ".join(_pct(c["posterior"][g]) for g in GROUPS) + f" | {pp} |")
    md += ["", "## Leave one experiment out (held-out cells; smoothed, docs/calibration.md)", "",
           "| predictor | summed log score | summed Brier | mean P(paper's outcome) |", "|---|---|---|---|"]
    for k in ("posterior", "prior", "climatology", "uniform"):
        md.append(f"| {k} | {loo['log_score'][k]:.3f} | {loo['brier'][k]:.3f} | {loo['mean_p_paper'][k]:.3f} |")
    md += ["", "| held-out cell | paper | ESS of the fit | P(paper): posterior / prior / climatology / uniform |",
           "|---|---|---|---|"]
    for c in loo["cells"]:
        md.append(f"| {c['cell']} | {GROUPS[c['y']]} | {c['ess']:.1f} | " +
                  " / ".join(f"{c['p'][k][c['y']]:.2f}" for k in ("posterior", "prior", "climatology", "uniform")) + " |")
    md += ["", "## Posterior against prior (binned KL, nats; posterior.png)", "",
           "| unknown | scope | prior | KL | KL by chance | prior mean | posterior mean ± sd |",
           "|---|---|---|---|---|---|---|"]
    for u in sorted(res["unknowns"], key=lambda r: -r["kl"]):
        pm = f"{u['prior_mean']:.3g}" if "prior_mean" in u else "–"
        qm = f"{u['posterior_mean']:.3g} ± {u['posterior_sd']:.2g}" if "posterior_mean" in u else "–"
        md.append(f"| `{u['unknown']}` | {u['scope']} | {u['prior']} | {u['kl']:.3f} | {u['kl_chance']:.2f} | {pm} | {qm} |")
    md += ["", f"Best sample: {res['best_sample']['sample']} (weight {res['best_sample']['weight']:.3f})."]
    return "\n".join(md) + "\n"


def posterior_figure(path: Path, res: dict) -> None:
    """Prior and posterior bin probabilities of every unknown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["unknowns"]
    if not rows:
        return
    ncol = 4
    nrow = math.ceil(len(rows) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.2 * nrow), squeeze=False)
    for ax, r in zip(axes.flat, rows):
        x = np.arange(len(r["bins"]))
        ax.bar(x - 0.2, r["prior_p"], 0.4, color="0.7", label="prior")
        ax.bar(x + 0.2, r["posterior_p"], 0.4, color="tab:blue", label="posterior")
        ax.set_xticks(x, r["bins"], fontsize=5, rotation=45)
        ax.set_title(f"{r['scope']}: {r['unknown']} (KL {r['kl']:.2f})", fontsize=6)
        ax.tick_params(labelsize=5)
    for ax in list(axes.flat)[len(rows):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=5)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def dumps(res: dict) -> str:
    return json.dumps(res, indent=1, sort_keys=True, default=lambda o: o.item() if hasattr(o, "item") else str(o))


def _check_round(out_dir, rep, no: int) -> None:
    if rep.n_remaining or rep.stopped_by or rep.n_errors:
        raise CalibrationError(f"{out_dir}: round {no} stopped before its runs finished ({rep.n_remaining} left, "
                               f"{rep.n_errors} raised): run the same command again to finish it")


def calibrate(out_dir, report=None, rounds: int = 0, write_priors=None, seed: int = 0, png: bool = True,
              workers=None, progress=None, round_size: int | None = None) -> dict:
    """Fit, run up to ``rounds`` rounds while the ESS is below ESS_TARGET, refit, write the outputs;
    returns the result (calibration.json's content)."""
    out_dir = Path(out_dir)
    report = Path(report) if report is not None else out_dir
    d = load(out_dir)
    if isinstance(d, CampaignData):
        if rounds:
            raise CalibrationError(f"{out_dir}: --rounds: rounds are built for replay ensembles only (a campaign "
                                   f"ensemble's rounds would rerun whole pose sets)")
        return _write(out_dir, report, d, fit_campaign(d), campaign_md, write_priors, png)
    past = list(d.meta.get("calibration_rounds") or [])
    if past and rounds:   # an interrupted round is finished first (its samples are in the meta)
        rep = run_round(out_dir, d, past[-1], new=False, workers=workers, progress=progress)
        _check_round(out_dir, rep, past[-1]["round"])
        d = load(out_dir)
    res = fit(d)
    for r in range(rounds):
        if res["ess"] >= ESS_TARGET:
            break
        if not len(d.shared):
            raise CalibrationError(f"{out_dir}: --rounds: the ensemble has no shared (cell-file) unknowns to refine")
        no = len(d.meta.get("calibration_rounds") or []) + 1
        n = round_size or max(1, len(d.samples) // no)
        _, record = propose(d, np.asarray(res["weights"]), n, seed, no)
        _check_round(out_dir, run_round(out_dir, d, record, new=True, workers=workers, progress=progress), no)
        d = load(out_dir)
        res = fit(d)
    return _write(out_dir, report, d, res, report_md, write_priors, png)


def _write(out_dir, report: Path, d, res: dict, md, write_priors, png: bool) -> dict:
    from twin.rundir import make_dir

    make_dir(report)
    write_text(report / "calibration.json", dumps(res) + "\n")
    write_text(report / "calibration.md", md(res, out_dir))
    if png:
        posterior_figure(report / "posterior.png", res)
    if write_priors is not None:
        import yaml

        doc = {"title": f"posterior of {out_dir} (twin calibrate, ESS {res['ess']:.1f})",
               "uncertain": posterior_priors(d, np.asarray(res["weights"]))}
        parse_unknowns(doc["uncertain"], source=str(write_priors))   # what it writes, it reads
        write_text(Path(write_priors), "# the posterior of the shared unknowns as priors: a cell file for replay run "
                   "files (their cell: key), or a campaign file's uncertain: section (docs/calibration.md)\n" +
                   yaml.safe_dump(doc, sort_keys=False))
    return res


@click.command("calibrate")
@click.argument("out_dir", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--out", "report", type=click.Path(file_okay=False), default=None,
              help="directory of calibration.md / .json / posterior.png [DIR]")
@click.option("--rounds", type=click.IntRange(0, 20), default=0, show_default=True,
              help="resample-jitter-rerun rounds while the ESS is below 50 (new samples appended to DIR's store)")
@click.option("--round-size", type=click.IntRange(1, 4096), default=None,
              help="samples per round [the store's samples / (rounds so far + 1)]")
@click.option("--write-priors", type=click.Path(dir_okay=False), default=None,
              help="write the shared unknowns' posterior as a cell file of priors")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True,
              help="seed of the rounds' resampling and jitter")
@click.option("--workers", type=click.IntRange(1, 256), default=None, help="pool workers of the rounds' runs")
@click.option("--no-png", is_flag=True, help="no posterior.png")
def calibrate_command(out_dir, report, rounds, round_size, write_priors, seed, workers, no_png):
    """Calibrate the unknowns of the ensemble in DIR against the paper's outcomes (a replay ensemble)
    or Table I's rates (a campaign ensemble)."""
    from twin.apps.cliutil import fail, input_errors

    try:
        res = calibrate(out_dir, report, rounds, write_priors, seed, png=not no_png, workers=workers,
                        round_size=round_size)
    except input_errors() as exc:
        fail(str(exc))
    loo = res["loo"]
    fit = (f"in sample the paper's outcome is modal in {res['in_sample']['modal_is_paper']}/"
           f"{res['in_sample']['n_paper_cells']} cells" if "in_sample" in res else "Table I rates")
    click.echo(f"ESS {res['ess']:.1f} of {res['n_samples']} samples; {fit}; leave-one-out log score "
               f"{loo['log_score']['posterior']:.2f} (prior {loo['log_score']['prior']:.2f}, climatology "
               f"{loo['log_score']['climatology']:.2f}, uniform {loo['log_score']['uniform']:.2f})")
    click.echo(f"wrote {Path(report or out_dir) / 'calibration.md'}, calibration.json" +
               (f", {write_priors}" if write_priors else ""))
