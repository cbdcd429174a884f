"""`twin campaign`: the paper's simulation protocol (Sec. IV, Table I) as a campaign of servo runs.

A campaign file (YAML; ``runs/sim/table1.yaml`` is the commented example of every field) is
validated (errors name the file and the field), then expanded deterministically into a fixed,
ordered list of runs. The runs go to a local process pool (``concurrent.futures``, spawn context,
one BLAS thread in every worker) or to a Ray cluster (``--ray``; the same task function);
each task is :func:`twin.apps.run.execute` into ``DIR/runs/<run_id>/`` without a recording, and
returns its summary. Only this parent process writes ``DIR/results.sqlite``
(:mod:`twin.campaign_store`), one transaction per finished run. SIGINT / SIGTERM: no new run is
submitted, queued runs are cancelled, running ones end at their next iteration (outcome
'interrupted', never recorded) and the parent exits with 130 / 143; a SIGKILLed parent's workers
notice within a second and exit. ``--resume`` skips the recorded runs and runs the rest.

Expansion (:func:`expand`), from ONE ``numpy.random.Generator(PCG64(seed))`` drawn in this fixed
order, independent of ``--limit`` / ``--workers`` / ``--ray``::

    for pose p = 1..n_poses:
        desired pose: repeat { x, y, z uniform in a free box clipped in z to poses.height_m (the
            box chosen with probability ∝ its clipped volume: uniform over the free space in the
            band); yaw uniform in poses.yaw_deg; roll, pitch uniform in ±poses.roll_pitch_deg }
            until the rig origin is >= min_separation_m from every earlier desired pose and the
            whole camera has clearance >= clearance_m
        for difficulty d_k, k = 1..K:
            displacement: repeat { |t_i| uniform in t_range_m, |θu_i| uniform in r_range_deg,
                i = x, y, z, each with a random sign (the paper's ±[a, b]^3) } until the start
                (T_world_start = T_world_desired @ exp(Δr)) has its rig origin inside the scene's
                bounds and the whole camera clearance >= start_clearance_m and, if
                path_clearance_m is set, every point of the straight segment of the rig origin
                start → desired (5 cm steps) has clearance >= path_clearance_m
        for method in methods: run ``p{p:02d}-d{k}-{method}`` (all methods share the start)

The resampling (rejection) uses the same generator, so it is deterministic too; a pose's draws
depend only on the draws before it, so the first n poses of a campaign do not change when
n_poses grows. Clearance of the whole camera: the smallest distance from the rig origin, the
camera body and both lens bumps (:func:`twin.world.rig_body.camera_parts`, the lenses ≈ 0.17 m
from the rig origin, where the calibration puts them) to any obstacle, as the free rig's collision
check measures it (PyBullet: :class:`twin.world.rig_body.RigCollision`; analytic: the parts'
vertices against the walls, :func:`twin.world.rig_body.box_room_clearance`). The path's
clearance is the rig origin's (its orientation along the way is the servo's). "Free box": the
scene's ``free_boxes`` (PyBullet scenes, :func:`twin.world.scenes.build_scene`: the sampling
regions of the rooms) or the analytic room's interior; "bounds": the scene's ``cell_box`` (the
house: its whole shell) or the analytic room -- starts are not held to the free boxes, whose
height band (house: 0.8 m) is narrower than a d3 displacement (each component 0.66-1 m); a
point's clearance: :meth:`Scene.clearance` (PyBullet: obstacles include floor, ceiling and walls)
or the distance to the nearest wall (analytic). Rejection makes the displacements conditional on
a feasible start (e.g. near the floor or ceiling the sign of the vertical component is
constrained); pick desired heights that leave room both ways (house: ~1.3 m in a 2.6 m high shell).

Run ids are ordered pose-major, then difficulty, then method; ``--limit K`` takes the first K.

``--ensemble K`` (:func:`campaign_ensemble`, :mod:`twin.apps.ensemble`): K samples of the file's
``uncertain:`` section (by default the pose seed alone), sample k a whole campaign with its own
pose set, runs ``k<k:03d>-<run id>`` in sample-major order; :func:`run_runs` is the engine of both.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import click

from twin.apps.table import TOLERANCE_PP, directory_checks, gate_options, load_campaign_expectation
from twin.campaignfile import (POSE_SEED, CampaignError, CampaignSpec, config_hash,  # noqa: F401 - the campaign's
                               load_campaign, parse_campaign, run_spec)                # file, used with it
from twin.campaign_store import campaign_run_id, sample_run_id
from twin.records import RunSummary
from twin.runfile import RunFileError, RunSpec
from twin.threads import one_blas_thread
from twin.uncertainty import DESIGN_VERSION


# ---------------------------------------------------------------------------------- expansion
@dataclass(frozen=True)
class CampaignRun:
    """One run of a campaign or an ensemble (``sample``, ``experiment``, ``unknowns``: an
    ensemble's; ``record``: write a Rerun recording)."""

    seq: int
    run_id: str
    pose: int  # 1-based, as the paper's p
    difficulty: str  # 'd1'...
    method: str
    spec: RunSpec
    sample: int | None = None
    experiment: str | None = None
    unknowns: dict | None = None
    record: bool = False


class _FreeSpace:
    """Boxes where poses may lie and the clearances, for one scene: ``clearance(p)`` of a point,
    ``rig_clearance(T_world_rig, max_distance)`` of the whole camera at a rig pose (rig origin,
    camera body, lenses; at most ``max_distance``)."""

    def __init__(self, boxes, bounds, clearance: Callable, rig_clearance: Callable, close: Callable = lambda: None):
        import numpy as np

        self.boxes = [(np.asarray(lo, float), np.asarray(hi, float)) for lo, hi in boxes]
        self.bounds = (np.asarray(bounds[0], float), np.asarray(bounds[1], float))
        self.clearance = clearance
        self.rig_clearance = rig_clearance
        self.close = close

    def inside(self, p) -> bool:
        """Is ``p`` inside the scene's bounds (the cell box: where the rig may be at all)?"""
        import numpy as np

        return bool(np.all(p >= self.bounds[0]) and np.all(p <= self.bounds[1]))


def free_space(spec: CampaignSpec, scene=None, rig_collision=None) -> _FreeSpace:
    """The scene's free boxes (desired poses), bounds (start poses) and clearances (analytic: numpy;
    others: a PyBullet DIRECT client, closed by ``.close()``, or ``scene``: an open
    :class:`twin.world.scenes.Scene` of the campaign's scene, which stays open; ``rig_collision``:
    that scene's :class:`twin.world.rig_body.RigCollision`, if one is built already). The camera's
    parts: :func:`twin.world.rig_body.camera_parts` with the lens poses of the campaign's calibration."""
    import numpy as np

    from twin.calib import load_rig
    from twin.world.rig_body import RigCollision, box_room_clearance, camera_parts

    parts = camera_parts(load_rig(run_spec(spec, (0.0,) * 6, (0.0,) * 6, "space").camera.calib).T_flange_camera)
    if spec.scene == "analytic":
        from twin.analytic import AnalyticBoxWorld

        w = AnalyticBoxWorld(seed=spec.scene_seed)
        return _FreeSpace([(w.lo, w.hi)], (w.lo, w.hi),
                          lambda p: float(np.min(np.minimum(np.asarray(p) - w.lo, w.hi - np.asarray(p)))),
                          lambda T, d: min(box_room_clearance(parts, T, w.lo, w.hi), d))
    world = None
    if scene is None:
        from twin.world.assembly import open_world

        world = open_world(spec.scene, spec.scene_seed)
        scene = world.scene
    rc = rig_collision or RigCollision(scene, parts)
    boxes = list(scene.free_boxes.values()) or [scene.free_box]
    return _FreeSpace(boxes, scene.cell_box, scene.clearance, rc.clearance,
                      (lambda: None) if world is None else world.close)


def start_ok(space: _FreeSpace, ps, T_world_desired, t_m, thetau_deg) -> bool:
    """May a run start at ``T_world_start = T_world_desired @ exp(Δr)``: the rig origin inside the
    scene's bounds, the whole camera ``ps.start_clearance_m`` clear, and, if ``ps.path_clearance_m``
    is set, every point of the straight segment start -> desired (5 cm steps) that clear (``ps``:
    the campaign's :class:`PoseSampling`)."""
    import numpy as np

    from twin.geometry import pose_from_tu

    T_start = T_world_desired @ pose_from_tu(t_m, thetau_deg)
    a = T_start[:3, 3]
    if not space.inside(a) or space.rig_clearance(T_start, ps.start_clearance_m) < ps.start_clearance_m:
        return False
    if ps.path_clearance_m is None:
        return True
    b = np.asarray(T_world_desired)[:3, 3]
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / 0.05)) + 1)
    return all(space.clearance(a + s * (b - a)) >= ps.path_clearance_m for s in np.linspace(0, 1, n)[1:-1])


