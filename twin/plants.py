"""Plants: what moves the rig when the servo law commands a twist.

A plant takes a rig twist ``v_rig`` (the rig frame is the flange frame, as in the paper; the twist is
expressed in the rig frame, linear part first, twin/geometry.py) and a frame period ``dt``, moves,
and returns a :class:`StepResult`: the new rig pose, or the violation that stopped it.

    * :class:`FreeFlyingPlant`: the camera alone, as in the paper's simulation protocol (Sec. IV):
      ``T_world_rig <- T_world_rig @ se3_exp(v_rig * dt)``, exact; it stops at the cell box and,
      given the world layer's checker, where its own body comes too close to an obstacle.
    * :class:`ArmPlant`: the A0509 in PyBullet (twin.world.robot.A0509): rig twist -> world twist ->
      joint velocities by damped least squares -> velocity motors (physics, 240 Hz) or joint resets
      (kinematic), with every limit of twin.safety checked after every substep.

Two ways to command them (``plant.command``):

    * ``velocity`` (default): each image's twist is applied for one frame period while the next
      image is taken (``latency_frames = 1``: image k's twist is applied at frame k+1).
    * ``step``: the authors' loop on the real arm (each twist turned into a relative tool motion
      exp(v dt) with dt = 0.3 s, sent to the controller, which settles before the next image):
      the rig moves by ``exp(v * step_period_s)`` and comes to rest; the arm does it as a
      synchronised joint-space move to the IK solution of ``T_world_flange exp(v dt)`` at its
      velocity and acceleration limits (:func:`joint_move_profile`), every limit checked along the
      way. The plant's clock advances by the move's duration.

With ``enforce=False`` (``safety.enforce: false``) a plant checks every limit but does not stop:
it records the first limit it would have stopped at (:class:`Crossing`) and goes on, the
limits-off counterfactual of a run.

``import twin.plants`` does not import pybullet: the arm plant reaches PyBullet only through the
robot object it is given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from twin.geometry import pose_from_tu, se3_exp, se3_log
from twin.records import Violation, cell_box_margin
from twin.safety import SafetyConfig, SafetyMonitor, empty_margins
from twin.validate import InputError

#: Joint acceleration limits of the A0509 controller (robots/a0509/README.md): 360 deg/s^2 (J1-J3),
#: 720 deg/s^2 (J4-J6). Used by ArmPlant only when ``accel_limits="controller"``.
A0509_ACCEL_LIMITS = np.radians([360.0, 360.0, 360.0, 720.0, 720.0, 720.0])

#: Default damped-least-squares parameters (see :func:`dls_joint_velocities`).
DLS_LAMBDA0 = 0.05
DLS_W0 = 0.02

#: How a plant takes a twist (module docstring).
COMMANDS = ("velocity", "step")
#: Step period of the authors' real-arm loop (s): each twist became the tool motion exp(v 0.3 s).
STEP_PERIOD_S = 0.3
#: IK tolerances of a step move: the arm settles at T_world_flange exp(v dt) within these.
STEP_IK_POS_TOL_M = 1e-6
STEP_IK_ROT_TOL_DEG = 1e-4
STEP_IK_MAX_ITER = 50


@dataclass(frozen=True)
class StepResult:
    """What one plant step produced.

    Attributes:
        T_world_rig: rig (flange) pose after the step, 4x4.
        q: joint positions (rad) after the step; None for the free-flying plant.
        violation: the violation that stopped the plant (this step or an earlier one), else None.
        margins: safety signals at the end of the step (twin.safety.empty_margins keys; inf = far).
        qdot_cmd: commanded joint velocities (rad/s) of this step; None for the free plant.
        info: solver facts: ``manipulability``, ``damping`` (DLS lambda), ``velocity_scale``;
            a step move: ``ik_residual_mm``, ``ik_residual_deg``, ``substeps``.
        time: plant time (s) at the end of the step.
        v_applied: the twist applied in this step (with latency: an earlier one), None if none.
        duration: a step move's duration (s), None in velocity mode.
    """
    T_world_rig: np.ndarray
    q: np.ndarray | None
    violation: Violation | None
    margins: dict
    qdot_cmd: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    time: float = 0.0
    v_applied: np.ndarray | None = None
    duration: float | None = None


class Plant(Protocol):
    """The plant interface shared by the free-flying rig and the arm."""

    def rig_pose(self) -> np.ndarray: ...

    def step(self, v_rig, dt: float, iteration: int = 0) -> StepResult: ...

    @property
    def violation(self) -> Violation | None: ...


# ---------------------------------------------------------------------- shared: command, counterfactual
def check_command(command: str, step_period_s: float, latency_frames: int) -> tuple[str, float, int]:
    """The command settings of a plant, checked (ValueError naming the argument); the latency
    applies to ``velocity`` only (a step move settles before the next image): 0 with ``step``."""
    if command not in COMMANDS:
        raise ValueError(f"command must be one of {', '.join(COMMANDS)}, not {command!r}")
    if not (isinstance(step_period_s, (int, float)) and 0.0 < float(step_period_s) <= 10.0):
        raise ValueError(f"step_period_s: expected a number in (0, 10] s, got {step_period_s!r}")
    if latency_frames not in (0, 1) or isinstance(latency_frames, bool):
        raise ValueError(f"latency_frames: expected 0 or 1, got {latency_frames!r}")
    return command, float(step_period_s), 0 if command == "step" else int(latency_frames)


class _Latency:
    """The twist applied now: the commanded one, or that of ``frames`` images ago (zero before)."""

    def __init__(self, frames: int):
        self.frames = int(frames)
        self.reset()

    def reset(self) -> None:
        self._queue = [np.zeros(6)] * self.frames

    def __call__(self, v_rig):
        if not self.frames:
            return v_rig
        self._queue.append(np.asarray(v_rig, dtype=float).copy())
        return self._queue.pop(0)


def limit_excess(violation: Violation, margins: dict | None = None) -> tuple[float | None, str]:
    """How far past its limit a violation's bound is: at detection (``margins=None``: from the
    record) or in a state's ``margins`` (:func:`twin.safety.empty_margins`; None when they do not
    hold that signal). Returns (excess, unit): deg beyond the joint margin, m^3 below the
    manipulability bound, m past a cell-box face, below a minimum height or inside a collision
    margin."""
    d, kind = violation.detail, violation.kind
    bound = d.get("bound")
    unit = "deg" if kind == "joint_limit" else "m^3" if bound == "manipulability" else "m"

    def sig(key):
        x = None if margins is None else margins.get(key)
        return None if not isinstance(x, (int, float)) or not math.isfinite(x) else float(x)

    if margins is None:
        if kind == "joint_limit":
            return math.degrees(float(d["beyond_margin_rad"])), unit
        if kind in ("self_collision", "collision"):
            return float(d["margin_m"]) - float(d["distance_m"]), unit
        by = d.get("by")
        return (None if by is None else float(by)), unit
    if kind == "joint_limit":
        x = sig("joint_margin_rad")
        return (None if x is None else float(d["margin_deg"]) - math.degrees(x)), unit
    if kind == "self_collision" or kind == "collision":
        x = sig("self_distance_m" if kind == "self_collision" else "env_distance_m")
        return (None if x is None else float(d["margin_m"]) - x), unit
    key = {"manipulability": "manipulability", "floor_height": "height_above_floor_m",
           "table_height": "height_above_table_m"}.get(bound)
    if key is not None:
        x = sig(key)
        return (None if x is None else float(d["limit"]) - x), unit
    if str(bound).startswith("cell_box_"):
        x = sig("cell_box_margin_m")
        return (None if x is None else -x), unit
    return None, unit


@dataclass
class Crossing:
    """The first limit a plant with its stops off would have stopped at.

    Attributes:
        violation: the violation record at detection (iteration, time, detail).
        by: how far past the limit at detection (``unit``, :func:`limit_excess`).
        unit: 'deg', 'm^3' or 'm'.
        max_by: the most the same limit was crossed by over the run (frame-end states).
        max_iteration: the iteration of ``max_by``.
    """

    violation: Violation
    by: float | None
    unit: str
    max_by: float | None
    max_iteration: int

    def to_dict(self) -> dict:
        return {"violation": self.violation.to_dict(), "by": self.by, "unit": self.unit, "max_by": self.max_by,
                "max_iteration": self.max_iteration}


class _Counterfactual:
    """What a plant with its limit stops off keeps: the first violation and how far past it went."""

    def __init__(self):
        self.crossing: Crossing | None = None

    def note(self, violation: Violation | None, margins: dict, iteration: int) -> None:
        c = self.crossing
        if c is None:
            if violation is None:
                return
            by, unit = limit_excess(violation)
            self.crossing = Crossing(violation, by, unit, by, int(iteration))
            c = self.crossing
        x, _ = limit_excess(c.violation, margins)
        if x is not None and (c.max_by is None or x > c.max_by):
            c.max_by, c.max_iteration = x, int(iteration)


# ---------------------------------------------------------------------- free-flying rig
class FreeFlyingPlant:
    """The DH camera alone, moved exactly by the commanded twist (paper Sec. IV).

    Args:
        T_world_rig0: initial rig pose.
        cell_box_min, cell_box_max: optional world-frame bounds of the rig origin; leaving them is a
            ``workspace`` violation (detail: bound and excess), after which the plant does not move.
        collision: optional checker of the camera's own body against the scene, built once by the
            world layer (:class:`twin.world.rig_body.RigCollision`): ``closest(T_world_rig)`` ->
            (distance m, part, obstacle), (inf, None, None) when nothing is near. A part (the rig
            origin, the camera body, a lens) closer than ``collision_margin_m`` to an obstacle is a
            ``collision`` violation (detail: link = the part, object, distance_m, margin_m).
        collision_margin_m: that margin (m).
        command, step_period_s, latency_frames: how twists are applied (module docstring); a step
            moves the rig by ``exp(v * step_period_s)`` in ``step_period_s``.
        enforce: False: the limits are checked but do not stop the rig (:attr:`would_have_stopped`).

    Attributes:
        collision: the checker given (None: the cell box only).
    """

    def __init__(self, T_world_rig0, cell_box_min=None, cell_box_max=None, collision=None,
                 collision_margin_m: float = 0.005, command: str = "velocity", step_period_s: float = STEP_PERIOD_S,
                 latency_frames: int = 0, enforce: bool = True):
        if (cell_box_min is None) != (cell_box_max is None):
            raise ValueError("cell_box_min and cell_box_max must be given together")
        self._box_lo = None if cell_box_min is None else np.asarray(cell_box_min, float)
        self._box_hi = None if cell_box_max is None else np.asarray(cell_box_max, float)
        self.collision, self._collision_margin = collision, float(collision_margin_m)
        self._closest = (math.inf, None, None)
        self.command, self.step_period_s, latency_frames = check_command(command, step_period_s, latency_frames)
        self._delay = _Latency(latency_frames)
        self.enforce = bool(enforce)
        self.reset(T_world_rig0)

    def reset(self, T_world_rig) -> None:
        """Put the rig at ``T_world_rig``, clear any violation, restart the clock."""
        self._T = np.array(T_world_rig, dtype=float).reshape(4, 4)
        self._time = 0.0
        self._violation: Violation | None = None
        self._cf = _Counterfactual()
        self._delay.reset()
        self._margins = self._compute_margins()

    def rig_pose(self) -> np.ndarray:
        """T_world_rig."""
        return self._T.copy()

    @property
    def violation(self) -> Violation | None:
        return self._violation

    @property
    def would_have_stopped(self) -> Crossing | None:
        """With ``enforce=False``: the first limit crossed (None: none, or the limits enforced)."""
        return self._cf.crossing

    @property
    def time(self) -> float:
        return self._time

    def _compute_margins(self) -> dict:
        mg = empty_margins()
        mg["cell_box_margin_m"], mg["cell_box_bound"] = cell_box_margin(self._T[:3, 3], self._box_lo, self._box_hi)
        if self.collision is not None:
            self._closest = d, part, ob = self.collision.closest(self._T)
            mg["env_distance_m"], mg["env_link"], mg["env_object"] = d, part, ob
        return mg

    def _limits(self, iteration: int) -> Violation | None:
        """The cell box, then the camera body's clearance, at the current pose."""
        if self._box_lo is not None:
            viol = Violation.cell_box(self._T[:3, 3], self._box_lo, self._box_hi, iteration, self._time,
                                      T_world_flange=self._T.tolist())
            if viol is not None:
                return viol
        d, part, ob = self._closest
        if self.collision is not None and d < self._collision_margin:
            return Violation(kind="collision", iteration=int(iteration), time=self._time,
                             detail={"link": part, "object": ob, "distance_m": float(d),
                                     "margin_m": self._collision_margin},
                             q=None, T_world_flange=self._T.tolist())
        return None

    def step(self, v_rig, dt: float = 1.0 / 30.0, iteration: int = 0) -> StepResult:
        """T_world_rig <- T_world_rig @ se3_exp(v_rig * dt) (exact; a step: dt = step_period_s),
        then the cell-box check and the camera body's collision check."""
        if self._violation is not None:
            return StepResult(self._T.copy(), None, self._violation, dict(self._margins), time=self._time)
        step = self.command == "step"
        dt = self.step_period_s if step else float(dt)
        v = self._delay(v_rig)
        self._T = self._T @ se3_exp(np.asarray(v, dtype=float) * dt)
        self._time += dt
        self._margins = self._compute_margins()
        viol = self._limits(iteration)
        if self.enforce:
            self._violation = viol
        else:
            self._cf.note(viol, self._margins, iteration)
        return StepResult(self._T.copy(), None, self._violation, dict(self._margins), time=self._time,
                          v_applied=np.array(v, dtype=float), duration=dt if step else None)


