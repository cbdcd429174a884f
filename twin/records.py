"""The records the twin's floors hand each other, with one schema each.

* :class:`LensImage` -- one lens's acquisition (renderers and the analytic world produce it).
* :class:`PoseError` -- the current rig pose in the desired rig frame, as the paper reports it.
* :class:`Violation` -- a limit the plant hit (the run stops there); :meth:`Violation.message`
  is the one sentence every report and log uses for it.
* :class:`StepRecord`, :class:`RunInfo`, :class:`RunResult` -- what the servo loop gives its sinks.
* :class:`RunSummary` -- ``summary.json`` of a run (format :data:`RUN_FORMAT`), written by the
  summary sink through :mod:`twin.rundir` and read back by replay tables, campaigns and analyses.

Nothing here knows how a record is produced; everything is plain numpy and Python.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twin.fmt import margin_mm, mm, num, sig

#: Format tag of summary.json; bump the number when a field changes meaning or is removed.
RUN_FORMAT = "twin-run/1"

#: How a run ends (see twin.servo); 'incomplete' is a checkpoint written while a run is going.
OUTCOMES = ("converged", "local_minimum", "max_iterations", "violation", "degenerate", "interrupted", "error",
            "incomplete")

VIOLATION_KINDS = ("joint_limit", "workspace", "self_collision", "collision")

#: The classes of a finished run (:func:`outcome_class`).
OUTCOME_CLASSES = ("converged", "violation", "local_minimum", "max_iterations", "degenerate")
#: Class -> the paper's outcome groups: converged; violation; failed without a limit.
OUTCOME_GROUP = {"converged": "converged", "violation": "violation", "local_minimum": "failed",
                 "max_iterations": "failed", "degenerate": "failed"}
#: The paper's reported outcomes -> the same groups ('diverged' and 'local_minimum': failed).
PAPER_OUTCOME_GROUP = {"converged": "converged", "violation": "violation", "local_minimum": "failed",
                       "diverged": "failed"}


def outcome_class(outcome: str, converged: bool) -> str:
    """The class of a finished run from its servo ``outcome`` and ``converged`` (the paper's CS
    criterion on the final pose: < 1 cm and < 1 deg).

    A violation is a violation, whatever the final pose. Otherwise CS decides: a run whose final
    pose meets CS is 'converged' however it stopped (also 'max_iterations' or 'degenerate'), and
    one that does not keeps how it stopped ('local_minimum', 'max_iterations', 'degenerate'; an
    outcome 'converged' without CS, which the servo never writes, counts as 'local_minimum').
    Unfinished outcomes ('interrupted', 'error', 'incomplete') are returned unchanged: no class.
    """
    if outcome == "violation":
        return "violation"
    if converged:
        return "converged"
    return "local_minimum" if outcome == "converged" else outcome


class RecordError(ValueError):
    """A record (summary.json, a campaign row) does not follow its schema."""


# ---------------------------------------------------------------------------------- acquisition
@dataclass(frozen=True)
class LensImage:
    """One lens's acquisition.

    Attributes:
        image: (H, W) float32 grey levels 0-255 (0 where there is no content).
        mask: (H, W) bool validity mask (the 191 deg circle minus the border where the image has
            content), or None when the producer does not know it.
        range_m: (H, W) float32 distance from the lens centre to the surface along each pixel's
            ray (m), NaN where no surface was hit; None unless requested.
        robot_mask: (H, W) bool, True where the robot's own links are seen (None unless requested).
        terms: the lens's share of the control law's normal equations
            (:class:`twin.control.LensTerms`) when the process that rendered the lens computed it
            (:meth:`twin.cell.Cell.offload`), else None.
    """

    image: np.ndarray
    mask: np.ndarray | None
    range_m: np.ndarray | None = None
    robot_mask: np.ndarray | None = None
    terms: Any = None

    @classmethod
    def blank(cls, camera) -> "LensImage":
        """A lens that is not acquired: zeros, no valid pixel."""
        z = np.zeros((camera.height, camera.width), np.float32)
        return cls(z, np.zeros(z.shape, bool), None)


# ---------------------------------------------------------------------------------- pose error
@dataclass(frozen=True)
class PoseError:
    """The current rig pose expressed in the desired rig frame (zero at convergence).

    Attributes:
        t_mm: translation (mm), 3 components.
        r_deg: rotation theta*u (deg), 3 components.
        t_norm_mm, r_norm_deg: their norms.
    """

    t_mm: tuple
    r_deg: tuple
    t_norm_mm: float
    r_norm_deg: float

    @classmethod
    def between(cls, T_world_current, T_world_desired) -> "PoseError":
        from twin.geometry import pose_error

        t, r = pose_error(T_world_current, T_world_desired)
        return cls(tuple(float(x) for x in 1000 * t), tuple(float(x) for x in r),
                   float(1000 * np.linalg.norm(t)), float(np.linalg.norm(r)))

    def to_dict(self) -> dict:
        return {"t_mm": list(self.t_mm), "r_deg": list(self.r_deg), "t_norm_mm": self.t_norm_mm,
                "r_norm_deg": self.r_norm_deg}

    @classmethod
    def from_dict(cls, d) -> "PoseError":
        try:
            t = tuple(float(x) for x in d["t_mm"])
            r = tuple(float(x) for x in d["r_deg"])
            if len(t) != 3 or len(r) != 3:
                raise ValueError("3 components each")
            tn = float(d.get("t_norm_mm", math.sqrt(sum(x * x for x in t))))
            rn = float(d.get("r_norm_deg", math.sqrt(sum(x * x for x in r))))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RecordError(f"pose error: expected {{t_mm: [3], r_deg: [3], t_norm_mm, r_norm_deg}} ({exc})") from None
        return cls(t, r, tn, rn)

    def words(self) -> str:
        return f"{num(self.t_norm_mm)} mm / {num(self.r_norm_deg, '.2f')}°"


# ---------------------------------------------------------------------------------- violation
@dataclass(frozen=True)
class Violation:
    """A limit violation: the run stops here.

    Attributes:
        kind: one of :data:`VIOLATION_KINDS`.
        iteration: servo iteration (camera frame) during which it happened.
        time: plant time (s) of the substep that detected it.
        detail: kind-specific facts (see :func:`violation_sentence` for the keys of each kind).
        q: joint positions (rad) at detection, None for the free-flying plant.
        T_world_flange: the rig pose at detection, 4x4 nested list.
    """

    kind: str
    iteration: int
    time: float
    detail: dict
    q: list | None
    T_world_flange: list

    @classmethod
    def cell_box(cls, p_world, lo, hi, iteration: int, time: float, q=None, T_world_flange=None) -> "Violation | None":
        """The ``workspace`` violation of a rig origin outside the box [lo, hi], or None inside."""
        margin, face = cell_box_margin(p_world, lo, hi)
        if margin >= 0:
            return None
        k = "xyz".index(face[0])
        limit = float(lo[k] if face.endswith("min") else hi[k])
        p = [float(x) for x in p_world]
        return cls(kind="workspace", iteration=int(iteration), time=float(time),
                   detail={"bound": f"cell_box_{face}", "value": p[k], "limit": limit, "by": -margin, "rig_origin": p},
                   q=q, T_world_flange=T_world_flange)

    def to_dict(self) -> dict:
        """A JSON-ready dict (floats, lists, strings)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d) -> "Violation":
        """The record of ``to_dict``; raises RecordError when a field is missing or malformed."""
        try:
            kind = d["kind"]
            if kind not in VIOLATION_KINDS:
                raise ValueError(f"kind {kind!r} is not one of {', '.join(VIOLATION_KINDS)}")
            detail = d["detail"]
            if not isinstance(detail, dict):
                raise ValueError("detail is not a mapping")
            q = d.get("q")
            q = None if q is None else [float(x) for x in q]
            T = d.get("T_world_flange")
            if T is not None and np.asarray(T, float).shape != (4, 4):
                raise ValueError("T_world_flange is not 4x4")
            return cls(kind, int(d["iteration"]), float(d.get("time", 0.0)), detail, q,
                       None if T is None else np.asarray(T, float).tolist())
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RecordError(f"violation record: {exc}") from None

    def message(self) -> str:
        """One sentence: what was hit, by how much (without the iteration)."""
        return violation_sentence(self.to_dict())


