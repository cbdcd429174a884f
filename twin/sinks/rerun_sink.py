"""Rerun recording (.rrd) of a servo run, written headless, with a blueprint that lays it out.

Entities:
    images/{c1,c2}/{desired,current,difference}   JPEG-compressed grey images (difference:
        128 + (I - I*) / 2, so zero error is mid-grey)
    error/cost                                     ||e||^2 (eq. 9)
    velocity                                       twist sent to the plant (rig frame): vx vy vz wx wy wz
    pose_error/{tx,ty,tz}_mm, pose_error/{rx,ry,rz}_deg
    conditioning/cond                              cond(L_Theta)
    alignment/{t,r}                                cosines of the twist with the goal's twist xi =
                                                   log(T_rig^-1 T_desired), translation and rotation
    plant/move_s                                   a step move's duration (``plant.command: step``)
    safety/<margin>                                limit margins reported by the plant (SI: m, rad, m^3);
                                                   names of the closest pair / joint / bound as TextLog
    joints/<joint>_deg                             joint positions (arm runs)
    {error,velocity,pose_error,safety}/violation   a marker (red cross) at the iteration of a violation,
                                                   on each time-series plot
    world/rig, world/desired, world/start          rig frames; world/{rig,desired}/{c1,c2} the lens frames
    world/trajectory, world/straight_line          the rig origin's path and the straight line start -> goal
    world/scene/<body>                             the scene's static meshes (static, one colour each)
    world/scene/people/<person>[/<body>]           people: meshes in their frame, moved every iteration
    world/robot                                    the URDF (viewer's loader) + per-joint transforms
    world/violation                                where the violation happened
    events                                         violations and the outcome (TextLog)
Timelines: ``iteration`` (sequence) and ``sim_time`` (duration, s).

The 3D content comes from :attr:`twin.records.RunInfo.view` (plain data: robot model, scene meshes,
people's paths, lens poses), never from the world itself. The blueprint (:func:`blueprint`) is sent
with every recording: the six images in a grid, the 3D cell, and the time series.

Writing happens on a background thread (``background=True``, the default): each hook copies what
it needs and queues the logging, so JPEG encoding and Rerun's serialisation overlap the next
acquisition instead of adding to the iteration. The queue is bounded (the loop waits if the writer
falls behind).

Checkpoints: the stream goes to memory (``RecordingStream.binary_stream``), and every
``checkpoint_every`` iterations what it holds is written as a finished segment (an RRD stream with
its footer) ``recording.rrd.d/NNNN.rrd``, atomically through :mod:`twin.rundir`, before the
run's checkpoint summary. At the end the segments are joined (``rerun rrd merge``) into
``recording.rrd`` and removed -- before the final summary is written, so a summary that says the
run ended always stands beside a finished recording. A run killed at any moment leaves the
segments up to its last checkpoint, each of which ``rerun rrd verify`` accepts and the viewer
opens (``rerun DIR/recording.rrd.d/*.rrd``); ``twin repair DIR`` joins them into
``recording.rrd``. A write that fails (a full disk, a file-size limit, a read-only directory)
raises :class:`twin.rundir.OutputError` at the next step, which ends the run at once.
"""

from __future__ import annotations

import importlib.util
import os
import queue
import shutil
import subprocess
import sys
import threading
import uuid
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from twin.rundir import OutputError, make_dir, output_error, write_bytes
from twin.sinks import Sink

JPEG_QUALITY = 80
#: Rerun batches what is logged into chunks at most this often (its default is 0.2 s: ~3 iterations
#: per chunk, whose per-chunk overhead then outweighs the scalars in it).
FLUSH_TICK_S = 2.0
#: Iterations per recording segment of a run without checkpoints.
SEGMENT_EVERY = 50
VEL_NAMES = ("vx", "vy", "vz", "wx", "wy", "wz")
LENS = ("c1", "c2")
IMAGE_KINDS = ("current", "desired", "difference")
#: Time-series groups that carry a violation marker: on the cost curve (error), at the pose
#: error's norm (pose_error), at 0 (velocity, safety: where a margin crosses its limit).
MARKER_GROUPS = ("error", "velocity", "pose_error", "safety")
VIOLATION_RGB = (230, 0, 0)


