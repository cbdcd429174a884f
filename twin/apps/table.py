"""`twin table DIR`: a campaign's aggregate table in the layout of the paper's Table I.

Rows DHPVS, HPVS_c1, HPVS_c2; columns CS, TL, TA, CN for each difficulty d1, d2, d3; each twin
value is followed by the paper's in parentheses. Written to DIR/table.md, DIR/table.csv and
DIR/table.png; the Markdown is also printed.

Aggregation per method x difficulty, over the runs with status 'done' in DIR/results.sqlite (runs
that raised are counted and listed, never averaged):
    CS  percentage of runs meeting the CS criterion (final error < 1 cm and < 1 deg).
    TL  mean trajectory length of the rig origin (m).
    TA  mean trajectory area (m^2): the ruled surface between the rig-origin path and its
        orthogonal projection onto the straight line start -> desired (twin.metrics.trajectory_area).
    CN  mean over runs of each run's mean cond(L_Theta) over its iterations (CN at the start of
        each run is in the CSV as cn_start).
The paper does not say over which runs TL, TA and CN are averaged. The main table averages them
over ALL runs (failed runs included: a diverging run's long path counts); a second table averages
them over the converged runs only.

Units: the paper's caption says TL in cm and TA in cm^2; the numbers do not fit that pair.
TL: for d1 every translation component is up to 0.33 m (straight-line distance up to 0.57 m), so
DHPVS's 0.41 is metres, not 0.41 cm. TA: whatever the unit u, an area between a path and the
straight line through its two ends is at most TL * (largest distance from the line) <= TL^2 / 2
(u^2), because each path point is at most TL / 2 from the line; 8 of the 9 paper cells exceed that
(DHPVS d1: TL^2 / 2 = 0.084 vs TA 1.12, a factor 13), so TA is in a unit at least ~13x smaller
than TL's squared: with TL in m, TA in dm^2 or in the caption's cm^2 -- the paper does not say
which. The twin reports TL in m and TA in m^2 (:func:`twin.metrics.trajectory_area`) and shows the
paper's numbers as printed: compare TL directly, TA only through the ordering of the methods.

The gate (``--expect paper|FILE``, :func:`campaign_checks`, reported by :mod:`twin.apps.gate`):
against the campaign file's ``paper:`` section or FILE, the table.csv of an earlier ``twin table``,
CS of every (method, difficulty) cell the reference gives within ``--tolerance-pp`` percentage
points, and every ordering the reference holds (DHPVS better than both HPVS, over all runs) holds.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import click

from twin.apps import gate
from twin.rundir import read_run, save_figure, write_text

LABELS = {"dhpvs": "DHPVS", "hpvs-c1": "HPVS_c1", "hpvs-c2": "HPVS_c2"}
METRICS = (("cs_pct", "CS", "%", 0), ("tl_m", "TL", "m", 2), ("ta_m2", "TA", "m²", 3), ("cn", "CN", "", 2))
#: which direction is better, for the ordering check: CS higher, the others lower.
BETTER_HIGH = {"cs_pct": True, "tl_m": False, "ta_m2": False, "cn": False}


def _mean(xs):
    xs = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return sum(xs) / len(xs) if xs else None


def aggregate(rows, methods, difficulties, converged_only: bool = False) -> dict:
    """{(method, d): {n, n_cs, cs_pct, tl_m, ta_m2, cn, cn_start}} from store rows (status 'done')."""
    out = {}
    for m in methods:
        for d in difficulties:
            rs = [r for r in rows if r["method"] == m and r["difficulty"] == d]
            avg = [r for r in rs if r["cs"]] if converged_only else rs
            n_cs = sum(1 for r in rs if r["cs"])
            out[(m, d)] = {
                "n": len(rs), "n_cs": n_cs, "cs_pct": (100.0 * n_cs / len(rs)) if rs else None,
                "tl_m": _mean(r["tl_m"] for r in avg), "ta_m2": _mean(r["ta_m2"] for r in avg),
                "cn": _mean(r["cn_mean"] for r in avg), "cn_start": _mean(r["cn_start"] for r in avg),
                "n_averaged": len(avg),
            }
    return out


def _fmt(v, nd):
    return "–" if v is None else f"{v:.{nd}f}"


#: the paper's baselines: the ordering check is DHPVS against these (methods beyond the paper are
#: compared in the table, not in the paper's ordering).
BASELINES = ("hpvs-c1", "hpvs-c2")


def ordering(values: dict, methods, difficulties) -> dict:
    """{(metric, d): True/False/None}: is DHPVS better than both HPVS of the campaign (CS: >=, others: <)?"""
    res = {}
    others = [m for m in methods if m in BASELINES]
    for key, *_ in METRICS:
        for d in difficulties:
            dv = (values.get(("dhpvs", d)) or {}).get(key)
            ov = [(values.get((m, d)) or {}).get(key) for m in others]
            if "dhpvs" not in methods or not others or dv is None or any(v is None for v in ov):
                res[(key, d)] = None
            elif BETTER_HIGH[key]:
                res[(key, d)] = all(dv >= v for v in ov)
            else:
                res[(key, d)] = all(dv < v for v in ov)
    return res


#: campaign-file paper keys (Table I as printed) -> the twin's metric keys.
PAPER_KEYS = {"cs": "cs_pct", "tl": "tl_m", "ta": "ta_m2", "cn": "cn"}


def paper_values(paper: dict) -> dict:
    """{(method, d): {cs_pct, tl_m, ta_m2, cn}} from the campaign file's ``paper`` section."""
    return {(m, d): {PAPER_KEYS[k]: x for k, x in v.items() if k in PAPER_KEYS}
            for m, per in (paper or {}).items() for d, v in per.items()}