def cell_box_margin(p_world, lo, hi) -> tuple[float, str | None]:
    """Signed distance of a point to the nearest face of a box (m; negative outside) and that face
    (``x_min`` ... ``z_max``); ``(inf, None)`` when there is no box."""
    if lo is None:
        return math.inf, None
    px, py, pz = (float(v) for v in p_world)
    m = (px - lo[0], py - lo[1], pz - lo[2], hi[0] - px, hi[1] - py, hi[2] - pz)
    k = min(range(6), key=m.__getitem__)
    return float(m[k]), ("x_min", "y_min", "z_min", "x_max", "y_max", "z_max")[k]


def violation_sentence(v: dict) -> str:
    """A violation record (a dict, possibly malformed) as one sentence, e.g. 'self-collision between
    link_2 and camera_body (distance 3.9 mm, margin 5 mm)'. An unknown kind or missing keys give the
    raw detail instead; never raises."""
    d = v.get("detail") if isinstance(v, dict) else None
    kind = v.get("kind") if isinstance(v, dict) else None
    dd = d if isinstance(d, dict) else {}
    try:
        if kind == "joint_limit":
            return (f"joint limit: {dd['joint']} at {num(dd['value_deg'])}° ({dd.get('bound', '?')} limit "
                    f"{num(dd['limit_deg'])}°, margin {num(dd.get('margin_deg'), 'g')}°)")
        if kind == "workspace":
            b = str(dd.get("bound"))
            if b == "manipulability":
                return (f"workspace: manipulability {sig(dd['value'], 2)} < {sig(dd['limit'], 2)} "
                        f"(the arm is near a singularity)")
            if b.startswith("cell_box_"):
                face = b[len("cell_box_"):]
                return (f"workspace: rig left the cell box at {face} by {mm(dd['by'])} "
                        f"({face[0]} = {num(dd['value'], '.3f')} m, bound {num(dd['limit'], '.3f')} m)")
            if b == "ik_unreachable":
                return (f"workspace: a step's target is out of the arm's reach (IK residual {num(dd['value'], '.3f')} mm, "
                        f"tolerance {sig(dd['limit'], 2)} mm)")
            if b in ("floor_height", "table_height"):
                surf = "floor" if b == "floor_height" else "table top"
                return (f"workspace: {dd.get('point', 'a rig point')} {mm(dd['value'])} above the {surf} "
                        f"(minimum {margin_mm(dd['limit'])})")
            return f"workspace: {b} {sig(dd.get('value'), 3)} vs limit {sig(dd.get('limit'), 3)}"
        if kind == "self_collision":
            return (f"self-collision between {dd['link_a']} and {dd['link_b']} (distance {mm(dd['distance_m'])}, "
                    f"margin {margin_mm(dd['margin_m'])})")
        if kind == "collision":
            return (f"collision: {dd['link']} with {dd['object']} (distance {mm(dd['distance_m'])}, "
                    f"margin {margin_mm(dd['margin_m'])})")
    except (KeyError, TypeError, ValueError):
        pass
    return f"{kind}: {json.dumps(d if d is not None else {}, default=str)}"


