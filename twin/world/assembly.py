"""One way to open a PyBullet world: a DIRECT client, a scene, optionally the A0509, and a renderer
for the rig's lenses -- :func:`open_world`, used by every run, snapshot, planner, benchmark and
render worker, so that all of them build the same world in the same order. With render workers
(:class:`ParallelDHRenderer`) each worker process opens the same world with it
(:func:`render_worker`) and renders one lens.

Order matters: TinyRenderer draws bodies in creation order, which can decide exact depth ties, so
the scene is built first and the arm loaded after it, at the scene's mount.
"""

from __future__ import annotations

import os
import traceback
from dataclasses import dataclass, field

import numpy as np

from twin.records import LensImage
from twin.threads import one_blas_thread
from twin.world.client import connect_direct, disconnect
from twin.world.settings import LightSettings, RenderSettings


@dataclass
class World:
    """An open PyBullet world (close it, or use it as a context manager).

    Attributes:
        client_id: the DIRECT client.
        scene: the :class:`twin.world.scenes.Scene`, or None for a bare client.
        robot: the :class:`twin.world.robot.A0509`, or None.
        renderer: a DHRenderer (or ParallelDHRenderer with render workers), or None.
        cameras: the lenses the renderer draws (c1, c2).
        T_flange_lens: each lens's pose in the rig (flange) frame, for :meth:`render`.
    """

    client_id: int
    scene: object = None
    robot: object = None
    renderer: object = None
    cameras: tuple = ()
    T_flange_lens: tuple = ()
    _closers: list = field(default_factory=list, repr=False)

    @property
    def parallel(self) -> bool:
        return self.renderer is not None and not hasattr(self.renderer, "render_lens")

    def render(self, T_world_rig, iteration: int = 0, lenses=None, with_range: bool = False,
               robot_mask: bool = False, post_args=None) -> list:
        """The ideal images of the lenses at rig pose ``T_world_rig`` in the world's current state,
        lit as the scene is at servo ``iteration``. Only ``lenses`` are drawn (others come back
        blank), except with render workers, which always draw both. With ``robot_mask`` (and the
        arm in the world) each image marks where the arm's own links are seen. ``post_args``
        (render workers only): arguments of the workers' post-processing, whose results come back
        instead of the images (:meth:`ParallelDHRenderer.install`)."""
        light = self.scene.light_at(iteration) if self.scene is not None else None
        poses = [np.asarray(T_world_rig, float) @ T for T in self.T_flange_lens]
        if self.parallel:
            return self.renderer.render(poses, light=light, with_range=with_range, robot_mask=robot_mask,
                                        post_args=post_args)
        if post_args is not None:
            raise ValueError("post-processing arguments need render workers")
        bodies = (self.robot.body_id,) if robot_mask and self.robot is not None else ()
        if lenses is None or tuple(lenses) == tuple(range(len(poses))):
            return self.renderer.render(poses, light=light, with_range=with_range, mask_bodies=bodies)
        return [self.renderer.render_lens(i, T, light, with_range, bodies) if i in lenses else LensImage.blank(c)
                for i, (c, T) in enumerate(zip(self.cameras, poses))]

    def close(self) -> None:
        """Close the renderer (workers, GL context) and the client; safe to call twice."""
        closers, self._closers = self._closers, []
        for c in reversed(closers):
            try:
                c()
            except Exception:  # noqa: BLE001 - best effort at teardown
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_world(scene: str | None = None, seed: int = 0, *, overrides: dict | None = None, robot: bool = False,
               cameras=None, T_flange_lens=None, settings: RenderSettings | None = None, workers: int = 0,
               urdf_path=None) -> World:
    """Open a world.

    Args:
        scene: a scene name (:func:`twin.world.scenes.build_scene`), or None for an empty client.
        seed: the scene's texture seed.
        overrides: scene parameter overrides (plain data: render workers get them too).
        robot: load the A0509 at the scene's mount (the world origin without a scene).
        cameras: lenses to render (none: no renderer).
        T_flange_lens: the lenses' poses in the flange frame (for :meth:`World.render`).
        settings: render settings; a None light is the scene's light.
        workers: 2 renders the lenses in two worker processes (each opens the same world); 0 in
            this process.
        urdf_path: another URDF for the arm.

    Raises:
        twin.world.scenes.SceneError: unknown or malformed scene; ValueError from the robot model.
    """
    cid = connect_direct()
    world = World(cid)
    world._closers.append(lambda: disconnect(cid))
    try:
        if scene is not None:
            from twin.world.scenes import build_scene

            world.scene = build_scene(cid, scene, seed, **(overrides or {}))
        if robot:
            from twin.world.robot import A0509

            base = None if world.scene is None else world.scene.T_world_base
            if world.scene is not None and base is None:
                from twin.world.scenes import SceneError

                raise SceneError(f"scene {scene!r} has no robot mount")
            finish = "white" if world.scene is None else world.scene.arm_finish
            world.robot = A0509.load(cid, T_world_base=base, urdf_path=urdf_path, finish=finish)
        if cameras is not None:
            settings = settings if settings is not None else RenderSettings()
            if settings.light is None:
                settings = settings.with_light(world.scene.base_light if world.scene is not None else LightSettings())
            world.cameras = tuple(cameras)
            world.T_flange_lens = tuple(np.asarray(T, float) for T in (T_flange_lens or ()))
            if workers and workers > 1:
                world.renderer = ParallelDHRenderer(cameras, settings, scene=world.scene, robot=world.robot)
            else:
                from twin.world.renderer import DHRenderer

                world.renderer = DHRenderer(cid, cameras, settings)
            world._closers.append(world.renderer.close)
        return world
    except BaseException:
        world.close()
        raise