def sample_poses(spec: CampaignSpec, space: _FreeSpace):
    """Desired poses and displacements, drawn as the module docstring says.

    Returns:
        [(desired (t_m + θu_deg, 6 floats), [displacement per difficulty (6 floats)])] per pose.
    """
    import numpy as np
    from scipy.spatial.transform import Rotation

    from twin.geometry import pose_from_tu

    ps = spec.poses
    rng = np.random.Generator(np.random.PCG64(spec.seed))
    z_lo, z_hi = ps.height_m
    # each box's volume inside the height band: the poses are uniform over the free space there
    vols = np.array([float(np.prod(np.clip([hi[0] - lo[0], hi[1] - lo[1], min(hi[2], z_hi) - max(lo[2], z_lo)],
                                           0, None))) for lo, hi in space.boxes])
    usable = [(lo, hi) for lo, hi in space.boxes if min(hi[2], z_hi) >= max(lo[2], z_lo)]
    if not usable:
        raise CampaignError(f"{spec.source}: field 'poses.height_m': {list(ps.height_m)} does not overlap any free box "
                            f"of scene {spec.scene!r} ({[[lo.tolist(), hi.tolist()] for lo, hi in space.boxes]})")
    weights = vols / vols.sum() if vols.sum() > 0 else np.full(len(vols), 1.0 / len(vols))
    out = []
    for p in range(spec.n_poses):
        for _ in range(ps.max_tries):
            i = int(rng.choice(len(space.boxes), p=weights))
            u = rng.uniform(size=3)
            yaw = rng.uniform(*ps.yaw_deg)
            pitch, roll = rng.uniform(-ps.roll_pitch_deg, ps.roll_pitch_deg, size=2)
            lo, hi = space.boxes[i]
            lo = np.array([lo[0], lo[1], max(lo[2], z_lo)])
            hi = np.array([hi[0], hi[1], min(hi[2], z_hi)])
            if hi[2] < lo[2]:
                continue
            pos = lo + u * (hi - lo)
            if any(np.linalg.norm(pos - np.asarray(q[0][:3])) < ps.min_separation_m for q in out):
                continue
            tu = Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_rotvec(degrees=True)
            if space.rig_clearance(pose_from_tu(pos, tu), ps.clearance_m) < ps.clearance_m:
                continue
            desired = tuple(float(x) for x in (*pos, *tu))
            break
        else:
            raise CampaignError(f"{spec.source}: field 'poses': no desired pose {p + 1} with clearance "
                                f"{ps.clearance_m} m / separation {ps.min_separation_m} m found in {ps.max_tries} tries")
        T_des = pose_from_tu(desired[:3], desired[3:])
        disps = []
        for d in spec.difficulties:
            for _ in range(ps.max_tries):
                t = rng.uniform(*d.t_range_m, size=3) * rng.choice([-1.0, 1.0], size=3)
                r = rng.uniform(*d.r_range_deg, size=3) * rng.choice([-1.0, 1.0], size=3)
                if not start_ok(space, ps, T_des, t, r):
                    continue
                disps.append(tuple(float(x) for x in (*t, *r)))
                break
            else:
                raise CampaignError(
                    f"{spec.source}: field 'difficulties.{d.name}': no start pose for desired pose {p + 1} at "
                    f"{np.round(desired[:3], 3).tolist()} inside the scene's bounds with clearance {ps.start_clearance_m} m"
                    f" in {ps.max_tries} tries")
        out.append((desired, disps))
    return out