# ---------------------------------------------------------------------------------- the loop's records
@dataclass(frozen=True)
class StepRecord:
    """One iteration: the acquisition at ``T_world_rig`` and the twist computed from it.

    Attributes:
        iteration, time_s: the camera frame and its time.
        T_world_rig: rig pose at the acquisition.
        error: pose error at the acquisition.
        cost: ||e||^2 (eq. 9), NaN when no twist was computed.
        cond: cond(L_Theta).
        v_rig: twist sent to the plant (rig frame), zeros if none was sent.
        images: the current acquisition (c1, c2), grey images.
        q: joint positions after the plant step (arm), else None.
        margins: the plant's safety signals after the step.
        violation: the violation the step ended in, else None.
        timings_ms: this iteration's stage times.
        extra: facts of the control law (method-specific, JSON-able scalars).
        alignment_t, alignment_r: cosines of ``v_rig`` with the goal's twist
            xi = log(T_rig^-1 T_desired), translation and rotation parts
            (:func:`twin.metrics.twist_alignment`; NaN where a part is zero).
        v_applied: the twist the plant applied this iteration (with command latency the one of an
            earlier image), None when none was applied.
        move_s: the duration of this iteration's move (``plant.command: step``), else None.
    """

    iteration: int
    time_s: float
    T_world_rig: np.ndarray
    error: PoseError
    cost: float
    cond: float
    v_rig: np.ndarray
    images: list
    q: list | None = None
    margins: dict = field(default_factory=dict)
    violation: Violation | None = None
    timings_ms: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    alignment_t: float = math.nan
    alignment_r: float = math.nan
    v_applied: np.ndarray | None = None
    move_s: float | None = None


