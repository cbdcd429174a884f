"""`twin replay` and `twin servo`: run experiments and print the paper-vs-twin table."""

from __future__ import annotations

import json
from pathlib import Path

import click

from twin.photometric import METHODS
from twin.runfile import Displacement, PlantSpec, RunFileError, RunSpec, load_run, runs_dir
from twin.servo import StopFlag, stop_on_signals


def resolve_runs(which: str) -> list[Path]:
    """'1'..'6', 'all' or a path -> run files."""
    real = runs_dir() / "real"
    if which == "all":
        return [real / f"exp{i}.yaml" for i in range(1, 7)]
    if which.isdigit():
        if not 1 <= int(which) <= 6:
            raise RunFileError(f"experiment: expected 1..6, 'all' or a run-file path, got {which!r}")
        return [real / f"exp{int(which)}.yaml"]
    p = Path(which)
    if not p.exists():
        raise RunFileError(f"{which}: no such run file (expected 1..6, 'all' or a run-file path)")
    return [p]


def agreement(paper: dict | None, summary: dict) -> str:
    """'agree' / 'disagree' / 'n/a' (paper did not report the cell)."""
    if not paper:
        return "n/a"
    twin = summary["outcome"]
    p = paper["outcome"]
    if p == "converged":
        ok = summary["converged"] and twin in ("converged", "max_iterations")
    elif p == "violation":
        ok = twin == "violation"
    else:  # local_minimum / diverged: the twin failed without a limit
        ok = (not summary["converged"]) and twin in ("local_minimum", "max_iterations", "degenerate")
    return "agree" if ok else "disagree"


def _fmt_err(e) -> str:
    if not e:
        return "-"
    t = e.get("t_mm")
    r = e.get("r_deg")
    tn = e.get("t_norm_mm", sum(x * x for x in t) ** 0.5)
    rn = e.get("r_norm_deg", sum(x * x for x in r) ** 0.5)
    return f"{tn:.1f} mm / {rn:.2f}°"


def table_rows(summaries) -> list[dict]:
    rows = []
    for s in summaries:
        p = s.get("paper")
        rows.append({
            "experiment": s["experiment"], "method": s["method"],
            "paper": (p or {}).get("outcome", "not reported"), "paper_error": _fmt_err((p or {}).get("final_error")),
            "twin": s["outcome"] + (f" ({s['violation']['kind']})" if s.get("violation") else ""),
            "twin_error": _fmt_err(s["final_error"]), "iterations": s["iterations"],
            "agreement": agreement(p, s),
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
            click.echo(f"{spec.experiment} {method}: {s['outcome']} after {s['iterations']} it, final {_fmt_err(s['final_error'])}, "
                       f"{s['iterations_per_s'] or 0:.1f} it/s -> {out / f'{spec.experiment}-{method}'}")
    return summaries


def replay_main(which, method, width, max_iter, out, record=True, preset=None, render_workers=0, seed=None,
                renderer=None):
    specs = [load_run(p) for p in resolve_runs(which)]
    todo = []
    for spec in specs:
        loop = dict(spec.loop)
        if max_iter is not None:
            loop["max_iterations"] = max_iter
        sensor = dict(spec.sensor, preset=preset) if preset else None
        render = dict(spec.render, renderer=renderer) if renderer else None
        spec = spec.with_overrides(width=width, loop=loop, sensor=sensor, seed=seed, render=render)
        methods = spec.methods if method == "all" else (method,)
        todo += [(spec, m) for m in methods]
    summaries = _run_all(todo, out, record, render_workers)
    rows = table_rows(summaries)
    md = markdown_table(rows)
    click.echo("\n" + md)
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "replay.md").write_text(md)
    (Path(out) / "replay.json").write_text(json.dumps(rows, indent=2))


def servo_main(displacement, plant, scene, desired_joints, desired_pose, method, width, max_iter, gain, seed, out,
               record=True, renderer="tiny"):
    from twin.runfile import SCENES

    if scene not in SCENES:
        raise RunFileError(f"--scene: expected one of {', '.join(SCENES)}, got {scene!r}")
    if plant == "free" and desired_pose is None:
        raise RunFileError("--desired-pose: required with --plant free (x y z in m, theta*u in deg)")
    if plant == "arm" and desired_pose is not None:
        raise RunFileError("--desired-pose: only with --plant free (the arm takes --desired-joints)")
    loop = {} if max_iter is None else {"max_iterations": max_iter}
    control = {} if gain is None else {"gain": gain}
    spec = RunSpec(
        experiment="servo", displacement=Displacement(tuple(displacement[:3]), tuple(displacement[3:])),
        scene=scene, scene_seed=seed,
        plant=PlantSpec(kind=plant, desired_joints_deg=tuple(desired_joints) if desired_joints else None,
                        desired_pose=Displacement(tuple(desired_pose[:3]), tuple(desired_pose[3:])) if desired_pose else None),
        methods=(method,), width=width, loop=loop, control=control, seed=seed, source="twin servo",
        render={"renderer": renderer},
    )
    from twin.apps.run import execute

    stop = StopFlag()
    with stop_on_signals(stop):
        s = execute(spec, method, Path(out), record=record, stop=stop)
    click.echo(f"servo {method}: {s['outcome']} ({s['reason']}) after {s['iterations']} it, final {_fmt_err(s['final_error'])} -> {out}")


__all__ = ["replay_main", "servo_main", "METHODS"]
