"""`twin ensemble-report DIR`: outcome distributions of an ensemble (``--ensemble K``), per cell,
beside the paper, and which unknown moves them most. Writes ``DIR/ensemble.md``, ``cells.csv``,
``sensitivity.csv``, ``runs.csv``, ``outcomes.png`` and ``sensitivity*.png``; returns the summary
the ensemble prints when it ends.

Outcome of a run (one class each, :func:`twin.records.outcome_class`): ``violation`` (an arm or
cell limit stopped it, by kind), else ``converged`` (the paper's CS criterion: < 1 cm and < 1 deg
at the end), else how it stopped: ``local_minimum``, ``max_iterations`` or ``degenerate``. The
paper's outcomes group the classes as the replay table does (:data:`twin.records.OUTCOME_GROUP`):
converged; violation; failed without a limit (its 'local_minimum', the twin's local_minimum /
max_iterations / degenerate).

Per cell: P(class) = k / n over the cell's samples with a 95 % Wilson interval; the paper's outcome
and its probability; the modal class; quantiles of the final error among converged runs. Over the
cells the paper reports: how many have the paper's outcome as the most probable group (ties
counted apart), the mean probability of the paper's outcomes and their log-likelihood. A zero
probability makes the raw log-likelihood -inf (reported as such, with the cells that cause it);
the figure compared is Jeffreys-smoothed, log((k + 1/2) / (n + 3/2)) over the 3 groups, beside the
log-likelihood of knowing nothing (1/3 each).

Sensitivity of P(converged) to each unknown (not seeds: a seed has no order to bin along): the
unknown's samples cut into bins -- one per value of a choice (or of an integer range of at most 6
values), else 4 bins of equal prior probability (quantiles of the prior; the Sobol design puts
K/4 samples in each) -- and P(converged | bin) with Wilson intervals. Effect statistic: the
correlation ratio eta^2 of the converged indicator over the bins (between-bin share of its
variance, the binned first-order sensitivity index), with a seeded permutation p-value (2000
shuffles); unknowns are ranked by eta^2. With B bins and n samples pure chance gives eta^2 of about
(B - 1) / (n - 1): read the p-value before the ranking at small K.
"""

from __future__ import annotations

import csv
import io
import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import click
import numpy as np

from twin import records
from twin.apps.table import BASELINES, LABELS, aggregate
from twin.records import OUTCOME_CLASSES, OUTCOME_GROUP, PAPER_OUTCOME_GROUP
from twin.rundir import save_figure, write_text
from twin.uncertainty import Unknowns, correlation_ratio, parse_unknowns, permutation_p, wilson

GROUPS = ("converged", "violation", "failed")
N_PERM = 2000
MAX_BINS = 4
COLORS = {"converged": "tab:green", "violation": "tab:red", "local_minimum": "tab:orange",
          "max_iterations": "tab:olive", "degenerate": "tab:gray"}


def outcome_class(row) -> str:
    """The run's class (:func:`twin.records.outcome_class` of its outcome and CS)."""
    return records.outcome_class(row["outcome"], bool(row["cs"]))


def _p(k: int, n: int) -> str:
    if n == 0:
        return "–"
    lo, hi = wilson(k, n)
    return f"{k / n:.2f} [{lo:.2f}, {hi:.2f}]"


def _short(v) -> str:
    s = json.dumps(v) if not isinstance(v, float) else f"{v:g}"
    return s if len(s) <= 18 else s[:17] + "…"


