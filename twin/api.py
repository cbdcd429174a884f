"""The twin as a Python library: the stable names of :data:`__all__` (``docs/python-api.md``).

    from twin import api

    spec = api.load_run(1)                                   # runs/real/exp1.yaml, a path, or a mapping
    summary = api.run(spec, method="dhpvs", fields={"control.gain": 5.0})   # what summary.json holds
    with api.open_cell(spec) as cell:                        # step by step
        servo = api.make_servo(cell, "dhpvs")
        images = [a.image for a in cell.acquire(0)]
        cell.step(servo.step(images).v_rig)
    api.run_campaign("runs/sim/table1.yaml", out="out/t1", limit=9)
    rows = api.read_results("out/t1")                        # a DataFrame with pandas, else a list of dicts

Everything here goes through the same code as the command line (:func:`twin.apps.run.execute`,
:func:`twin.apps.campaign.run_campaign`): a run of the API and a run of ``twin servo`` with the same
spec write the same summary.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from pathlib import Path

from twin import methods
from twin.apps.campaign import CampaignReport
from twin.campaignfile import CampaignSpec
from twin.cell import Cell
from twin.records import RecordError, RunSummary
from twin.runfile import RunSpec
from twin.servo import StopFlag
from twin.sinks import Sink

#: Columns of :func:`read_results`, in order (``fields`` add more after them).
RESULT_COLUMNS = ("run_id", "experiment", "method", "scene", "plant", "pose", "difficulty", "status", "outcome",
                  "converged", "iterations", "final_t_mm", "final_r_deg", "initial_t_mm", "initial_r_deg",
                  "trajectory_length_m", "trajectory_area_m2", "max_deviation_m", "condition_number_mean",
                  "condition_number_start", "cost_initial", "cost_final", "violation", "wall_time_s",
                  "iterations_per_s", "error")


def load_run(run, source: str | None = None) -> RunSpec:
    """A validated run spec from a run file's path, a real experiment's number (1-6), a mapping
    with a run file's content, or a RunSpec (returned as is).

    Raises:
        twin.runfile.RunFileError: the file, mapping or number is not a valid run (the message
            names the file or ``source`` and the field).
    """
    from twin.runfile import RunFileError, parse_run
    from twin.runfile import load_run as load_file

    if isinstance(run, RunSpec):
        return run
    if isinstance(run, Mapping):
        return parse_run(json.loads(json.dumps(dict(run))), source or "<mapping>")
    if (isinstance(run, int) and not isinstance(run, bool)) or (isinstance(run, str) and run.isdigit()):
        from twin.apps.replay import resolve_runs

        return load_file(resolve_runs(str(run))[0])
    if isinstance(run, (str, Path)):
        return load_file(run)
    raise RunFileError(f"run: expected a run file path, an experiment number, a mapping or a RunSpec, "
                       f"got {type(run).__name__}")


def _spec(spec, fields, seed) -> RunSpec:
    spec = load_run(spec)
    changes = dict(fields or {})
    if seed is not None:
        changes["seed"] = seed
    return spec.with_fields(changes) if changes else spec


def run(spec, method: str | None = None, *, sinks=(), seed: int | None = None, out=None, record: bool | None = None,
        fields: Mapping | None = None, progress: bool = False, stop: StopFlag | None = None,
        render_workers: int = 0) -> RunSummary:
    """Run one method of a run, as ``twin servo`` / ``twin replay`` do; returns the summary that
    ``summary.json`` holds.

    Args:
        spec: anything :func:`load_run` takes.
        method: a registered method (default: the run's first).
        sinks: more sinks (objects with ``on_start(info)``, ``on_step(record)``, ``on_end(result)``,
            see :class:`twin.sinks.Sink`), e.g. to collect the StepRecords in memory.
        seed: the run's seed (sensor noise), instead of the file's.
        out: the run directory; None: a temporary one, removed before returning.
        record: write ``recording.rrd`` (default: when ``out`` is given).
        fields: run-file fields to change by dotted path, e.g. ``{"control.gain": 5.0,
            "camera.width": 64}`` (:meth:`twin.runfile.RunSpec.with_fields`).
        progress: a progress line on stderr.
        stop: a :class:`StopFlag`; setting it ends the run at its next iteration ('interrupted').
        render_workers: 2 renders the lenses in two processes.
    """
    from twin.apps.run import execute

    spec = _spec(spec, fields, seed)
    method = spec.methods[0] if method is None else method
    record = out is not None if record is None else bool(record)
    if out is None:
        if record:
            raise ValueError("record=True needs an out directory (the recording is written there)")
        with tempfile.TemporaryDirectory(prefix="twin-run-") as tmp:
            return execute(spec, method, Path(tmp), record=False, stop=stop, progress=progress,
                           render_workers=render_workers, sinks=sinks)
    return execute(spec, method, Path(out), record=record, stop=stop, progress=progress,
                   render_workers=render_workers, sinks=sinks)


def open_cell(spec, *, fields: Mapping | None = None, seed: int | None = None, lenses=(0, 1),
              with_range: bool = False, workers: int = 0) -> Cell:
    """The run's cell for step-by-step use (close it, or use ``with``): ``cell.acquire(i)`` ->
    [LensImage c1, c2], ``cell.step(v_rig)`` moves the rig for one frame period,
    ``cell.reset(...)`` starts again; see :class:`twin.cell.Cell`. ``fields`` and ``seed`` as in
    :func:`run`; ``with_range``: acquisitions carry range maps (for methods that need them)."""
    from twin.cell import open_cell as _open

    return _open(_spec(spec, fields, seed), lenses=lenses, workers=workers, with_range=with_range)


def make_servo(cell: Cell, method: str = "dhpvs", options=None):
    """The control law of a registered method for the cell's desired acquisition, with the run's
    feature and control settings: ``servo.step(images).v_rig`` is the twist to send to
    ``cell.step``. ``options``: a mapping or the method's Options (default: the run's)."""
    m = methods.get(method)
    opts = methods.make_options(m, options if options is not None else cell.spec.method_options.get(method))
    return m.build(cell.rig.cameras, cell.rig.T_flange_camera, cell.desired_images, cell.spec.feature,
                   cell.spec.control, opts, cell.desired_ranges)


def load_campaign(campaign, source: str | None = None) -> CampaignSpec:
    """A validated campaign from a campaign file's path, a mapping with its content, or a
    CampaignSpec (returned as is). Raises :class:`twin.campaignfile.CampaignError`."""
    from twin.campaignfile import CampaignError, parse_campaign
    from twin.campaignfile import load_campaign as load_file

    if isinstance(campaign, CampaignSpec):
        return campaign
    if isinstance(campaign, Mapping):
        return parse_campaign(json.loads(json.dumps(dict(campaign))), source or "<mapping>")
    if isinstance(campaign, (str, Path)):
        return load_file(campaign)
    raise CampaignError(f"campaign: expected a campaign file path, a mapping or a CampaignSpec, "
                        f"got {type(campaign).__name__}")


def run_campaign(campaign, out=None, *, workers: int | None = None, width: int | None = None,
                 limit: int | None = None, resume: bool = False, ray: str | None = None, progress: bool | None = None,
                 stop: StopFlag | None = None) -> CampaignReport:
    """Run a campaign (anything :func:`load_campaign` takes) into ``out/results.sqlite``, as
    ``twin campaign`` does (see :func:`twin.apps.campaign.run_campaign` for the arguments;
    ``progress``: True a redrawn bar on stderr, False one line per finished run on stdout, None
    the bar on a terminal); returns its report. Read the results with :func:`read_results`."""
    from twin.apps.campaign import run_campaign as _run

    return _run(load_campaign(campaign), out=out, workers=workers, width=width, limit=limit, resume=resume, ray=ray,
                progress=progress, stop=stop)


def _field(doc: dict, path: str):
    node = doc
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _row(summary: RunSummary | None, fields, **base) -> dict:
    row = dict.fromkeys(RESULT_COLUMNS)
    row.update(base)
    if summary is not None:
        fe, ie = summary.final_error, summary.initial_error
        row.update(
            experiment=summary.experiment, method=summary.method, scene=summary.scene, plant=summary.plant,
            outcome=summary.outcome, converged=summary.converged, iterations=summary.iterations,
            final_t_mm=fe.t_norm_mm, final_r_deg=fe.r_norm_deg,
            initial_t_mm=None if ie is None else ie.t_norm_mm, initial_r_deg=None if ie is None else ie.r_norm_deg,
            trajectory_length_m=summary.trajectory_length_m, trajectory_area_m2=summary.trajectory_area_m2,
            max_deviation_m=summary.max_deviation_m, condition_number_mean=summary.condition_number_mean,
            condition_number_start=summary.condition_number_start, cost_initial=summary.cost_initial,
            cost_final=summary.cost_final, violation=None if summary.violation is None else summary.violation.kind,
            wall_time_s=summary.wall_time_s, iterations_per_s=summary.iterations_per_s)
        if row["status"] is None:
            row["status"] = "incomplete" if summary.outcome == "incomplete" else "done"
    doc = summary.to_dict() if summary is not None and fields else {}
    for f in fields:
        row[f.removeprefix("configuration.")] = _field(doc, f)
    return row


def _results(path: Path, fields) -> list[dict]:
    from twin.campaign_store import DB_NAME, CampaignStore
    from twin.rundir import SUMMARY, find_run_dirs, read_summary

    if (path / DB_NAME).exists():
        with CampaignStore.open_read(path) as store:
            done = store.rows("done")
            rows = [_row(store.summary(r), fields, run_id=r["run_id"], pose=r["pose"], difficulty=r["difficulty"],
                         status="done") for r in done]
            rows += [_row(None, fields, run_id=r["run_id"], pose=r["pose"], difficulty=r["difficulty"],
                          method=r["method"], status="error", error=r["error"]) for r in store.rows("error")]
            rows += [_row(None, fields, run_id=rid, status="error", error=f"the store's row cannot be trusted: {why}")
                     for rid, why in store.invalid_rows()]
            order = {rid: i for i, rid in enumerate(store.meta().get("run_order") or [])}
        return sorted(rows, key=lambda r: order.get(r["run_id"], len(order)))
    dirs = [path] if (path / SUMMARY).is_file() else find_run_dirs(path)[0]
    rows = []
    for d in dirs:
        try:
            rows.append(_row(read_summary(d), fields, run_id=d.name))
        except RecordError as exc:
            rows.append(_row(None, fields, run_id=d.name, status="error", error=str(exc)))
    return rows


def read_results(path, *, fields=(), frame: bool | None = None):
    """The results under ``path`` as rows, one per run: a campaign directory (its
    ``results.sqlite``: finished runs in the campaign's order, then failed ones), a run directory,
    or a directory of run directories (``twin replay --out``, :func:`run` outputs).

    Args:
        fields: more columns, as dotted paths into summary.json (``"configuration.control.gain"``
            gives a column ``control.gain``; a missing field is None).
        frame: True: a pandas DataFrame (pandas required); False: a list of dicts; None: a
            DataFrame where pandas is installed, else the list.

    Returns:
        Columns :data:`RESULT_COLUMNS` then ``fields``; ``status`` is 'done', 'incomplete' (a run
        still going or killed) or 'error' (``error`` says why).

    Raises:
        FileNotFoundError: ``path`` is not a directory.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: not a directory")
    rows = _results(path, tuple(fields))
    if frame is None:
        try:
            import pandas  # noqa: F401
        except ImportError:
            frame = False
        else:
            frame = True
    if not frame:
        return rows
    import pandas as pd

    columns = list(RESULT_COLUMNS) + [f.removeprefix("configuration.") for f in fields]
    return pd.DataFrame.from_records(rows, columns=columns)


__all__ = ["Cell", "CampaignReport", "CampaignSpec", "RESULT_COLUMNS", "RunSpec", "RunSummary", "Sink", "StopFlag",
           "load_campaign", "load_run", "make_servo", "open_cell", "read_results", "run", "run_campaign"]
