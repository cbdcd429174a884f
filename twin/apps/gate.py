"""Regression gates: a replay's or a campaign's cells checked against the paper or an earlier result.

A gate turns results into :class:`Check` s, one per cell (a replay's (experiment, method), a
campaign's (method, difficulty), and one per ordering of Table I), each passed, failed or not
compared. :func:`finish` prints one line per failed check and the tally, writes the JUnit XML
(one ``testcase`` per check, ``failure`` with the reason) and gives the exit code: 1 when a check
failed, 0 otherwise.

Replays (``twin replay ... --expect paper|FILE``, :func:`replay_checks`):
    paper  the twin's outcome against the run file's ``paper:`` section
           (:func:`twin.apps.replay.agreement`); cells the paper does not report are not compared.
    FILE   a ``replay.json`` of an earlier ``twin replay``: the outcome class
           (:func:`twin.records.outcome_class`) must be the same and, where both converged,
           the final translation error within ``tolerance_mm``.
Campaigns (``twin campaign FILE --expect ...``, ``twin table DIR --expect ...``): the checks are
:func:`twin.apps.table.campaign_checks`, beside the table they check.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import click

from twin.records import outcome_class
from twin.rundir import make_dir, write_text
from twin.validate import InputError

#: the default tolerance of the replay gate on the final translation error (mm).
TOLERANCE_MM = 1.0


class GateError(InputError):
    """An expectation file that cannot be used; one line naming the file and what is wrong."""


@dataclass(frozen=True)
class Check:
    """One cell of a gate: ``ok`` True (agrees), False (differs) or None (not compared)."""

    suite: str
    name: str
    ok: bool | None
    detail: str


# ---------------------------------------------------------------------------------- replays
def replay_fields(summary) -> dict:
    """The fields of a replay.json row a later gate reads (besides the table's columns)."""
    fe = summary.final_error
    return {"outcome": summary.outcome, "converged": bool(summary.converged),
            "class": outcome_class(summary.outcome, summary.converged),
            "violation_kind": None if summary.violation is None else summary.violation.kind,
            "final_t_mm": None if fe is None else fe.t_norm_mm, "final_r_deg": None if fe is None else fe.r_norm_deg}


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_replay_expectation(path) -> dict:
    """{(experiment, method): row} of an earlier run's replay.json (GateError names what is wrong)."""
    path = Path(path)
    try:
        rows = json.loads(path.read_text())
    except OSError as exc:
        raise GateError(f"{path}: cannot read the expectation file ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise GateError(f"{path}: not JSON ({exc})") from None
    if not isinstance(rows, list) or not rows:
        raise GateError(f"{path}: expected the replay.json of an earlier `twin replay` (a list of cells), "
                        f"got {type(rows).__name__}")
    out = {}
    for i, r in enumerate(rows):
        where = f"{path}: row {i}"
        if not isinstance(r, dict):
            raise GateError(f"{where}: expected an object, got {type(r).__name__}")
        for k in ("experiment", "method", "class"):
            if not isinstance(r.get(k), str):
                raise GateError(f"{where}: field '{k}': expected a string, got {r.get(k)!r:.40}"
                                + (" (a replay.json of an older twin: replay again to make it)" if k == "class" else ""))
        if r["class"] == "converged" and not _number(r.get("final_t_mm")):
            raise GateError(f"{where}: field 'final_t_mm': expected a finite number (mm) for a converged cell, "
                            f"got {r.get('final_t_mm')!r:.40}")
        key = (r["experiment"], r["method"])
        if key in out:
            raise GateError(f"{where}: cell {key[0]} {key[1]} appears twice")
        out[key] = r
    return out


def _twin_words(r) -> str:
    return r["class"] + (f" ({r['violation_kind']})" if r.get("violation_kind") else "")


def replay_checks(rows, expect="paper", tolerance_mm: float = TOLERANCE_MM) -> list[Check]:
    """The checks of a replay's rows (:func:`twin.apps.replay.table_rows`) against the paper
    (``expect == 'paper'``) or the rows of :func:`load_replay_expectation`."""
    checks = []
    for r in rows:
        name = f"{r['experiment']} {r['method']}"
        if r.get("outcome") == "interrupted":
            ok, detail = None, "interrupted before it ended: not compared"
        elif expect == "paper":
            ok = {"agree": True, "disagree": False}.get(r["agreement"])
            detail = (f"paper {r['paper']}, twin {_twin_words(r)}" if ok is not None
                      else "the paper does not report this cell")
        elif (r["experiment"], r["method"]) not in expect:
            ok, detail = None, "not in the expectation file"
        else:
            e = expect[(r["experiment"], r["method"])]
            if e["class"] != r["class"]:
                ok, detail = False, f"expected {_twin_words(e)}, twin {_twin_words(r)}"
            elif r["class"] == "converged":
                d = abs(r["final_t_mm"] - e["final_t_mm"])
                ok = d <= tolerance_mm
                detail = (f"converged, final error {e['final_t_mm']:.2f} mm expected, {r['final_t_mm']:.2f} mm "
                          f"(|difference| {d:.2f} mm, tolerance {tolerance_mm:g} mm)")
            else:
                ok, detail = True, f"{_twin_words(r)} as expected"
        checks.append(Check("replay", name, ok, detail))
    if expect != "paper":
        ran = {(r["experiment"], r["method"]) for r in rows}
        checks += [Check("replay", f"{e} {m}", None, "expected, but not replayed") for e, m in expect if (e, m) not in ran]
    return checks


# ---------------------------------------------------------------------------------- reporting
def junit_xml(checks, name: str = "twin") -> str:
    """JUnit XML: one testsuite per suite, one testcase per check (failure / skipped with the reason)."""
    root = ET.Element("testsuites", name=name, tests=str(len(checks)),
                      failures=str(sum(c.ok is False for c in checks)), skipped=str(sum(c.ok is None for c in checks)))
    for suite in dict.fromkeys(c.suite for c in checks):
        cs = [c for c in checks if c.suite == suite]
        el = ET.SubElement(root, "testsuite", name=suite, tests=str(len(cs)),
                           failures=str(sum(c.ok is False for c in cs)), skipped=str(sum(c.ok is None for c in cs)),
                           errors="0")
        for c in cs:
            tc = ET.SubElement(el, "testcase", classname=f"{name}.{suite}", name=c.name)
            if c.ok is False:
                ET.SubElement(tc, "failure", message=c.detail).text = c.detail
            elif c.ok is None:
                ET.SubElement(tc, "skipped", message=c.detail)
            else:
                ET.SubElement(tc, "system-out").text = c.detail
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def finish(checks, junit=None, what: str = "gate") -> int:
    """Print one line per differing check and the tally, write ``junit``; 1 if a check failed, else 0."""
    failed = [c for c in checks if c.ok is False]
    for c in failed:
        click.echo(f"DIFFERS {c.suite} {c.name}: {c.detail}")
    n_ok = sum(c.ok is True for c in checks)
    n_skip = sum(c.ok is None for c in checks)
    click.echo(f"{what}: {n_ok} agree, {len(failed)} differ, {n_skip} not compared")
    if junit is not None:
        make_dir(Path(junit).parent)
        write_text(junit, junit_xml(checks))
        click.echo(f"wrote {junit}")
    return 1 if failed else 0


def check_flags(expect, tolerance, tol_flag: str, junit) -> None:
    """Refuse a gate flag given without ``--expect`` (one line naming the flag)."""
    for flag, given in ((tol_flag, tolerance is not None), ("--junit", junit is not None)):
        if expect is None and given:
            raise GateError(f"{flag}: only with --expect paper|FILE")