# ---------------------------------------------------------------------------------- cells
@dataclass
class Cell:
    """One (experiment, method) or (method, difficulty) cell and its runs."""

    key: tuple
    label: str
    unknowns: Unknowns
    paper: str | None = None  # the paper's outcome (replay) or None
    paper_cs: float | None = None  # the paper's CS in % (campaign)
    rows: list = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.rows)

    def classes(self) -> list[str]:
        return [outcome_class(r) for r in self.rows]

    def count(self, cls: str) -> int:
        return sum(1 for c in self.classes() if c == cls)

    def kinds(self) -> dict:
        out: dict = {}
        for r in self.rows:
            if r["outcome"] == "violation":
                k = r.get("violation_kind") or "?"
                out[k] = out.get(k, 0) + 1
        return dict(sorted(out.items()))

    def group_counts(self) -> dict:
        g = {x: 0 for x in GROUPS}
        for c in self.classes():
            g[OUTCOME_GROUP[c]] += 1
        return g

    def k_paper(self) -> int | None:
        return None if self.paper is None else self.group_counts()[PAPER_OUTCOME_GROUP[self.paper]]

    def modal(self) -> list[str]:
        counts = {c: self.count(c) for c in OUTCOME_CLASSES}
        top = max(counts.values()) if counts else 0
        return [c for c in OUTCOME_CLASSES if counts[c] == top and top > 0]

    def modal_groups(self) -> list[str]:
        g = self.group_counts()
        top = max(g.values())
        return [x for x in GROUPS if g[x] == top and top > 0]

    def converged_errors(self):
        t = [r["final_t_mm"] for r in self.rows if outcome_class(r) == "converged" and r["final_t_mm"] is not None]
        a = [r["final_r_deg"] for r in self.rows if outcome_class(r) == "converged" and r["final_r_deg"] is not None]
        return np.asarray(t, float), np.asarray(a, float)

    def y(self) -> np.ndarray:
        return np.array([1.0 if c == "converged" else 0.0 for c in self.classes()])


def _error_text(cell: Cell) -> str:
    t, a = cell.converged_errors()
    if t.size == 0:
        return "–"
    q = np.quantile(t, [0.1, 0.5, 0.9])
    return f"{q[1]:.1f} mm [{q[0]:.1f}–{q[2]:.1f}] / {np.median(a):.2f}° (max {t.max():.1f} mm)"


# ---------------------------------------------------------------------------------- sensitivity
@dataclass
class Sensitivity:
    path: str
    labels: list
    n: list
    k: list
    eta2: float
    p_value: float

    @property
    def spread(self) -> float:
        ps = [k / n for k, n in zip(self.k, self.n) if n]
        return max(ps) - min(ps) if ps else 0.0


def bin_index(unknown, values) -> tuple[list[str], list[int]]:
    """(bin labels, the bin of each value) for one unknown (module docstring)."""
    pr = unknown.prior
    if pr.kind == "choice":
        labels = [("q*" if unknown.path.endswith("desired_joints_deg") else "") + (f"{i + 1}" if isinstance(v, list)
                  else _short(v)) for i, v in enumerate(pr.args)]
        idx = []
        for v in values:
            hit = [i for i, c in enumerate(pr.args) if c == v]
            idx.append(hit[0] if hit else -1)
        return labels, idx
    if pr.kind == "integer" and pr.args[1] - pr.args[0] + 1 <= 6:
        labels = [str(x) for x in range(pr.args[0], pr.args[1] + 1)]
        return labels, [int(v) - pr.args[0] for v in values]
    edges = [pr.value(j / MAX_BINS) for j in range(MAX_BINS + 1)]
    edges[0], edges[-1] = (pr.args[0], pr.args[1]) if pr.kind in ("uniform", "integer") else (edges[0], edges[-1])
    labels = [f"{edges[j]:.3g}–{edges[j + 1]:.3g}" for j in range(MAX_BINS)]
    return labels, [int(np.searchsorted(edges[1:-1], float(v), side="right")) for v in values]