def blueprint(robot: bool = False):
    """The recording's layout: the lenses' current / desired / difference images in a grid and the
    3D cell on the left; cost, twist, pose error, safety margins (and cond(L), joints, events in
    tabs) on the right."""
    import rerun.blueprint as rrb

    images = rrb.Grid(*[rrb.Spatial2DView(origin=f"/images/{lens}/{kind}", name=f"{lens} {kind}")
                        for lens in LENS for kind in IMAGE_KINDS], grid_columns=3, name="lenses")
    cell = rrb.Spatial3DView(origin="/world", name="cell")
    tabs = [rrb.TimeSeriesView(origin="/conditioning", name="cond(L)"),
            rrb.TimeSeriesView(origin="/alignment", name="alignment cos(v, xi)")]
    if robot:
        tabs.append(rrb.TimeSeriesView(origin="/joints", name="joints (deg)"))
    tabs.append(rrb.TextLogView(origin="/events", name="events"))
    series = rrb.Vertical(
        rrb.TimeSeriesView(origin="/error", name="photometric cost ||e||^2"),
        rrb.TimeSeriesView(origin="/velocity", name="twist v_rig (m/s, rad/s)"),
        rrb.TimeSeriesView(origin="/pose_error", name="pose error (mm, deg)"),
        rrb.TimeSeriesView(origin="/safety", name="safety margins (m, rad, m^3)"),
        rrb.Tabs(*tabs), name="time series")
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(images, cell, row_shares=[2, 3]), series, column_shares=[3, 2]),
                         collapse_panels=True)


def _part(name) -> str:
    import rerun as rr

    return rr.escape_entity_path_part(str(name))


