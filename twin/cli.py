"""The `twin` command line: argument parsing only, one function per verb.

Every flag is checked here, at the edge (types with ranges; numbers finite); run files and the
other inputs are checked by their loaders. Exit codes: 0 whenever a run executed, whatever its
outcome (with a gate, ``--expect``: 0 when every cell agrees, 1 when one differs); 2 with a
one-line reason for bad input (a malformed file names the file and the field; a flag names the
flag); 130 / 143 when interrupted by SIGINT / SIGTERM.
"""

from __future__ import annotations

import sys

import click

#: verb -> "module:attribute" of a click command, imported only when used.
LAZY = {
    "snapshot": "twin.apps.snapshot:snapshot",
    "campaign": "twin.apps.campaign:campaign",
    "domain": "twin.apps.domain:domain_command",
    "table": "twin.apps.table:table",
    "analyze": "twin.apps.analyze:analyze_command",
    "plan-desired": "twin.apps.plan_desired:plan_desired_command",
    "ensemble-report": "twin.apps.ensemble_report:ensemble_report_command",
    "calibrate": "twin.apps.calibrate:calibrate_command",
}

from twin.apps.cliutil import Finite, MethodName, fail, input_errors, interrupt_code, raise_terminated  # noqa: E402
from twin.realism import PRESETS  # noqa: E402
from twin.runfile import SCENES, WIDTH_RANGE  # noqa: E402
from twin.world.settings import RENDERERS  # noqa: E402

PRESETS = tuple(PRESETS)
WIDTH = click.IntRange(*WIDTH_RANGE)
SEED = click.IntRange(0, 2**63 - 1)
ITERATIONS = click.IntRange(1, 1_000_000)


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(LAZY))

    def get_command(self, ctx, name):
        if name in LAZY:
            mod, attr = LAZY[name].split(":")
            return getattr(__import__(mod, fromlist=[attr]), attr)
        return super().get_command(ctx, name)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Click's main, with every usage error (a bad flag or value) as one line and exit code 2."""
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var, standalone_mode=False,
                              **extra)
        except click.exceptions.Exit as exc:
            sys.exit(exc.exit_code)
        except click.UsageError as exc:
            cmd = exc.ctx.command_path if exc.ctx is not None else "twin"
            fail(f"{cmd}: {exc.format_message()}")
        except click.ClickException as exc:
            fail(exc.format_message())
        except (KeyboardInterrupt, click.Abort) as exc:
            click.echo("twin: interrupted", err=True)
            sys.exit(interrupt_code(exc))
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=LazyGroup)
@click.version_option(package_name="twin")
def cli():
    """Digital twin for dual-hemispherical photometric visual servoing (DHPVS)."""


@cli.command()
@click.argument("which")
@click.option("--method", default="all", type=MethodName(extra=("all",)), show_default=True,
              help="a registered method, or 'all': the run file's methods")
@click.option("--width", type=WIDTH, default=None, help="px per lens (default: the run file's)")
@click.option("--max-iter", type=ITERATIONS, default=None, help="iteration budget (default: the run file's)")
@click.option("--out", default=None, type=click.Path(file_okay=False),
              help="output directory [default: out/replay; with --ensemble: out/ensemble/replay]")
@click.option("--no-record", is_flag=True, help="skip the Rerun recording")
@click.option("--preset", type=click.Choice(PRESETS), default=None,
              help="sensor realism preset, replacing the run file's sensor section (the real experiments use "
                   "'realistic')")
@click.option("--render-workers", type=click.Choice(["0", "2"]), default="0", show_default=True,
              help="2: render the two lenses in two worker processes (the same trajectory as one process)")
@click.option("--seed", type=SEED, default=None,
              help="sensor-noise seed (default: the run file's, 0); with --ensemble: the ensemble's seed [0]")
@click.option("--renderer", type=click.Choice(RENDERERS), default=None,
              help="tiny: PyBullet's TinyRenderer (default); gl: the same world drawn with OpenGL, ~3x faster, "
                   "the same images but at a few edge pixels (needs pip install 'twin[gl]' and EGL)")