def markdown(agg, paper, methods, difficulties, title: str) -> str:
    head = "| method | " + " | ".join(f"{d} {lab}" + (f" ({u})" if u else "") for d in difficulties
                                      for _, lab, u, _ in METRICS) + " |"
    sep = "|---|" + "---|" * (len(difficulties) * len(METRICS))
    lines = [f"**{title}** — twin (paper)", "", head, sep]
    for m in methods:
        cells = []
        for d in difficulties:
            a = agg[(m, d)]
            pv = paper.get((m, d), {})
            for key, _, _, nd in METRICS:
                p = pv.get(key)
                cells.append(f"{_fmt(a.get(key), nd)} ({p:g})" if p is not None else _fmt(a.get(key), nd))
        lines.append(f"| {LABELS.get(m, m)} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("runs per cell (converged / done): " + ", ".join(
        f"{LABELS.get(m, m)} {d} {agg[(m, d)]['n_cs']}/{agg[(m, d)]['n']}" for m in methods for d in difficulties))
    return "\n".join(lines)


def ordering_markdown(ord_all, ord_cs, ord_paper, values_all, values_paper, methods, difficulties) -> str:
    lines = ["**Does the paper's ordering hold?** DHPVS better than both HPVS (CS: ≥, a tie is marked; TL, TA, CN: <)"
             " — twin over all runs / twin over converged runs / paper", "",
             "| metric | " + " | ".join(difficulties) + " |", "|---|" + "---|" * len(difficulties)]

    def yn(v):
        return "–" if v is None else ("yes" if v else "no")

    def tie(values, key, d):  # DHPVS level with the best other method
        dv = (values.get(("dhpvs", d)) or {}).get(key)
        ov = [(values.get((m, d)) or {}).get(key) for m in methods if m in BASELINES]
        return key == "cs_pct" and dv is not None and ov and None not in ov and dv == max(ov)

    for key, lab, _, _ in METRICS:
        cells = []
        for d in difficulties:
            a = yn(ord_all[(key, d)]) + (" (tie)" if ord_all[(key, d)] and tie(values_all, key, d) else "")
            c = "=" if key == "cs_pct" else yn(ord_cs[(key, d)])  # CS is the same in both tables
            pp = yn(ord_paper[(key, d)]) + (" (tie)" if ord_paper[(key, d)] and tie(values_paper, key, d) else "")
            cells.append(f"{a} / {c} / {pp}")
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Over all runs, a failed run that stalls near its start has a short, straight path: TL and TA "
                 "'better' there is no merit; read TL and TA over the converged runs where they exist.")
    return "\n".join(lines)