# ---------------------------------------------------------------------- arm
def dls_joint_velocities(J, v_world, velocity_limits=None, lambda0: float = DLS_LAMBDA0, w0: float = DLS_W0):
    """Joint velocities for a world-frame flange twist by damped least squares.

    ``qdot = J^T (J J^T + lambda^2 I)^-1 v_world`` with the damping adapted to the manipulability
    ``w = sqrt(det(J J^T))`` (Nakamura & Hanafusa 1986; Chiaverini 1997):
    ``lambda^2 = lambda0^2 (1 - (w / w0)^2)`` for ``w < w0``, else 0 (the exact inverse). Then, if a
    joint would exceed its velocity limit, qdot is scaled uniformly (its direction is kept).

    Defaults: w0 = 0.02 m^3 (the A0509 reaches it with the elbow or the wrist ~11 deg from straight;
    ready is 0.074), lambda0 = 0.05 (m-scale; at the singularity a direction of singular value 0.05 is
    followed at half gain).

    Returns:
        (qdot, info) with info = {"manipulability", "damping", "velocity_scale"}.
    """
    J = np.asarray(J, dtype=float)
    v_world = np.asarray(v_world, dtype=float)
    A = J @ J.T
    w = abs(float(np.linalg.det(J)))            # = sqrt(det(J J^T)) for the square 6x6 J
    lam2 = lambda0 ** 2 * (1.0 - (w / w0) ** 2) if w < w0 else 0.0
    qdot = J.T @ np.linalg.solve(A + lam2 * np.eye(6), v_world)
    scale = 1.0
    if velocity_limits is not None:
        ratio = float(np.max(np.abs(qdot) / np.asarray(velocity_limits, dtype=float)))
        if ratio > 1.0:
            scale = 1.0 / ratio
            qdot = qdot * scale
    return qdot, {"manipulability": w, "damping": math.sqrt(lam2), "velocity_scale": scale}