def render_worker(conn, spec: dict) -> None:  # pragma: no cover - runs in a child process
    """Main function of a ParallelDHRenderer worker: open the world of ``spec`` and render its lens
    on request; with a post-processing callable installed (:meth:`ParallelDHRenderer.install`),
    a request that carries arguments for it is answered with ``post(lens_image, args)`` instead of
    the image, and ``repost`` applies it again to the last image with new arguments."""
    try:
        import cv2

        cv2.setNumThreads(1)
        one_blas_thread()
        os.environ.setdefault("LP_NUM_THREADS", "1")  # renderer 'gl' on llvmpipe: one thread per worker
        name, seed, overrides = spec["scene"]
        world = open_world(name, seed, overrides=overrides, robot=spec["robot"], cameras=[spec["camera"]],
                           settings=spec["settings"])
        renderer = world.renderer
        conn.send(("ready", renderer.masks[0], renderer.describe()))
        post, last = None, None
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                break
            if msg[0] == "stats":
                conn.send(("stats", dict(renderer.stats)))
                continue
            if msg[0] == "install":
                post = msg[1]
                conn.send(("installed",))
                continue
            if msg[0] == "repost":
                conn.send(("post", post(last, msg[1])))
                continue
            _, q, t_s, light, T, with_range, robot_mask, post_args = msg
            if world.robot is not None and q is not None:
                world.robot.set_joint_positions(np.asarray(q, dtype=float))
            if t_s is not None:
                world.scene.set_time(t_s)
            bodies = (world.robot.body_id,) if robot_mask and world.robot is not None else ()
            li = renderer.render([T], light, with_range, bodies)[0]
            if post is not None and post_args is not None:
                last = li
                conn.send(("post", post(li, post_args)))
            else:
                conn.send(("image", li.image, li.range_m, li.robot_mask))
        world.close()
    except Exception:
        try:
            conn.send(("error", traceback.format_exc()))
        except Exception:
            pass
    finally:
        conn.close()