def expand(spec: CampaignSpec, width: int | None = None, space: _FreeSpace | None = None) -> list[CampaignRun]:
    """Every run of the campaign, in the fixed order (pose-major, then difficulty, then method)."""
    own = space is None
    space = space or free_space(spec)
    try:
        drawn = sample_poses(spec, space)
    finally:
        if own:
            space.close()
    runs = []
    for p, (desired, disps) in enumerate(drawn, start=1):
        for d, disp in zip(spec.difficulties, disps):
            rs = None
            for m in spec.methods:
                rid = campaign_run_id(p, d.name, m)
                if rs is None:
                    rs = run_spec(spec, desired, disp, f"p{p:02d}-{d.name}", width)
                runs.append(CampaignRun(len(runs), rid, p, d.name, m, rs))
    return runs


# ---------------------------------------------------------------------------------- workers
_WORKER_STOP = None


def _watch_parent(ppid: int) -> None:
    """A worker whose parent died (SIGKILL) exits instead of lingering."""
    while True:
        time.sleep(1.0)
        if os.getppid() != ppid:
            os._exit(3)


def _worker_init(stop_event, ppid: int) -> None:
    """Pool worker set-up: one BLAS thread, SIGINT left to the parent, SIGTERM or the parent's stop
    event ends the current run at its next iteration (outcome 'interrupted', never recorded)."""
    one_blas_thread()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from twin.servo import StopFlag

    class _Stop(StopFlag):
        def is_set(self) -> bool:
            if stop_event.is_set() and not super().is_set():
                self.set("campaign stop")
            return super().is_set()

    global _WORKER_STOP
    _WORKER_STOP = _Stop()
    signal.signal(signal.SIGTERM, lambda signum, frame: _WORKER_STOP.set("SIGTERM"))
    threading.Thread(target=_watch_parent, args=(ppid,), daemon=True).start()


