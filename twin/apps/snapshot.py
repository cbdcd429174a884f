"""``twin snapshot``: one dual-fisheye acquisition written as a PNG (c1 | c2 side by side), so that a
person can look at what the twin sees."""

from __future__ import annotations

import sys

import click
import numpy as np


def snapshot_image(scene: str = "lab", joints_deg=None, pose=None, width: int = 200, seed: int = 0,
                   calib=None, time_s: float = 0.0, iteration: int = 0, settings=None) -> np.ndarray:
    """Render one acquisition and return the (W, 2W) uint8 image c1 | c2, 0 outside the circles.

    Args:
        scene: scene name.
        joints_deg: the arm's six joint angles (deg); default: the 'ready' configuration.
        pose: (x, y, z, rx, ry, rz) = T_world_flange (m, theta*u in deg) of a free rig (no arm).
        width: image width per lens (px); the height equals the width.
        seed: scene texture seed.
        calib: rig calibration YAML (default: ``$TWIN_CALIB`` or the repository's file).
        time_s: scene time (moves the people of ``lab_people``).
        iteration: servo iteration (selects the light of a light schedule, e.g. ``hall``).
        settings: :class:`twin.world.renderer.RenderSettings` (default settings if None).
    """
    from twin.calib import load_rig
    from twin.geometry import make_pose, pose_from_tu
    from twin.world.renderer import DHRenderer, lens_pose_list
    from twin.world.scenes import build_scene

    if joints_deg is not None and pose is not None:
        raise click.UsageError("give --joints or --pose, not both")
    rig = load_rig(calib, width=int(width))
    from twin.world.client import connect_direct, disconnect

    cid = connect_direct()
    try:
        sc = build_scene(cid, scene, seed=seed)
        sc.set_time(time_s)
        if pose is None and sc.T_world_base is None and joints_deg is None:
            # No arm in this scene: a free rig at the centre of the free box, oriented as the arm's
            # ready configuration holds it (flange z horizontal, lenses looking sideways).
            c = 0.5 * (np.asarray(sc.free_box[0]) + np.asarray(sc.free_box[1]))
            T_wf = make_pose(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), c)
            lens_poses = [T_wf @ T for T in rig.T_flange_camera]
        elif pose is not None:
            T_wf = pose_from_tu(pose[:3], pose[3:])
            lens_poses = [T_wf @ T for T in rig.T_flange_camera]
        else:
            if sc.T_world_base is None:
                raise click.UsageError(f"scene {scene!r} has no robot: use --pose")
            from twin.world.robot import A0509

            robot = A0509.load(cid, T_world_base=sc.T_world_base)
            q = robot.named_configuration("ready") if joints_deg is None else np.radians(np.asarray(joints_deg, float))
            robot.set_joint_positions(q)
            lens_poses = lens_pose_list(robot)
        renderer = DHRenderer(cid, rig.cameras, settings)
        out = renderer.render(lens_poses, light=sc.light_at(iteration))
        halves = []
        for cam, plan, li in zip(rig.cameras, renderer.plans, out):
            visible = cam.mask(border=0) & plan.content
            halves.append(np.where(visible, np.clip(np.rint(li.image), 0, 255), 0).astype(np.uint8))
        return np.hstack(halves)
    finally:
        disconnect(cid)


@click.command("snapshot")
@click.option("--scene", default="lab", show_default=True, help="lab, lab_people, hall or house")
@click.option("--joints", nargs=6, type=float, default=None, metavar="Q1 .. Q6",
              help="arm joint angles in degrees (default: the 'ready' configuration)")
@click.option("--pose", nargs=6, type=float, default=None, metavar="X Y Z RX RY RZ",
              help="free rig without the arm: T_world_flange, m and theta*u in degrees")
@click.option("--width", default=200, show_default=True, type=click.IntRange(16, 4096), help="px per lens")
@click.option("--seed", default=0, show_default=True, help="scene texture seed")
@click.option("--calib", default=None, type=click.Path(dir_okay=False),
              help="rig calibration (default: $TWIN_CALIB or calib/insta360_one_x2.yaml)")
@click.option("--time", "time_s", default=0.0, show_default=True, help="scene time (s), moves people")
@click.option("--iteration", default=0, show_default=True, help="servo iteration (light schedule)")
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="output PNG")
@click.option("--renderer", type=click.Choice(["tiny", "gl"]), default="tiny", show_default=True,
              help="see 'twin replay --help'")
def snapshot(scene, joints, pose, width, seed, calib, time_s, iteration, out, renderer):
    """Write one acquisition as c1 | c2 side by side (height = width per lens, 0 outside the
    fisheye circles)."""
    import cv2

    from twin.cli import fail, input_errors
    from twin.world.renderer import RenderSettings

    try:
        img = snapshot_image(scene, joints if joints else None, pose if pose else None, width, seed, calib,
                             time_s, iteration, settings=RenderSettings(renderer=renderer))
    except input_errors() as exc:
        fail(str(exc))
    if not cv2.imwrite(out, img):
        raise click.ClickException(f"cannot write {out}")
    click.echo(f"wrote {out} ({img.shape[1]}x{img.shape[0]}, scene {scene}, seed {seed})", err=True)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(snapshot())