@click.option("--self-mask/--no-self-mask", "self_mask", default=None,
              help="leave the arm's own links out of s and L, or use every pixel as the paper's code (default: the run file's)")
@click.option("--ensemble", "ensemble_k", type=click.IntRange(1, 4096), default=None, metavar="K",
              help="K samples of every run file's uncertain: section per (experiment, method) cell, into DIR/results.sqlite "
                   "(docs/ensembles.md)")
@click.option("--workers", type=click.IntRange(1, 4096), default=None,
              help="--ensemble: worker processes (default: CPU count; with --ray: cluster CPUs)")
@click.option("--ray", "ray_address", default=None, metavar="ADDRESS|auto|local",
              help="--ensemble: run on a Ray cluster ('auto': the running one; 'local': start one here)")
@click.option("--resume", is_flag=True, help="--ensemble: continue DIR, skipping its finished runs")
@click.option("--record", is_flag=True, help="--ensemble: also write a Rerun recording of every run")
@click.option("--expect", default=None, metavar="paper|FILE",
              help="gate: exit 1 when a cell differs from the run file's paper: section, or from FILE, the replay.json of "
                   "an earlier replay (outcome class; final error where both converged) (docs/ci.md)")
@click.option("--tolerance-mm", type=Finite(0.0, 1e6), default=None,
              help="--expect FILE: final translation error tolerance where both converged [1 mm]")
@click.option("--junit", default=None, type=click.Path(dir_okay=False),
              help="--expect: also write the gate as JUnit XML, one testcase per (experiment, method) cell")
def replay(which, method, width, max_iter, out, no_record, preset, render_workers, seed, renderer, self_mask, ensemble_k,
           workers, ray_address, resume, record, expect, tolerance_mm, junit):
    """Replay real experiment WHICH (1..6, a list such as 1,5,6, 'all' or a run-file PATH) and print paper vs twin."""
    from twin.apps import gate
    from twin.apps.replay import replay_main

    if ensemble_k is None:
        for flag, given in (("--workers", workers is not None), ("--ray", ray_address is not None),
                            ("--resume", resume), ("--record", record)):
            if given:
                fail(f"{flag}: only with --ensemble K (a single replay runs its cells one after the other)")
    elif no_record:
        fail("--no-record: not with --ensemble (ensemble runs record nothing unless --record)")
    elif render_workers != "0":
        fail("--render-workers: not with --ensemble (each ensemble worker renders its own lenses)")
    if ensemble_k is not None and (expect or junit):
        fail(f"{'--expect' if expect else '--junit'}: not with --ensemble (the gate checks a single replay's cells)")
    try:
        gate.check_flags(expect, tolerance_mm, "--tolerance-mm", junit)
        reference = expect if expect in (None, "paper") else gate.load_replay_expectation(expect)
        if ensemble_k is not None:
            from twin.apps.ensemble import ensemble_main

            code = ensemble_main(which, method, width, max_iter, out, preset, seed or 0, renderer, ensemble_k, workers,
                                 ray_address, resume, record, self_mask=self_mask)
            if code:
                sys.exit(code)
            return
        rows, code = replay_main(which, method, width, max_iter, out or "out/replay", record=not no_record,
                                 preset=preset, render_workers=int(render_workers), seed=seed, renderer=renderer,
                                 self_mask=self_mask)
        if reference is not None and not code:      # a replay a signal stopped is not judged: exit 130 / 143
            checks = gate.replay_checks(rows, reference, gate.TOLERANCE_MM if tolerance_mm is None else tolerance_mm)
            code = gate.finish(checks, junit, f"gate (--expect {expect})")
    except input_errors() as exc:
        fail(str(exc))
    sys.exit(code)


@cli.command()
@click.option("--displacement", nargs=6, type=Finite(), required=True,
              help="tx ty tz (m) rx ry rz (theta*u, deg): start in desired rig frame")
