"""`twin bench`: measured speeds of the twin's stages, written to a results file.

Speed goals live here, never in unit tests. Each section is a function returning a dict.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from twin.timing import median_ms


def bench_control_law(widths=(200, 300, 400), n: int = 30) -> dict:
    """One control-law iteration for both lenses (pre-blur, gradients, L_Theta, 6x6 solve) on
    textured synthetic images, median ms per width; blur 1 px (the default) and none."""
    import cv2

    from twin.calib import load_rig
    from twin.control import ControlConfig, PhotometricServo
    from twin.photometric import DHFeature, FeatureConfig

    rng = np.random.default_rng(0)
    out = {}
    for W in widths:
        rig = load_rig(width=W)
        imgs, imgs_star = ([cv2.GaussianBlur(rng.uniform(0, 255, (W, W)).astype(np.float32), (0, 0), 3) for _ in range(2)] for _ in range(2))
        row = {}
        for blur in (1.0, 0.0):
            feat = DHFeature(rig.cameras, rig.T_flange_camera, FeatureConfig(blur_sigma_px=blur), "dhpvs")
            servo = PhotometricServo(feat, imgs_star, ControlConfig())
            row[f"blur{blur:g}_ms"] = round(median_ms(lambda: servo.step(imgs), n), 3)
            row["n_pixels"] = feat.n_pixels
        out[str(W)] = row
    return out


def bench_render_section(n: int = 30, renderers=("tiny",)) -> dict:
    """DH pair rates of the renderer (one process and two workers), W = 200 / 300 / 400. The
    TinyRenderer figures at the top level; ``by_renderer[r]`` for every renderer measured."""
    from twin.world.renderer import RenderSettings, bench_render

    out = {}
    for r in renderers:
        out[r] = bench_render(widths=(200, 300, 400), n=n, settings=RenderSettings(renderer=r))
    top = dict(out.get("tiny") or next(iter(out.values())))
    top["by_renderer"] = {r: v["results"] for r, v in out.items()}
    return top


def bench_arm_frame(n: int = 200) -> dict:
    """One camera frame of arm control: Jacobian, DLS solve, substeps, limit checks."""
    from twin.safety import bench_control_frame

    return bench_control_frame(n=n)


def bench_replay(n: int = 300, width: int = 200, workers=(0, 2), renderers=("tiny",)) -> dict:
    """Iterations per second of a replay (real experiment 1, DHPVS, with recording) and the
    per-stage split, in one process and with two render workers, per renderer (``workers_<w>``
    for TinyRenderer, ``<renderer>/workers_<w>`` for the others)."""
    import tempfile

    from twin.apps.run import execute
    from twin.runfile import load_run, runs_dir

    out = {}
    base = load_run(runs_dir() / "real" / "exp1.yaml")
    loop = dict(base.loop, max_iterations=int(n), stall_window=int(n))  # no early stop: a fixed count
    for r in renderers:
        spec = base.with_overrides(width=width, loop=loop, render=dict(base.render, renderer=r))
        for w in workers:
            with tempfile.TemporaryDirectory() as d:
                s = execute(spec, "dhpvs", d, record=True, progress=False, render_workers=w)
            key = f"workers_{w}" if r == "tiny" else f"{r}/workers_{w}"
            out[key] = {"iterations": s["iterations"], "wall_time_s": round(s["wall_time_s"], 2),
                        "iterations_per_s": round(s["iterations_per_s"], 1),
                        "stage_ms": {k: round(v, 2) for k, v in s["timings_ms"].items()}}
    return out


SECTIONS = {"control": bench_control_law, "render": bench_render_section, "arm": bench_arm_frame,
            "replay": bench_replay}


def run_bench(sections, out_path: Path, quick: bool = False, renderers=None) -> dict:
    """Run the named sections and write ``out_path`` (JSON). ``renderers``: for the render and
    replay sections (default: 'tiny', and 'gl' where an OpenGL context can be made)."""
    if renderers is None:
        from twin.world.gl_renderer import gl_available

        renderers = ("tiny", "gl") if gl_available() else ("tiny",)
    results = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    for name in sections:
        fn = SECTIONS[name]
        kw = {"renderers": tuple(renderers)} if name in ("render", "replay") else {}
        results[name] = fn(n={"replay": 30, "arm": 20}.get(name, 5), **kw) if quick else fn(**kw)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2))
    return results
