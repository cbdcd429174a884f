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


def _median_ms(fn, n: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(ts))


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
            row[f"blur{blur:g}_ms"] = round(_median_ms(lambda: servo.step(imgs), n), 3)
            row["n_pixels"] = feat.n_pixels
        out[str(W)] = row
    return out


SECTIONS = {"control": bench_control_law}


def run_bench(sections, out_path: Path, quick: bool = False) -> dict:
    """Run the named sections and write ``out_path`` (JSON)."""
    results = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    for name in sections:
        fn = SECTIONS[name]
        results[name] = fn(n=5) if quick else fn()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2))
    return results