@click.option("--plant", default="arm", type=click.Choice(["arm", "free"]), show_default=True)
@click.option("--scene", default="lab", show_default=True, type=click.Choice(SCENES))
@click.option("--desired-joints", nargs=6, type=Finite(), default=None, help="q* (deg) for the arm; default 'ready'")
@click.option("--desired-pose", nargs=6, type=Finite(), default=None,
              help="x y z (m) rx ry rz (deg): T_world_rig* for --plant free; default: the rig pose of the arm's "
                   "'ready' configuration on the scene's mount, or the centre of the scene's first free box")
@click.option("--method", default="dhpvs", type=MethodName(), show_default=True)
@click.option("--width", type=WIDTH, default=160, show_default=True)
@click.option("--max-iter", type=ITERATIONS, default=None)
@click.option("--gain", type=Finite(0.0, 1e4, lo_open=True), default=None, help="lambda (1/s)")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--out", default="out/servo", show_default=True, type=click.Path(file_okay=False))
@click.option("--no-record", is_flag=True)
@click.option("--renderer", type=click.Choice(RENDERERS), default="tiny", show_default=True,
              help="see 'twin replay --help'")
def servo(displacement, plant, scene, desired_joints, desired_pose, method, width, max_iter, gain, seed, out, no_record,
          renderer):
    """One servo run from a displacement (start rig frame in the desired rig frame)."""
    from twin.apps.replay import servo_main

    try:
        code = servo_main(displacement, plant, scene, desired_joints or None, desired_pose or None, method, width,
                          max_iter, gain, seed, out, record=not no_record, renderer=renderer)
    except input_errors() as exc:
        fail(str(exc))
    sys.exit(code)


@cli.command()
@click.argument("run_dir", metavar="DIR", type=click.Path(file_okay=False))
def repair(run_dir):
    """Join the recording segments a stopped run left (DIR/recording.rrd.d/) into DIR/recording.rrd."""
    from pathlib import Path

    from twin.rundir import RECORDING, RunDirLock
    from twin.sinks.rerun_sink import join_segments

    try:
        if not Path(run_dir).is_dir():
            fail(f"{run_dir}: no such run directory")
        with RunDirLock(run_dir):
            path = join_segments(Path(run_dir) / RECORDING)
    except input_errors() as exc:
        fail(str(exc))
    click.echo(f"wrote {path}" if path else f"{run_dir}: no recording segments to join (nothing to repair)")


@cli.command()
@click.option("--out", default="bench-out/bench.json", show_default=True, type=click.Path(dir_okay=False))
@click.option("--section", "sections", multiple=True, type=click.Choice(["control", "render", "sensor", "arm", "replay"]),
              help="sections to run (default all)")
@click.option("--quick", is_flag=True, help="few repetitions (smoke test)")
@click.option("--renderer", "renderers", multiple=True, type=click.Choice(RENDERERS),
              help="renderers to measure in the render and replay sections (default: tiny, and gl where available)")
def bench(out, sections, quick, renderers):
    """Measure the twin's speeds and write a JSON results file."""
    import json
    from pathlib import Path

    from twin.apps.bench import SECTIONS, run_bench

    try:
        if "gl" in renderers:
            from twin.world.gl_renderer import GLTiles, GLUnavailable

            try:
                GLTiles.check()
            except GLUnavailable as exc:
                fail(f"--renderer gl: {exc}")
        res = run_bench(sections or tuple(SECTIONS), Path(out), quick=quick, renderers=renderers or None)
    except input_errors() as exc:
        fail(str(exc))
    click.echo(json.dumps(res, indent=2))
    click.echo(f"wrote {out}")


def main():
    import signal

    signal.signal(signal.SIGTERM, raise_terminated)   # every verb: SIGTERM ends in exit 143, as SIGINT in 130
    cli(prog_name="twin")


if __name__ == "__main__":
    main()