def sensitivity(cell: Cell) -> list[Sensitivity]:
    """Per unknown with a design dimension: P(converged | bin), eta^2 and its permutation p."""
    y = cell.y()
    out = []
    vals = [json.loads(r["unknowns_json"]) if r.get("unknowns_json") else {} for r in cell.rows]
    for u in cell.unknowns.items:
        if not u.prior.has_dimension:
            continue
        labels, idx = bin_index(u, [v.get(u.path) for v in vals])
        idx = np.asarray(idx)
        n = [int((idx == b).sum()) for b in range(len(labels))]
        k = [int(y[idx == b].sum()) for b in range(len(labels))]
        seed = zlib.crc32(("/".join(map(str, cell.key)) + "|" + u.path).encode())
        out.append(Sensitivity(u.path, labels, n, k, correlation_ratio(y, idx),
                               permutation_p(y, idx, N_PERM, seed) if len(y) > 1 else 1.0))
    return sorted(out, key=lambda s: (-s.eta2, s.path))


# ---------------------------------------------------------------------------------- reading
def _unknowns(doc) -> Unknowns:
    return parse_unknowns(doc or {}, source="ensemble meta")


def load_cells(out_dir) -> tuple[dict, list[Cell], list, list]:
    """(meta, cells, done rows, error rows) of an ensemble directory; the meta's ``invalid_rows``:
    the rows that cannot be trusted ([(run_id, why)]), named by the report and left out of it."""
    from twin.campaign_store import CampaignStore, CampaignStoreError

    with CampaignStore.open_read(out_dir) as store:
        meta = store.meta()
        rows = store.rows("done")
        errors = store.rows("error")
        meta["invalid_rows"] = store.invalid_rows()    # the report names them; they are in no number
    kind = meta.get("kind", "campaign")
    if kind not in ("replay-ensemble", "campaign-ensemble"):
        raise CampaignStoreError(f"{Path(out_dir) / 'results.sqlite'}: not an ensemble (made by `twin campaign` "
                                 f"without --ensemble): `twin table {out_dir}` reads it")
    order = {rid: i for i, rid in enumerate(meta.get("run_order") or [])}
    rows = [r for r in rows if r["run_id"] in order]
    ens = meta.get("ensemble") or {}
    cells: list[Cell] = []
    if kind == "replay-ensemble":
        for e in ens.get("experiments", []):
            unk = _unknowns(e.get("unknowns"))
            for m in e.get("methods", []):
                paper = (e.get("paper") or {}).get(m, {}).get("outcome")
                cells.append(Cell((e["experiment"], m), f"{e['experiment']} {m}", unk, paper=paper,
                                  rows=[r for r in rows if r["experiment"] == e["experiment"] and r["method"] == m]))
    else:
        cfg = meta.get("config_json") or {}
        unk = _unknowns(ens.get("unknowns"))
        paper = cfg.get("paper") or {}
        for m in cfg.get("methods", []):
            for d in (cfg.get("difficulties") or {}):
                cs = (paper.get(m) or {}).get(d, {}).get("cs")
                cells.append(Cell((m, d), f"{LABELS.get(m, m)} {d}", unk, paper_cs=cs,
                                  rows=[r for r in rows if r["method"] == m and r["difficulty"] == d]))
    return meta, cells, rows, errors