def run_task(run_id: str, spec: RunSpec, method: str, out_dir: str, record: bool = False) -> RunSummary:
    """One campaign run in a worker (pool or Ray): :func:`twin.apps.run.execute`, without a
    recording unless ``record``."""
    from twin.apps.run import execute

    return execute(spec, method, Path(out_dir), record=record, stop=_WORKER_STOP, progress=False)


# ---------------------------------------------------------------------------------- progress
def _hms(s: float) -> str:
    s = int(round(max(s, 0)))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """A progress bar with ETA on a terminal (stderr, redrawn while runs go on), else one plain line
    per finished run (stdout, for CI logs)."""

    def __init__(self, total: int, already: int, todo: int, tty: bool | None = None):
        self.total, self.already, self.todo = total, already, todo
        self.n = 0
        self.last = ""
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty() if tty is None else tty

    def _rate_eta(self):
        el = time.perf_counter() - self.t0
        rate = self.n / el * 60 if el > 0 and self.n else None
        eta = (self.todo - self.n) * el / self.n if self.n else None
        return el, rate, eta

    def draw(self) -> None:
        """Redraw the bar (terminal only): call it while waiting."""
        if not self.tty:
            return
        el, rate, eta = self._rate_eta()
        done = self.already + self.n
        w = 30
        k = int(w * done / max(self.total, 1))
        sys.stderr.write(f"\r[{'#' * k}{'.' * (w - k)}] {done}/{self.total}  "
                         f"{'--' if rate is None else f'{rate:.2f}'} runs/min  elapsed {_hms(el)}  "
                         f"ETA {'--' if eta is None else _hms(eta)}  {self.last:<48.48}")
        sys.stderr.flush()

    def update(self, run_id: str, what: str) -> None:
        self.n += 1
        self.last = f"{run_id}: {what}"
        if self.tty:
            self.draw()
        else:
            _, rate, eta = self._rate_eta()
            click.echo(f"[{self.already + self.n}/{self.total}] {run_id}: {what}  ({rate:.2f} runs/min, ETA {_hms(eta)})")

    def close(self) -> None:
        if self.tty and self.n:
            sys.stderr.write("\n")
            sys.stderr.flush()


# ---------------------------------------------------------------------------------- backends
class _PoolBackend:
    """concurrent.futures.ProcessPoolExecutor with the spawn context."""

    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("spawn")
        self.event = ctx.Event()
        self.workers = workers
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                      initargs=(self.event, os.getpid()))
        self.capacity = workers + 1

    def submit(self, run: CampaignRun, out_dir: str):
        return self.ex.submit(run_task, run.run_id, run.spec, run.method, out_dir, run.record)

    def wait(self, handles, timeout: float):
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(handles, timeout=timeout, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, h):
        """(summary, None), (None, error text) or (None, None) when cancelled."""
        from concurrent.futures import CancelledError
        from concurrent.futures.process import BrokenProcessPool

        try:
            return h.result(), None
        except CancelledError:
            return None, None
        except BrokenProcessPool as exc:
            raise _Broken(f"a worker process died ({exc}); rerun with --resume") from None
        except Exception as exc:  # noqa: BLE001 - a failing run is recorded, the campaign goes on
            return None, f"{type(exc).__name__}: {exc}"

    def stop(self, handles) -> None:
        self.event.set()
        for h in handles:
            h.cancel()

    def close(self) -> None:
        self.ex.shutdown(wait=True, cancel_futures=True)


class _Broken(RuntimeError):
    pass


#: ``result()`` of a run whose Ray worker or node died: not finished, not recorded; --resume runs it.
LOST = "lost"