class ArmPlant:
    """The A0509 moving the rig, in a PyBullet client.

    Per camera frame: ``v_world = [R v; R w]`` with ``R = R_world_flange`` (the flange twist re-expressed
    in the world frame, same reference point: the flange origin), ``qdot`` by
    :func:`dls_joint_velocities` on the world-frame flange Jacobian of PyBullet's calculateJacobian,
    uniform scaling to the URDF velocity limits, then ``substeps`` substeps of ``dt / substeps``:

    * ``physics`` (default): VELOCITY_CONTROL motors with the URDF efforts as maximum forces,
      ``stepSimulation`` at ``physics_hz`` (240 Hz; gravity on): the arm follows with its dynamics.
    * ``kinematic``: ``q += qdot * dt_sub`` by joint resets.

    After every substep the :class:`~twin.safety.SafetyMonitor` checks every limit (the last substep
    with a full collision query, which gives the frame's margins). A violation stops the arm at once
    (``robot.stop()``) and ends the run: later ``step`` calls return the same violation and do not
    move the arm -- unless the monitor's ``config.enforce`` is False: then the first violation is
    kept (:attr:`would_have_stopped`) and the arm goes on.

    ``command='step'``: each call is one step move (:meth:`move`) of ``exp(v * step_period_s)``.

    Args:
        robot: twin.world.robot.A0509.
        monitor: the SafetyMonitor of the scene (None: a SafetyMonitor with default limits, no obstacles).
        mode: ``physics`` or ``kinematic``.
        frame_period_s: default dt of :meth:`step` (the ONE X2 streams at 30 Hz at most).
        physics_hz: substep rate; substeps = round(dt * physics_hz) (8 at 1/30 s); the physics time
            step is dt / substeps (1/240 s at 30 Hz; reset when a frame period is not a multiple).
        substeps: substeps per camera frame, instead of ``physics_hz`` (the run file's
            ``plant.substeps``); the physics time step is then dt / substeps.
        dls_lambda0, dls_w0: see :func:`dls_joint_velocities`.
        max_forces: motor forces (N m), default the URDF efforts.
        accel_limits: None (default), "controller" (A0509_ACCEL_LIMITS) or an array (rad/s^2): ramp the
            joint velocity targets at most this fast (the real controller's behaviour; more lag).
        gravity: gravity on (-9.81 m/s^2 along world z) in physics mode. With gravity, PyBullet's
            velocity motors leave a residual joint velocity of ~3e-4 rad/s: at zero twist the arm
            creeps ~0.02 deg/s per joint (measured at ready: 0.05 mm/s, 0.03 deg/s at the flange),
            which the visual loop corrects; ``hold_gain`` removes it.
        hold_gain: physics mode, 1/s: velocity target ``qdot + hold_gain * (q_ref - q)`` with q_ref the
            integral of the commanded qdot since the last reset/stop (a position-holding controller,
            as a real arm's). 0 (default): plain velocity motors.
        configure_client: set the client's time step to 1/physics_hz and the gravity.
        command, step_period_s, latency_frames: how twists are applied (module docstring).
        step_accel_limits: the joint accelerations of a step move (rad/s^2; default the controller's,
            A0509_ACCEL_LIMITS).
    """

    def __init__(self, robot, monitor: SafetyMonitor | None = None, mode: str = "physics",
                 frame_period_s: float = 1.0 / 30.0, physics_hz: float = 240.0,
                 dls_lambda0: float = DLS_LAMBDA0, dls_w0: float = DLS_W0, max_forces=None,
                 accel_limits=None, gravity: bool = True, hold_gain: float = 0.0, configure_client: bool = True,
                 substeps: int | None = None, command: str = "velocity", step_period_s: float = STEP_PERIOD_S,
                 latency_frames: int = 0, step_accel_limits=A0509_ACCEL_LIMITS):
        self.command, self.step_period_s, latency_frames = check_command(command, step_period_s, latency_frames)
        self._delay = _Latency(latency_frames)
        self.step_accel_limits = np.broadcast_to(np.asarray(step_accel_limits, float), (6,))
        if mode not in ("physics", "kinematic"):
            raise ValueError(f"mode must be 'physics' or 'kinematic', not {mode!r}")
        if substeps is not None:
            if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or not 1 <= substeps <= 1000:
                raise ValueError(f"substeps: expected an integer in [1, 1000], got {substeps!r}")
            physics_hz = substeps / float(frame_period_s)
        self._fixed_substeps = None if substeps is None else int(substeps)
        self.robot = robot
        self.monitor = monitor if monitor is not None else SafetyMonitor(robot, SafetyConfig())
        self.mode = mode
        self.frame_period_s = float(frame_period_s)
        self.physics_hz = float(physics_hz)
        self.dls_lambda0, self.dls_w0 = float(dls_lambda0), float(dls_w0)
        self.max_forces = robot.efforts if max_forces is None else np.broadcast_to(np.asarray(max_forces, float), (6,))
        if isinstance(accel_limits, str):
            if accel_limits != "controller":
                raise ValueError("accel_limits: None, 'controller' or an array")
            accel_limits = A0509_ACCEL_LIMITS
        self.accel_limits = None if accel_limits is None else np.broadcast_to(np.asarray(accel_limits, float), (6,))
        self._vlim = robot.velocity_limits
        self.hold_gain = float(hold_gain)
        self._q_ref = None
        self._timestep = None
        if configure_client and mode == "physics":
            robot.configure_physics(timestep=1.0 / self.physics_hz, gravity=(0.0, 0.0, -9.81 if gravity else 0.0))
            self._timestep = 1.0 / self.physics_hz
        self._violation: Violation | None = None
        self._cf = _Counterfactual()
        self._time = 0.0
        self._qdot_target = np.zeros(6)
        self._margins = empty_margins()
        robot.stop()

    @property
    def enforce(self) -> bool:
        """A violation stops the arm (the monitor's ``config.enforce``)."""
        return bool(getattr(self.monitor.config, "enforce", True))

    @property
    def would_have_stopped(self) -> Crossing | None:
        """With the limit stops off: the first limit crossed (None: none, or the limits enforced)."""
        return self._cf.crossing

    def _stop_at(self, viol: Violation, margins: dict, iteration: int) -> bool:
        """A violation found: stop the arm (True), or with the stops off note it and go on (False)."""
        if not self.enforce:
            self._cf.note(viol, margins, iteration)
            return False
        self.robot.stop()
        self._qdot_target = np.zeros(6)
        self._q_ref = None
        self._violation = viol
        return True

    @property
    def substeps(self) -> int:
        """Substeps per camera frame at the default frame period."""
        return self._substeps(self.frame_period_s)

    def _substeps(self, dt: float) -> int:
        if self._fixed_substeps is not None:
            return self._fixed_substeps
        return max(1, int(round(dt * self.physics_hz)))

    @property
    def violation(self) -> Violation | None:
        return self._violation

    @property
    def time(self) -> float:
        return self._time

    def rig_pose(self) -> np.ndarray:
        """T_world_rig = T_world_flange."""
        return self.robot.flange_pose()

    def reset(self, q=None) -> StepResult:
        """Put the arm at ``q`` (rad; default: where it is) at rest, clear any violation, restart the
        clock, and check the limits there (a violating start is reported, not raised)."""
        if q is not None:
            self.robot.set_joint_positions(q)
        self.robot.stop()
        self._violation, self._time = None, 0.0
        self._cf = _Counterfactual()
        self._delay.reset()
        self._qdot_target = np.zeros(6)
        self._q_ref = None
        self.monitor.invalidate()
        viol, self._margins = self.monitor.check(0, 0.0, full=True)
        if viol is not None:
            self._stop_at(viol, self._margins, 0)
        return self._result(None, {})

    def _here(self, jacobian: bool = False):
        """(q, T_world_flange, world Jacobian or None) at the current state: the monitor's from its
        last check when the joints have not moved since (the same values, without asking again)."""
        q = self.robot.joint_positions()
        st = self.monitor.last_state
        if st is not None and st[1] is not None and np.array_equal(st[0], q):
            return q, st[1].copy(), st[2].copy() if jacobian else None
        return q, self.robot.flange_pose(), self.robot.jacobian(q) if jacobian else None

    def _result(self, qdot, info, v_applied=None, duration=None) -> StepResult:
        q, T, _ = self._here()
        return StepResult(T, q, self._violation, dict(self._margins), None if qdot is None else np.array(qdot), info,
                          self._time, None if v_applied is None else np.array(v_applied, dtype=float), duration)

    def joint_velocities_for(self, v_rig) -> tuple[np.ndarray, dict]:
        """The DLS joint velocities (rad/s) for a rig twist at the current state (no motion)."""
        _, T, J = self._here(jacobian=True)
        R = T[:3, :3]
        v_rig = np.asarray(v_rig, dtype=float)
        v_world = np.concatenate([R @ v_rig[:3], R @ v_rig[3:]])
        return dls_joint_velocities(J, v_world, self._vlim, self.dls_lambda0, self.dls_w0)

    def step(self, v_rig, dt: float | None = None, iteration: int = 0) -> StepResult:
        """Move the rig by the twist ``v_rig`` (flange frame) for one camera frame ``dt`` (s); a
        step move (:meth:`move`) with ``command='step'``."""
        if self._violation is not None:
            return self._result(None, {})
        v_rig = self._delay(v_rig)
        if self.command == "step":
            return self.move(v_rig, self.step_period_s, iteration)
        dt = self.frame_period_s if dt is None else float(dt)
        n = self._substeps(dt)
        h = dt / n
        qdot, info = self.joint_velocities_for(v_rig)
        r = self.robot
        self.monitor.sync_obstacles()            # scripted occluders move between camera frames
        q = r.joint_positions() if self.mode == "kinematic" else None
        if self.mode == "physics":
            if self._timestep != h:          # a frame period that is not a multiple of 1/physics_hz
                r.configure_physics(timestep=h, gravity=None)
                self._timestep = h
            if self.accel_limits is None and self.hold_gain == 0.0:
                r.set_velocity_targets(qdot, self.max_forces)
            if self.hold_gain and self._q_ref is None:
                self._q_ref = r.joint_positions()
        for k in range(n):
            target = qdot
            if self.accel_limits is not None:
                step_max = self.accel_limits * h
                target = self._qdot_target + np.clip(qdot - self._qdot_target, -step_max, step_max)
            self._qdot_target = target
            if self.mode == "physics":
                if self.hold_gain:
                    self._q_ref = self._q_ref + target * h
                    r.set_velocity_targets(target + self.hold_gain * (self._q_ref - r.joint_positions()),
                                           self.max_forces)
                elif self.accel_limits is not None:
                    r.set_velocity_targets(target, self.max_forces)
                r.step_physics(1)
            else:
                q = q + target * h
                r.set_joint_positions(q)
            self._time += h
            # obstacles were synced at the start of the frame and do not move within it
            viol, mg = self.monitor.check(iteration, self._time, full=(k == n - 1), sync=False)
            if k == n - 1 or viol is not None:
                self._margins = mg
            if viol is not None and self._stop_at(viol, mg, iteration):
                break
        if not self.enforce:
            self._cf.note(None, self._margins, iteration)
        return self._result(qdot, info, v_rig)

    def move(self, v_rig, dt: float, iteration: int = 0) -> StepResult:
        """One step move: the flange to ``T_world_flange @ se3_exp(v_rig * dt)``, at rest.

        The target's joint configuration by the damped Newton IK from the current one
        (:data:`STEP_IK_POS_TOL_M`, :data:`STEP_IK_ROT_TOL_DEG`; a target it cannot reach is a
        ``workspace`` violation, bound ``ik_unreachable``), then the synchronised joint-space move
        of :func:`joint_move_profile` at the URDF velocity limits and ``step_accel_limits``, every
        limit checked at ``ceil(duration * physics_hz)`` substeps along it (the last one a full
        check). The arm ends exactly at the IK solution with zero joint velocities; the plant's
        clock advances by the duration (``StepResult.duration``). Obstacles stand where they
        were at the move's start."""
        if self._violation is not None:
            return self._result(None, {})
        r = self.robot
        q0, T0, _ = self._here()
        T_target = T0 @ se3_exp(np.asarray(v_rig, dtype=float) * float(dt))
        q1, ep, er = _newton_ik(r, T_target, q0, STEP_IK_MAX_ITER, STEP_IK_POS_TOL_M, STEP_IK_ROT_TOL_DEG)
        r.set_joint_positions(q0)
        info = {"ik_residual_mm": 1e3 * ep, "ik_residual_deg": er}
        self.monitor.sync_obstacles()
        if not (ep < STEP_IK_POS_TOL_M and er < STEP_IK_ROT_TOL_DEG):
            viol = Violation("workspace", int(iteration), self._time,
                             {"bound": "ik_unreachable", "value": 1e3 * ep, "limit": 1e3 * STEP_IK_POS_TOL_M,
                              "by": 1e3 * ep - 1e3 * STEP_IK_POS_TOL_M, "residual_deg": er,
                              "target": T_target.tolist()}, [float(x) for x in q0], T0.tolist())
            if self._stop_at(viol, self._margins, iteration):
                return self._result(None, info, v_rig, 0.0)
        duration, s_of = joint_move_profile(q1 - q0, self._vlim, self.step_accel_limits)
        n = max(1, int(math.ceil(duration * self.physics_hz - 1e-9)))
        info["substeps"] = n
        t_start = self._time
        for k in range(1, n + 1):
            tau = duration * k / n
            q = q1 if k == n else q0 + s_of(tau) * (q1 - q0)
            r.set_joint_positions(q)
            self._time = t_start + tau
            viol, mg = self.monitor.check(iteration, self._time, full=(k == n), sync=False)
            if k == n or viol is not None:
                self._margins = mg
            if viol is not None and self._stop_at(viol, mg, iteration):
                return self._result(None, info, v_rig, tau)
        r.stop()
        if not self.enforce:
            self._cf.note(None, self._margins, iteration)
        return self._result(None, info, v_rig, duration)


