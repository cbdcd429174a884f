"""`twin domain`: the convergence domain, the convergence rate per bin of start displacement.

Bins: consecutive translation edges a b c ... (m) give the bins [a, b), [b, c), ... of ‖Δt‖, the
rotation edges (deg) those of ‖θu‖; the grid is every (translation bin, rotation bin) pair, bin
``t<i>r<j>`` (1-based). The desired poses are the campaign file's (:func:`twin.apps.campaign.sample_poses`,
the same scene, seed and clearance rules). Starts, for each bin from its own generator
``PCG64(SeedSequence(seed, spawn_key=(i, j)))`` (so a bin's first N starts do not change when N
grows or other bins are added)::

    for start k = 1..N: desired pose p = (k - 1) mod n_poses + 1
        repeat { Δt = ‖Δt‖ u, u uniform on the sphere, ‖Δt‖ uniform in the translation bin;
                 θu = ‖θu‖ a, a uniform on the sphere, ‖θu‖ uniform in the rotation bin }
        until the start satisfies the campaign's start rules (:func:`twin.apps.campaign.start_ok`)
        for method in methods: run ``t<i>r<j>-n<k:03d>-<method>`` (all methods share the start)

The runs go through the campaign engine (:func:`twin.apps.campaign.run_runs`) into
``DIR/results.sqlite`` (meta ``kind: domain``), so a killed run continues with ``--resume``. The
rate of a (method, bin) cell is the share of its done runs meeting the paper's CS criterion, with
its 95 % Wilson interval (:func:`twin.uncertainty.wilson`): ``domain.md``, ``domain.csv`` and
``domain.png`` (the rate against ‖Δt‖, one panel per rotation bin, one curve per method).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
from pathlib import Path

import click

from twin.apps.campaign import CampaignRun, exit_status, free_space, report_line, run_runs, sample_poses, start_ok
from twin.campaign_store import domain_bin, domain_run_id
from twin.campaignfile import CampaignError, CampaignSpec, config_hash, load_campaign, run_spec
from twin.rundir import save_figure, write_text

#: Bump when the start sampling changes (part of the domain's config hash: old stores are not resumed).
DOMAIN_VERSION = "twin-domain/1"
MAX_PER_BIN = 10_000


def check_edges(edges, flag: str, hi: float) -> tuple[float, ...]:
    """Bin edges (numbers, or a string of them separated by spaces): at least two finite, increasing
    numbers in [0, hi] (one line naming the flag)."""
    if isinstance(edges, str):
        edges = edges.split()
    try:
        e = tuple(float(x) for x in edges)
    except (TypeError, ValueError):
        raise CampaignError(f"{flag}: expected numbers (bin edges), got {' '.join(map(str, edges))!r:.60}") from None
    if len(e) < 2:
        raise CampaignError(f"{flag}: expected at least two bin edges (a b gives the bin [a, b)), got {len(e)}")
    if not all(math.isfinite(x) and 0 <= x <= hi for x in e) or any(b <= a for a, b in zip(e, e[1:])):
        raise CampaignError(f"{flag}: expected increasing bin edges in [0, {hi:g}], got {' '.join(f'{x:g}' for x in e)}")
    return e


def _unit(rng):
    """A direction uniform on the unit sphere (a normalised Gaussian vector)."""
    import numpy as np

    while True:
        v = rng.normal(size=3)
        n = float(np.linalg.norm(v))
        if n > 1e-9:
            return v / n


def draw_starts(spec: CampaignSpec, space, desired, t_edges, r_edges, per_bin: int, seed: int) -> list[tuple]:
    """[(i, j, k, pose index, Δr (6 floats))] for every bin (i, j) and start k, as the module says."""
    import numpy as np

    from twin.geometry import pose_from_tu

    ps = spec.poses
    T_des = [pose_from_tu(d[:3], d[3:]) for d in desired]
    out = []
    for i, (t_lo, t_hi) in enumerate(zip(t_edges, t_edges[1:])):
        for j, (r_lo, r_hi) in enumerate(zip(r_edges, r_edges[1:])):
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(i, j))))
            for k in range(per_bin):
                p = k % len(desired)
                for _ in range(ps.max_tries):
                    t = _unit(rng) * rng.uniform(t_lo, t_hi)
                    r = _unit(rng) * rng.uniform(r_lo, r_hi)
                    if start_ok(space, ps, T_des[p], t, r):
                        break
                else:
                    raise CampaignError(
                        f"{spec.source}: bin {domain_bin(i, j)} (‖Δt‖ in [{t_lo:g}, {t_hi:g}) m, ‖θu‖ in [{r_lo:g}, "
                        f"{r_hi:g}) deg): no start for desired pose {p + 1} satisfying field 'poses' "
                        f"(start_clearance_m {ps.start_clearance_m} m) in {ps.max_tries} tries")
                out.append((i, j, k, p, tuple(float(x) for x in (*t, *r))))
    return out


def domain_spec(spec: CampaignSpec, methods) -> CampaignSpec:
    """The campaign with the domain's methods (their options: the campaign file's, else the defaults)."""
    return dataclasses.replace(spec, methods=tuple(methods))


def expand_domain(spec: CampaignSpec, methods, t_edges, r_edges, per_bin: int, seed: int, width: int | None = None,
                  space=None) -> list[CampaignRun]:
    """Every run of the domain, bin-major, then start, then method."""
    spec = domain_spec(spec, methods)
    own = space is None
    space = space or free_space(spec)
    try:
        desired = [d for d, _ in sample_poses(spec, space)]
        starts = draw_starts(spec, space, desired, t_edges, r_edges, per_bin, seed)
    finally:
        if own:
            space.close()
    runs = []
    for i, j, k, p, disp in starts:
        b = domain_bin(i, j)
        rs = run_spec(spec, desired[p], disp, f"{b}-n{k + 1:03d}", width)
        for m in methods:
            runs.append(CampaignRun(len(runs), domain_run_id(b, k + 1, m), p + 1, b, m, rs))
    return runs


def domain_hash(spec: CampaignSpec, methods, t_edges, r_edges, per_bin, seed, width) -> str:
    blob = {"kind": "domain", "version": DOMAIN_VERSION, "campaign": config_hash(domain_spec(spec, methods), width),
            "translation_m": list(t_edges), "rotation_deg": list(r_edges), "per_bin": int(per_bin), "seed": int(seed)}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def run_domain(config, methods, t_edges, r_edges, per_bin: int, out=None, *, seed: int | None = None,
               width: int | None = None, workers: int | None = None, ray: str | None = None, resume: bool = False,
               progress: bool | None = None, stop=None):
    """Expand and run a convergence domain into ``out`` (default ``out/domain/<campaign>``); the
    campaign engine's :class:`twin.apps.campaign.CampaignReport`."""
    from twin import __version__
    from twin.apps.campaign import check_options

    spec = config if isinstance(config, CampaignSpec) else load_campaign(config)
    methods = tuple(dict.fromkeys(methods))
    if not methods:
        raise CampaignError("--method: expected at least one method")
    t_edges = check_edges(t_edges, "--translation-m", 10.0)
    r_edges = check_edges(r_edges, "--rotation-deg", 180.0)
    if not isinstance(per_bin, int) or not 1 <= per_bin <= MAX_PER_BIN:
        raise CampaignError(f"--per-bin: expected a number of starts in 1..{MAX_PER_BIN}, got {per_bin!r}")
    check_options(workers=workers, width=width)
    seed = spec.seed if seed is None else int(seed)
    out = Path(out) if out is not None else Path("out") / "domain" / spec.name
    runs = expand_domain(spec, methods, t_edges, r_edges, per_bin, seed, width)
    dom = {"methods": list(methods), "translation_m": list(t_edges), "rotation_deg": list(r_edges),
           "per_bin": per_bin, "seed": seed, "version": DOMAIN_VERSION}
    meta = {"kind": "domain", "name": spec.name, "config_json": domain_spec(spec, methods).to_dict(), "domain": dom,
            "config_path": str(spec.source), "n_runs": len(runs), "run_order": [r.run_id for r in runs],
            "twin_version": __version__}
    return run_runs(out, runs, runs, domain_hash(spec, methods, t_edges, r_edges, per_bin, seed, width), meta,
                    {"width_override": width}, resume=resume, workers=workers, ray=ray, progress=progress, stop=stop)


