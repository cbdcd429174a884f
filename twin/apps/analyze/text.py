"""The words of a run analysis: the cause of a run's end in sentences, and the Markdown reports of one
run (:func:`run_report`) and of a replay directory (:func:`replay_report`)."""

from __future__ import annotations

import math
import traceback
from pathlib import Path

import numpy as np

from twin.apps.analyze import plots
from twin.apps.analyze.counterfactual import counterfactual_lines
from twin.apps.analyze.facts import (COMPARISON_HEAD, COMPARISON_NOTE, REFERENCE_METHOD, _method_key, _same_start,
                                     closest_approaches, comparison_rows, run_metrics, safety_limits,
                                     urdf_joint_limits, violation_facts)
from twin.fmt import num, sig
from twin.records import violation_sentence
from twin.rundir import OutputError, RunDir, make_dir, write_text


def _at(v: dict) -> str:
    it, t = v.get("iteration"), v.get("time")
    s = f" at iteration {it}" if it is not None else ""
    if t is not None:
        s += f" (t = {num(t, '.2f')} s)"
    return s


def cause_sentence(v: dict | None) -> str:
    """The violation in plain words (:func:`twin.records.violation_sentence`) and when it happened,
    e.g. 'self-collision between link_2 and camera_body (distance 3.9 mm, margin 5 mm) at iteration
    12 (t = 0.41 s)'. Never raises on a malformed record."""
    if not v:
        return "no violation"
    return violation_sentence(v) + _at(v)


OUTCOME_WORDS = {
    "converged": "the image error stalled at the desired pose, within the CS criterion",
    "local_minimum": "the image error stalled away from the desired pose (a local minimum)",
    "max_iterations": "the iteration budget ran out",
    "degenerate": "the interaction matrix was degenerate: no twist was sent",
    "interrupted": "the run was interrupted",
    "error": "an exception ended the run",
}


def outcome_sentence(run: RunDir) -> str:
    """Why a run ended, in words (for the violation itself see :func:`cause_sentence`)."""
    o = run.summary.outcome
    if o == "violation":
        return cause_sentence(run.violation)
    words = OUTCOME_WORDS.get(o, "the outcome is unknown" if o is None else f"outcome {o!r}")
    reason = run.summary.reason
    return f"{o} ({words}" + (f"; {reason})" if reason else ")")


def _err(e) -> str:
    """A pose error in words, '–' when unknown."""
    return "–" if e is None else e.words()


def _title(run: RunDir) -> str:
    return f"{run.experiment} — {plots.METHOD_LABELS.get(run.method, run.method)}: {run.outcome}"


def _md_table(head, rows) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return out


