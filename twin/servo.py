"""The servo loop: acquire -> feature -> L_Theta -> v -> plant -> limits -> StepRecord.

Time: image k is taken at ``k * frame_period_s``, except with a plant that settles after every
move (``plant.command == 'step'``): then at the plant's clock, which each move advances by its
duration. Every StepRecord carries the alignment of its twist with the goal's twist
(:func:`twin.metrics.twist_alignment`), a diagnostic only: the law never sees the goal pose.

The loop knows no renderer, robot or Rerun: it is handed an ``acquire`` callable, a plant, the
control law and sinks. Sinks receive ``on_start(RunInfo)``, ``on_step(StepRecord)`` for every
iteration and ``on_end(RunResult)`` exactly once, also when the run is interrupted or fails.

Outcomes:
    converged      the image error stalled and the final pose error meets the CS criterion
    local_minimum  the image error stalled elsewhere
    max_iterations the iteration budget ran out first
    violation      the plant reported a joint / workspace / collision limit (record attached)
    degenerate     L_Theta rank-deficient or non-finite: no twist was sent to the plant
    interrupted    SIGINT / SIGTERM (or a stop request) before any of the above
    error          an exception escaped, also from a sink (an output that cannot be written ends
                   the run at once): re-raised after the sinks have closed the run
"""

from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from typing import Any, Callable, Protocol

import numpy as np

from twin.control import DegenerateInteraction
from twin.metrics import converged as cs_criterion
from twin.metrics import twist_alignment
from twin.records import OUTCOMES, PoseError, RunInfo, RunResult, StepRecord  # noqa: F401 - the loop's records
from twin.validate import number, optional_number

#: Largest iteration budget.
MAX_ITERATIONS = 1_000_000
#: Shortest frame period (s): 10 kHz, far beyond any camera; the plant integrates each twist over
#: it, and shorter periods only make the steps vanish against the pose's float precision.
FRAME_PERIOD_MIN_S = 1e-4


@dataclass(frozen=True)
class LoopConfig:
    """Loop settings.

    Attributes:
        max_iterations: iteration budget.
        frame_period_s: camera frame period; the plant integrates each twist over it (1/30 s, the
            ONE X2's video rate).
        stall_window: iterations over which the best image error must improve ...
        stall_rel: ... by at least this fraction, and over which the rig must move by at least
        stall_motion_m / stall_motion_deg (net, first to last pose of the window); a run has
            stalled only when both fail -- slow but steady progress under image noise or moving
            occluders is not a stall.
        min_iterations: never stall before this many iterations.
        max_linear_mps, max_angular_dps: optional uniform twist saturation (None = off, as the
            paper's code).
        checkpoint_every: write the run's summary and trace every this many iterations while it
            goes on (0: only at the end), so that a killed run leaves what it did.
    """

    max_iterations: int = 600
    frame_period_s: float = 1.0 / 30.0
    stall_window: int = 30
    stall_rel: float = 0.01
    stall_motion_m: float = 0.002
    stall_motion_deg: float = 0.2
    min_iterations: int = 10
    max_linear_mps: float | None = None
    max_angular_dps: float | None = None
    checkpoint_every: int = 50

    def __post_init__(self):
        def put(name, v):
            object.__setattr__(self, name, v)

        put("max_iterations", number(self.max_iterations, "max_iterations", lo=1, hi=MAX_ITERATIONS, integer=True))
        put("frame_period_s", number(self.frame_period_s, "frame_period_s", lo=FRAME_PERIOD_MIN_S, hi=10.0, unit="s"))
        put("stall_window", number(self.stall_window, "stall_window", lo=0, hi=MAX_ITERATIONS, integer=True))
        put("stall_rel", number(self.stall_rel, "stall_rel", lo=0.0, hi=1.0, hi_open=True))
        put("stall_motion_m", number(self.stall_motion_m, "stall_motion_m", lo=0.0, hi=10.0, unit="m"))
        put("stall_motion_deg", number(self.stall_motion_deg, "stall_motion_deg", lo=0.0, hi=180.0, unit="deg"))
        put("min_iterations", number(self.min_iterations, "min_iterations", lo=0, hi=MAX_ITERATIONS, integer=True))
        put("max_linear_mps", optional_number(self.max_linear_mps, "max_linear_mps", lo=0.0, lo_open=True, hi=100.0,
                                              unit="m/s"))
        put("max_angular_dps", optional_number(self.max_angular_dps, "max_angular_dps", lo=0.0, lo_open=True,
                                               hi=1e4, unit="deg/s"))
        put("checkpoint_every", number(self.checkpoint_every, "checkpoint_every", lo=0, hi=MAX_ITERATIONS,
                                       integer=True))

    def to_dict(self) -> dict:
        return asdict(self)


class Plant(Protocol):
    def rig_pose(self) -> np.ndarray: ...

    def step(self, v_rig: np.ndarray, dt: float, iteration: int) -> Any: ...