# ---------------------------------------------------------------------------------- text
def cells_table(cells: list[Cell], replay: bool) -> str:
    deg = any(c.count("degenerate") for c in cells)
    head = ["cell", "n", "P(converged)", "P(violation) (kinds)", "P(local_minimum)", "P(max_iterations)"]
    head += ["P(degenerate)"] if deg else []
    head += (["paper", "P(paper's outcome)"] if replay else []) + ["modal", "final error, converged (median [10–90 %])"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in cells:
        kinds = ", ".join(f"{k} {v}/{c.n}" for k, v in c.kinds().items())
        row = [c.label, str(c.n), _p(c.count("converged"), c.n),
               _p(c.count("violation"), c.n) + (f" ({kinds})" if kinds else ""),
               _p(c.count("local_minimum"), c.n), _p(c.count("max_iterations"), c.n)]
        row += [_p(c.count("degenerate"), c.n)] if deg else []
        if replay:
            row += [c.paper or "not reported", "–" if c.paper is None else _p(c.k_paper(), c.n)]
        row += [" / ".join(c.modal()) or "–", _error_text(c)]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def paper_summary(cells: list[Cell]) -> tuple[str, dict]:
    """How likely the twin finds the paper's outcomes, over the cells the paper reports."""
    rep = [c for c in cells if c.paper is not None and c.n]
    if not rep:
        return "No cell with a paper outcome has a finished run yet.", {}
    strict = sum(1 for c in rep if c.modal_groups() == [PAPER_OUTCOME_GROUP[c.paper]])
    tied = sum(1 for c in rep if PAPER_OUTCOME_GROUP[c.paper] in c.modal_groups() and len(c.modal_groups()) > 1)
    probs = [c.k_paper() / c.n for c in rep]
    zeros = [c.label for c in rep if c.k_paper() == 0]
    raw = -math.inf if zeros else float(sum(math.log(p) for p in probs))
    smooth = float(sum(math.log((c.k_paper() + 0.5) / (c.n + 1.5)) for c in rep))
    base = len(rep) * math.log(1.0 / 3.0)
    stats = {"n_cells": len(rep), "modal_strict": strict, "modal_tied": tied, "mean_p": float(np.mean(probs)),
             "loglik_raw": raw, "loglik_jeffreys": smooth, "loglik_uniform": base, "zero_cells": zeros}
    text = (f"Over the {len(rep)} cells the paper reports: the paper's outcome is the twin's most probable one in "
            f"**{strict}** (and tied for it in {tied}); mean probability of the paper's outcomes "
            f"**{stats['mean_p']:.2f}**; log-likelihood {'-inf' if zeros else f'{raw:.2f}'} raw"
            + (f" (probability 0 in {len(zeros)} cells: {', '.join(zeros)})" if zeros else "")
            + f", **{smooth:.2f}** Jeffreys-smoothed ((k + 1/2) / (n + 3/2)), against {base:.2f} for 1/3 each.")
    return text, stats


def ranking_table(cells: list[Cell], sens: dict) -> str:
    """Per cell: the unknowns by eta^2 (the first three), with P(converged) over the first's bins."""
    lines = ["| cell | P(converged) | moves it most (eta², permutation p; P(converged) per bin) | next |",
             "|---|---|---|---|"]
    for c in cells:
        s = sens[c.key]
        y = c.y()
        if c.n == 0:
            continue
        if y.min() == y.max():
            lines.append(f"| {c.label} | {y.mean():.2f} | – (every sample {'converged' if y[0] else 'failed'}) | – |")
            continue
        if not s:
            lines.append(f"| {c.label} | {y.mean():.2f} | – (only seeds vary: no unknown with a range to bin) | – |")
            continue
        top = s[0]
        bins = ", ".join(f"{lab}: {k}/{n}" for lab, k, n in zip(top.labels, top.k, top.n) if n)
        nxt = "; ".join(f"{x.path} {x.eta2:.2f} (p {x.p_value:.2f})" for x in s[1:3])
        lines.append(f"| {c.label} | {y.mean():.2f} | **{top.path}** {top.eta2:.2f} (p {top.p_value:.3f}; {bins}) | "
                     f"{nxt} |")
    return "\n".join(lines)


def overall_ranking(cells: list[Cell], sens: dict) -> str:
    """Unknowns ranked by their mean eta^2 over the cells whose outcome varies."""
    agg: dict = {}
    for c in cells:
        y = c.y()
        if c.n < 2 or y.min() == y.max():
            continue
        for i, s in enumerate(sens[c.key]):
            a = agg.setdefault(s.path, {"eta2": [], "top": 0, "sig": 0})
            a["eta2"].append(s.eta2)
            a["top"] += i == 0
            a["sig"] += s.p_value < 0.05
    if not agg:
        return "No cell's P(converged) varies over its samples: no unknown moves it."
    lines = ["| unknown | mean eta² over the varying cells | cells where it ranks first | cells with p < 0.05 |",
             "|---|---|---|---|"]
    for path, a in sorted(agg.items(), key=lambda kv: -np.mean(kv[1]["eta2"])):
        lines.append(f"| {path} | {np.mean(a['eta2']):.3f} ({len(a['eta2'])} cells) | {a['top']} | {a['sig']} |")
    return "\n".join(lines)


def sensitivity_tables(cells: list[Cell], sens: dict) -> str:
    out = []
    for c in cells:
        if not sens.get(c.key):
            continue
        out.append(f"**{c.label}** (n = {c.n}):\n")
        out.append("| unknown | eta² | p | P(converged) per bin (k/n) |\n|---|---|---|---|")
        for s in sens[c.key]:
            bins = ", ".join(f"{lab}: {k}/{n}" for lab, k, n in zip(s.labels, s.k, s.n))
            out.append(f"| {s.path} | {s.eta2:.3f} | {s.p_value:.3f} | {bins} |")
        out.append("")
    return "\n".join(out)


# ---------------------------------------------------------------------------------- Table I
def pose_set_cs(cell: Cell) -> dict:
    """{sample: CS in %} of a campaign-ensemble cell."""
    by: dict = {}
    for r in cell.rows:
        by.setdefault(r["sample"], []).append(1.0 if r["cs"] else 0.0)
    return {k: 100.0 * float(np.mean(v)) for k, v in sorted(by.items())}


def table1(cells: list[Cell], methods, difficulties) -> str:
    """Table I over the ensemble's pose sets. CS is the paper's criterion (final error < 1 cm and
    < 1 deg: the ``cs`` column, a run a violation stopped included, as `twin table` counts it),
    pooled and per pose set; TL, TA and CN are `twin table`'s means over all runs of the cell."""
    lines = ["| method | d | runs | CS pooled % [95 % Wilson] | CS over pose sets: median (min–max) | paper CS | "
             "pose sets with CS ≥ paper's | TL (m) | TA (m²) | CN |", "|---|---|---|---|---|---|---|---|---|---|"]
    by = {c.key: c for c in cells}
    for m in methods:
        for d in difficulties:
            c = by.get((m, d))
            if c is None or c.n == 0:
                continue
            a = aggregate(c.rows, [m], [d])[(m, d)]
            k = a["n_cs"]
            lo, hi = wilson(k, c.n)
            cs = np.array(list(pose_set_cs(c).values()))
            ge = "–" if c.paper_cs is None else f"{int((cs >= c.paper_cs - 1e-9).sum())}/{cs.size}"

            def mean(key):
                return "–" if a[key] is None else f"{a[key]:.3g}"

            lines.append(f"| {LABELS.get(m, m)} | {d} | {c.n} | {100 * k / c.n:.0f} [{100 * lo:.0f}, {100 * hi:.0f}] | "
                         f"{np.median(cs):.0f} ({cs.min():.0f}–{cs.max():.0f}) | "
                         f"{'–' if c.paper_cs is None else f'{c.paper_cs:g}'} | {ge} | {mean('tl_m')} | "
                         f"{mean('ta_m2')} | {mean('cn')} |")
    lines.append("")
    lines.append("Does DHPVS converge at least as often as both HPVS (the paper's CS ordering) in each pose set?")
    lines.append("")
    for d in difficulties:
        dh = by.get(("dhpvs", d))
        others = [by.get((m, d)) for m in methods if m in BASELINES]
        if dh is None or not others or any(o is None for o in others):
            continue
        a = pose_set_cs(dh)
        os_ = [pose_set_cs(o) for o in others]
        ks = [k for k in a if all(k in o for o in os_)]
        ge = sum(1 for k in ks if all(a[k] >= o[k] for o in os_))
        gt = sum(1 for k in ks if all(a[k] > o[k] for o in os_))
        lines.append(f"* {d}: in {ge} of {len(ks)} pose sets (strictly better than both in {gt})")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- files
def _csv_cells(cells: list[Cell], replay: bool) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    head = ["cell", "n"]
    for c in OUTCOME_CLASSES:
        head += [f"p_{c}", f"p_{c}_lo", f"p_{c}_hi"]
    head += ["violation_kinds", "paper", "p_paper", "p_paper_lo", "p_paper_hi", "paper_cs", "modal",
             "final_t_mm_median_converged", "final_r_deg_median_converged"]
    w.writerow(head)
    for c in cells:
        row = [c.label, c.n]
        for cls in OUTCOME_CLASSES:
            k = c.count(cls)
            lo, hi = wilson(k, c.n)
            row += [f"{k / c.n:.6g}" if c.n else "", f"{lo:.6g}", f"{hi:.6g}"]
        kp = c.k_paper()
        plo, phi = wilson(kp, c.n) if kp is not None else (None, None)
        t, a = c.converged_errors()
        row += [json.dumps(c.kinds()), c.paper or "", "" if kp is None or not c.n else f"{kp / c.n:.6g}",
                "" if plo is None else f"{plo:.6g}", "" if phi is None else f"{phi:.6g}",
                "" if c.paper_cs is None else c.paper_cs, "/".join(c.modal()),
                f"{np.median(t):.6g}" if t.size else "", f"{np.median(a):.6g}" if a.size else ""]
        w.writerow(row)
    return buf.getvalue()


def _csv_sensitivity(cells: list[Cell], sens: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["cell", "unknown", "eta2", "p_value", "bin", "n", "k_converged", "p_converged", "p_lo", "p_hi"])
    for c in cells:
        for s in sens.get(c.key, []):
            for lab, n, k in zip(s.labels, s.n, s.k):
                lo, hi = wilson(k, n)
                w.writerow([c.label, s.path, f"{s.eta2:.6g}", f"{s.p_value:.6g}", lab, n, k,
                            f"{k / n:.6g}" if n else "", f"{lo:.6g}", f"{hi:.6g}"])
    return buf.getvalue()


def shared_of(meta: dict) -> dict:
    """{experiment: [the unknowns its cell file shares]} of a replay ensemble's meta."""
    return {e["experiment"]: list(e.get("shared") or []) for e in (meta.get("ensemble") or {}).get("experiments", [])}


def _csv_runs(rows, shared: dict | None = None) -> str:
    """One line per run; ``unknowns_json`` all its unknowns, ``shared_json`` those shared by the cell."""
    shared = shared or {}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run_id", "experiment", "pose", "difficulty", "method", "sample", "class", "outcome", "violation_kind",
                "cs", "iterations", "final_t_mm", "final_r_deg", "tl_m", "unknowns_json", "shared_json"])
    for r in rows:
        paths = shared.get(r.get("experiment"), [])
        vals = json.loads(r["unknowns_json"]) if r.get("unknowns_json") and paths else {}
        w.writerow([r["run_id"], r.get("experiment") or "", r["pose"], r["difficulty"], r["method"], r.get("sample"),
                    outcome_class(r), r["outcome"], r.get("violation_kind") or "", r["cs"], r["iterations"],
                    f"{r['final_t_mm']:.6g}", f"{r['final_r_deg']:.6g}", f"{r['tl_m']:.6g}", r.get("unknowns_json") or "",
                    json.dumps({p: vals[p] for p in paths if p in vals}, sort_keys=True) if paths else ""])
    return buf.getvalue()