class ParallelDHRenderer:
    """One spawn-started worker process per lens, each with its own DIRECT client rebuilt from the
    replicable description of the world: the scene (name, seed, overrides) and the robot.

    Per call the main process sends the replicable state -- robot joint positions (or None),
    scene time, light and lens pose -- and the workers render in parallel. The images are
    bit-identical to :class:`DHRenderer` rendering the same state (same code per lens) when the
    main world was built the way the workers build theirs, by :func:`open_world`
    (the scene, then the arm at the scene's mount: TinyRenderer draws in creation order, which can
    decide exact depth ties).

    Args:
        cameras: UnifiedCamera per lens.
        settings: :class:`RenderSettings`.
        scene: a :class:`twin.world.scenes.Scene` (its name, seed, overrides and current time are
            used) or a scene name.
        seed, overrides: when ``scene`` is a name.
        robot: an A0509 object (its joint positions are read on every call unless passed), True to
            load one at the scene's mount, or False/None for no robot.
        worker: the workers' main function ``worker(conn, spec)`` (default :func:`render_worker`).
        start_timeout_s: how long to wait for the workers to build their worlds.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, cameras, settings: RenderSettings | None = None, *, scene, seed: int = 0,
                 overrides: dict | None = None, robot=None, worker=None, start_timeout_s: float = 120.0):
        import multiprocessing as mp

        self.cameras = list(cameras)
        self.settings = settings if settings is not None else RenderSettings()
        if self.settings.light is None:
            self.settings = self.settings.with_light(LightSettings())
        if isinstance(scene, str):
            self._scene_obj = None
            spec_scene = (scene, int(seed), dict(overrides or {}))
        else:
            self._scene_obj = scene
            spec_scene = scene.spec
        self._robot_obj = robot if (robot is not None and robot is not False and robot is not True) else None
        with_robot = bool(robot)
        worker = render_worker if worker is None else worker
        ctx = mp.get_context("spawn")
        self._procs, self._conns = [], []
        self.masks = []
        self.worker_describe = []  # each worker's DHRenderer.describe()
        self._closed = False
        try:
            for cam in self.cameras:
                parent, child = ctx.Pipe()
                spec = {"scene": spec_scene, "robot": with_robot, "camera": cam, "settings": self.settings}
                proc = ctx.Process(target=worker, args=(child, spec), daemon=True)
                proc.start()
                child.close()
                self._procs.append(proc)
                self._conns.append(parent)
            for conn in self._conns:
                if not conn.poll(start_timeout_s):
                    raise RuntimeError("render worker did not start in time")
                try:
                    msg = conn.recv()
                except EOFError:
                    raise RuntimeError("a render worker died while building its world") from None
                if msg[0] == "error":
                    raise RuntimeError(f"render worker failed:\n{msg[1]}")
                self.masks.append(msg[1])
                self.worker_describe.append(msg[2])
        except BaseException:
            self.close()
            raise

    def render(self, T_world_lenses, light: LightSettings | None = None, with_range: bool = False, *,
               joint_positions=None, time_s: float | None = None, robot_mask: bool = False,
               post_args=None) -> list:
        """Like :meth:`DHRenderer.render`; the world state is ``joint_positions`` (default: the robot
        object's current ones) and ``time_s`` (default: the scene object's current time).

        ``post_args``: one argument per lens for the workers' installed post-processing
        (:meth:`install`); the result is then the list of what it returned, one per lens."""
        if self._closed:
            raise RuntimeError("ParallelDHRenderer is closed")
        if len(T_world_lenses) != len(self.cameras):
            raise ValueError(f"expected {len(self.cameras)} lens poses, got {len(T_world_lenses)}")
        if joint_positions is None and self._robot_obj is not None:
            joint_positions = self._robot_obj.joint_positions()
        if time_s is None and self._scene_obj is not None:
            time_s = self._scene_obj.time_s
        q = None if joint_positions is None else np.asarray(joint_positions, dtype=float)
        light = self.settings.light if light is None else light
        args = [None] * len(self._conns) if post_args is None else list(post_args)
        for conn, T, a in zip(self._conns, T_world_lenses, args):
            conn.send(("render", q, time_s, light, np.asarray(T, dtype=float), bool(with_range), bool(robot_mask), a))
        out = []
        for conn, mask in zip(self._conns, self.masks):
            msg = self._receive(conn)
            out.append(msg[1] if msg[0] == "post" else LensImage(msg[1], mask, msg[2], msg[3]))
        return out

    def install(self, posts) -> None:
        """Give worker i the picklable callable ``posts[i]`` (or None): ``post(lens_image, args)``
        runs in the worker on its lens's image whenever :meth:`render` passes arguments for it --
        per-lens work done where the lens is rendered, in parallel."""
        if self._closed:
            raise RuntimeError("ParallelDHRenderer is closed")
        for conn, post in zip(self._conns, posts):
            conn.send(("install", post))
        for conn in self._conns:
            self._receive(conn)

    def repost(self, post_args) -> list:
        """The installed post-processing applied again to each worker's last image, with new
        arguments (one per lens); returns what it returned."""
        for conn, a in zip(self._conns, post_args):
            conn.send(("repost", a))
        return [self._receive(conn)[1] for conn in self._conns]

    def _receive(self, conn):
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            self.close()
            raise RuntimeError("a render worker died") from None
        if msg[0] == "error":
            self.close()
            raise RuntimeError(f"render worker failed:\n{msg[1]}")
        return msg

    def worker_stats(self) -> list:
        """Each worker's :attr:`DHRenderer.stats`."""
        out = []
        for conn in self._conns:
            conn.send(("stats",))
            out.append(self._receive(conn)[1])
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close",))
            except Exception:
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
        for conn in self._conns:
            conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