def run_report(run: RunDir, out_dir: Path, ref: RunDir | None = None, ref_note: str = "") -> str:
    """Write out_dir/report.md (and its PNGs) for one run; returns the Markdown."""
    make_dir(out_dir)
    s = run.summary
    notes = list(run.notes)
    limits, lim_src = safety_limits(s)
    try:
        jl = urdf_joint_limits()
    except Exception as exc:  # noqa: BLE001 - the plots go on without limits
        jl = None
        if "q" in run.trace:
            notes.append(f"joint limits unavailable ({type(exc).__name__}: {exc}): joint plot without limits")
    v = run.violation
    v_it = None if v is None else v.get("iteration")
    q_none = "q" not in run.trace
    md = [f"# {_title(run)}", ""]
    facts = [f"Run directory `{run.dir}`", f"plant {s.plant or '?'}", f"scene {s.scene or '?'}",
             f"{s.iterations if s.iterations is not None else run.n} iterations"]
    md += [" · ".join(facts) + ".", ""]
    md += [f"Final pose error {_err(s.final_error)} (initial {_err(s.initial_error)}); "
           f"CS criterion (< 1 cm and < 1°) {'met' if s.converged else 'not met'}.", ""]
    paper = s.paper
    if isinstance(paper, dict) and paper.get("outcome"):
        md += [f"Paper: {paper['outcome']}" + (f" — {paper['note']}" if paper.get("note") else "") + ".", ""]

    # --- cause
    if v is not None:
        f = violation_facts(v)
        md += ["## Cause", "", f"**{cause_sentence(v)}.**", ""]
        md += _md_table(["kind", "iteration", "time (s)", "joint / link pair / bound", "value / distance",
                         "limit / margin"],
                        [[f["kind"], f["iteration"], num(f["time"], ".3f"), f["where"], f["value"], f["limit"]]])
        extra = []
        if v.get("q") is not None:
            try:
                extra.append("joint positions at detection: [" + ", ".join(num(math.degrees(x)) for x in v["q"]) + "]°")
            except (TypeError, ValueError):
                pass
        try:
            p = np.asarray(v["T_world_flange"], float)[:3, 3]
            extra.append("rig origin at detection: (" + ", ".join(num(x, ".3f") for x in p) + ") m")
        except (KeyError, TypeError, ValueError, IndexError):
            pass
        md += [""] + ([("; ".join(extra)) + "."] if extra else []) + [""]
    else:
        md += ["## Cause", "", f"No limit was hit. The run ended {outcome_sentence(run)}.", ""]
    try:
        md += counterfactual_lines(run)
    except Exception as exc:  # noqa: BLE001 - the report goes on without the section
        notes.append(f"the counterfactuals could not be read ({type(exc).__name__}: {exc})")

    # --- closest approaches
    md += ["## Closest approach to each limit", ""]
    appr = closest_approaches(run, limits, jl)
    if any(a.iteration is not None for a in appr):
        md += _md_table(["limit", "closest approach", "iteration", "threshold"],
                        [[a.limit, a.text, "–" if a.iteration is None else a.iteration, a.threshold] for a in appr])
        md += ["", f"Thresholds: {lim_src}. Safety signals are those at the end of each iteration's plant step.", ""]
    else:
        md += ["No safety signal was recorded: "
               + ("a free-flying rig has no joints, links or workspace bound here" if s.plant == "free" or q_none
                  else "every margin is unknown") + ".", ""]

    # --- trajectory
    md += ["## Camera trajectory", ""]
    paths, start, goal, markers = plots.trajectory_inputs(run, ref)
    png = plots.draw(notes, plots.plot_trajectory, out_dir / "trajectory.png", paths, start, goal, markers,
                title=f"{_title(run)}: rig-origin path")
    if png:
        md += ["![camera trajectory in three orthogonal projections](trajectory.png)", ""]
    m = run_metrics(run)
    line = (f"Rig-origin (flange, F_Θ) path length {num(m['tl'], '.3f')} m for a straight-line distance of "
            f"{num(m['straight'], '.3f')} m; largest deviation from the straight line {num(m['dev'], '.3f')} m.")
    if ref is not None:
        rm = run_metrics(ref)
        line += (f" {ref.method} from the same start: {num(rm['tl'], '.3f')} m long, largest deviation "
                 f"{num(rm['dev'], '.3f')} m ({ref.outcome}).")
    elif ref_note:
        line += f" {ref_note}"
    md += [line, ""]

    # --- joints
    md += ["## Joint positions against their limits", ""]
    q = run.trace.get("q")
    if q is not None and np.isfinite(q).any():
        names = jl[0] if jl else tuple(f"joint_{k + 1}" for k in range(q.shape[1]))
        png = plots.draw(notes, plots.plot_joints, out_dir / "joints.png", run.iterations(), np.degrees(q), names,
                    None if jl is None else np.degrees(jl[1]), None if jl is None else np.degrees(jl[2]),
                    limits.get("joint_margin_deg"), v_it, title=_title(run))
        if png:
            md += ["![joint positions against their limits](joints.png)", ""]
    else:
        why = "free-flying plant" if s.plant == "free" or "q" not in run.trace else "no finite value"
        md += [f"No joint positions in the trace ({why}): no joint plot.", ""]

    # --- safety signals
    md += ["## Safety signals", ""]
    panels, shown = plots.safety_panels(run, limits)
    if shown:
        png = plots.draw(notes, plots.plot_safety, out_dir / "safety.png", run.iterations(), panels, v_it,
                    title=f"{_title(run)}: safety signals")
        if png:
            md += ["![safety signals over the iterations](safety.png)", ""]
    else:
        md += ["No safety signal has a finite value in the trace (a free-flying rig without a cell box, or no "
               "trace): no safety plot.", ""]

    # --- photometric error
    md += ["## Photometric error", ""]
    if "cost" in run.trace and run.n:
        et, er = run.trace.get("err_t_mm"), run.trace.get("err_r_deg")
        png = plots.draw(notes, plots.plot_error, out_dir / "error.png", run.iterations(), run.trace["cost"],
                    None if et is None else np.linalg.norm(et, axis=1), None if er is None else np.linalg.norm(er, axis=1),
                    v_it, title=_title(run))
        if png:
            md += ["![photometric error over the iterations](error.png)", ""]
        c = np.asarray(run.trace["cost"], float)
        ok = np.isfinite(c)
        if ok.any():
            c0, c1 = c[ok][0], c[ok][-1]
            red = f", a {num(100 * (1 - c1 / c0), '.1f')} % reduction" if c0 > 0 else ""
            md += [f"‖e‖² from {sig(c0, 3)} to {sig(c1, 3)}{red}."
                   + (f" {int((~ok).sum())} iteration(s) with a non-finite cost (no twist sent)." if (~ok).any() else ""),
                   ""]
        else:
            md += ["No finite photometric error in the trace.", ""]
    else:
        c0, c1 = s.cost_initial, s.cost_final
        md += [f"No per-iteration cost (trace missing); summary.json: initial {sig(c0, 3)}, final {sig(c1, 3)}.", ""]

    # --- the twist against the goal's, and the step moves
    md += loop_lines(s)

    # --- acquisitions
    md += ["## Acquisitions", ""]
    rows, stats = plots.acquisition_rows(run)
    if any(img is not None for row in rows for _, img in row):
        png = plots.draw(notes, plots.plot_acquisitions, out_dir / "acquisitions.png", rows,
                    title=f"{_title(run)}: DH acquisitions (c1 | c2)",
                    note="Each image: lens c1 | lens c2.\nDifferences 128 + (I − I*)/2: mid-grey where I = I*,\n"
                         "brighter where the current image is brighter.")
        if png:
            md += ["![desired, initial and final acquisitions and their differences](acquisitions.png)", ""]
        if stats:
            md += ["Mean |I − I*| (grey levels, c1 / c2): " + "; ".join(
                f"{k} {num(a)} / {num(b)}" for k, (a, b) in stats.items()) + ".", ""]
    else:
        md += ["No acquisition images in the run directory.", ""]

    # --- missing
    md += ["## Missing or incomplete", ""]
    md += [f"- {n}" for n in notes] if notes else ["Nothing: summary.json, trace.npz and the three acquisitions "
                                                   "were all read."]
    md.append("")
    text = "\n".join(md)
    write_text(out_dir / "report.md", text)
    return text