def outcomes_figure(path: Path, cells: list[Cell], replay: bool) -> None:
    """Stacked bars of the class probabilities per cell; the paper's outcome marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.5, 0.32 * len(cells) + 1.3))
    ys = np.arange(len(cells))[::-1]
    for y, c in zip(ys, cells):
        left = 0.0
        for cls in OUTCOME_CLASSES:
            p = c.count(cls) / c.n if c.n else 0.0
            if p > 0:
                ax.barh(y, p, left=left, color=COLORS[cls], edgecolor="white", lw=0.5)
            left += p
        if replay and c.paper is not None:
            ax.text(1.01, y, f"paper: {c.paper}", va="center", fontsize=7)
        elif c.paper_cs is not None:
            ax.plot([c.paper_cs / 100] * 2, [y - 0.4, y + 0.4], color="k", lw=2)
    ax.set_yticks(ys, [f"{c.label} (n={c.n})" for c in cells], fontsize=7)
    ax.set_xlim(0, 1.25 if replay else 1.0)
    ax.set_xlabel("probability over the samples" + ("" if replay else " (black tick: the paper's CS)"))
    handles = [plt.Rectangle((0, 0), 1, 1, color=COLORS[c]) for c in OUTCOME_CLASSES]
    ax.legend(handles, OUTCOME_CLASSES, fontsize=7, ncol=5, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def sensitivity_figure(path: Path, cells: list[Cell], sens: dict) -> bool:
    """P(converged | bin) with Wilson intervals: a row per cell, a column per unknown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for c in cells:
        for s in sorted(sens.get(c.key, []), key=lambda s: s.path):
            if s.path not in paths:
                paths.append(s.path)
    if not paths or not cells:
        return False
    paths = [u.path for u in cells[0].unknowns.items if u.path in paths] + \
        [p for p in paths if p not in [u.path for u in cells[0].unknowns.items]]
    fig, axes = plt.subplots(len(cells), len(paths), figsize=(2.1 * len(paths) + 0.8, 1.7 * len(cells) + 0.6),
                             squeeze=False, sharey=True)
    for i, c in enumerate(cells):
        by = {s.path: s for s in sens.get(c.key, [])}
        for j, pth in enumerate(paths):
            ax = axes[i, j]
            s = by.get(pth)
            if s is not None:
                x = np.arange(len(s.labels))
                p = np.array([k / n if n else np.nan for k, n in zip(s.k, s.n)])
                ci = np.array([wilson(k, n) for k, n in zip(s.k, s.n)])
                ok = np.isfinite(p)
                ax.errorbar(x[ok], p[ok], yerr=[p[ok] - ci[ok, 0], ci[ok, 1] - p[ok]], fmt="o-", ms=3, lw=1,
                            capsize=2, color="tab:blue")
                ax.set_xticks(x, s.labels, fontsize=5, rotation=45)
                ax.set_title(f"η² {s.eta2:.2f}, p {s.p_value:.2f}", fontsize=6)
            else:
                ax.set_axis_off()
            ax.set_ylim(-0.05, 1.05)
            ax.tick_params(labelsize=6)
            if i == 0:
                ax.annotate(pth.replace("scene.params.", "").replace("sensor.", "").replace("plant.", ""),
                            (0.5, 1.35), xycoords="axes fraction", ha="center", fontsize=7)
            if j == 0:
                ax.set_ylabel(f"{c.label}\nP(conv)", fontsize=6)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    return True


