"""``twin snapshot``: one dual-fisheye acquisition written as a PNG (c1 | c2 side by side), so that a
person can look at what the twin sees."""

from __future__ import annotations

import sys
from pathlib import Path

import click
import numpy as np

from twin.validate import InputError


def snapshot_image(scene: str = "lab", joints_deg=None, pose=None, width: int = 200, seed: int = 0,
                   calib=None, time_s: float = 0.0, iteration: int = 0, settings=None) -> np.ndarray:
    """Render one acquisition and return the (W, 2W) uint8 image c1 | c2, 0 outside the circles.

    Args:
        scene: scene name.
        joints_deg: the arm's six joint angles (deg), within the URDF limits; default: the 'ready'
            configuration.
        pose: (x, y, z, rx, ry, rz) = T_world_flange (m, theta*u in deg) of a free rig (no arm),
            inside the scene's cell box.
        width: image width per lens (px); the height equals the width.
        seed: scene texture seed.
        calib: rig calibration YAML (default: ``$TWIN_CALIB`` or the repository's file).
        time_s: scene time (moves the people of ``lab_people``).
        iteration: servo iteration (selects the light of a light schedule, e.g. ``hall``).
        settings: :class:`twin.world.settings.RenderSettings` (the scene's light if its light is None).

    Raises:
        InputError: joints outside their limits, a pose outside the scene, both given, a scene without
        a robot for ``joints_deg``.
    """
    from twin.calib import load_rig
    from twin.cell import R_WORLD_RIG_DEFAULT
    from twin.geometry import make_pose, pose_from_tu
    from twin.world.assembly import open_world
    from twin.world.catalog import base_pose_from_params, scene_params

    if joints_deg is not None and pose is not None:
        raise InputError("--joints and --pose: give one of them, not both")
    rig = load_rig(calib, width=int(width))
    has_mount = base_pose_from_params(scene_params(scene)) is not None
    if joints_deg is not None and not has_mount:
        raise InputError(f"--joints: scene {scene!r} has no robot: use --pose")
    arm = pose is None and has_mount
    with open_world(scene, seed, robot=arm, cameras=rig.cameras, T_flange_lens=rig.T_flange_camera,
                    settings=settings) as world:
        sc = world.scene
        sc.set_time(time_s)
        if arm:
            robot = world.robot
            if joints_deg is None:
                q = robot.named_configuration("ready")
            else:
                q = np.radians(np.asarray(joints_deg, float))
                for name, qi, lo, hi in zip(robot.joint_names, q, robot.lower, robot.upper):
                    if not lo <= qi <= hi:
                        raise InputError(f"--joints: {name} at {np.degrees(qi):g} deg is outside its limits "
                                         f"[{np.degrees(lo):g}, {np.degrees(hi):g}] deg")
            robot.set_joint_positions(q)
            T_wf = robot.flange_pose()
        elif pose is not None:
            T_wf = pose_from_tu(pose[:3], pose[3:])
            lo, hi = sc.cell_box
            if np.any(T_wf[:3, 3] < lo) or np.any(T_wf[:3, 3] > hi):
                raise InputError(f"--pose: {np.round(T_wf[:3, 3], 3).tolist()} is outside scene {scene!r}'s cell box "
                                 f"{np.asarray(sc.cell_box).round(3).tolist()}")
        else:
            # No arm in this scene: a free rig at the centre of the free box, oriented as the arm's
            # ready configuration holds it (flange z horizontal, lenses looking sideways).
            T_wf = make_pose(R_WORLD_RIG_DEFAULT, 0.5 * (np.asarray(sc.free_box[0]) + np.asarray(sc.free_box[1])))
        out = world.render(T_wf, iteration)
        halves = []
        for cam, plan, li in zip(rig.cameras, world.renderer.plans, out):
            visible = cam.mask(border=0) & plan.content
            halves.append(np.where(visible, np.clip(np.rint(li.image), 0, 255), 0).astype(np.uint8))
        return np.hstack(halves)


from twin.apps.cliutil import Finite, fail, input_errors  # noqa: E402 - the CLI's flag types
from twin.runfile import WIDTH_RANGE  # noqa: E402
from twin.world.catalog import SCENE_NAMES  # noqa: E402


@click.command("snapshot")
@click.option("--scene", default="lab", show_default=True, type=click.Choice(SCENE_NAMES))
@click.option("--joints", nargs=6, type=Finite(), default=None, metavar="Q1 .. Q6",
              help="arm joint angles in degrees (default: the 'ready' configuration)")
@click.option("--pose", nargs=6, type=Finite(), default=None, metavar="X Y Z RX RY RZ",
              help="free rig without the arm: T_world_flange, m and theta*u in degrees")
@click.option("--width", default=200, show_default=True, type=click.IntRange(16, WIDTH_RANGE[1]), help="px per lens")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**31 - 1), help="scene texture seed")
@click.option("--calib", default=None, type=click.Path(dir_okay=False),
              help="rig calibration (default: $TWIN_CALIB or calib/insta360_one_x2.yaml)")
@click.option("--time", "time_s", default=0.0, show_default=True, type=Finite(-1e6, 1e6),
              help="scene time (s), moves people")
@click.option("--iteration", default=0, show_default=True, type=click.IntRange(0, 1_000_000),
              help="servo iteration (light schedule)")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="output PNG (a .png file)")
@click.option("--renderer", type=click.Choice(["tiny", "gl"]), default="tiny", show_default=True,
              help="see 'twin replay --help'")
def snapshot(scene, joints, pose, width, seed, calib, time_s, iteration, out, renderer):
    """Write one acquisition as c1 | c2 side by side (height = width per lens, 0 outside the
    fisheye circles)."""
    from twin.rundir import make_dir, write_png
    from twin.world.settings import RenderSettings

    try:
        if not out.lower().endswith(".png"):
            raise InputError(f"--out: expected a .png file, got {out!r:.80}")
        make_dir(Path(out).parent)
        img = snapshot_image(scene, joints if joints else None, pose if pose else None, width, seed, calib,
                             time_s, iteration, settings=RenderSettings(renderer=renderer, light=None))
        write_png(out, img)
    except input_errors() as exc:
        fail(str(exc))
    click.echo(f"wrote {out} ({img.shape[1]}x{img.shape[0]}, scene {scene}, seed {seed})", err=True)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(snapshot())