def loop_lines(s) -> list[str]:
    """The alignment of the twists with the goal's twist and the step moves' durations, in words
    (nothing for a summary that records neither)."""
    a, m = s.alignment, s.move_s
    if not a and not m:
        return []
    md = ["## Twist against the goal", ""]
    if a:
        cell = lambda k: " / ".join(num(a.get(k, {}).get(x), "+.2f") for x in ("t", "r"))  # noqa: E731
        md += [f"Cosine of the commanded twist with the goal's twist ξ = log(T_rig⁻¹ T_desired), translation / "
               f"rotation: {cell('start')} at the start, {cell('mean')} on average, {cell('end')} at the end.", ""]
    if m:
        md += [f"Step moves: {num(m.get('mean'), '.3f')} s on average, {num(m.get('max'), '.3f')} s at most, "
               f"{num(m.get('total'), '.1f')} s in all.", ""]
    return md


def safe_run_report(run: RunDir, out_dir: Path, ref: RunDir | None = None, ref_note: str = "") -> str:
    """:func:`run_report`, or, if the analysis itself fails on unexpected data, a short report with
    the cause and the error (the command never crashes on a run directory it can read)."""
    try:
        return run_report(run, out_dir, ref, ref_note)
    except OutputError:
        raise
    except Exception as exc:  # noqa: BLE001 - reported in the file
        make_dir(out_dir)
        cause = cause_sentence(run.violation) if run.violation else f"no limit was hit; {outcome_sentence(run)}"
        text = (f"# {_title(run)}\n\nRun directory `{run.dir}`.\n\n## Cause\n\n{cause}.\n\n"
                f"## Analysis failed\n\n{type(exc).__name__}: {exc}\n\n```\n{traceback.format_exc()}```\n")
        write_text(out_dir / "report.md", text)
        return text


