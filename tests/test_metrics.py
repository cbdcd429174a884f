import numpy as np
import pytest

from twin.geometry import make_pose, pose_from_tu
from twin.metrics import converged, max_deviation, trajectory_area, trajectory_length
from twin.records import PoseError


def test_straight_path_has_zero_area_and_length_of_line():
    p = np.linspace([0, 0, 0], [1, 2, 2], 50)
    assert trajectory_length(p) == pytest.approx(3.0)
    assert trajectory_area(p, p[0], p[-1]) == pytest.approx(0.0, abs=1e-12)
    assert max_deviation(p, p[0], p[-1]) == pytest.approx(0.0, abs=1e-12)


def test_semicircle_area():
    th = np.linspace(0, np.pi, 2001)
    p = np.stack([np.cos(th), np.sin(th), 0 * th], 1)
    assert trajectory_area(p, p[0], p[-1]) == pytest.approx(np.pi / 2, rel=1e-4)
    assert trajectory_length(p) == pytest.approx(np.pi, rel=1e-5)
    assert max_deviation(p, p[0], p[-1]) == pytest.approx(1.0, rel=1e-6)


def test_error_and_cs():
    Td = make_pose(t=[1, 2, 3])
    e = PoseError.between(Td @ pose_from_tu([0.003, 0, -0.004], [0, 0.5, 0]), Td)
    assert e.t_norm_mm == pytest.approx(5.0) and e.r_deg[1] == pytest.approx(0.5)
    assert converged(e)
    assert not converged(PoseError.between(Td @ pose_from_tu([0.011, 0, 0], [0, 0, 0]), Td))
    assert not converged(PoseError.between(Td @ pose_from_tu([0, 0, 0], [0, 1.01, 0]), Td))
