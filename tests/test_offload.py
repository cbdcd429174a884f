"""Per-lens work in the render workers (Cell.offload): each worker applies its lens's sensor model
and computes its share of the normal equations; the trajectory is the one-process trajectory bit
for bit -- with auto-exposure (the first frame's gain settles on both lenses), the robot self-mask,
and for methods that cannot be split (they get images, as before)."""

import numpy as np
import pytest

from twin import api
from twin.calib import load_rig
from twin.realism import SensorModel, preset

FIELDS = {"camera.width": 48, "loop.max_iterations": 40, "loop.min_iterations": 40}


def _trace(out):
    with np.load(out / "trace.npz") as tr:
        return {k: tr[k].copy() for k in tr.files}


def _same(a, b):
    assert sorted(a) == sorted(b)
    return [k for k in a if not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")]


@pytest.mark.parametrize("run,method,fields", [
    (1, "dhpvs", {}),                                                   # arm, realistic sensor (AE), self-mask
    (2, "hpvs-c1", {"sensor.preset": "ideal"}),                          # one lens, ideal sensor
    (1, "dhpvs", {"control.L_at": "mean", "feature.self_mask": False}),
    (1, "dhpvs-robust", {}),                                            # not split: images from the workers
])
def test_two_workers_give_the_one_process_trajectory(tmp_path, run, method, fields):
    f = {**FIELDS, **fields}
    one = api.run(run, method, out=tmp_path / "one", record=False, fields=f)
    two = api.run(run, method, out=tmp_path / "two", record=False, fields=f, render_workers=2)
    assert one.iterations == two.iterations >= 5 and one.outcome == two.outcome
    assert _same(_trace(tmp_path / "one"), _trace(tmp_path / "two")) == []
    assert two.configuration["world"].get("lens_work_in_render_workers", False) == (method != "dhpvs-robust")
    assert "acquire/worker_feature_L" in two.timings_ms if method != "dhpvs-robust" else True


def test_a_recorded_run_gets_the_same_images_from_the_workers(tmp_path):
    one = api.run(1, "dhpvs", out=tmp_path / "one", record=False, fields={**FIELDS, "loop.max_iterations": 5})
    two = api.run(1, "dhpvs", out=tmp_path / "two", record=True, fields={**FIELDS, "loop.max_iterations": 5},
                  render_workers=2)
    assert one.final_error == two.final_error
    import cv2

    for name in ("initial", "final"):
        a = cv2.imread(str(next((tmp_path / "one" / "images").glob(f"{name}*"))), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(next((tmp_path / "two" / "images").glob(f"{name}*"))), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(a, b)


def test_each_lens_has_its_own_noise_stream():
    """Without auto-exposure a lens's image does not depend on the other lens, and the per-lens
    calls (what a worker runs) compose to apply()."""
    rig = load_rig(width=64)
    cfg = preset("realistic", auto_exposure=False)
    rng = np.random.default_rng(0)
    a, b, c = (rng.uniform(0, 255, (64, 64)).astype(np.float32) for _ in range(3))
    m1, m2, m3 = (SensorModel(cfg, rig.cameras) for _ in range(3))
    for _ in range(3):
        y1 = m1.apply([a, b])
        y2 = m2.apply([a, c])
        t = m3.frame_time()
        g = m3.frame_gain(t)
        parts = [m3.lens_finish(i, m3.lens_linear(i, im), g) for i, im in enumerate((a, b))]
        m3.end_frame(t, parts[0][1] + parts[1][1])
        assert np.array_equal(y1[0], y2[0]) and not np.array_equal(y1[1], y2[1])
        assert all(np.array_equal(y, p[0]) for y, p in zip(y1, parts))