def replay_report(root: Path, runs: list[RunDir], incomplete: list[Path], out: Path) -> str:
    groups: dict[str, list[RunDir]] = {}
    for r in runs:
        groups.setdefault(r.experiment, []).append(r)
    md = [f"# Analysis of `{root}`", "",
          f"{len(runs)} run(s) in {len(groups)} experiment(s): "
          + ", ".join(f"{e} ({', '.join(r.method for r in sorted(g, key=_method_key))})" for e, g in groups.items())
          + ".", ""]
    for exp, group in groups.items():
        group.sort(key=_method_key)
        md += [f"## {exp}", ""]
        notes = []
        ref = next((r for r in group if r.method == REFERENCE_METHOD), None)
        paths, drawn = [], []
        start = goal = None
        for k, r in enumerate(group):
            if ref is not None and r is not ref and not _same_start(r, ref)[0]:
                notes.append(f"{r.method} starts elsewhere than {REFERENCE_METHOD} ({_same_start(r, ref)[1]})")
            paths.append({"label": f"{r.method} ({r.outcome})", "points": r.positions(),
                          "color": plots.method_color(r.method, k), "lw": 1.8 if r.method == REFERENCE_METHOD else 1.4})
            drawn.append(r)
        base = ref or group[0]
        if base.pose("T_world_start") is not None:
            start = base.pose("T_world_start")[:3, 3]
        if base.pose("T_world_desired") is not None:
            goal = base.pose("T_world_desired")[:3, 3]
        markers = []
        for r in group:
            v = r.violation
            if v is not None:
                try:
                    markers.append({"label": f"{r.method}: {v.get('kind')}", "point": np.asarray(v["T_world_flange"], float)[:3, 3],
                                    "color": plots.method_color(r.method), "marker": "X"})
                except (KeyError, TypeError, ValueError, IndexError):
                    pass
        name = f"{exp}-trajectories.png"
        png = plots.draw(notes, plots.plot_trajectory, out / name, paths, start, goal, markers,
                    title=f"{exp}: rig-origin paths of every method")
        if png:
            md += [f"![{exp}: camera trajectories of every method]({name})", ""]
        md += _md_table(COMPARISON_HEAD, comparison_rows(group))
        md += ["", COMPARISON_NOTE, "", "Causes:", ""]
        for r in group:
            md.append(f"- **{r.method}**: " + (cause_sentence(r.violation) if r.violation
                                               else f"no limit was hit; {outcome_sentence(r)}") + ".")
        md.append("")
        if notes:
            md += [f"Note: {n}." for n in notes] + [""]
    if incomplete:
        md += ["## Not analysed", ""]
        md += [f"- `{p.name}`: no summary.json (the run did not finish writing its outputs)" for p in incomplete]
        md.append("")
    md += ["Each method's own report (cause, closest approaches, trajectory, joints, safety signals, photometric "
           "error, acquisitions) is linked from the method column.", ""]
    text = "\n".join(md)
    write_text(out / "report.md", text)
    return text