def _csv(agg_all, agg_cs, paper, methods, difficulties) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["method", "difficulty", "n_runs", "n_converged", "cs_pct", "tl_m", "ta_m2", "cn_mean", "cn_start",
                "tl_m_converged", "ta_m2_converged", "cn_mean_converged", "paper_cs_pct", "paper_tl_m",
                "paper_ta_m2", "paper_cn"])

    def f(v):
        return "" if v is None else f"{v:.6g}"

    for m in methods:
        for d in difficulties:
            a, c, p = agg_all[(m, d)], agg_cs[(m, d)], paper.get((m, d), {})
            w.writerow([m, d, a["n"], a["n_cs"], f(a["cs_pct"]), f(a["tl_m"]), f(a["ta_m2"]), f(a["cn"]),
                        f(a["cn_start"]), f(c["tl_m"]), f(c["ta_m2"]), f(c["cn"]), f(p.get("cs_pct")),
                        f(p.get("tl_m")), f(p.get("ta_m2")), f(p.get("cn"))])
    return buf.getvalue()


def figure(path: Path, out_dir: Path, rows, agg, paper, methods, difficulties, n_traj: int = 3) -> None:
    """Grouped bars of CS per difficulty and method (paper values as black ticks), and the rig
    paths of every method for the first ``n_traj`` poses (3D, with the straight line), each at the
    hardest difficulty in which some method converged (else the hardest)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    colors = {"dhpvs": "tab:blue", "hpvs-c1": "tab:orange", "hpvs-c2": "tab:green"}
    poses = sorted({r["pose"] for r in rows})[:n_traj]

    def pick(p):
        ok = [d for d in difficulties if any(r["cs"] for r in rows if r["pose"] == p and r["difficulty"] == d)]
        return ok[-1] if ok else (difficulties[-1] if difficulties else None)

    fig = plt.figure(figsize=(4.5 + 4.0 * max(len(poses), 1), 4.2))
    ax = fig.add_subplot(1, 1 + max(len(poses), 1), 1)
    x = np.arange(len(difficulties))
    wbar = 0.8 / max(len(methods), 1)
    for i, m in enumerate(methods):
        vals = [agg[(m, d)]["cs_pct"] or 0.0 for d in difficulties]
        ax.bar(x + (i - (len(methods) - 1) / 2) * wbar, vals, wbar, label=LABELS.get(m, m), color=colors.get(m))
        pv = [paper.get((m, d), {}).get("cs_pct") for d in difficulties]
        for j, p in enumerate(pv):
            if p is not None:
                xx = x[j] + (i - (len(methods) - 1) / 2) * wbar
                ax.plot([xx - wbar / 2.5, xx + wbar / 2.5], [p, p], color="k", lw=2,
                        label="paper" if (i == 0 and j == 0) else None)
    ax.set_xticks(x, difficulties)
    ax.set_ylim(0, 125)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("convergence success CS (%)")
    ax.set_title("CS per difficulty (bars: twin, ticks: paper)", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", ncol=2)
    by_id = {r["run_id"]: r for r in rows}
    for k, p in enumerate(poses):
        ax3 = fig.add_subplot(1, 1 + len(poses), 2 + k, projection="3d")
        start = goal = None
        pts = []
        hardest = pick(p)
        for m in methods:
            rid = f"p{p:02d}-{hardest}-{m}"
            r = by_id.get(rid)
            run_dir = out_dir / "runs" / rid
            if r is None or not (run_dir / "summary.json").is_file():
                continue
            run = read_run(run_dir)
            P = run.positions()
            if run.pose("T_world_start") is None or run.pose("T_world_desired") is None or len(P) < 2:
                continue
            start, goal = run.pose("T_world_start")[:3, 3], run.pose("T_world_desired")[:3, 3]
            pts.append(P)
            ax3.plot(P[:, 0], P[:, 1], P[:, 2], color=colors.get(m), lw=1.2,
                     label=f"{LABELS.get(m, m)} ({'CS' if r['cs'] else 'fail'}, TL {r['tl_m']:.2f} m)")
        if start is not None:
            ax3.plot(*np.stack([start, goal]).T, "k--", lw=0.8, label="straight line")
            ax3.scatter(*start, color="k", marker="o", s=12, label="start")
            ax3.scatter(*goal, color="r", marker="*", s=40, label="desired")
            allp = np.vstack(pts + [start[None], goal[None]])
            ax3.set_box_aspect(np.maximum(np.ptp(allp, axis=0), 0.05 * np.ptp(allp, axis=0).max() + 1e-6))
        ax3.set_title(f"pose p{p:02d}, {hardest}: rig paths", fontsize=9)
        ax3.set_xlabel("x (m)", fontsize=7)
        ax3.set_ylabel("y (m)", fontsize=7)
        ax3.set_zlabel("z (m)", fontsize=7)
        ax3.tick_params(labelsize=6)
        ax3.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def read_campaign(out_dir) -> dict:
    """A campaign directory's store read for its table: {meta, cfg, rows ('done'), errors, invalid,
    methods, difficulties, paper (:func:`paper_values`)}."""
    from twin.campaign_store import CampaignStore

    out_dir = Path(out_dir)
    with CampaignStore.open_read(out_dir) as store:
        meta = store.meta()
        if meta.get("kind") == "domain":
            from twin.campaign_store import CampaignStoreError

            raise CampaignStoreError(f"{out_dir / 'results.sqlite'}: not a campaign but a convergence domain: "
                                     f"`twin domain` reports it ({out_dir / 'domain.md'})")
        if meta.get("kind", "campaign") != "campaign":
            from twin.campaign_store import CampaignStoreError

            raise CampaignStoreError(f"{out_dir / 'results.sqlite'}: an ensemble ({meta.get('kind')}), not one campaign: "
                                     f"`twin ensemble-report {out_dir}` tables it")
        rows = store.rows("done")
        errors = store.rows("error")
        invalid = store.invalid_rows()
    cfg = meta.get("config_json") or {}
    methods = [m for m in cfg.get("methods", list(LABELS))]
    difficulties = list((cfg.get("difficulties") or {}).keys()) or sorted({r["difficulty"] for r in rows})
    return {"meta": meta, "cfg": cfg, "rows": rows, "errors": errors, "invalid": invalid, "methods": methods,
            "difficulties": difficulties, "paper": paper_values(cfg.get("paper"))}


def build_table(out_dir, png: bool = True) -> str:
    """Read DIR/results.sqlite, write table.md / table.csv / table.png; returns the Markdown."""
    from twin.campaign_store import left_out

    out_dir = Path(out_dir)
    c = read_campaign(out_dir)
    meta, cfg, rows, errors, invalid = c["meta"], c["cfg"], c["rows"], c["errors"], c["invalid"]
    methods, difficulties, paper = c["methods"], c["difficulties"], c["paper"]
    agg_all = aggregate(rows, methods, difficulties)
    agg_cs = aggregate(rows, methods, difficulties, converged_only=True)
    n_total = meta.get("n_runs")
    name = cfg.get("campaign", meta.get("name", "campaign"))
    md = [f"# {name}: {cfg.get('title', '')}".rstrip(": "), "",
          f"{len(rows)} of {n_total} runs done" + (f", {len(errors)} raised (not averaged: "
                                                   f"{', '.join(r['run_id'] for r in errors[:10])}"
                                                   f"{' …' if len(errors) > 10 else ''})" if errors else "")
          + (f", {left_out(invalid)}" if invalid else "") + ".",
          f"Scene {cfg.get('scene', {}).get('name')!s} (seed {cfg.get('scene', {}).get('seed')!s}), "
          f"{cfg.get('n_poses')} desired poses, campaign seed {cfg.get('seed')}.", "",
          markdown(agg_all, paper, methods, difficulties,
                   "Table I — TL, TA, CN averaged over all runs"), "",
          markdown(agg_cs, paper, methods, difficulties,
                   "Table I — TL, TA, CN averaged over converged runs only (CS as above)"), "",
          "CN at the start of the runs (mean over all runs): " + "; ".join(
              f"{LABELS.get(m, m)} " + ", ".join(f"{d} {_fmt(agg_all[(m, d)]['cn_start'], 2)}" for d in difficulties)
              for m in methods) + ".", "",
          ordering_markdown(ordering(agg_all, methods, difficulties), ordering(agg_cs, methods, difficulties),
                            ordering(paper, methods, difficulties), agg_all, paper, methods, difficulties), "",
          "CS: % of runs with final error < 1 cm and < 1°. TL: rig-origin path length (m). TA: area (m²) of the "
          "ruled surface between the path and its projection on the straight line start → desired. CN: mean "
          "cond(L_Θ) over each run's iterations, averaged over runs. Units: the paper's caption gives TL in cm and TA in "
          "cm²; its TL values only fit m (d1 translations alone reach 0.57 m), and its TA values exceed TL²/2, the "
          "largest area any path of length TL can have against its chord, in 8 of 9 cells (by up to 13×), so TA is "
          "in a unit ≥ 13× smaller than TL's squared (dm² or cm² with TL in m; the paper does not say). The paper's "
          "numbers are shown as printed: compare TL directly, TA only by the ordering of the methods.", ""]
    text = "\n".join(md)
    write_text(out_dir / "table.md", text)
    write_text(out_dir / "table.csv", _csv(agg_all, agg_cs, paper, methods, difficulties))
    if png:
        figure(out_dir / "table.png", out_dir, rows, agg_all, paper, methods, difficulties)
    return text


# ---------------------------------------------------------------------------------- the gate
#: the default CS tolerance of the campaign gate (percentage points).
TOLERANCE_PP = 10.0


def load_table_expectation(path) -> dict:
    """{(method, difficulty): {cs_pct, tl_m, ta_m2, cn}} of an earlier ``twin table``'s table.csv."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise gate.GateError(f"{path}: cannot read the expectation file ({exc.strerror or exc})") from None
    reader = csv.DictReader(text.splitlines())
    need = ("method", "difficulty", "cs_pct", "tl_m", "ta_m2", "cn_mean")
    missing = [c for c in need if c not in (reader.fieldnames or ())]
    if missing:
        raise gate.GateError(f"{path}: expected the table.csv of an earlier `twin table` (columns {', '.join(need)}), "
                        f"missing {', '.join(missing)}")
    out = {}
    for i, r in enumerate(reader, start=2):
        vals = {}
        for col, key in (("cs_pct", "cs_pct"), ("tl_m", "tl_m"), ("ta_m2", "ta_m2"), ("cn_mean", "cn")):
            if r[col] in ("", None):
                continue
            try:
                vals[key] = float(r[col])
            except ValueError:
                raise gate.GateError(f"{path}: line {i}: field '{col}': expected a number, got {r[col]!r:.40}") from None
        out[(r["method"], r["difficulty"])] = vals
    if not out:
        raise gate.GateError(f"{path}: no cells (expected the table.csv of an earlier `twin table`)")
    return out