# ---------------------------------------------------------------------------------- the report
def domain_cells(rows, dom: dict) -> list[dict]:
    """One dict per (method, translation bin, rotation bin): the bin's edges, n (done runs),
    n_converged, rate and its 95 % Wilson interval (rate None when n = 0)."""
    from twin.uncertainty import wilson

    t, r = dom["translation_m"], dom["rotation_deg"]
    count: dict = {}
    for row in rows:
        n, k = count.get((row["method"], row["difficulty"]), (0, 0))
        count[(row["method"], row["difficulty"])] = (n + 1, k + int(bool(row["cs"])))
    cells = []
    for m in dom["methods"]:
        for i in range(len(t) - 1):
            for j in range(len(r) - 1):
                n, k = count.get((m, domain_bin(i, j)), (0, 0))
                lo, hi = wilson(k, n)
                cells.append({"method": m, "bin": domain_bin(i, j), "t_lo_m": t[i], "t_hi_m": t[i + 1],
                              "r_lo_deg": r[j], "r_hi_deg": r[j + 1], "n": n, "n_converged": k,
                              "rate": k / n if n else None, "ci_lo": lo if n else None, "ci_hi": hi if n else None})
    return cells


def _csv(cells) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = ("method", "bin", "t_lo_m", "t_hi_m", "r_lo_deg", "r_hi_deg", "n", "n_converged", "rate", "ci_lo", "ci_hi")
    w.writerow(cols)
    for c in cells:
        w.writerow(["" if c[k] is None else (f"{c[k]:.6g}" if isinstance(c[k], float) else c[k]) for k in cols])
    return buf.getvalue()


