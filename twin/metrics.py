"""Run metrics of the paper's protocol (Sec. IV): CS, TL, TA, CN, and pose errors.

    CS  convergence success: final position error < 1 cm and orientation error < 1 deg.
    TL  trajectory length: the polyline length of the rig-origin path (m).
    TA  trajectory area (m^2): area of the ruled surface between the rig-origin path and its
        orthogonal projection onto the straight line start -> desired; each path segment
        (p_i, p_i+1) with its projections (q_i, q_i+1) spans a quadrilateral, split into two
        triangles. For a planar path on one side of the line this is the ordinary area between
        path and line; it is 0 for a straight path.
    CN  condition number of L_Theta: mean over the run (and the value at the start).
"""

from __future__ import annotations

import numpy as np

from twin.records import PoseError

CS_T_M = 0.01
CS_R_DEG = 1.0


def converged(err: PoseError) -> bool:
    """The paper's CS criterion (< 1 cm and < 1 deg)."""
    return err.t_norm_mm < 1000 * CS_T_M and err.r_norm_deg < CS_R_DEG


def trajectory_length(points) -> float:
    """TL: length of the polyline through (N, 3) points (m)."""
    p = np.asarray(points, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def _tri_area(a, b, c) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)


def trajectory_area(points, start, goal) -> float:
    """TA: area between the path and the straight line start -> goal (m^2); see module doc."""
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return 0.0
    a, b = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    d = b - a
    n = np.linalg.norm(d)
    if n < 1e-12:
        q = np.repeat(a[None], len(p), axis=0)
    else:
        d = d / n
        q = a + ((p - a) @ d)[:, None] * d
    p0, p1, q0, q1 = p[:-1], p[1:], q[:-1], q[1:]
    return float(np.sum(_tri_area(p0, p1, q1) + _tri_area(p0, q1, q0)))


def max_deviation(points, start, goal) -> float:
    """Largest distance of the path from the straight line start -> goal (m)."""
    p = np.asarray(points, dtype=float)
    a, b = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    d = b - a
    n = np.linalg.norm(d)
    if n < 1e-12:
        return float(np.max(np.linalg.norm(p - a, axis=1)))
    d = d / n
    r = (p - a) - ((p - a) @ d)[:, None] * d
    return float(np.max(np.linalg.norm(r, axis=1)))


def twist_alignment(v_rig, T_world_rig, T_world_desired) -> tuple[float, float]:
    """Cosines of a rig twist with the goal's twist ``xi = log(T_world_rig^-1 T_world_desired)``
    (the twist that reaches the desired pose in unit time, ``T_rig exp(xi) = T_desired``; both in
    the rig frame), for the translation and the rotation parts separately; NaN for a part where
    either twist is zero."""
    from twin.geometry import invert, se3_log

    v = np.asarray(v_rig, dtype=float).reshape(6)
    xi = se3_log(invert(np.asarray(T_world_rig, float)) @ np.asarray(T_world_desired, float))
    out = []
    for a, b in ((v[:3], xi[:3]), (v[3:], xi[3:])):
        n = float(np.linalg.norm(a) * np.linalg.norm(b))
        out.append(float(np.dot(a, b) / n) if n > 0.0 else float("nan"))
    return out[0], out[1]
