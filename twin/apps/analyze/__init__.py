"""`twin analyze DIR`: a Markdown failure-analysis report, with PNG plots, of one run or a replay.

DIR is either
    * one run directory (it holds ``summary.json``, as written by ``twin servo`` or by
      twin.sinks.summary.SummarySink), or
    * a replay directory (``twin replay``'s layout DIR/<experiment>-<method>/summary.json): every run
      is analysed and the runs are grouped by experiment, the DHPVS run of an experiment being the
      comparison trajectory of the others.

Output (default DIR/analysis/): ``report.md`` and its PNGs; for a replay directory the top report
holds the cross-method comparison per experiment and every run has its own report in
``<run name>/report.md``. A run's report gives

    * the cause: the violation record in plain words (kind, iteration, time, joint / link pair /
      bound, value or distance, limit and margin), or that no limit was hit and why the run ended;
    * the closest approach to each limit over the run (joint limits, self-collision, manipulability,
      cell box, floor / table height, obstacles);
    * the rig-origin ("camera") trajectory in three orthogonal projections with the straight line to
      the goal and the DHPVS trajectory of the same experiment from the same start;
    * joint positions against their URDF limits; the safety signals over the iterations;
    * the photometric error ||e||^2 (eq. 9) and the pose error over the iterations;
    * the desired, initial and final (for a violation: last, at-violation) acquisitions and their
      differences with the desired one;
    * what was missing from the run directory (trace.npz, images, joint positions...);
    * for a run a limit stopped, its counterfactuals (:mod:`twin.apps.analyze.counterfactual`):
      whether and where it converges with the limit stops off, and as a free rig, and by how much
      the limit was crossed. ``--counterfactual`` runs those not on disk yet.

Whatever the run's outcome, and with parts of the run directory missing, a report is written; only
a DIR without any summary.json is refused (:class:`AnalyzeError`, exit code 2 on the command line).

Python: ``analyze(path, out=None, counterfactual=False) -> Path`` (the report.md written).
"""

from __future__ import annotations

from pathlib import Path

import click

from twin.apps.analyze.counterfactual import run_counterfactuals
from twin.apps.analyze.facts import REFERENCE_METHOD, _pick_reference, _same_start
from twin.apps.analyze.text import cause_sentence, replay_report, safe_run_report  # noqa: F401 - the analysis' words
from twin.rundir import RunDir, find_run_dirs, make_dir, read_run
from twin.validate import InputError


class AnalyzeError(InputError):
    """DIR cannot be analysed (no such directory, no summary.json anywhere). ``path`` names it."""

    def __init__(self, path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


# ---------------------------------------------------------------------- entry point
def analyze(path, out=None, counterfactual: bool = False) -> Path:
    """Analyse a run directory or a replay directory; returns the path of the report.md written.

    Args:
        path: a run directory (holds summary.json) or a directory of run directories.
        out: report directory (default ``path/analysis``).
        counterfactual: first run the counterfactuals of every run a limit stopped (those not on
            disk yet; :func:`twin.apps.analyze.counterfactual.run_counterfactuals`).

    Raises:
        AnalyzeError: ``path`` is not a directory, or holds no summary.json at any depth <= 2.
    """
    root = Path(path)
    if not root.is_dir():
        raise AnalyzeError(root, "no such directory")
    out = Path(out) if out is not None else root / "analysis"
    if (root / "summary.json").is_file():
        run = read_run(root)
        if counterfactual:
            run.notes.extend(run_counterfactuals(run))
        ref, note = None, ""
        sib = root.parent / f"{run.experiment}-{REFERENCE_METHOD}"
        if run.method != REFERENCE_METHOD and (sib / "summary.json").is_file() and sib.resolve() != root.resolve():
            try:
                cand = read_run(sib)
                ok, why = _same_start(run, cand)
                ref, note = (cand, "") if ok else (None, f"The {REFERENCE_METHOD} run `{sib.name}` is not drawn: {why}.")
            except AnalyzeError:
                pass
        elif run.method != REFERENCE_METHOD:
            note = f"No {REFERENCE_METHOD} run of {run.experiment} next to this one (`{sib.name}`) to compare with."
        safe_run_report(run, out, ref, note)
        return out / "report.md"
    runs_dirs, incomplete = find_run_dirs(root)
    if not runs_dirs:
        found = [p.name for p in (root / "images", root / "trace.npz", root / "recording.rrd") if p.exists()]
        hint = (f" (found {', '.join(found)}: the run did not finish writing its outputs)" if found else
                " (expected a run directory written by twin servo / twin replay, or a directory of them)")
        raise AnalyzeError(root, "no summary.json here or in its subdirectories" + hint)
    make_dir(out)
    runs = [read_run(d) for d in runs_dirs]
    if counterfactual:
        for r in runs:
            r.notes.extend(run_counterfactuals(r))
    groups: dict[str, list[RunDir]] = {}
    for r in runs:
        groups.setdefault(r.experiment, []).append(r)
    for r in runs:
        ref, note = _pick_reference(r, groups[r.experiment])
        safe_run_report(r, out / r.name, ref, note)
    replay_report(root, runs, incomplete, out)
    return out / "report.md"


@click.command("analyze")
@click.argument("path", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--out", default=None, type=click.Path(file_okay=False), help="report directory [default: DIR/analysis]")
@click.option("--counterfactual", is_flag=True,
              help="first run, for every run a limit stopped, the same run with the limit stops off and the free rig "
                   "(into <run dir>/counterfactual/; those on disk are reused)")
def analyze_command(path, out, counterfactual):
    """Failure analysis of a run directory or a replay directory: report.md with PNG plots."""
    from twin.apps.cliutil import fail, input_errors

    try:
        report = analyze(path, out, counterfactual=counterfactual)
    except input_errors() as exc:
        fail(str(exc))
    click.echo(str(report))