@dataclass(frozen=True)
class RunInfo:
    """What sinks learn at the start of a run.

    Attributes:
        T_world_desired, T_world_start: desired and start rig poses.
        desired_images: the desired acquisition (c1, c2).
        config: the resolved configuration (JSON-able), recorded in the summary.
        q_desired, q_start: the arm's configurations (lists, rad), None for a free rig.
        view: what a 3D view of the run can show, plain data: ``{robot, scene, T_rig_lenses}``
            (:func:`twin.apps.run.run_view`: the robot model, the scene's meshes and people, the
            lens poses), or None.
    """

    T_world_desired: np.ndarray
    T_world_start: np.ndarray
    desired_images: list
    config: dict
    q_desired: Any = None
    q_start: Any = None
    view: Any = None


@dataclass
class RunResult:
    """How the loop ended (see twin.servo for the outcomes); ``would_have_stopped``: with the
    limit stops off (``safety.enforce: false``), the first limit the plant would have stopped at
    (:meth:`twin.plants.Crossing.to_dict`), else None."""

    outcome: str
    iterations: int
    T_world_final: np.ndarray
    final_error: PoseError
    converged: bool
    violation: Violation | None
    reason: str
    wall_time_s: float
    timings_ms: dict
    would_have_stopped: dict | None = None


# ---------------------------------------------------------------------------------- summary.json
def _kind(test, what, convert=None):
    """A field reader: ``test(v)`` or ValueError('<name> is not <what>'), then ``convert(v)``."""
    def read(v, name):
        if not test(v):
            raise ValueError(f"{name} is not {what}")
        return convert(v) if convert else v
    return read


def _optional(read):
    return lambda v, name: None if v is None else read(v, name)


def _as_pose(v):
    a = np.asarray(v, dtype=float)
    if a.shape != (4, 4):
        raise ValueError("not a 4x4 pose")
    return a


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_str = _kind(lambda v: isinstance(v, str), "a string")
_bool = _kind(lambda v: isinstance(v, bool), "true or false")
_int = _kind(lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "a non-negative integer")
_float = _kind(_is_number, "a number", float)
_outcome = _kind(lambda v: v in OUTCOMES, f"one of {', '.join(OUTCOMES)}")
_opt_float = _optional(_float)
_dict = _optional(_kind(lambda v: isinstance(v, dict), "a mapping"))
_list_or_none = _optional(_kind(lambda v: isinstance(v, (list, tuple)), "a list", lambda v: [float(x) for x in v]))
_pose = _optional(_kind(lambda v: isinstance(v, (list, tuple, np.ndarray)), "a 4x4 pose", _as_pose))


def _pose_error(v, name):
    return None if v is None else PoseError.from_dict(v)


def _violation(v, name):
    return None if v is None else Violation.from_dict(v)


def _would_have_stopped(v, name):
    """``{violation, by, unit, max_by, max_iteration}``: the violation record is checked."""
    if v is None:
        return None
    if not isinstance(v, dict) or "violation" not in v:
        raise ValueError(f"{name} is not a mapping with a 'violation' record")
    Violation.from_dict(v["violation"])
    return v


#: summary.json fields: name -> (reader, required). Readers raise ValueError / RecordError.
_SUMMARY_FIELDS = {
    "experiment": (_str, True), "method": (_str, True), "plant": (_str, True), "scene": (_str, True),
    "paper": (_dict, False), "outcome": (_outcome, True), "reason": (_str, True), "converged": (_bool, True),
    "iterations": (_int, True), "final_error": (_pose_error, True), "initial_error": (_pose_error, False),
    "trajectory_length_m": (_float, True), "trajectory_area_m2": (_float, True), "max_deviation_m": (_float, True),
    "condition_number_mean": (_opt_float, False), "condition_number_start": (_opt_float, False),
    "cost_initial": (_opt_float, False), "cost_final": (_opt_float, False), "violation": (_violation, False),
    "wall_time_s": (_float, True), "iterations_per_s": (_opt_float, False), "timings_ms": (_dict, False),
    "T_world_desired": (_pose, False), "T_world_start": (_pose, False), "T_world_final": (_pose, False),
    "q_desired": (_list_or_none, False), "q_start": (_list_or_none, False), "configuration": (_dict, False),
    "versions": (_dict, False), "extra_final": (_dict, False), "alignment": (_dict, False),
    "move_s": (_dict, False), "would_have_stopped": (_would_have_stopped, False),
}