class _RayBackend:
    """The same task on a Ray cluster (``--ray auto|ADDRESS``, or ``local`` for a new local instance)."""

    def __init__(self, address: str, workers: int | None):
        try:
            import ray
        except ImportError:
            raise CampaignError("--ray: Ray is not installed (pip install 'twin[ray]')") from None
        self.ray = ray
        self.started = False
        env = {"env_vars": {"OPENBLAS_NUM_THREADS": "1"}}
        if not ray.is_initialized():
            try:
                if address == "local":
                    ray.init(num_cpus=workers, include_dashboard=False, runtime_env=env, log_to_driver=False)
                else:
                    ray.init(address=address, runtime_env=env, log_to_driver=False)
            except Exception as exc:  # noqa: BLE001 - no cluster there: a one-line input error
                raise CampaignError(f"--ray {address}: cannot start or reach a Ray cluster: {exc}".splitlines()[0]) from None
            self.started = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers or cpus
        self.capacity = self.workers + 1  # one run queued ahead, as the pool: no CPU waits for the next submit
        self.remote = ray.remote(num_cpus=1, max_retries=0)(run_task)

    def submit(self, run: CampaignRun, out_dir: str):
        return self.remote.remote(run.run_id, run.spec, run.method, out_dir, run.record)

    def wait(self, handles, timeout: float):
        ready, _ = self.ray.wait(list(handles), num_returns=1, timeout=timeout)
        return ready

    def result(self, h):
        """As the pool's; (None, LOST) when the task's worker process or node died (a run that
        never finished, never recorded: ``--resume`` runs it again)."""
        ray = self.ray
        ex = ray.exceptions
        lost = tuple(getattr(ex, n) for n in ("WorkerCrashedError", "NodeDiedError", "ObjectLostError",
                                               "OwnerDiedError", "LocalRayletDiedError", "RaySystemError")
                     if hasattr(ex, n))
        try:
            return ray.get(h), None
        except (ray.exceptions.TaskCancelledError,):
            return None, None
        except lost:
            return None, LOST
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if getattr(exc, "cause", None) is not None else exc
            if isinstance(cause, KeyboardInterrupt):
                return None, None
            return None, f"{type(cause).__name__}: {cause}"

    def stop(self, handles) -> None:
        for h in handles:
            self.ray.cancel(h, force=False)  # a running task gets KeyboardInterrupt -> 'interrupted'

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()


# ---------------------------------------------------------------------------------- the campaign
@dataclass
class CampaignReport:
    out_dir: str
    n_runs: int  # in the campaign
    n_selected: int  # after --limit
    n_done_before: int  # skipped (already done; --resume)
    n_done_now: int
    n_errors: int
    n_remaining: int  # selected but not done (interrupted, errors)
    wall_time_s: float
    runs_per_min: float | None
    workers: int
    backend: str
    stopped_by: str | None = None
    n_lost: int = 0  # Ray: runs whose worker or node died (not recorded; --resume runs them)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def run_campaign(config, out=None, workers: int | None = None, width: int | None = None, limit: int | None = None,
                 resume: bool = False, ray: str | None = None, progress: bool | None = None,
                 stop=None) -> CampaignReport:
    """Expand ``config``, skip finished runs (``resume``), run the rest, commit each as it finishes.

    Args:
        config: campaign file path, or a :class:`CampaignSpec`.
        out: results directory (default ``out/campaign/<name>``).
        workers: processes (pool) or concurrent tasks (Ray); default: the CPU count (Ray: the
            cluster's CPUs).
        width: override every run's ``camera.width`` (part of the config hash).
        limit: run only the first ``limit`` runs of the fixed order.
        resume: continue ``out`` (same config hash required); without it an existing database is refused.
        ray: None (process pool), 'auto', 'local' or a Ray address.
        progress: force the progress bar on/off (default: when stderr is a terminal).
        stop: a :class:`twin.servo.StopFlag`; SIGINT / SIGTERM set it while the campaign runs.

    Returns:
        A :class:`CampaignReport`.
    """
    from twin import __version__

    spec = config if isinstance(config, CampaignSpec) else load_campaign(config)
    check_options(limit=limit, workers=workers, width=width)
    out = Path(out) if out is not None else Path("out") / "campaign" / spec.name
    runs = expand(spec, width)
    selected = runs[:limit] if limit else runs
    meta = {"config_json": spec.to_dict(), "config_path": spec.source, "name": spec.name, "kind": "campaign",
            "n_runs": len(runs), "run_order": [r.run_id for r in runs], "twin_version": __version__}
    return run_runs(out, runs, selected, config_hash(spec, width), meta, {"width_override": width}, resume=resume,
                    workers=workers, ray=ray, progress=progress, stop=stop)


def check_options(limit=None, workers=None, width=None, error: type[Exception] = CampaignError) -> None:
    """The numeric options of a campaign or an ensemble, each a one-line error naming the flag."""
    if limit is not None and limit < 1:
        raise error(f"--limit: expected a positive integer, got {limit!r}")
    if workers is not None and workers < 1:
        raise error(f"--workers: expected a positive integer, got {workers!r}")
    if width is not None and width < 8:
        raise error(f"--width: expected at least 8 px, got {width!r}")


def check_calibrations(runs: list) -> None:
    """Read every calibration file the runs use (CalibrationError, one line, before any store is
    made or worker started: a campaign with a bad calibration would fail every run)."""
    from twin.calib import load_rig

    for calib in {r.spec.camera.calib for r in runs}:
        load_rig(calib)