class StopFlag:
    """Set by SIGINT/SIGTERM (inside :func:`stop_on_signals`) or by :meth:`set`."""

    def __init__(self):
        self._event = threading.Event()
        self.signal_name = None

    def set(self, name: str = "stop requested"):
        self.signal_name = name
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    @property
    def exit_code(self) -> int:
        """The shell's code of the stop: 128 + the signal's number (130 SIGINT, 143 SIGTERM); 0 when
        not stopped by a signal."""
        try:
            return 128 + int(signal.Signals[self.signal_name]) if self.is_set() else 0
        except KeyError:
            return 0


@contextmanager
def stop_on_signals(flag: StopFlag):
    """Route SIGINT and SIGTERM to ``flag`` for the duration (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    old = {}

    def handler(signum, frame):
        flag.set(signal.Signals(signum).name)

    for s in (signal.SIGINT, signal.SIGTERM):
        old[s] = signal.signal(s, handler)
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def saturate(v: np.ndarray, max_linear: float | None, max_angular_rad: float | None) -> np.ndarray:
    """Uniformly scale a twist so that |v| <= max_linear and |w| <= max_angular (direction kept)."""
    k = 1.0
    if max_linear is not None:
        n = np.linalg.norm(v[:3])
        if n > max_linear:
            k = min(k, max_linear / n)
    if max_angular_rad is not None:
        n = np.linalg.norm(v[3:])
        if n > max_angular_rad:
            k = min(k, max_angular_rad / n)
    return v * k


class _Stall:
    """Stall detector over a sliding window: the best cost has not improved by ``rel`` and the rig
    has not moved by ``motion_m`` / ``motion_deg`` (net) over ``window`` iterations."""

    def __init__(self, window: int, rel: float, min_iterations: int, motion_m: float = 0.0, motion_deg: float = 0.0):
        self.window, self.rel, self.min_it = window, rel, min_iterations
        self.motion_m, self.motion_rad = motion_m, np.radians(motion_deg)
        self.best = []  # running best cost after each iteration
        self.poses = []

    def update(self, cost: float, T_world_rig=None) -> bool:
        b = min(cost, self.best[-1]) if self.best else cost
        self.best.append(b)
        if T_world_rig is not None:
            self.poses.append(np.asarray(T_world_rig, float))
        n = len(self.best)
        if b == 0.0:
            return True
        if n <= max(self.window, self.min_it):
            return False
        if not b > (1.0 - self.rel) * self.best[-1 - self.window]:
            return False
        if len(self.poses) > self.window:
            A, B = self.poses[-1 - self.window], self.poses[-1]
            dt = np.linalg.norm(B[:3, 3] - A[:3, 3])
            c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
            if dt >= self.motion_m or np.arccos(c) >= self.motion_rad:
                return False
        return True


def run_loop(
    acquire: Callable[[int, float], list],
    plant: Plant,
    servo,
    T_world_desired: np.ndarray,
    config: LoopConfig,
    sinks=(),
    info: RunInfo | None = None,
    stop: StopFlag | None = None,
    needs_ranges: bool = False,
) -> RunResult:
    """Run the closed loop until an outcome is reached.

    Args:
        acquire: ``acquire(iteration, time_s) -> [LensImage c1, LensImage c2]`` at the plant's
            current state.
        plant: moves the rig (``step(v_rig, dt, iteration)`` returns an object with
            ``T_world_rig``, ``violation`` (a :class:`twin.records.Violation` or None), ``q`` and
            ``margins``, optionally ``v_applied`` and ``duration``); a plant with ``command ==
            'step'`` also gives the clock (``time``); ``would_have_stopped`` (optional): the
            limits-off crossing, recorded in the result.
        servo: the control law with its desired acquisition: ``servo.step(images, ranges)``.
        T_world_desired: desired rig pose (for the pose-error metrics only: the law never sees it).
        config: :class:`LoopConfig`.
        sinks: objects with on_start / on_step / on_end.
        info: passed to ``on_start``.
        stop: a :class:`StopFlag`, checked every iteration.
        needs_ranges: hand the servo the acquisition's range maps (else None).
    """
    stop = stop or StopFlag()
    stall = _Stall(config.stall_window, config.stall_rel, config.min_iterations,
                   config.stall_motion_m, config.stall_motion_deg)
    totals = {"acquire": 0.0, "control": 0.0, "plant": 0.0, "sinks": 0.0}
    sub = {}  # sub-stages in s: acquire/<k> from acquire.last_timings_ms, control/<k> from the ControlStep
    t0 = time.perf_counter()
    outcome, reason, violation = "max_iterations", f"no stop rule met within {config.max_iterations} iterations", None
    it = 0
    T = np.asarray(plant.rig_pose(), dtype=float)
    stepped = getattr(plant, "command", "velocity") == "step"
    failure = None
    try:
        if info is not None:
            for s in sinks:
                s.on_start(info)
        for it in range(config.max_iterations):
            if stop.is_set():
                outcome, reason = "interrupted", f"interrupted by {stop.signal_name}"
                break
            time_s = float(plant.time) if stepped else it * config.frame_period_s
            T = np.asarray(plant.rig_pose(), dtype=float)
            ta = time.perf_counter()
            acq = acquire(it, time_s)
            tb = time.perf_counter()
            _add_sub_stages(sub, "acquire", getattr(acquire, "last_timings_ms", None))
            images = [a.image for a in acq]
            err = PoseError.between(T, T_world_desired)
            degenerate, extra = None, {}
            try:
                rng = [a.range_m for a in acq] if needs_ranges else None
                exclude = [a.robot_mask for a in acq]
                terms = [a.terms for a in acq if getattr(a, "terms", None) is not None]
                if terms:                                  # the lenses' shares, computed where they were rendered
                    cs = servo.step_terms(terms)
                elif any(m is not None for m in exclude):  # the robot's own links: left out of s and L
                    cs = servo.step(images, rng, exclude=exclude)
                else:
                    cs = servo.step(images, rng)
                v = saturate(cs.v_rig, config.max_linear_mps,
                             None if config.max_angular_dps is None else np.radians(config.max_angular_dps))
                cost, cond = cs.cost, cs.cond
                extra = dict(getattr(cs, "extra", None) or {})
                _add_sub_stages(sub, "control", getattr(cs, "timings_ms", None))
            except DegenerateInteraction as exc:
                degenerate = str(exc)
                v, cost, cond = np.zeros(6), float("nan"), float("inf")
            tc = time.perf_counter()
            res = None
            if degenerate is None:
                if not np.all(np.isfinite(v)):  # never reaches the plant
                    degenerate, v = "non-finite twist", np.zeros(6)
                else:
                    res = plant.step(v, config.frame_period_s, it)
            td = time.perf_counter()
            viol = None if res is None else getattr(res, "violation", None)
            cos_t, cos_r = twist_alignment(v, T, T_world_desired)
            v_applied = None if res is None else getattr(res, "v_applied", None)
            rec = StepRecord(
                iteration=it, time_s=time_s, T_world_rig=T, error=err, cost=cost, cond=cond, v_rig=np.asarray(v, float),
                images=images, q=None if res is None else _tolist(getattr(res, "q", None)),
                margins={} if res is None else dict(getattr(res, "margins", {}) or {}),
                violation=viol,
                timings_ms={"acquire": 1e3 * (tb - ta), "control": 1e3 * (tc - tb), "plant": 1e3 * (td - tc)},
                extra=extra, alignment_t=cos_t, alignment_r=cos_r,
                v_applied=None if v_applied is None else np.asarray(v_applied, float),
                move_s=None if res is None else getattr(res, "duration", None),
            )
            for s in sinks:
                s.on_step(rec)
            te = time.perf_counter()
            for k, dtk in (("acquire", tb - ta), ("control", tc - tb), ("plant", td - tc), ("sinks", te - td)):
                totals[k] += dtk
            if degenerate is not None:
                outcome, reason = "degenerate", degenerate
                it += 1
                break
            if viol is not None:
                outcome, violation, reason = "violation", viol, viol.message()
                it += 1
                break
            if stall.update(cost, plant.rig_pose()):
                ok = cs_criterion(PoseError.between(np.asarray(plant.rig_pose()), T_world_desired))
                outcome = "converged" if ok else "local_minimum"
                reason = (f"stalled: image error improved < {100 * config.stall_rel:g}% and the rig moved < "
                          f"{1e3 * config.stall_motion_m:g} mm / {config.stall_motion_deg:g} deg over "
                          f"{config.stall_window} iterations")
                it += 1
                break
        else:
            it = config.max_iterations
    except KeyboardInterrupt:
        outcome, reason = "interrupted", "interrupted by KeyboardInterrupt"
    except BaseException as exc:
        outcome, reason = "error", f"{type(exc).__name__}: {exc}"
        failure = exc
        raise
    finally:
        T_final = np.asarray(plant.rig_pose(), dtype=float)
        final = PoseError.between(T_final, T_world_desired)
        n = max(it, 1)
        crossing = getattr(plant, "would_have_stopped", None)
        result = RunResult(
            outcome=outcome, iterations=it, T_world_final=T_final, final_error=final, converged=cs_criterion(final),
            violation=violation, reason=reason, wall_time_s=time.perf_counter() - t0,
            timings_ms={k: 1e3 * v / n for k, v in {**totals, **sub}.items()},
            would_have_stopped=None if crossing is None else crossing.to_dict(),
        )
        first = None
        for s in sinks:                 # every sink closes its outputs, even if another one fails ...
            try:
                s.on_end(result)
            except BaseException as exc:  # noqa: BLE001 - re-raised below, after the others
                first = first or exc
                if result.outcome != "error":   # ... and the later ones (the summary) say it did
                    result = replace(result, outcome="error", reason=f"{type(exc).__name__}: {exc}")
        if first is not None and failure is None:
            raise first
    return result


def _add_sub_stages(totals_s: dict, stage: str, timings_ms) -> None:
    """Accumulate an optional {name: ms} of one iteration into totals_s['<stage>/<name>'] (s)."""
    for k, ms in (timings_ms or {}).items():
        key = f"{stage}/{k}"
        totals_s[key] = totals_s.get(key, 0.0) + 1e-3 * ms


def _tolist(q):
    return None if q is None else [float(x) for x in np.asarray(q).ravel()]
