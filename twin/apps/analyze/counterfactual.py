"""The counterfactuals of a run that a limit stopped: the same run with the limit stops off, and
the free rig between the same poses -- whether and where it would have converged without the
limit, and by how much that limit was crossed.

Layout: a run directory's counterfactuals are run directories of their own, in
``<run dir>/counterfactual/limits-off/`` (:func:`twin.runfile.limits_off_spec`: the same arm from
the same start, every limit checked, none stopping it) and ``<run dir>/counterfactual/free-rig/``
(:func:`twin.runfile.free_rig_spec` with the limits off: the camera alone from the run's start
rig pose to its desired one; not for a run that already is a free rig). They are run from the
run file as the run resolved it (``configuration.run`` of summary.json) by
``twin analyze DIR --counterfactual``; a counterfactual directory that holds a summary.json is
read, not run again.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twin.fmt import num, sig
from twin.records import RecordError, Violation, violation_sentence
from twin.rundir import SUMMARY, RunDir, read_run

COUNTERFACTUAL_DIR = "counterfactual"
#: The counterfactuals, in report order, and what each one is in words.
KINDS = {"limits-off": "the same run with the limit stops off",
         "free-rig": "the camera alone between the same poses, limits off"}


def counterfactual_dir(run_dir, kind: str) -> Path:
    return Path(run_dir) / COUNTERFACTUAL_DIR / kind


def _run_spec(run: RunDir):
    """The run's RunSpec from summary.json's ``configuration.run`` (None: not recorded)."""
    from twin.runfile import parse_run

    doc = (run.summary.configuration or {}).get("run")
    if not isinstance(doc, dict):
        return None
    doc = {k: v for k, v in doc.items() if k not in ("uncertain", "cell")}   # a single run uses no unknowns
    return parse_run(doc, str(run.dir / SUMMARY))


def run_counterfactuals(run: RunDir, record: bool = False) -> list[str]:
    """Run the counterfactuals of a run that a limit stopped (module docstring), those not on disk
    yet; returns notes on what could not be run (a run without a violation has none to run)."""
    if run.violation is None:
        return []
    from twin.apps.run import execute
    from twin.runfile import free_rig_spec, limits_off_spec
    from twin.validate import InputError

    try:
        spec = _run_spec(run)
    except InputError as exc:
        return [f"counterfactuals not run: the recorded run file does not read back ({exc})"]
    if spec is None:
        return ["counterfactuals not run: summary.json does not record the run file (configuration.run)"]
    notes = []
    for kind in KINDS:
        out = counterfactual_dir(run.dir, kind)
        if (out / SUMMARY).is_file():
            continue
        try:
            if kind == "limits-off":
                cf = limits_off_spec(spec)
            elif run.summary.plant == "free":
                continue                                   # the limits-off run is the free rig
            else:
                Td, Ts = run.pose("T_world_desired"), run.pose("T_world_start")
                if Td is None or Ts is None:
                    notes.append(f"{kind}: not run (summary.json lacks the desired or start pose)")
                    continue
                cf = limits_off_spec(free_rig_spec(spec, Td, Ts))
            execute(cf, run.method, out, record=record, progress=False)
        except InputError as exc:
            notes.append(f"{kind}: not run ({exc})")
    return notes


def _same_limit(a: dict, b: dict) -> bool:
    da, db = a.get("detail") or {}, b.get("detail") or {}
    return a.get("kind") == b.get("kind") and all(da.get(k) == db.get(k) for k in ("bound", "joint", "link_a",
                                                                                 "link_b", "link", "object"))


def _amount(x, unit: str, detail: dict | None = None) -> str:
    """An excess in its unit: deg, mm (from m), m^3 with the share of the bound."""
    if x is None:
        return "–"
    if unit == "deg":
        return f"{num(x, '.2f')}°"
    if unit == "m^3":
        lim = (detail or {}).get("limit")
        share = f" ({num(100 * x / lim, '.1f')} % of the bound)" if isinstance(lim, (int, float)) and lim > 0 else ""
        return f"{sig(x, 2)} m³{share}"
    return f"{num(1e3 * x, '.1f')} mm"


def excess_of(v: dict) -> tuple[float | None, str]:
    """How far past its limit a violation record is at detection (twin.plants.limit_excess)."""
    from twin.plants import limit_excess

    try:
        return limit_excess(Violation.from_dict(v))
    except (RecordError, KeyError, TypeError, ValueError):
        return None, "m"


def _closest_to_goal(cf: RunDir):
    et, er = cf.trace.get("err_t_mm"), cf.trace.get("err_r_deg")
    if et is None or er is None or not len(et):
        return None
    t = np.linalg.norm(et, axis=1)
    k = int(np.nanargmin(t))
    return int(cf.iterations()[k]), float(t[k]), float(np.linalg.norm(er[k]))


def counterfactual_lines(run: RunDir) -> list[str]:
    """The report's section on the counterfactuals of a run that a limit stopped (Markdown lines);
    none for a run without a violation."""
    v = run.violation
    if v is None:
        return []
    md = ["## Without the limits", ""]
    by, unit = excess_of(v)
    md += [f"The run stopped at iteration {v.get('iteration')} on {violation_sentence(v)}: past that limit by "
           f"{_amount(by, unit, v.get('detail'))} at detection.", ""]
    found = {k: counterfactual_dir(run.dir, k) for k in KINDS if (counterfactual_dir(run.dir, k) / SUMMARY).is_file()}
    if not found:
        md += ["No counterfactual next to this run: `twin analyze DIR --counterfactual` runs the same run with the "
               "limit stops off and the free rig between the same poses.", ""]
        return md
    rows, words = [], []
    for kind, d in found.items():
        cf = read_run(d)
        s = cf.summary
        c = s.would_have_stopped or {}
        cv = c.get("violation")
        crossed = "none" if not cv else (f"{violation_sentence(cv)} at it. {cv.get('iteration')}"
                                         + (" (the limit that stopped the run)" if _same_limit(cv, v) else ""))
        worst = "–" if not cv else f"{_amount(c.get('max_by'), c.get('unit', 'm'), cv.get('detail'))} (it. {c.get('max_iteration')})"
        near = _closest_to_goal(cf)
        near_s = "–" if near is None else f"{num(near[1])} mm / {num(near[2], '.2f')}° (it. {near[0]})"
        fe = s.final_error
        Tf = cf.pose("T_world_final")
        where = "–" if Tf is None else "(" + ", ".join(num(x, ".3f") for x in Tf[:3, 3]) + ") m"
        rows.append([f"[{kind}]({d.relative_to(run.dir)}/summary.json)", cf.outcome, s.iterations,
                     "–" if fe is None else fe.words(), where, near_s, crossed, worst])
        what = KINDS[kind]
        if s.converged:
            words.append(f"**{kind}** ({what}): converges after {s.iterations} iterations, "
                         f"{fe.words()} from the desired pose at {where}"
                         + (f", having crossed the limit by up to {worst}" if cv else ", inside every limit") + ".")
        else:
            words.append(f"**{kind}** ({what}): does not converge either ({cf.outcome}, {s.iterations} iterations, "
                         f"ends {'–' if fe is None else fe.words()} from the desired pose"
                         + ("" if near is None else f"; closest {near_s}") + ").")
    md += ["| counterfactual | outcome | iterations | final error | final rig origin | closest to the goal | "
           "first limit crossed | crossed by at most |", "|" + "---|" * 8]
    md += ["| " + " | ".join(str(x).replace("|", "\\|") for x in r) + " |" for r in rows]
    md += [""] + [f"- {w}" for w in words] + [""]
    return md