def run_identities(runs: list) -> dict:
    """{run_id: (seq, pose, difficulty, method, sample, experiment)} of an expansion: what the
    store's rows must agree with."""
    return {r.run_id: (r.seq, r.pose, r.difficulty, r.method, r.sample, r.experiment) for r in runs}


def run_runs(out: Path, runs: list, selected: list, h: str, meta: dict, create_meta: dict | None = None, *,
             resume: bool = False, workers: int | None = None, ray: str | None = None, progress: bool | None = None,
             stop=None) -> CampaignReport:
    """Run ``selected`` (a subset of ``runs``, in order) into ``out``'s store: skip the finished ones
    (``resume``, same config hash ``h``), commit each run as it finishes. The engine of campaigns
    and ensembles: SIGINT / SIGTERM, --resume and the backends behave as the module docstring says.

    Args:
        meta: the store's meta (written on create, updated on resume); ``create_meta`` only on create.
    """
    from twin.campaign_store import CampaignStore
    from twin.servo import StopFlag, stop_on_signals

    check_calibrations(selected)
    if resume:  # check the directory before starting any worker or cluster
        store = CampaignStore.resume(out, h, meta, expected=run_identities(runs))
        done = store.done_ids()
    else:
        CampaignStore.check_new(out)
        store, done = None, set()
    todo = [r for r in selected if r.run_id not in done]
    n_before = len(selected) - len(todo)
    stop = stop or StopFlag()
    t0 = time.perf_counter()
    n_now = n_err = n_lost = 0
    backend_name = "ray" if ray else "pool"
    n_workers = workers or (None if ray else (os.cpu_count() or 1))
    backend = None
    try:
        if todo:  # a Ray address that does not answer fails here, before a database is made
            backend = _RayBackend(ray, n_workers) if ray else _PoolBackend(n_workers)
            n_workers = backend.workers
        if store is None:
            store = CampaignStore.create(out, dict(meta, config_hash=h, **(create_meta or {})))
    except BaseException:
        if backend is not None:
            backend.close()
        if store is not None:
            store.close()
        raise
    bar = Progress(len(selected), n_before, len(todo), tty=progress)
    try:
        with stop_on_signals(stop):
            if backend is not None and not stop.is_set():
                queue = list(todo)
                inflight: dict = {}
                stopping = False
                while queue or inflight:
                    if stop.is_set() and not stopping:
                        stopping = True
                        queue.clear()
                        backend.stop(list(inflight))
                    while queue and len(inflight) < backend.capacity:
                        r = queue.pop(0)
                        inflight[backend.submit(r, str(out / "runs" / r.run_id))] = r
                    if not inflight:
                        break
                    bar.draw()
                    for hdl in backend.wait(list(inflight), 0.25):
                        r = inflight.pop(hdl)
                        try:
                            summary, error = backend.result(hdl)
                        except _Broken as exc:
                            if not stop.is_set():
                                stop.set(str(exc))
                            summary = error = None
                        extra = {"sample": r.sample, "experiment": r.experiment, "unknowns": r.unknowns}
                        if error is LOST:
                            n_lost += 1
                            bar.update(r.run_id, "LOST with its Ray worker or node (not recorded; --resume runs it)")
                        elif error is not None:                    # also while stopping: it failed
                            store.record_error(r.run_id, r.seq, r.pose, r.difficulty, r.method, error, **extra)
                            n_err += 1
                            bar.update(r.run_id, f"ERROR {error}")
                        elif summary is not None and summary.outcome != "interrupted":
                            store.record_done(r.run_id, r.seq, r.pose, r.difficulty, r.method, summary, **extra)
                            n_now += 1
                            bar.update(r.run_id, f"{summary.outcome}, CS {'yes' if summary.converged else 'no'}, "
                                                 f"{summary.iterations} it")
    finally:
        bar.close()
        if backend is not None:
            backend.close()
        store.close()
    wall = time.perf_counter() - t0
    return CampaignReport(
        out_dir=str(out), n_runs=len(runs), n_selected=len(selected), n_done_before=n_before, n_done_now=n_now,
        n_errors=n_err, n_remaining=len(todo) - n_now, wall_time_s=wall,
        runs_per_min=(n_now / wall * 60) if n_now and wall > 0 else None, workers=n_workers or 0,
        backend=backend_name, stopped_by=stop.signal_name if stop.is_set() else None, n_lost=n_lost)


def report_line(rep: CampaignReport) -> str:
    """The one-line account of a campaign or ensemble run."""
    rate = f"{rep.runs_per_min:.2f} runs/min" if rep.runs_per_min else "-"
    return (f"{rep.out_dir}: {rep.n_done_before + rep.n_done_now}/{rep.n_selected} runs done "
            f"({rep.n_done_now} now, {rep.n_done_before} before, {rep.n_errors} errors"
            + (f", {rep.n_lost} lost" if rep.n_lost else "") + f") in {rep.wall_time_s:.1f} s, "
            f"{rate}, {rep.workers} {rep.backend} worker{'s' if rep.workers != 1 else ''}")


