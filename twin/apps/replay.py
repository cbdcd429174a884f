"""`twin replay` and `twin servo`: run experiments and print the paper-vs-twin table."""

from __future__ import annotations

import json
from pathlib import Path

import click

from twin.records import OUTCOME_GROUP, PAPER_OUTCOME_GROUP, PoseError, RunSummary, outcome_class
from twin.resources import locate
from twin.rundir import RunDirLock, make_dir, write_text
from twin.runfile import RunFileError, load_run, parse_run, runs_dir
from twin.servo import StopFlag, stop_on_signals


def resolve_runs(which: str) -> list[Path]:
    """'1'..'6', a list of them ('1,5,6'), 'all' or a path -> run files."""
    real = runs_dir() / "real"
    if which == "all":
        return [real / f"exp{i}.yaml" for i in range(1, 7)]
    if "," in which and all(w.strip().isdigit() for w in which.split(",")):
        out = [p for w in which.split(",") for p in resolve_runs(w.strip())]
        if len(set(out)) != len(out):
            raise RunFileError(f"experiment: expected distinct experiments, got {which!r}")
        return out
    if which.isdigit():
        if not 1 <= int(which) <= 6:
            raise RunFileError(f"experiment: expected 1..6, a list of them (1,5,6), 'all' or a run-file path, got {which!r}")
        return [real / f"exp{int(which)}.yaml"]
    p = locate(which)
    if not p.exists():
        raise RunFileError(f"{which}: no such run file (expected 1..6, 'all' or a run-file path)")
    return [p]


def agreement(paper: dict | None, summary: RunSummary) -> str:
    """'agree' / 'disagree' / 'n/a' (paper did not report the cell): the twin's outcome class and
    the paper's outcome in the same group (:func:`twin.records.outcome_class`)."""
    if not paper:
        return "n/a"
    cls = outcome_class(summary.outcome, summary.converged)
    return "agree" if OUTCOME_GROUP.get(cls) == PAPER_OUTCOME_GROUP.get(paper["outcome"]) is not None else "disagree"


def _fmt_err(e) -> str:
    """A pose error (PoseError or the paper's {t_mm, r_deg}) as 'x mm / y°'."""
    if not e:
        return "-"
    if isinstance(e, dict):
        e = PoseError.from_dict(e)
    return f"{e.t_norm_mm:.1f} mm / {e.r_norm_deg:.2f}°"


def table_rows(summaries) -> list[dict]:
    """The paper-vs-twin table's rows (replay.md's columns), with the fields a gate reads
    (:func:`twin.apps.gate.replay_fields`)."""
    from twin.apps.gate import replay_fields

    rows = []
    for s in summaries:
        p = s.paper
        rows.append({
            "experiment": s.experiment, "method": s.method,
            "paper": (p or {}).get("outcome", "not reported"), "paper_error": _fmt_err((p or {}).get("final_error")),
            "twin": s.outcome + (f" ({s.violation.kind})" if s.violation else ""),
            "twin_error": _fmt_err(s.final_error), "iterations": s.iterations,
            "agreement": agreement(p, s), **replay_fields(s),
        })
    return rows


def markdown_table(rows) -> str:
    head = "| exp | method | paper | paper final error | twin | twin final error | iterations | agreement |\n|---|---|---|---|---|---|---|---|\n"
    return head + "".join(
        f"| {r['experiment']} | {r['method']} | {r['paper']} | {r['paper_error']} | {r['twin']} | {r['twin_error']} | {r['iterations']} | {r['agreement']} |\n"
        for r in rows)


def _run_all(specs_methods, out, record, render_workers=0):
    from twin.apps.run import execute

    out = Path(out)
    summaries = []
    stop = StopFlag()
    with stop_on_signals(stop):
        for spec, method in specs_methods:
            if stop.is_set():
                break
            s = execute(spec, method, out / f"{spec.experiment}-{method}", record=record, stop=stop,
                        render_workers=render_workers)
            summaries.append(s)
            click.echo(f"{spec.experiment} {method}: {s.outcome} after {s.iterations} it, final {_fmt_err(s.final_error)}, "
                       f"{s.iterations_per_s or 0:.1f} it/s -> {out / f'{spec.experiment}-{method}'}")
    return summaries, stop


