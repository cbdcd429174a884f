"""Execute one (run spec, method) pair: open the cell, run the loop, write the run directory.

Output directory per run (:mod:`twin.rundir`): ``summary.json``, ``trace.npz``, ``images/`` and
``recording.rrd``. The directory is owned for the run (a second writer is refused with the
holder's pid) and cleared of an earlier run's files first.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict
from pathlib import Path

import numpy as np

from twin import methods
from twin.cell import open_cell
from twin.records import RunInfo, RunSummary
from twin.rundir import LOCK, RECORDING, own_run_dir
from twin.runfile import RunSpec
from twin.servo import StopFlag, run_loop
from twin.validate import InputError
from twin.sinks.progress import ProgressSink
from twin.sinks.summary import SummarySink
from twin.threads import one_blas_thread


def executed_doc(spec: RunSpec) -> dict:
    """The run file of what ran: the spec's document without its unknowns (``uncertain``, and the
    ``cell`` file that declares the shared ones), which a single run does not use -- so that it
    reads back anywhere (``twin analyze --counterfactual`` re-runs it)."""
    doc = spec.to_doc()
    doc.pop("uncertain", None)
    doc.pop("cell", None)
    return doc


def run_configuration(spec: RunSpec, method: str, cell, servo) -> dict:
    """Every resolved setting of a run, as its summary records it; ``run``: the run file as
    resolved (:meth:`RunSpec.to_doc`, the unknowns' values in place), from which the run can be
    run again (``twin analyze --counterfactual``)."""
    return {
        "run_file": spec.source,
        "experiment": spec.experiment,
        "method": method,
        "method_options": dataclasses.asdict(spec.method_options[method]) if method in spec.method_options else {},
        "width": spec.camera.width,
        "calibration": cell.rig.to_dict(),
        "feature": spec.feature.to_dict(),
        "control": spec.control.to_dict(),
        "loop": spec.loop.to_dict(),
        "plant": asdict(spec.plant),
        "displacement": asdict(spec.displacement),
        "world": cell.describe,
        "events": [asdict(e) for e in spec.events],
        "sensor": cell.sensor.describe(),
        "seed": spec.seed,
        "n_pixels": getattr(getattr(servo, "feature", None), "n_pixels", None),
        "run": executed_doc(spec),
    }


def run_view(cell, scene: bool = True) -> dict:
    """What a 3D view of the run can show (:attr:`twin.records.RunInfo.view`): ``robot``, the
    robot model (arm runs, else None); ``scene``, the scene's meshes and people
    (:meth:`twin.cell.Cell.scene_view`; None unless ``scene``: reading the textures for their
    colours takes 0.1-0.6 s); ``T_rig_lenses``, the lens poses in the rig frame."""
    return {"robot": cell.view, "scene": cell.scene_view() if scene else None,
            "T_rig_lenses": [np.asarray(T, float) for T in cell.rig.T_flange_camera]}


def execute(spec: RunSpec, method: str, out_dir, record: bool = True, stop: StopFlag | None = None,
            progress: bool | None = None, render_workers: int = 0, sinks=()) -> RunSummary:
    """Run ``method`` of ``spec`` into ``out_dir``; returns its :class:`RunSummary` (also written to
    ``out_dir/summary.json``).

    ``render_workers=2`` renders the two lenses in two worker processes: the same trajectory as one
    process (the renderer pins TinyRenderer's call parity: :mod:`twin.world.renderer`). ``sinks``:
    more sinks (:class:`twin.sinks.Sink`), called after the recording's and the summary's. BLAS runs on
    one thread meanwhile (:func:`twin.threads.one_blas_thread`).

    Raises:
        RunDirBusy: another process writes ``out_dir``.
        OutputError: an output cannot be written (the summary then says ``error`` and why, if it
            could be written)."""
    lock = own_run_dir(out_dir)
    fresh = lock.made
    try:
        with one_blas_thread():
            return _execute(spec, method, Path(out_dir), fresh, record, stop, progress, render_workers, sinks)
    finally:
        lock.release()


def _execute(spec, method, out_dir, fresh, record, stop, progress, render_workers, sinks) -> RunSummary:
    m = methods.get(method)
    options = spec.method_options.get(method) or methods.make_options(m)
    # Without a recording (or sinks of the caller's) nobody looks at the lens a one-lens method does not
    # use: skip rendering it (1/3 less time). Not with auto-exposure, which meters both lenses (the
    # trajectory must not change).
    skip = not record and not sinks and not spec.sensor.auto_exposure
    try:
        cell = open_cell(spec, lenses=tuple(m.lenses) if skip else (0, 1), workers=render_workers,
                         with_range=m.needs_ranges)
    except InputError:              # refused before anything was written: leave no empty directory behind
        if fresh and all(p.name == LOCK for p in out_dir.iterdir()):
            (out_dir / LOCK).unlink(missing_ok=True)
            out_dir.rmdir()
        raise
    with cell:
        servo = m.build(cell.rig.cameras, cell.rig.T_flange_camera, cell.desired_images, spec.feature, spec.control,
                        options, cell.desired_ranges)
        if cell.offload(servo, m.needs_ranges):     # render workers also do each lens's sensor and L
            cell.describe["lens_work_in_render_workers"] = True
        header = {"experiment": spec.experiment, "method": method, "plant": spec.plant.kind, "scene": spec.scene.name,
                  "paper": spec.paper.get(method)}
        summary = SummarySink(out_dir, header, checkpoint_every=spec.loop.checkpoint_every)
        extra, sinks = list(sinks), []
        view = run_view(cell, scene=record)
        if record:     # before the summary: its segment (and at the end the joined file) is on disk first
            from twin.sinks.rerun_sink import RerunSink

            sinks.append(RerunSink(out_dir / RECORDING, name=f"{spec.experiment}-{method}",
                                   checkpoint_every=spec.loop.checkpoint_every))
        sinks.append(summary)
        sinks += extra
        sinks.append(ProgressSink(f"{spec.experiment} {method}", spec.loop.max_iterations, force=progress))
        info = RunInfo(T_world_desired=cell.T_world_desired, T_world_start=cell.T_world_start,
                       desired_images=cell.desired_images, config=run_configuration(spec, method, cell, servo),
                       q_desired=cell.q_desired, q_start=cell.q_start, view=view)

        def acquire(iteration, time_s):
            out = cell.acquire(iteration, time_s)
            acquire.last_timings_ms = cell.last_timings_ms
            return out

        run_loop(acquire, cell.plant, servo, cell.T_world_desired, spec.loop, sinks=sinks, info=info, stop=stop,
                 needs_ranges=m.needs_ranges)
        return summary.summary