def exit_status(rep: CampaignReport) -> int | None:
    """The exit code a finished campaign or ensemble ends with (None: 0), after printing why."""
    if rep.stopped_by:
        click.echo(f"stopped ({rep.stopped_by}): {rep.n_remaining} runs not finished; continue with --resume", err=True)
        return 130 if "SIGINT" in rep.stopped_by else 143 if "SIGTERM" in rep.stopped_by else 1
    if rep.n_lost:
        click.echo(f"{rep.n_lost} runs lost with a Ray worker or node: continue with --resume", err=True)
        return 1
    if rep.n_errors:
        return 1
    return None


# ---------------------------------------------------------------------------------- ensembles
#: Bump when an ensemble's expansion changes (part of every ensemble's config hash).
ENSEMBLE_VERSION = "twin-ensemble/1"
MAX_K = 4096


class EnsembleError(RunFileError):
    """An ensemble that cannot be made (no unknowns, a bad flag); one line naming the file or flag."""


def check_k(k) -> int:
    """The number of samples of ``--ensemble``."""
    if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= MAX_K:
        raise EnsembleError(f"--ensemble: expected a number of samples in 1..{MAX_K}, got {k!r}")
    return k


def expand_campaign(spec: CampaignSpec, k: int, seed: int = 0, width: int | None = None, record: bool = False,
                    space=None) -> list[CampaignRun]:
    """The runs of a campaign ensemble: sample k's pose set and unknowns, the whole campaign each."""
    check_k(k)
    unknowns = spec.ensemble_unknowns()
    samples = unknowns.design(k, seed)
    own = space is None
    space = space or free_space(spec)
    runs: list[CampaignRun] = []
    try:
        for i, smp in enumerate(samples):
            spec_k = dataclasses.replace(spec, seed=int(smp.values.get(POSE_SEED, spec.seed)))
            changes = {p: v for p, v in smp.values.items() if p != POSE_SEED}
            resolved: dict = {}
            for r in expand(spec_k, width, space):
                key = id(r.spec)  # the methods of a (pose, difficulty) share one spec
                if key not in resolved:
                    resolved[key] = r.spec.with_fields(changes, spec.source) if changes else r.spec
                runs.append(CampaignRun(len(runs), sample_run_id(i + 1, r.run_id), r.pose, r.difficulty, r.method,
                                        resolved[key], sample=i + 1, unknowns=smp.values, record=record))
    finally:
        if own:
            space.close()
    return runs


def campaign_ensemble_hash(spec: CampaignSpec, seed: int, width: int | None) -> str:
    blob = {"kind": "campaign-ensemble", "version": ENSEMBLE_VERSION, "design": DESIGN_VERSION, "seed": int(seed),
            "campaign": config_hash(spec, width), "unknowns": spec.ensemble_unknowns().to_doc()}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def campaign_ensemble(config, k: int, out=None, *, seed: int = 0, width=None, workers=None, ray=None,
                      resume: bool = False, record: bool = False, progress=None, stop=None):
    """Run a campaign ensemble (K pose sets and unknowns) into ``out``; returns the report."""
    from twin import __version__

    spec = load_campaign(config)
    check_options(workers=workers, width=width, error=CampaignError)
    out = Path(out) if out is not None else Path("out") / "ensemble" / spec.name
    runs = expand_campaign(spec, k, seed, width, record)
    ens = {"k": k, "seed": int(seed), "design": DESIGN_VERSION, "version": ENSEMBLE_VERSION,
           "unknowns": spec.ensemble_unknowns().to_doc(),
           "pose_seeds": sorted({(r.sample, r.unknowns.get(POSE_SEED, spec.seed)) for r in runs})}
    meta = {"kind": "campaign-ensemble", "name": spec.name, "config_json": spec.to_dict(), "ensemble": ens,
            "config_path": str(config), "n_runs": len(runs), "run_order": [r.run_id for r in runs],
            "twin_version": __version__}
    return run_runs(out, runs, runs, campaign_ensemble_hash(spec, seed, width), meta, {"width_override": width},
                    resume=resume, workers=workers, ray=ray, progress=progress, stop=stop)


def finish_ensemble(rep, out, png: bool = True) -> int | None:
    """After an ensemble: write its report and print its summary (when it was not stopped: a
    stopped one is reported by `twin ensemble-report DIR`), the run line; the exit code."""
    from twin.apps.ensemble_report import build_report

    if rep.n_done_before + rep.n_done_now and not rep.stopped_by:
        summary = build_report(out, png=png)
        click.echo("\n" + summary)
    click.echo(report_line(rep))
    if rep.stopped_by:
        click.echo(f"the finished runs so far: twin ensemble-report {out}", err=True)
    return exit_status(rep)