def joint_move_profile(dq, velocity_limits, accel_limits):
    """A synchronised point-to-point joint move: every joint follows ``q0 + s(t) dq`` with one
    trapezoidal profile s: 0 -> 1 whose peak rate and acceleration are the largest that keep every
    joint within its velocity and acceleration limits (``|dq_i| s' <= v_i``,
    ``|dq_i| s'' <= a_i``): a triangle when the move is too short to reach the peak rate.

    Returns:
        (duration in s, s as a function of t in [0, duration]); (0, s = 1) for dq = 0.
    """
    d = np.abs(np.asarray(dq, dtype=float))
    if not np.any(d > 0.0):
        return 0.0, lambda t: 1.0
    moving = d > 0.0
    sv = float(np.min(np.asarray(velocity_limits, float)[moving] / d[moving]))   # peak ds/dt
    sa = float(np.min(np.asarray(accel_limits, float)[moving] / d[moving]))      # ds/dt^2
    if sv * sv / sa >= 1.0:                      # triangle: accelerate to s = 1/2, decelerate
        ta = math.sqrt(1.0 / sa)
        duration, sv, tc = 2.0 * ta, sa * ta, 0.0
    else:
        ta = sv / sa
        tc = 1.0 / sv - ta                       # cruise
        duration = 2.0 * ta + tc

    def s_of(t: float) -> float:
        t = min(max(float(t), 0.0), duration)
        if t < ta:
            return 0.5 * sa * t * t
        if t <= ta + tc:
            return 0.5 * sa * ta * ta + sv * (t - ta)
        u = duration - t
        return 1.0 - 0.5 * sa * u * u

    return duration, s_of