def rerun_cli() -> list[str]:
    """The command of Rerun's CLI (the binary of the ``rerun_cli`` package, else ``rerun`` on PATH)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / "rerun"
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    return [exe]


def segments_dir(path) -> Path:
    """Where the finished segments of recording ``path`` go while its run goes on."""
    path = Path(path)
    return path.with_name(path.name + ".d")


def join_segments(path) -> Path | None:
    """Join the segments of ``path`` (:func:`segments_dir`) into ``path``, atomically, and remove
    them; None when there are none. Raises OutputError (one line) when the join cannot be written."""
    path = Path(path)
    d = segments_dir(path)
    parts = sorted(d.glob("[0-9]*.rrd")) if d.is_dir() else []
    if not parts:
        return None
    if len(parts) == 1:
        try:
            os.replace(parts[0], path)
        except OSError as exc:
            raise output_error(path, exc) from None
    else:
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            done = subprocess.run([*rerun_cli(), "rrd", "merge", *map(str, parts), "-o", str(tmp)],
                                  capture_output=True, text=True, env={**os.environ, "RUST_LOG": "error"})
        except OSError as exc:
            raise OutputError(f"{path}: cannot join the recording's segments: {exc.strerror or exc}") from None
        try:
            if done.returncode != 0:
                last = (done.stderr.strip().splitlines() or ["rerun rrd merge failed"])[-1]
                why = "file too large (over the file-size limit)" if done.returncode == -25 else last[-200:]
                raise OutputError(f"{path}: cannot write: {why} (the segments stay in {d})")
            os.replace(tmp, path)
        except OSError as exc:
            raise output_error(path, exc) from None
        finally:
            tmp.unlink(missing_ok=True)
    shutil.rmtree(d, ignore_errors=True)
    return path


def _u8(img) -> np.ndarray:
    return np.clip(np.asarray(img), 0, 255).astype(np.uint8)


class RerunSink(Sink):
    """Writes one ``.rrd`` file per run.

    Args:
        path: output file.
        name: recording name (application id is 'twin-dhpvs').
        robot: optional dict {urdf_path, T_world_base, joint_names}: the URDF is logged once through
            the viewer's loader under ``world/robot`` and its joints are moved every step with
            named-frame transforms (``rerun.urdf.UrdfJoint.compute_transform``). Default: the
            ``robot`` of the run's view.
        trajectory_every: re-log the trajectory strip every this many iterations.
        checkpoint_every: write a finished segment every this many iterations (0: every
            :data:`SEGMENT_EVERY`, so that the stream never holds more than that in memory).
    """

    def __init__(self, path, name: str = "run", robot=None, trajectory_every: int = 10, background: bool = True,
                 checkpoint_every: int = 0):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        make_dir(self.path.parent)
        self.segments = segments_dir(self.path)
        shutil.rmtree(self.segments, ignore_errors=True)
        rid = uuid.uuid5(uuid.NAMESPACE_URL, f"twin/{name}")
        self.rec = rr.RecordingStream("twin-dhpvs", recording_id=rid,
                                      batcher_config=rr.ChunkBatcherConfig(flush_tick=FLUSH_TICK_S, flush_num_bytes=4 << 20))
        self._stream = self.rec.binary_stream()
        self._n_segments = 0
        self.checkpoint_every = int(checkpoint_every) or SEGMENT_EVERY
        self._steps = 0
        self.robot = robot
        self.people = {}
        self.every = trajectory_every
        self.points = []
        self.desired = None
        self._joints = None
        self._last_names = {}
        self._closed = False
        self._error = None
        self._queue = queue.Queue(maxsize=16) if background else None
        if background:
            self._thread = threading.Thread(target=self._work, name="rerun-sink", daemon=True)
            self._thread.start()

    # --- background writer --------------------------------------------------------------

    def _work(self):
        while True:
            job = self._queue.get()
            if job is None:
                return
            if self._error is None:
                try:
                    job()
                except BaseException as exc:  # noqa: BLE001 - raised by the loop's next hook
                    self._error = exc

    def _submit(self, job, wait: bool = False):
        self._raise()
        if self._queue is None:
            job()
            return
        if not wait:
            self._queue.put(job)
            return
        done = threading.Event()

        def then():
            try:
                job()
            finally:
                done.set()

        self._queue.put(then)
        done.wait()
        self._raise()

    def _raise(self):
        """The writer's error, as one line naming the file (OutputError) or the recording."""
        exc = self._error
        if exc is None:
            return
        if isinstance(exc, OutputError):
            raise exc
        raise OutputError(f"{self.path}: cannot record: {type(exc).__name__}: {exc}") from exc

    def _write_segment(self):
        """What the stream holds since the last segment, as the next finished segment file."""
        data = self._stream.read(flush=True)
        if not data:
            return
        make_dir(self.segments)
        write_bytes(self.segments / f"{self._n_segments:04d}.rrd", bytes(data))
        self._n_segments += 1

    # --- helpers -----------------------------------------------------------------------

    def _frame(self, entity, T, static=False, axis_length=0.1):
        rr = self.rr
        T = np.asarray(T, dtype=float)
        self.rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=static)
        self.rec.log(entity, rr.TransformAxes3D(axis_length), static=static)

    def _image(self, entity, img, static=False):
        ok, buf = cv2.imencode(".jpg", _u8(img), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError(f"JPEG encoding failed for {entity}")
        self.rec.log(entity, self.rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"), static=static)

    # --- hooks -------------------------------------------------------------------------

    def on_start(self, info):
        desired = [np.array(i, dtype=np.float32) for i in info.desired_images]
        self._submit(lambda: self._start(info, desired))

    def on_step(self, r):
        r = replace(r, images=[np.array(i, copy=True) for i in r.images], margins=dict(r.margins))
        self._steps += 1
        checkpoint = self.checkpoint_every and self._steps % self.checkpoint_every == 0 and r.violation is None
        if checkpoint:     # the segment is on disk before the run's checkpoint summary
            self._submit(lambda: (self._step(r), self._write_segment()), wait=True)
        else:
            self._submit(lambda: self._step(r))

    def on_end(self, result):
        """Finish the recording: the last segment, then the segments joined into the ``.rrd``."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._error is None:
                self._submit(lambda: self._end(result))
        finally:
            if self._queue is not None:
                self._queue.put(None)
                self._thread.join()
        self._raise()
        join_segments(self.path)

    # --- logging (on the writer thread) ----------------------------------------------------

    def _start(self, info, desired):
        rr = self.rr
        rec = self.rec
        view = getattr(info, "view", None)
        view = view if isinstance(view, dict) else {}
        if self.robot is None:
            self.robot = view.get("robot")
        rec.send_blueprint(blueprint(robot=self.robot is not None))
        self.desired = desired
        for lens, img in zip(LENS, desired):
            self._image(f"images/{lens}/desired", img, static=True)
        rec.log("velocity", rr.SeriesLines(names=list(VEL_NAMES)), static=True)
        for group in MARKER_GROUPS:
            rec.log(f"{group}/violation", rr.SeriesPoints(colors=[VIOLATION_RGB], markers=["cross"], names=["violation"],
                                                          marker_sizes=[8.0]), static=True)
        self._frame("world/desired", info.T_world_desired, static=True)
        self._frame("world/start", info.T_world_start, static=True)
        for lens, T in zip(LENS, view.get("T_rig_lenses") or ()):
            for parent in ("world/rig", "world/desired"):
                self._frame(f"{parent}/{lens}", T, static=True, axis_length=0.05)
        self._scene(view.get("scene"))
        rec.log("world/straight_line", rr.LineStrips3D([[info.T_world_start[:3, 3], info.T_world_desired[:3, 3]]],
                                                       colors=[[0, 200, 0]]), static=True)
        self._joints = None
        if self.robot is not None:
            try:
                import rerun.urdf as rru

                urdf = str(self.robot["urdf_path"])
                self._frame("world/robot", self.robot["T_world_base"], static=True, axis_length=0.0)
                rec.log_file_from_path(urdf, entity_path_prefix="world/robot", static=True)
                tree = rru.UrdfTree.from_file_path(urdf, entity_path_prefix="world/robot")
                by_name = {j.name: j for j in tree.joints()}
                self._joints = [by_name[n] for n in self.robot["joint_names"]]
            except Exception as exc:  # noqa: BLE001 - the recording goes on without the model
                rec.log("events", rr.TextLog(f"URDF not logged: {exc}", level="WARN"), static=True)

    def _scene(self, scene) -> None:
        """The scene's meshes, once: static bodies where they stand, people in their own frames."""
        if not scene:
            return
        rr = self.rr
        for m in scene.get("meshes", ()):
            mesh = rr.Mesh3D(vertex_positions=m["vertices"], triangle_indices=m["triangles"],
                             vertex_normals=m.get("normals"), albedo_factor=[*m["rgb"], 255], face_rendering="Front")
            if m.get("person"):
                self.rec.log(f"world/scene/people/{_part(m['person'])}/{_part(m['name'])}", mesh, static=True)
                continue
            entity = f"world/scene/{_part(m['name'])}"
            T = np.asarray(m["T_world_body"], float)
            self.rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            self.rec.log(entity, mesh, static=True)
        self.people = dict(scene.get("people") or {})

    def _step(self, r):
        rr = self.rr
        rec = self.rec
        rec.set_time("iteration", sequence=int(r.iteration))
        rec.set_time("sim_time", duration=float(r.time_s))
        for i, (lens, img) in enumerate(zip(LENS, r.images)):
            self._image(f"images/{lens}/current", img)
            if self.desired is not None:
                self._image(f"images/{lens}/difference", 128.0 + 0.5 * (np.asarray(img, np.float32) - self.desired[i]))
        if np.isfinite(r.cost):
            rec.log("error/cost", rr.Scalars(r.cost))
        if np.isfinite(r.cond):
            rec.log("conditioning/cond", rr.Scalars(r.cond))
        rec.log("velocity", rr.Scalars(np.asarray(r.v_rig, dtype=float)))
        for name, c in (("t", r.alignment_t), ("r", r.alignment_r)):
            if np.isfinite(c):
                rec.log(f"alignment/{name}", rr.Scalars(float(c)))
        if r.move_s is not None:
            rec.log("plant/move_s", rr.Scalars(float(r.move_s)))
        for k, name in enumerate(("tx", "ty", "tz")):
            rec.log(f"pose_error/{name}_mm", rr.Scalars(r.error.t_mm[k]))
        for k, name in enumerate(("rx", "ry", "rz")):
            rec.log(f"pose_error/{name}_deg", rr.Scalars(r.error.r_deg[k]))
        for k, val in r.margins.items():
            if isinstance(val, (int, float)) and np.isfinite(val):
                rec.log(f"safety/{k}", rr.Scalars(float(val)))
            elif isinstance(val, (str, list, tuple)) and val:  # which pair / joint / bound is closest
                name = "|".join(map(str, val)) if isinstance(val, (list, tuple)) else val
                if self._last_names.get(k) != name:
                    rec.log(f"safety/{k}", rr.TextLog(f"{k}: {name}"))
                    self._last_names[k] = name
        if self.robot is not None and r.q is not None:
            for n, qi in zip(self.robot["joint_names"], r.q):
                rec.log(f"joints/{n}_deg", rr.Scalars(float(np.degrees(qi))))
        self._frame("world/rig", r.T_world_rig)
        for name, person in self.people.items():
            x, y, yaw = person["path"].pose_xy_yaw(r.time_s)
            rec.log(f"world/scene/people/{_part(name)}",
                    rr.Transform3D(translation=[x, y, person["floor_z"]],
                                   rotation=rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=yaw)))
        self.points.append(np.asarray(r.T_world_rig)[:3, 3].copy())
        if len(self.points) % self.every == 1 or self.every == 1:
            rec.log("world/trajectory", rr.LineStrips3D([self.points], colors=[[255, 120, 0]]))
        if self._joints is not None and r.q is not None:
            for joint, qi in zip(self._joints, r.q):
                rec.log("world/robot/joint_transforms", joint.compute_transform(float(qi), clamp=False))
        if r.violation is not None:
            v = r.violation
            rec.log("events", rr.TextLog(f"violation {v.message()}", level="ERROR"))
            p = np.asarray(r.T_world_rig)[:3, 3]
            rec.log("world/violation", rr.Points3D([p], radii=[0.03], colors=[[255, 0, 0]], labels=[v.kind]))
            at = {"error": r.cost if np.isfinite(r.cost) else 0.0, "pose_error": r.error.t_norm_mm}
            for group in MARKER_GROUPS:
                rec.log(f"{group}/violation", rr.Scalars(float(at.get(group, 0.0))))

    def _end(self, result):
        rr = self.rr
        rec = self.rec
        self.points.append(np.asarray(result.T_world_final)[:3, 3])
        rec.log("world/trajectory", rr.LineStrips3D([self.points], colors=[[255, 120, 0]]))
        rec.log("events", rr.TextLog(f"outcome {result.outcome}: {result.reason}", level="INFO"))
        self._write_segment()
        rec.disconnect()
        self._write_segment()


def quat_xyzw(R) -> np.ndarray:
    return Rotation.from_matrix(np.asarray(R)).as_quat()