def campaign_checks(values: dict, methods, difficulties, reference: dict, tolerance_pp: float = TOLERANCE_PP,
                    suite: str = "campaign") -> list:
    """CS per (method, difficulty) of ``reference`` within ``tolerance_pp`` of the twin's ``values``
    (:func:`twin.apps.table.aggregate`, over all runs), and every ordering the reference holds."""
    checks = []
    for (m, d), ref in reference.items():
        if ref.get("cs_pct") is None:
            continue
        name = f"{LABELS.get(m, m)} {d} CS"
        got = (values.get((m, d)) or {})
        if got.get("cs_pct") is None:
            checks.append(gate.Check(suite, name, False, f"expected CS {ref['cs_pct']:g} %, but no run of the cell is done"))
            continue
        diff = got["cs_pct"] - ref["cs_pct"]
        checks.append(gate.Check(suite, name, abs(diff) <= tolerance_pp + 1e-9,
                            f"CS {got['cs_pct']:.0f} % ({got['n_cs']}/{got['n']}), expected {ref['cs_pct']:g} % "
                            f"(difference {diff:+.0f} pp, tolerance {tolerance_pp:g} pp)"))
    ref_order = ordering(reference, methods, difficulties)
    twin_order = ordering(values, methods, difficulties)
    for key, lab, _, _ in METRICS:
        for d in difficulties:
            name = f"ordering {lab} {d}"
            if ref_order[(key, d)] is not True:
                checks.append(gate.Check(suite, name, None, "the reference does not hold DHPVS better than both HPVS here"))
            elif twin_order[(key, d)] is None:
                checks.append(gate.Check(suite, name, False, "DHPVS better than both HPVS expected, but a cell has no value"))
            else:
                ok = twin_order[(key, d)]
                dv = values[("dhpvs", d)][key]
                ov = ", ".join(f"{LABELS.get(m, m)} {values[(m, d)][key]:.3g}" for m in methods
                               if m != "dhpvs" and (m, d) in values and m in LABELS)
                checks.append(gate.Check(suite, name, ok, f"DHPVS {dv:.3g} {'better than' if ok else 'not better than'} "
                                                     f"both HPVS ({ov})"))
    return checks