# ---------------------------------------------------------------------- initial poses
class StartPoseError(InputError):
    """A start pose that cannot be used; the message names the displacement and the reason.

    Attributes:
        t_m, thetau_deg: the displacement (start rig frame in the desired rig frame).
        reason: the reason alone.
        violation: the safety violation at the IK solution, if that was the reason.
    """

    def __init__(self, t_m, thetau_deg, reason: str, violation: Violation | None = None):
        self.t_m = [float(x) for x in t_m]
        self.thetau_deg = [float(x) for x in thetau_deg]
        self.reason = reason
        self.violation = violation
        t = ", ".join(f"{x:.3f}" for x in self.t_m)
        r = ", ".join(f"{x:.1f}" for x in self.thetau_deg)
        super().__init__(f"start pose refused for displacement dr = (t = [{t}] m, thetau = [{r}] deg): {reason}")


def _pose_residual(T_world_target, T_world_current) -> tuple[np.ndarray, float, float]:
    """World-frame error e = [p_target - p; rotvec(R_target R^T)], its position (m) and angle (deg)."""
    dp = T_world_target[:3, 3] - T_world_current[:3, 3]
    w = se3_log(np.block([[T_world_target[:3, :3] @ T_world_current[:3, :3].T, np.zeros((3, 1))],
                          [np.zeros((1, 3)), np.ones((1, 1))]]))[3:]
    return np.concatenate([dp, w]), float(np.linalg.norm(dp)), math.degrees(float(np.linalg.norm(w)))