@dataclass(frozen=True)
class RunSummary:
    """``summary.json`` of one run (format :data:`RUN_FORMAT`).

    Attributes:
        experiment, method, plant, scene: what ran (plant 'arm' or 'free').
        paper: what the paper reports for this (experiment, method), or None.
        outcome, reason: how it ended (:data:`OUTCOMES`) and why, in words.
        converged: the paper's CS criterion on the final pose (< 1 cm and < 1 deg).
        iterations: servo iterations done.
        final_error, initial_error: pose errors at the end and at the start.
        trajectory_length_m, trajectory_area_m2, max_deviation_m: TL, TA and the largest distance
            of the rig-origin path from the straight line start -> desired.
        condition_number_mean, condition_number_start: cond(L_Theta) over the run and at its start.
        cost_initial, cost_final: ||e||^2 at the first and the last iteration.
        violation: the violation record, or None.
        wall_time_s, iterations_per_s, timings_ms: speed (per-iteration means by stage).
        T_world_desired, T_world_start, T_world_final: 4x4 rig poses.
        q_desired, q_start: arm configurations (rad), None for a free rig.
        configuration: every resolved setting of the run (JSON).
        versions: package versions.
        extra_final: the control law's last step facts (method-specific).
        alignment: cosines of the commanded twist with the goal's twist xi (translation ``t``,
            rotation ``r``) at the ``start``, their ``mean`` over the run and at the ``end``:
            ``{start: {t, r}, mean: {t, r}, end: {t, r}}`` (null where undefined).
        move_s: ``plant.command: step``: the move durations ``{mean, max, total}`` (s), else None.
        would_have_stopped: a run with the limit stops off (``safety.enforce: false``): the first
            limit it crossed ``{violation, by, unit, max_by, max_iteration}`` (by how much at
            detection, and the most it was crossed by over the run), else None.
    """

    experiment: str
    method: str
    plant: str
    scene: str
    outcome: str
    reason: str
    converged: bool
    iterations: int
    final_error: PoseError
    trajectory_length_m: float
    trajectory_area_m2: float
    max_deviation_m: float
    wall_time_s: float
    paper: dict | None = None
    initial_error: PoseError | None = None
    condition_number_mean: float | None = None
    condition_number_start: float | None = None
    cost_initial: float | None = None
    cost_final: float | None = None
    violation: Violation | None = None
    iterations_per_s: float | None = None
    timings_ms: dict | None = None
    T_world_desired: np.ndarray | None = None
    T_world_start: np.ndarray | None = None
    T_world_final: np.ndarray | None = None
    q_desired: list | None = None
    q_start: list | None = None
    configuration: dict | None = None
    versions: dict | None = None
    extra_final: dict | None = None
    alignment: dict | None = None
    move_s: dict | None = None
    would_have_stopped: dict | None = None
    format: str = RUN_FORMAT

    def to_dict(self) -> dict:
        """The JSON document (numbers, lists, strings, null), ``format`` first."""
        out = {"format": self.format}
        for name in _SUMMARY_FIELDS:
            v = getattr(self, name)
            if isinstance(v, (PoseError, Violation)):
                v = v.to_dict()
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            out[name] = v
        return out

    @classmethod
    def from_dict(cls, d, strict: bool = True) -> "tuple[RunSummary, list[str]] | RunSummary":
        """The summary of a parsed summary.json.

        Args:
            d: the JSON document.
            strict: raise :class:`RecordError` on any missing or malformed field (the default);
                with ``strict=False`` return ``(summary, problems)`` where every unreadable field
                is None and ``problems`` says why -- for reading what a
                killed or older run left.
        """
        problems = []
        if not isinstance(d, dict):
            if strict:
                raise RecordError("summary: not a JSON object")
            d, problems = {}, ["summary.json is not a JSON object"]
        fmt = d.get("format")
        if fmt != RUN_FORMAT:
            msg = f"format {fmt!r} is not {RUN_FORMAT!r}" if fmt is not None else f"no format tag (expected {RUN_FORMAT!r})"
            if strict:
                raise RecordError(f"summary: {msg}")
            problems.append(msg)
        kw = {}
        for name, (reader, required) in _SUMMARY_FIELDS.items():
            if name not in d or (d[name] is None and required):
                if required:
                    if strict:
                        raise RecordError(f"summary: field '{name}' is missing")
                    problems.append(f"field '{name}' is missing")
                continue
            try:
                kw[name] = reader(d[name], name)
            except (ValueError, TypeError, RecordError) as exc:
                if strict:
                    raise RecordError(f"summary: field '{name}': {exc}") from None
                problems.append(f"field '{name}': {exc}")
        if not strict:
            for name, (_, required) in _SUMMARY_FIELDS.items():
                if required:
                    kw.setdefault(name, None)   # unknown: a partial summary
            return cls(**kw), problems
        return cls(**kw)

    def with_(self, **kw) -> "RunSummary":
        return dataclasses.replace(self, **kw)