def load_campaign_expectation(expect: str):
    """``expect`` of a campaign gate, read before any run: 'paper', or a table.csv's values."""
    return expect if expect == "paper" else load_table_expectation(expect)


def directory_checks(out_dir, expect, tolerance_pp: float = TOLERANCE_PP) -> list:
    """The campaign gate on a campaign directory's store: CS and orderings over all its done runs
    against its campaign file's ``paper:`` section (``expect == 'paper'``) or a table.csv's values."""
    c = read_campaign(out_dir)
    if expect == "paper":
        if not c["paper"]:
            raise gate.GateError(f"--expect paper: the campaign of {out_dir} has no paper: section to check against")
        reference = c["paper"]
    else:
        reference = expect
    values = aggregate(c["rows"], c["methods"], c["difficulties"])
    return campaign_checks(values, c["methods"], c["difficulties"], reference, tolerance_pp,
                           suite=str(c["cfg"].get("campaign", c["meta"].get("name", "campaign"))))


def gate_options(f):
    """The campaign gate's flags (``twin table``, ``twin campaign``; :mod:`twin.apps.gate`)."""
    from twin.apps.cliutil import Finite

    f = click.option("--junit", default=None, type=click.Path(dir_okay=False),
                     help="--expect: also write the gate as JUnit XML, one testcase per cell and ordering")(f)
    f = click.option("--tolerance-pp", type=Finite(0.0, 100.0), default=None,
                     help="--expect: CS tolerance per (method, difficulty) cell in percentage points [10]")(f)
    return click.option("--expect", default=None, metavar="paper|FILE",
                        help="gate: exit 1 when a cell's CS or an ordering of DHPVS over both HPVS differs from the "
                             "campaign file's paper: section or from FILE, the table.csv of an earlier `twin table` "
                             "(docs/ci.md)")(f)


@click.command()
@click.argument("out_dir", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--no-png", is_flag=True, help="skip the figure")
@gate_options
def table(out_dir, no_png, expect, tolerance_pp, junit):
    """Aggregate DIR/results.sqlite into the paper's Table I (table.md, table.csv, table.png)."""
    import sys

    from twin.apps.cliutil import fail
    from twin.validate import InputError

    try:
        gate.check_flags(expect, tolerance_pp, "--tolerance-pp", junit)
        reference = None if expect is None else load_campaign_expectation(expect)
        text = build_table(out_dir, png=not no_png)
        click.echo(text)
        click.echo(f"wrote {Path(out_dir) / 'table.md'}, table.csv" + ("" if no_png else ", table.png"))
        if reference is not None:
            code = gate.finish(directory_checks(out_dir, reference, TOLERANCE_PP if tolerance_pp is None
                                                else tolerance_pp), junit, f"gate (--expect {expect})")
            if code:
                sys.exit(code)
    except InputError as exc:
        fail(str(exc))
