"""summary.json, trace.npz and key acquisitions of one run.

``summary.json`` (always written, also for interrupted or failed runs; atomically):
    experiment, method, plant, scene, outcome, reason, converged (CS criterion), iterations,
    final_error {t_mm[3], r_deg[3], t_norm_mm, r_norm_deg}, initial_error (same form),
    trajectory_length_m, trajectory_area_m2, max_deviation_m, condition_number_mean,
    condition_number_start, violation (null or the record), wall_time_s, iterations_per_s,
    timings_ms (per-iteration means by stage), configuration (everything resolved), versions.
``trace.npz``: per-iteration arrays (iteration, time_s, T_world_rig, q, cost, cond, v_rig,
    err_t_mm, err_r_deg and every safety margin) for failure analysis.
``images/``: desired, initial and final acquisitions (PNG, 8-bit).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from twin.metrics import error_dict, max_deviation, trajectory_area, trajectory_length
from twin.sinks import Sink


def versions() -> dict:
    out = {}
    for mod in ("numpy", "pybullet", "rerun", "scipy", "cv2"):
        try:
            if mod == "pybullet":
                from importlib.metadata import version

                out[mod] = version("pybullet")
            elif mod == "rerun":
                from importlib.metadata import version

                out["rerun-sdk"] = version("rerun-sdk")
            else:
                out[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing package is reported, not fatal
            out[mod if mod != "rerun" else "rerun-sdk"] = None
    import twin

    out["twin"] = twin.__version__
    return out


def write_json_atomic(path: Path, doc) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=json_default, allow_nan=True))
    os.replace(tmp, path)


def json_default(o):
    """``json.dumps(default=...)`` for numpy values."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _finite_or_none(x):
    x = float(x)
    return x if np.isfinite(x) else None


def _png(path: Path, images) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.hstack([np.clip(np.asarray(i), 0, 255).astype(np.uint8) for i in images]))


class SummarySink(Sink):
    """Collects the run and writes ``summary.json``, ``trace.npz`` and ``images/`` into ``out_dir``."""

    def __init__(self, out_dir, header: dict):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.header = dict(header)
        self.info = None
        self.rows = []
        self.margin_keys = []
        self.first_images = None
        self.last_images = None
        self.summary = None

    def on_start(self, info):
        self.info = info
        _png(self.out_dir / "images" / "desired.png", info.desired_images)

    def on_step(self, r):
        if self.first_images is None:
            self.first_images = r.images
            _png(self.out_dir / "images" / "initial.png", r.images)
        self.last_images = r.images
        for k in r.margins:
            if k not in self.margin_keys:
                self.margin_keys.append(k)
        self.rows.append(r)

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
            "err_t_mm": np.array([r.error["t_mm"] for r in rows]).reshape(n, 3),
            "err_r_deg": np.array([r.error["r_deg"] for r in rows]).reshape(n, 3),
        }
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
        return arr

    def on_end(self, result):
        info = self.info
        rows = self.rows
        path = [r.T_world_rig[:3, 3] for r in rows] + [result.T_world_final[:3, 3]]
        start = info.T_world_start[:3, 3] if info else path[0]
        goal = info.T_world_desired[:3, 3] if info else path[-1]
        conds = np.array([r.cond for r in rows if np.isfinite(r.cond)])
        initial = error_dict(info.T_world_start, info.T_world_desired) if info else None
        s = dict(self.header)
        s.update(
            outcome=result.outcome,
            reason=result.reason,
            converged=bool(result.converged),
            iterations=int(result.iterations),
            final_error=result.final_error,
            initial_error=initial,
            trajectory_length_m=trajectory_length(path),
            trajectory_area_m2=trajectory_area(path, start, goal),
            max_deviation_m=max_deviation(path, start, goal),
            condition_number_mean=_finite_or_none(conds.mean()) if conds.size else None,
            condition_number_start=_finite_or_none(rows[0].cond) if rows else None,
            cost_initial=_finite_or_none(rows[0].cost) if rows else None,
            cost_final=_finite_or_none(rows[-1].cost) if rows else None,
            violation=result.violation,
            wall_time_s=result.wall_time_s,
            iterations_per_s=(result.iterations / result.wall_time_s) if result.wall_time_s > 0 else None,
            timings_ms=result.timings_ms,
            T_world_desired=info.T_world_desired if info else None,
            T_world_start=info.T_world_start if info else None,
            T_world_final=result.T_world_final,
            q_desired=info.q_desired if info else None,
            q_start=info.q_start if info else None,
            configuration=info.config if info else None,
            versions=versions(),
        )
        if rows:
            np.savez_compressed(self.out_dir / "trace.npz", **self._trace())
            _png(self.out_dir / "images" / "final.png", self.last_images)
        write_json_atomic(self.out_dir / "summary.json", s)
        self.summary = s
