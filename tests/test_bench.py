"""`twin bench` sections run and report every stage (speeds are measured there, never asserted here)."""

from twin.apps.bench import bench_control_frame


def test_bench_control_frame_reports_every_component():
    out = bench_control_frame(n=10)
    for k in ("physics_ms", "kinematic_ms", "jacobian_ms", "dls_ms", "check_full_ms", "check_substep_ms",
              "physics_step_ms"):
        assert out[k] > 0.0, k
    assert out["substeps"] == 8 and out["n"] == 10