def exit_code(stop: StopFlag, summaries=()) -> int:
    """The verb's exit code once its outputs are written: 130 / 143 when SIGINT / SIGTERM stopped
    it, else 0 (whatever the runs' outcomes)."""
    return stop.exit_code


def flag_changes(width=None, max_iter=None, preset=None, seed=None, renderer=None, self_mask=None) -> dict:
    """The run-file field changes of the replay flags that were given (``RunSpec.with_fields``);
    ``--preset`` replaces the run file's sensor section."""
    changes = {"camera.width": width, "loop.max_iterations": max_iter,
               "sensor": None if preset is None else {"preset": preset}, "seed": seed, "render.renderer": renderer,
               "feature.self_mask": self_mask}
    return {k: v for k, v in changes.items() if v is not None}


def replay_main(which, method, width, max_iter, out, record=True, preset=None, render_workers=0, seed=None,
                renderer=None, self_mask=None) -> tuple[list[dict], int]:
    """Replay the cells, print and write replay.md / replay.json; returns the rows and the signal's
    exit code (:func:`exit_code`: 0 unless SIGINT / SIGTERM stopped the replay)."""
    specs = [load_run(p) for p in resolve_runs(which)]
    changes = flag_changes(width, max_iter, preset, seed, renderer, self_mask)
    todo = []
    for spec in specs:
        spec = spec.with_fields(changes) if changes else spec
        methods = spec.methods if method == "all" else (method,)
        todo += [(spec, m) for m in methods]
    out = make_dir(out)
    with RunDirLock(out):                  # one replay at a time writes this --out
        summaries, stop = _run_all(todo, out, record, render_workers)
        rows = table_rows(summaries)
        md = markdown_table(rows)
        click.echo("\n" + md)
        write_text(out / "replay.md", md)
        write_text(out / "replay.json", json.dumps(rows, indent=2))
    return rows, exit_code(stop, summaries)


def servo_main(displacement, plant, scene, desired_joints, desired_pose, method, width, max_iter, gain, seed, out,
               record=True, renderer="tiny"):
    """One run from the command line's flags (validated as a run file named 'twin servo')."""
    if plant == "arm" and desired_pose is not None:
        raise RunFileError("--desired-pose: only with --plant free (the arm takes --desired-joints)")
    if plant == "free" and desired_joints is not None:
        raise RunFileError("--desired-joints: only with --plant arm (a free rig takes --desired-pose)")
    doc = {"experiment": "servo", "scene": {"name": scene, "seed": seed},
           "plant": {"kind": plant}, "methods": [method], "camera": {"width": width}, "seed": seed,
           "displacement": {"t_m": list(displacement[:3]), "thetau_deg": list(displacement[3:])},
           "render": {"renderer": renderer}}
    if desired_joints:
        doc["plant"]["desired_joints_deg"] = list(desired_joints)
    if desired_pose:
        doc["plant"]["desired_pose"] = {"t_m": list(desired_pose[:3]), "thetau_deg": list(desired_pose[3:])}
    if max_iter is not None:
        doc["loop"] = {"max_iterations": max_iter}
    if gain is not None:
        doc["control"] = {"gain": gain}
    spec = parse_run(doc, "twin servo")
    from twin.apps.run import execute

    stop = StopFlag()
    with stop_on_signals(stop):
        s = execute(spec, method, Path(out), record=record, stop=stop)
    click.echo(f"servo {method}: {s.outcome} ({s.reason}) after {s.iterations} it, final {_fmt_err(s.final_error)} -> {out}")
    return exit_code(stop, [s])