def _newton_ik(robot, T_world_target, q_init, max_iter: int, pos_tol_m: float, rot_tol_deg: float,
               max_step_rad: float = 0.2, damping: float = 1e-3):
    """Damped Newton on the exact pose error, from q_init. Returns (q, pos_err_m, rot_err_deg)."""
    q = np.array(q_init, dtype=float)
    robot.set_joint_positions(q)
    e, ep, er = _pose_residual(T_world_target, robot.flange_pose())
    best = (q.copy(), ep, er)
    for _ in range(int(max_iter)):
        if ep < pos_tol_m and er < rot_tol_deg:
            break
        J = robot.jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(6), e)
        nrm = float(np.max(np.abs(dq)))
        if nrm > max_step_rad:
            dq *= max_step_rad / nrm
        q = q + dq
        robot.set_joint_positions(q)
        e, ep, er = _pose_residual(T_world_target, robot.flange_pose())
        if ep + math.radians(er) < best[1] + math.radians(best[2]):
            best = (q.copy(), ep, er)
    return best


def solve_start_configuration(robot, q_desired, t_m, thetau_deg, safety_config=None, obstacles=None,
                              floor_z=None, table_top_z=None, table_xy_box=None, monitor=None,
                              pos_tol_m: float = 1e-4, rot_tol_deg: float = 0.01, max_iter: int = 200):
    """Joint configuration q0 of the start rig pose for a desired configuration and a displacement.

    ``T_world_start = T_world_flange(q*) @ pose_from_tu(t_m, thetau_deg)``: the displacement dr is the
    start rig frame expressed in the desired rig frame (the paper's dr = (t, theta*u), Sec. IV). IK
    candidates, each refined by a damped Newton on the exact pose error and accepted below
    ``pos_tol_m`` and ``rot_tol_deg``: (1) a continuation from q* (the target moved from the desired
    to the start pose in steps of <= 0.1 m / 10 deg), (2) PyBullet's calculateInverseKinematics
    (null-space, URDF joint limits, rest pose q*) and (3) its plain variant, both seeded at q*.
    Converged candidates are tried in order of joint-space distance to q*; the first that passes
    every limit of the SafetyMonitor is returned. The robot state is restored.

    Args:
        robot: twin.world.robot.A0509.
        q_desired: q* (rad).
        t_m, thetau_deg: the displacement.
        safety_config: twin.safety.SafetyConfig (default limits if None), used with ``obstacles``,
            ``floor_z``, ``table_top_z``, ``table_xy_box`` to build a SafetyMonitor, unless ``monitor``
            is given.

    Returns:
        q0 (rad).

    Raises:
        StartPoseError: ``unreachable: best IK residual x mm / y deg``, or the violated limit
            (e.g. ``joint_limit: joint_3 ...``, ``self_collision: ... link_3 and camera_body``).
    """
    if monitor is None:
        monitor = SafetyMonitor(robot, safety_config or SafetyConfig(), obstacles=obstacles, floor_z=floor_z,
                                table_top_z=table_top_z, table_xy_box=table_xy_box)
    q_star = np.asarray(q_desired, dtype=float)
    t_m, thetau_deg = np.asarray(t_m, float).reshape(3), np.asarray(thetau_deg, float).reshape(3)
    q_saved = robot.joint_positions()
    try:
        robot.set_joint_positions(q_star)
        T_world_desired = robot.flange_pose()
        T_world_start = T_world_desired @ pose_from_tu(t_m, thetau_deg)
        cands, best = [], (math.inf, math.inf)

        def consider(q_init, T_target=T_world_start, n_iter=max_iter):
            nonlocal best
            q, ep, er = _newton_ik(robot, T_target, q_init, n_iter, pos_tol_m, rot_tol_deg)
            if ep + math.radians(er) < best[0] + math.radians(best[1]):
                best = (ep, er)
            if ep < pos_tol_m and er < rot_tol_deg:
                cands.append(q)
            return q

        # (1) continuation along the displacement, from q*
        n_stage = max(1, int(math.ceil(max(np.linalg.norm(t_m) / 0.1, np.linalg.norm(thetau_deg) / 10.0))))
        q = q_star
        for s in range(1, n_stage):
            f = s / n_stage
            q, _, _ = _newton_ik(robot, T_world_desired @ pose_from_tu(f * t_m, f * thetau_deg), q, 30,
                                 pos_tol_m, rot_tol_deg)
        consider(q)
        # (2), (3) PyBullet IK seeded at q*
        if hasattr(robot, "inverse_kinematics"):
            consider(robot.inverse_kinematics(T_world_start, q_star, rest_q=q_star))
            consider(robot.inverse_kinematics(T_world_start, q_star, use_limits=False))
        if not cands:
            raise StartPoseError(t_m, thetau_deg, f"unreachable: best IK residual {1e3 * best[0]:.1f} mm / "
                                                  f"{best[1]:.2f} deg")
        cands.sort(key=lambda qc: float(np.linalg.norm(qc - q_star)))
        first_violation = None
        for qc in cands:
            viol, _ = monitor.check_configuration(qc)
            if viol is None:
                return qc
            first_violation = first_violation or viol
        raise StartPoseError(t_m, thetau_deg, first_violation.message(), first_violation)
    finally:
        robot.set_joint_positions(q_saved)
        monitor.invalidate()