def interrupted_message(rep) -> str:
    """What a Ctrl-C outside the runs' own stop stopped: the start (``rep`` None: no report yet,
    nothing ran) or the ensemble's report, written after every run was recorded."""
    if rep is None:
        return "interrupted before any run started"
    return (f"interrupted while writing the report; the runs are recorded in {rep.out_dir}: "
            f"write the report with twin ensemble-report {rep.out_dir}")


# ---------------------------------------------------------------------------------- CLI
@click.command()
@click.argument("config", type=click.Path(dir_okay=False))
@click.option("--workers", type=int, default=None, help="worker processes (default: CPU count; with --ray: cluster CPUs)")
@click.option("--width", type=int, default=None, help="px per lens for every run (default: the campaign file's)")
@click.option("--limit", type=int, default=None, help="run only the first K runs of the campaign's fixed order")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="results directory [default: out/campaign/<name>]")
@click.option("--resume", is_flag=True, help="continue DIR: skip finished runs, rerun unfinished ones")
@click.option("--ray", "ray_address", default=None, metavar="ADDRESS|auto|local",
              help="run on a Ray cluster ('auto': the running one; 'local': start one here) [extra twin[ray]]")
@click.option("--dry-run", is_flag=True, help="print the expanded runs and exit")
@click.option("--ensemble", "ensemble_k", type=click.IntRange(1, 4096), default=None, metavar="K",
              help="K samples of the file's uncertain: section (default: the pose seed alone), each a whole campaign "
                   "(docs/ensembles.md)")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=0, show_default=True,
              help="--ensemble: the ensemble's seed")
@click.option("--record", is_flag=True, help="--ensemble: also write a Rerun recording of every run")
@gate_options
def campaign(config, workers, width, limit, out, resume, ray_address, dry_run, ensemble_k, seed, record, expect,
             tolerance_pp, junit):
    """Run the campaign CONFIG (e.g. runs/sim/table1.yaml) into DIR/results.sqlite."""
    from twin.apps import gate
    from twin.campaign_store import CampaignStoreError
    from twin.apps.cliutil import fail, input_errors, interrupt_code

    if ensemble_k is not None and (limit is not None or dry_run or expect):
        fail(f"{'--limit' if limit is not None else '--dry-run' if dry_run else '--expect'}: not with --ensemble")
    try:
        gate.check_flags(expect, tolerance_pp, "--tolerance-pp", junit)
        reference = None if expect is None or dry_run else load_campaign_expectation(expect)
    except gate.GateError as exc:
        fail(str(exc))
    if ensemble_k is None and (seed or record):
        fail(f"{'--seed' if seed else '--record'}: only with --ensemble K")
    rep = None
    try:
        if ensemble_k is not None:
            rep = campaign_ensemble(config, ensemble_k, out, seed=seed, width=width, workers=workers, ray=ray_address,
                                    resume=resume, record=record)
            code = finish_ensemble(rep, rep.out_dir)
        elif dry_run:
            spec = load_campaign(config)
            runs = expand(spec, width)
            def f(v):
                return "[" + ", ".join(f"{x:8.3f}" for x in v) + "]"

            click.echo("run id              desired t (m)                    desired θu (deg)"
                       "                 Δt (m)                           Δθu (deg)")
            for r in runs[:limit] if limit else runs:
                d, dp = r.spec.displacement, r.spec.plant.desired_pose
                click.echo(f"{r.run_id:<18}  {f(dp.t_m)}  {f(dp.thetau_deg)}  {f(d.t_m)}  {f(d.thetau_deg)}")
            click.echo(f"config hash {config_hash(spec, width)}")
            return
        else:
            rep = run_campaign(config, out=out, workers=workers, width=width, limit=limit, resume=resume,
                               ray=ray_address)
    except (CampaignError, CampaignStoreError, *input_errors()) as exc:
        fail(str(exc))
    except KeyboardInterrupt as exc:  # outside the runs' own stop (SIGINT while they run stops them cleanly)
        click.echo(interrupted_message(rep), err=True)
        sys.exit(interrupt_code(exc))
    if ensemble_k is None:
        click.echo(report_line(rep))
        code = exit_status(rep)
        if code is None and reference is not None:
            try:
                code = gate.finish(directory_checks(rep.out_dir, reference, TOLERANCE_PP if tolerance_pp is None
                                                    else tolerance_pp), junit, f"gate (--expect {expect})") or None
            except input_errors() as exc:
                fail(str(exc))
    if code:
        sys.exit(code)