# ---------------------------------------------------------------------------------- report
def build_report(out_dir, png: bool = True) -> str:
    """Write the report files of ensemble directory ``out_dir``; return the printed summary."""
    from twin.campaign_store import left_out

    out_dir = Path(out_dir)
    meta, cells, rows, errors = load_cells(out_dir)
    replay = meta.get("kind") == "replay-ensemble"
    ens = meta.get("ensemble") or {}
    sens = {c.key: sensitivity(c) for c in cells}
    done, total = len(rows), meta.get("n_runs")
    head = [f"# Ensemble: {meta.get('name')} ({'real experiments' if replay else 'Table I protocol'})", "",
            f"{done} of {total} runs done" + (f", {len(errors)} raised (not counted)" if errors else "") +
            (f", {left_out(meta['invalid_rows'])}" if meta["invalid_rows"] else "") +
            f"; K = {ens.get('k')} samples per cell, ensemble seed {ens.get('seed')}, design {ens.get('design')} "
            f"(scrambled Sobol, twin/uncertainty.py). Probabilities are k/n over a cell's finished samples with "
            f"95 % Wilson intervals; classes and statistics: twin/apps/ensemble_report.py.", ""]
    summary = [cells_table(cells, replay), ""]
    if replay:
        text, _ = paper_summary(cells)
        summary += [text, ""]
    else:
        cfg = meta.get("config_json") or {}
        summary += [f"**Table I over pose sets** (each sample: its own {cfg.get('n_poses')} desired poses, their starts "
                    f"and the other unknowns)", "",
                    table1(cells, cfg.get("methods", []), list(cfg.get("difficulties") or {})), ""]
    summary += ["**Which unknown moves P(converged) most** (eta², the between-bin share of the converged "
                "indicator's variance; permutation p)", "", ranking_table(cells, sens), ""]
    md = head + summary + ["## Unknowns ranked over all cells", "", overall_ranking(cells, sens), "",
                           "## P(converged) per bin of every unknown", "", sensitivity_tables(cells, sens), "",
                           "## The unknowns", ""]
    if replay:
        for c in ens.get("cells", []):
            unk = _unknowns(c.get("unknowns"))
            md.append(f"* **shared by every experiment of {c['file']}** (one draw per sample k): " +
                      "; ".join(f"`{u.path}` {u.prior.describe()}" for u in unk.items))
        for e in ens.get("experiments", []):
            unk = _unknowns(e.get("unknowns"))
            own = [u for u in unk.items if u.path not in (e.get("shared") or [])]
            md.append(f"* **{e['experiment']}** ({e.get('run_file')}, design seed {e.get('design_seed')}" +
                      (f"; shares {len(e['shared'])} unknowns of {e.get('cell')}" if e.get("shared") else "") + "): " +
                      "; ".join(f"`{u.path}` {u.prior.describe()}" for u in own))
    else:
        unk = _unknowns(ens.get("unknowns"))
        md.append("* " + "; ".join(f"`{u.path}` {u.prior.describe()}" for u in unk.items))
    md += ["", "Files: cells.csv, sensitivity.csv, runs.csv" + (", outcomes.png, sensitivity*.png" if png else "") + "."]
    write_text(out_dir / "ensemble.md", "\n".join(md) + "\n")
    write_text(out_dir / "cells.csv", _csv_cells(cells, replay))
    write_text(out_dir / "sensitivity.csv", _csv_sensitivity(cells, sens))
    write_text(out_dir / "runs.csv", _csv_runs(rows, shared_of(meta)))
    if png:
        outcomes_figure(out_dir / "outcomes.png", cells, replay)
        if replay:
            for e in ens.get("experiments", []):
                sensitivity_figure(out_dir / f"sensitivity-{e['experiment']}.png",
                                   [c for c in cells if c.key[0] == e["experiment"]], sens)
        else:
            sensitivity_figure(out_dir / "sensitivity.png", cells, sens)
    return "\n".join(summary)


@click.command("ensemble-report")
@click.argument("out_dir", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--no-png", is_flag=True, help="skip the figures")
def ensemble_report_command(out_dir, no_png):
    """Outcome distributions of the ensemble in DIR (ensemble.md, cells.csv, sensitivity.csv, runs.csv, PNGs)."""
    from twin.apps.cliutil import fail
    from twin.rundir import OutputError
    from twin.campaign_store import CampaignStoreError

    try:
        text = build_report(out_dir, png=not no_png)
    except (CampaignStoreError, OutputError) as exc:  # the store, or DIR cannot take the files
        fail(str(exc))
    click.echo(text)
    click.echo(f"wrote {Path(out_dir) / 'ensemble.md'}, cells.csv, sensitivity.csv, runs.csv"
               + ("" if no_png else ", outcomes.png, sensitivity*.png"))