def _markdown(cells, dom, meta, n_done, n_errors) -> str:
    from twin.apps.table import LABELS

    t, r = dom["translation_m"], dom["rotation_deg"]
    cfg = meta.get("config_json") or {}
    lines = [f"# Convergence domain: {meta.get('name')}", "",
             f"{n_done} of {meta.get('n_runs')} runs done" + (f", {n_errors} raised (not counted)" if n_errors else "")
             + f". Scene {cfg.get('scene', {}).get('name')} ({cfg.get('n_poses')} desired poses of the campaign, "
               f"seed {cfg.get('seed')}); {dom['per_bin']} start{'s' if dom['per_bin'] != 1 else ''} per bin, start seed "
               f"{dom['seed']}; "
               f"‖Δt‖ and ‖θu‖ uniform in each bin, directions uniform.", "",
             "Rate: share of a bin's runs meeting the paper's CS criterion (final error < 1 cm and < 1°), "
             "k/n and the 95 % Wilson interval.", ""]
    for m in dom["methods"]:
        lines += [f"**{LABELS.get(m, m)}**", "",
                  "| ‖Δt‖ (m) \\ ‖θu‖ (deg) | " + " | ".join(f"[{a:g}, {b:g})" for a, b in zip(r, r[1:])) + " |",
                  "|---|" + "---|" * (len(r) - 1)]
        for i, (a, b) in enumerate(zip(t, t[1:])):
            row = []
            for j in range(len(r) - 1):
                c = next(c for c in cells if c["method"] == m and c["bin"] == domain_bin(i, j))
                row.append("–" if not c["n"] else
                           f"{c['rate']:.2f} [{c['ci_lo']:.2f}, {c['ci_hi']:.2f}] ({c['n_converged']}/{c['n']})")
            lines.append(f"| [{a:g}, {b:g}) | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def figure(path: Path, cells, dom) -> None:
    """The rate against ‖Δt‖ (bin centres, Wilson intervals as bars), one panel per rotation bin,
    one curve per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twin.apps.table import LABELS

    t, r = dom["translation_m"], dom["rotation_deg"]
    nr = len(r) - 1
    fig, axes = plt.subplots(1, nr, figsize=(3.4 * nr + 0.6, 3.3), sharey=True, squeeze=False)
    for j, ax in enumerate(axes[0]):
        for k, m in enumerate(dom["methods"]):
            cs = [c for c in cells if c["method"] == m and c["r_lo_deg"] == r[j] and c["n"]]
            x = [(c["t_lo_m"] + c["t_hi_m"]) / 2 + (k - (len(dom["methods"]) - 1) / 2) * 0.012 * (t[-1] - t[0])
                 for c in cs]
            y = [c["rate"] for c in cs]
            err = [[c["rate"] - c["ci_lo"] for c in cs], [c["ci_hi"] - c["rate"] for c in cs]]
            ax.errorbar(x, y, yerr=err, marker="o", ms=3, capsize=2, lw=1.2, label=LABELS.get(m, m))
        ax.set_title(f"‖θu‖ in [{r[j]:g}, {r[j + 1]:g}) deg", fontsize=9)
        ax.set_xlabel("‖Δt‖ (m), bin centre")
        ax.set_xticks(t)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("convergence rate (CS), 95 % Wilson")
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def build_domain(out_dir, png: bool = True) -> str:
    """Read DIR/results.sqlite of a domain; write domain.md / domain.csv / domain.png; the Markdown."""
    from twin.campaign_store import CampaignStore, CampaignStoreError

    out_dir = Path(out_dir)
    with CampaignStore.open_read(out_dir) as store:
        meta = store.meta()
        if meta.get("kind") != "domain":
            raise CampaignStoreError(f"{out_dir / 'results.sqlite'}: a {meta.get('kind', 'campaign')} store, not a "
                                     f"convergence domain's")
        rows = store.rows("done")
        n_err = len(store.rows("error"))
    dom = meta["domain"]
    cells = domain_cells(rows, dom)
    text = _markdown(cells, dom, meta, len(rows), n_err)
    write_text(out_dir / "domain.md", text)
    write_text(out_dir / "domain.csv", _csv(cells))
    if png:
        figure(out_dir / "domain.png", cells, dom)
    return text


# ---------------------------------------------------------------------------------- CLI
def _domain_options(f):
    from twin.apps.cliutil import MethodName, Values

    for opt in reversed([
        click.option("--method", "methods", multiple=True, required=True, type=MethodName(),
                     help="a registered method (repeat the flag for more)"),
        click.option("--translation-m", "t_edges", cls=Values, required=True, metavar="A B ...",
                     help="‖Δt‖ bin edges in m: a b c gives the bins [a, b), [b, c)"),
        click.option("--rotation-deg", "r_edges", cls=Values, required=True, metavar="A B ...",
                     help="‖θu‖ bin edges in deg"),
        click.option("--per-bin", type=click.IntRange(1, MAX_PER_BIN), required=True, help="starts per bin"),
        click.option("--workers", type=click.IntRange(1, 4096), default=None,
                     help="worker processes (default: CPU count; with --ray: cluster CPUs)"),
        click.option("--ray", "ray_address", default=None, metavar="ADDRESS|auto|local",
                     help="run on a Ray cluster ('auto': the running one; 'local': start one here)"),
        click.option("--width", type=click.IntRange(8, 4096), default=None,
                     help="px per lens for every run (default: the campaign file's)"),
        click.option("--out", type=click.Path(file_okay=False), default=None,
                     help="results directory [default: out/domain/<campaign>]"),
        click.option("--resume", is_flag=True, help="continue DIR: skip finished runs"),
        click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=None,
                     help="the starts' seed (default: the campaign file's seed)"),
        click.option("--no-png", is_flag=True, help="skip the figure"),
    ]):
        f = opt(f)
    return f


@click.command("domain")
@click.argument("config", type=click.Path(dir_okay=False))
@_domain_options
def domain_command(config, methods, t_edges, r_edges, per_bin, workers, ray_address, width, out, resume, seed, no_png):
    """The convergence domain of CONFIG's desired poses: the CS rate per bin of ‖Δt‖ x ‖θu‖ per method."""
    import sys

    from twin.apps.cliutil import fail, input_errors

    try:
        rep = run_domain(config, methods, t_edges, r_edges, per_bin, out, seed=seed, width=width, workers=workers,
                         ray=ray_address, resume=resume)
    except input_errors() as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        click.echo("interrupted before any run started", err=True)
        sys.exit(130)
    click.echo(report_line(rep))
    code = exit_status(rep)
    if not rep.stopped_by:
        try:
            click.echo("\n" + build_domain(rep.out_dir, png=not no_png))
        except input_errors() as exc:
            fail(str(exc))
        click.echo(f"wrote {Path(rep.out_dir) / 'domain.md'}, domain.csv" + ("" if no_png else ", domain.png"))
    if code is not None:
        sys.exit(code)
