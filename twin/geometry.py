"""Rigid-body geometry: SE(3) poses, twists, exponential map and the twist transform (eq. 17).

Conventions used throughout the twin:
    * ``T_a_b`` is a 4x4 homogeneous matrix, the pose of frame b expressed in frame a: it maps
      coordinates of a point in b to coordinates in a (``X_a = T_a_b @ X_b``).
    * A twist ``v_b = (vx, vy, vz, wx, wy, wz)`` is the velocity of frame b expressed in frame b
      (linear part first, as in ViSP and the paper).
    * Moving frame b by the twist v_b for dt seconds: ``T_a_b(t + dt) = T_a_b(t) @ se3_exp(v_b * dt)``.
    * Minimal pose form r = (t, theta*u) with theta*u a rotation vector (paper Sec. II-A).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def skew(w) -> np.ndarray:
    """[w]x, the 3x3 skew-symmetric matrix with [w]x @ a = w x a."""
    wx, wy, wz = np.asarray(w, dtype=float)
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def make_pose(R=None, t=None) -> np.ndarray:
    """4x4 pose from a rotation matrix (or scipy Rotation) and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R.as_matrix() if isinstance(R, Rotation) else np.asarray(R, dtype=float)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float)
    return T


def pose_from_quat(pos, quat_xyzw) -> np.ndarray:
    """4x4 pose from a position and a unit quaternion (x, y, z, w), PyBullet's order, in plain
    floats (fast: called per link per frame)."""
    x, y, z, w = quat_xyzw
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n
    xx, yy, zz = x * x * s, y * y * s, z * z * s
    xy, xz, yz = x * y * s, x * z * s, y * z * s
    wx, wy, wz = w * x * s, w * y * s, w * z * s
    return np.array([[1.0 - yy - zz, xy - wz, xz + wy, pos[0]],
                     [xy + wz, 1.0 - xx - zz, yz - wx, pos[1]],
                     [xz - wy, yz + wx, 1.0 - xx - yy, pos[2]],
                     [0.0, 0.0, 0.0, 1.0]])


def pose_from_tu(t, thetau_deg) -> np.ndarray:
    """Pose from the paper's minimal form r = (t in m, theta*u in degrees)."""
    return make_pose(Rotation.from_rotvec(np.radians(np.asarray(thetau_deg, dtype=float))), t)


def pose_to_tu(T) -> tuple[np.ndarray, np.ndarray]:
    """Minimal form (t in m, theta*u in degrees) of a pose."""
    T = np.asarray(T, dtype=float)
    return T[:3, 3].copy(), np.degrees(Rotation.from_matrix(T[:3, :3]).as_rotvec())


def invert(T) -> np.ndarray:
    """Inverse of a rigid transform (R^T, -R^T t)."""
    T = np.asarray(T, dtype=float)
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def twist_transform(T_a_b) -> np.ndarray:
    """The 6x6 twist transform ^aV_b of eq. 17: maps a twist of a rigidly attached frame
    expressed in b to the same motion expressed in a, v_a = ^aV_b @ v_b, with
    ^aV_b = [[R, [t]x R], [0, R]] where (R, t) = T_a_b (the full transform, lever arm included).
    """
    T_a_b = np.asarray(T_a_b, dtype=float)
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    V = np.zeros((6, 6))
    V[:3, :3] = R
    V[:3, 3:] = skew(t) @ R
    V[3:, 3:] = R
    return V


def se3_exp(v) -> np.ndarray:
    """Exponential map of a twist (v, w) -> 4x4 pose (closed form; tested against scipy expm)."""
    v = np.asarray(v, dtype=float)
    rho, w = v[:3], v[3:]
    th = float(np.linalg.norm(w))
    R = Rotation.from_rotvec(w).as_matrix()
    W = skew(w)
    if th < 1e-9:
        V = np.eye(3) + 0.5 * W
    else:
        V = np.eye(3) + (1 - np.cos(th)) / th**2 * W + (th - np.sin(th)) / th**3 * (W @ W)
    return make_pose(R, V @ rho)


def se3_log(T) -> np.ndarray:
    """Inverse of :func:`se3_exp`: the twist (v, w) with se3_exp(v) = T (rotation angle < pi)."""
    T = np.asarray(T, dtype=float)
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    th = float(np.linalg.norm(w))
    W = skew(w)
    if th < 1e-6:
        Vinv = np.eye(3) - 0.5 * W
    else:
        Vinv = np.eye(3) - 0.5 * W + (1 / th**2) * (1 - (th * np.sin(th)) / (2 * (1 - np.cos(th)))) * (W @ W)
    return np.concatenate([Vinv @ T[:3, 3], w])


def pose_error(T_world_current, T_world_desired) -> tuple[np.ndarray, np.ndarray]:
    """Pose error as the paper reports it: the current rig pose expressed in the desired rig frame,
    in minimal form (t in m, theta*u in degrees); zero at convergence."""
    return pose_to_tu(invert(T_world_desired) @ np.asarray(T_world_current, dtype=float))


def transform_points(T_a_b, X_b) -> np.ndarray:
    """Apply a pose to (N, 3) points."""
    T_a_b = np.asarray(T_a_b, dtype=float)
    return np.asarray(X_b, dtype=float) @ T_a_b[:3, :3].T + T_a_b[:3, 3]
