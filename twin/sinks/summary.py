"""summary.json, trace.npz and key acquisitions of one run (layout: :mod:`twin.rundir`).

``summary.json`` is a :class:`twin.records.RunSummary`: written at the end of every run (also an
interrupted or failed one) and, every ``checkpoint_every`` iterations while it goes on, as a
checkpoint with outcome 'incomplete' together with the trace so far -- so a run killed at any
moment leaves a valid summary and trace of what it did. ``trace.npz``: per-iteration arrays
(iteration, time_s, T_world_rig, q, cost, cond, v_rig, err_t_mm, err_r_deg, alignment_t,
alignment_r (cosines of v_rig with the goal's twist), v_applied (the twist the plant applied),
move_s (step moves' durations, ``plant.command: step``) and every safety margin as
``margin/<name>``). ``images/``: desired, initial and final acquisitions (PNG, 8-bit).
"""

from __future__ import annotations

import time

import numpy as np

from twin.metrics import max_deviation, trajectory_area, trajectory_length
from twin.records import PoseError, RunSummary
from twin.rundir import make_dir, write_images, write_summary, write_trace
from twin.sinks import Sink


def versions() -> dict:
    """Versions of the packages a run's numbers depend on."""
    from importlib.metadata import PackageNotFoundError, version

    import twin

    out = {}
    for dist in ("numpy", "pybullet", "rerun-sdk", "scipy", "opencv-python-headless"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    out["twin"] = twin.__version__
    return out


def _finite_or_none(x):
    x = float(x)
    return x if np.isfinite(x) else None


def alignment_summary(cos_t, cos_r) -> dict | None:
    """``{start, mean, end}`` of the per-iteration alignment cosines, each ``{t, r}`` (None where
    undefined: a zero twist part; the mean over the iterations where it is defined)."""
    t, r = np.asarray(cos_t, float), np.asarray(cos_r, float)
    if not t.size:
        return None

    def mean(a):
        a = a[np.isfinite(a)]
        return float(a.mean()) if a.size else None

    return {"start": {"t": _finite_or_none(t[0]), "r": _finite_or_none(r[0])},
            "mean": {"t": mean(t), "r": mean(r)},
            "end": {"t": _finite_or_none(t[-1]), "r": _finite_or_none(r[-1])}}


def move_summary(durations) -> dict | None:
    """``{mean, max, total}`` of the step moves' durations (s), None without step moves."""
    d = np.array([x for x in durations if x is not None], float)
    if not d.size:
        return None
    return {"mean": float(d.mean()), "max": float(d.max()), "total": float(d.sum())}


class SummarySink(Sink):
    """Collects the run and writes ``summary.json``, ``trace.npz`` and ``images/`` into ``out_dir``.

    Args:
        out_dir: the run directory (made if needed).
        header: experiment, method, plant, scene and paper of the run.
        checkpoint_every: write a checkpoint every this many iterations (0: only at the end).
    """

    def __init__(self, out_dir, header: dict, checkpoint_every: int = 0):
        self.out_dir = make_dir(out_dir)
        self.header = dict(header)
        self.checkpoint_every = int(checkpoint_every)
        self.info = None
        self.rows = []
        self.margin_keys = []
        self.last_images = None
        self.summary: RunSummary | None = None
        self._versions = versions()
        self._t0 = time.perf_counter()

    def on_start(self, info):
        self.info = info
        self._t0 = time.perf_counter()
        write_images(self.out_dir, "desired", info.desired_images)

    def on_step(self, r):
        if not self.rows:
            write_images(self.out_dir, "initial", r.images)
        self.last_images = r.images
        for k in r.margins:
            if k not in self.margin_keys:
                self.margin_keys.append(k)
        self.rows.append(r)
        n = len(self.rows)
        if self.checkpoint_every and n % self.checkpoint_every == 0 and r.violation is None:
            T = np.asarray(r.T_world_rig)
            self._write(self._summary("incomplete", f"checkpoint after {n} iterations (the run goes on)", n, T,
                                      r.error, None, time.perf_counter() - self._t0, {}, r.extra))

    def _trace(self):
        rows = self.rows
        n = len(rows)
        arr = {
            "iteration": np.array([r.iteration for r in rows], dtype=np.int64),
            "time_s": np.array([r.time_s for r in rows]),
            "T_world_rig": np.array([r.T_world_rig for r in rows]).reshape(n, 4, 4),
            "cost": np.array([r.cost for r in rows]),
            "cond": np.array([r.cond for r in rows]),
            "v_rig": np.array([r.v_rig for r in rows]).reshape(n, 6),
            "err_t_mm": np.array([r.error.t_mm for r in rows]).reshape(n, 3),
            "err_r_deg": np.array([r.error.r_deg for r in rows]).reshape(n, 3),
            "alignment_t": np.array([r.alignment_t for r in rows], dtype=float),
            "alignment_r": np.array([r.alignment_r for r in rows], dtype=float),
        }
        if any(r.v_applied is not None for r in rows):
            arr["v_applied"] = np.array([r.v_applied if r.v_applied is not None else [np.nan] * 6 for r in rows],
                                        dtype=float).reshape(n, 6)
        if any(r.move_s is not None for r in rows):
            arr["move_s"] = np.array([np.nan if r.move_s is None else r.move_s for r in rows], dtype=float)
        if any(r.q is not None for r in rows):
            arr["q"] = np.array([r.q if r.q is not None else [np.nan] * 6 for r in rows], dtype=float)
        for k in self.margin_keys:
            vals = [r.margins.get(k) for r in rows]
            if all(isinstance(v, (int, float, type(None))) for v in vals):
                arr[f"margin/{k}"] = np.array([np.nan if v is None else v for v in vals], dtype=float)
            else:  # names: the closest pair ("a|b"), joint, link, object, bound
                arr[f"margin/{k}"] = np.array(
                    ["|".join(map(str, v)) if isinstance(v, (list, tuple)) else ("" if v is None else str(v)) for v in vals],
                    dtype=str)
        extra_keys = sorted({k for r in rows for k, v in r.extra.items() if isinstance(v, (int, float))})
        for k in extra_keys:
            arr[f"extra/{k}"] = np.array([float(r.extra.get(k, np.nan)) for r in rows])
        return arr

    def _summary(self, outcome, reason, iterations, T_final, final_error: PoseError, violation, wall_time_s,
                 timings_ms, extra, would_have_stopped=None) -> RunSummary:
        from twin.metrics import converged

        info = self.info
        rows = self.rows
        path = [r.T_world_rig[:3, 3] for r in rows] + [np.asarray(T_final)[:3, 3]]
        start = info.T_world_start[:3, 3] if info else path[0]
        goal = info.T_world_desired[:3, 3] if info else path[-1]
        conds = np.array([r.cond for r in rows if np.isfinite(r.cond)])
        h = self.header
        return RunSummary(
            experiment=h["experiment"], method=h["method"], plant=h["plant"], scene=h["scene"], paper=h.get("paper"),
            outcome=outcome, reason=reason, converged=bool(converged(final_error)) and outcome != "incomplete",
            iterations=int(iterations), final_error=final_error,
            initial_error=PoseError.between(info.T_world_start, info.T_world_desired) if info else None,
            trajectory_length_m=trajectory_length(path), trajectory_area_m2=trajectory_area(path, start, goal),
            max_deviation_m=max_deviation(path, start, goal),
            condition_number_mean=_finite_or_none(conds.mean()) if conds.size else None,
            condition_number_start=_finite_or_none(rows[0].cond) if rows else None,
            cost_initial=_finite_or_none(rows[0].cost) if rows else None,
            cost_final=_finite_or_none(rows[-1].cost) if rows else None,
            violation=violation, wall_time_s=float(wall_time_s),
            iterations_per_s=(iterations / wall_time_s) if wall_time_s > 0 else None, timings_ms=timings_ms,
            T_world_desired=info.T_world_desired if info else None, T_world_start=info.T_world_start if info else None,
            T_world_final=np.asarray(T_final, float), q_desired=info.q_desired if info else None,
            q_start=info.q_start if info else None, configuration=info.config if info else None,
            versions=self._versions, extra_final=dict(extra) if extra else None,
            alignment=alignment_summary([r.alignment_t for r in rows], [r.alignment_r for r in rows]),
            move_s=move_summary([r.move_s for r in rows]), would_have_stopped=would_have_stopped)

    def _write(self, summary: RunSummary) -> None:
        if self.rows:
            write_trace(self.out_dir, self._trace())
        write_summary(self.out_dir, summary)
        self.summary = summary

    def on_end(self, result):
        s = self._summary(result.outcome, result.reason, result.iterations, result.T_world_final, result.final_error,
                          result.violation, result.wall_time_s, result.timings_ms,
                          self.rows[-1].extra if self.rows else None, getattr(result, "would_have_stopped", None))
        if self.rows:
            write_images(self.out_dir, "final", self.last_images)
        self._write(s)
