"""`twin bench` sections run and report every stage (speeds are measured there, never asserted here)."""

from twin.apps.bench import SECTIONS, bench_control_frame, bench_sensor


def test_bench_control_frame_reports_every_component():
    out = bench_control_frame(n=10)
    for k in ("physics_ms", "kinematic_ms", "jacobian_ms", "dls_ms", "check_full_ms", "check_substep_ms",
              "physics_step_ms"):
        assert out[k] > 0.0, k
    assert out["substeps"] == 8 and out["n"] == 10


def test_bench_control_frame_in_a_scene():
    out = bench_control_frame(n=4, scene="lab")
    assert out["obstacles"] > 10 and out["pairs"] > 100
    for k in ("physics_ms", "kinematic_ms", "sync_obstacles_ms", "analytic_bounds_ms", "queries_per_frame"):
        assert out[k] > 0.0, k


def test_bench_sensor_reports_the_realistic_pair():
    out = bench_sensor(n=3)
    assert set(out) == {"200"} and all(out["200"][k] > 0 for k in ("realistic_ms", "realistic_min_ms", "desired_ms"))
    assert "sensor" in SECTIONS
