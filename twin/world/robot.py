"""The Doosan A0509 + Insta360 ONE X2 rig as one PyBullet body, behind named readouts.

Nothing above this layer calls PyBullet joint or link functions: it asks ``arm.joint_positions()``,
``arm.flange_pose()``, ``arm.jacobian()``. Every call passes ``physicsClientId`` (no global client).

Frames (robots/a0509/README.md):
    * ``base_link``: the robot base, z up, J1 axis; ``T_world_base`` is given at load.
    * ``link_6``: the flange frame (origin on the flange face, +z out of the tool; robots/a0509/README.md).
      The rig frame of the paper (F_Theta) is this frame.
    * ``lens_c1``, ``lens_c2``: the lens frames, ``T_flange_lens`` of calib/insta360_one_x2.yaml.

PyBullet details handled here:
    * ``getLinkState`` returns the URDF link frame (indices 4, 5) in single precision only; the link
      pose is therefore rebuilt in double precision from the centre-of-mass frame (indices 0, 1) and
      the local inertial frame (indices 2, 3).
    * ``calculateJacobian``'s ``localPosition`` is taken in the URDF link frame in PyBullet 3.2.7
      (measured against finite differences; its docs say centre-of-mass frame): [0, 0, 0] is the
      link_6 origin; and the Jacobian it returns is expressed in the (fixed) base frame, not the
      world frame (also measured). :meth:`A0509.jacobian` rotates it into the world frame.
      tests/test_urdf.py pins both.
    * ``calculateInverseKinematics`` (with ``currentPositions``) wants its target in the base's
      centre-of-mass frame, with the end link's centre-of-mass orientation (measured; converted in
      :meth:`A0509.inverse_kinematics`).
    * ``URDF_USE_INERTIA_FROM_FILE`` is always set (otherwise PyBullet recomputes the inertia from
      the collision shapes).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import yaml
from scipy.spatial.transform import Rotation

from twin.geometry import invert, make_pose, pose_from_quat
from twin.resources import URDF_RELATIVE, locate, robots_dir
from twin.world.catalog import ARM_FINISHES

ARM_JOINT_NAMES = ("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")
FLANGE_LINK = "link_6"
LENS_LINKS = {"c1": "lens_c1", "c2": "lens_c2"}
CONFIGURATIONS_RELATIVE = Path("a0509") / "configurations.yaml"
BASE_LINK = "base_link"


def urdf_with_finish(urdf_path, finish: str = "white") -> Path:
    """The URDF of the arm painted in ``finish``: ``urdf_path`` itself for 'white'; else a copy in
    the cache directory (``$TWIN_CACHE_DIR/robots``, named by a hash of its contents) in which every
    top-level material M that has a material M_<finish> takes that colour and every mesh filename
    is absolute. Geometry, frames, inertials and collision elements are the same elements.

    Raises:
        ValueError: ``finish`` not in :data:`ARM_FINISHES`, or no material of the URDF has a
            ``_<finish>`` variant.
    """
    import hashlib

    from twin.world.textures import cache_dir, write_shared

    path = Path(urdf_path)
    if finish not in ARM_FINISHES:
        raise ValueError(f"arm finish {finish!r}: expected one of {', '.join(ARM_FINISHES)}")
    if finish == "white":
        return path
    root = ET.parse(path).getroot()
    materials = {m.get("name"): m for m in root.findall("material")}
    suffix = f"_{finish}"
    changed = [n for n in materials if not n.endswith(suffix) and n + suffix in materials]
    if not changed:
        raise ValueError(f"{path}: no material has a '{suffix}' variant for arm finish {finish!r}")
    for name in changed:
        materials[name].find("color").set("rgba", materials[name + suffix].find("color").get("rgba"))
    for mesh in root.iter("mesh"):
        mesh.set("filename", str((path.parent / mesh.get("filename")).resolve()))
    data = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    out = cache_dir("robots") / f"{path.stem}-{finish}-{hashlib.sha1(data).hexdigest()[:16]}.urdf"
    if not out.is_file():
        write_shared(out, lambda tmp: Path(tmp).write_bytes(data))
    return out


@dataclass(frozen=True)
class Proximity:
    """Closest points between a robot link and another link or body (a named getClosestPoints row).

    ``distance`` is the signed distance in m (negative: penetration); ``inf`` when nothing lies
    within the query distance (then the points are None).
    """
    distance: float
    link_a: str
    other: str            # link name of the same robot, or "body:<id>" / the link of another body
    point_a: tuple | None = None
    point_b: tuple | None = None


class A0509:
    """One A0509 (+ camera rig) body in a PyBullet client.

    Create with :meth:`load`. Joint quantities are numpy arrays over the six arm joints
    (``joint_1..joint_6``) in rad, rad/s, N m.
    """

    def __init__(self, client_id: int, body_id: int, urdf_path: Path, use_self_collision: bool = True,
                 finish: str = "white", loaded_path: Path | None = None):
        self._cid = int(client_id)
        self._body = int(body_id)
        self._urdf_path = Path(urdf_path)
        self._finish = str(finish)
        self._loaded_path = Path(loaded_path) if loaded_path is not None else self._urdf_path
        self.use_self_collision = bool(use_self_collision)
        cid = self._cid
        n = p.getNumJoints(self._body, physicsClientId=cid)
        link_names, joint_index, parent = [BASE_LINK], {}, {}
        lower, upper, vel, eff, jtype = {}, {}, {}, {}, {}
        for i in range(n):
            info = p.getJointInfo(self._body, i, physicsClientId=cid)
            jn, ln = info[1].decode(), info[12].decode()
            link_names.append(ln)
            joint_index[jn] = i
            parent[ln] = BASE_LINK if info[16] < 0 else link_names[info[16] + 1]
            jtype[ln] = info[2]
            lower[jn], upper[jn], eff[jn], vel[jn] = info[8], info[9], info[10], info[11]
        missing = [j for j in ARM_JOINT_NAMES if j not in joint_index]
        if missing:
            raise ValueError(f"{self._urdf_path}: joints {missing} missing")
        self._link_names = tuple(link_names)
        self._link_index = {nm: i - 1 for i, nm in enumerate(link_names)}   # base_link -> -1
        self._parent = parent
        self._fixed_child = {ln: jtype[ln] == p.JOINT_FIXED for ln in link_names[1:]}
        self._joint_ids = [joint_index[j] for j in ARM_JOINT_NAMES]
        self._lower = np.array([lower[j] for j in ARM_JOINT_NAMES])
        self._upper = np.array([upper[j] for j in ARM_JOINT_NAMES])
        self._vel = np.array([vel[j] for j in ARM_JOINT_NAMES])
        self._eff = np.array([eff[j] for j in ARM_JOINT_NAMES])
        # constant inverse local inertial frames: T_link_com^-1 for every link (base: index -1)
        self._T_com_link = {}
        for nm, li in self._link_index.items():
            d = p.getDynamicsInfo(self._body, li, physicsClientId=cid)
            self._T_com_link[nm] = invert(pose_from_quat(d[3], d[4]))
        self._link_pose_plans: dict = {}
        self._flange_id = self._link_index[FLANGE_LINK]
        # calculateJacobian's localPosition of the link_6 origin (link-frame coordinates, see above)
        self._flange_local = [0.0, 0.0, 0.0]
        self._zeros = [0.0] * len(self._joint_ids)
        # fixed base: R_world_base is constant (calculateJacobian answers in the base frame)
        self._R_world_base = self.link_pose(BASE_LINK)[:3, :3].copy()
        self._base_is_world = bool(np.allclose(self._R_world_base, np.eye(3), atol=0.0, rtol=0.0))
        pos, orn = p.getBasePositionAndOrientation(self._body, physicsClientId=cid)
        self._T_basecom_world = invert(pose_from_quat(pos, orn))
        self._T_flange_lens = self._compute_T_flange_lens()

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(cls, client_id: int, T_world_base=None, urdf_path=None, use_self_collision: bool = True,
             finish: str = "white") -> "A0509":
        """Load the URDF as a fixed-base body in ``client_id``.

        Args:
            client_id: PyBullet physics client id.
            T_world_base: 4x4 pose of ``base_link`` in the world (default identity).
            urdf_path: URDF file (default: :func:`robots_dir` / a0509/a0509.urdf).
            finish: one of :data:`ARM_FINISHES`; PyBullet loads :func:`urdf_with_finish`'s file
                (:attr:`visual_urdf_path`).
            use_self_collision: whether self-collision is to be monitored (by twin.safety with
                getClosestPoints on the capsule model). PyBullet's ``URDF_USE_SELF_COLLISION`` contact
                flag is never set: Doosan's capsules overlap structurally (base_link/link_2,
                link_5/camera_mount) and would create permanent contact forces.

        Raises:
            FileNotFoundError: the URDF cannot be found.
            ValueError: an unknown finish, or a URDF without its colours.
        """
        path = locate(urdf_path) if urdf_path is not None else robots_dir() / URDF_RELATIVE
        if not path.is_file():
            raise FileNotFoundError(f"A0509 URDF not found: {path}")
        painted = urdf_with_finish(path, finish)
        T = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=float)
        quat = Rotation.from_matrix(T[:3, :3]).as_quat()
        body = p.loadURDF(str(painted), basePosition=T[:3, 3].tolist(), baseOrientation=quat.tolist(),
                          useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=int(client_id))
        if body < 0:
            raise RuntimeError(f"PyBullet failed to load {painted}")
        return cls(client_id, body, path, use_self_collision, finish=finish, loaded_path=painted)

    # ------------------------------------------------------------------ static properties
    @property
    def client_id(self) -> int:
        return self._cid

    @property
    def body_id(self) -> int:
        return self._body

    @property
    def urdf_path(self) -> Path:
        """The robot's URDF (robots/a0509/a0509.urdf unless another was given)."""
        return self._urdf_path

    @property
    def finish(self) -> str:
        """The arm's paint finish (one of :data:`ARM_FINISHES`)."""
        return self._finish

    @property
    def visual_urdf_path(self) -> Path:
        """The file PyBullet loaded: :attr:`urdf_path` painted in :attr:`finish`."""
        return self._loaded_path

    @property
    def joint_names(self) -> tuple[str, ...]:
        return ARM_JOINT_NAMES

    @property
    def link_names(self) -> tuple[str, ...]:
        """All links in PyBullet index order, ``base_link`` first (index -1)."""
        return self._link_names

    @property
    def lower(self) -> np.ndarray:
        """Lower joint position limits from the URDF (rad)."""
        return self._lower.copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint position limits from the URDF (rad)."""
        return self._upper.copy()

    @property
    def velocity_limits(self) -> np.ndarray:
        """Joint velocity limits from the URDF (rad/s)."""
        return self._vel.copy()

    @property
    def efforts(self) -> np.ndarray:
        """Joint effort limits from the URDF (N m), the velocity motors' maximum forces."""
        return self._eff.copy()

    @property
    def T_flange_lens(self) -> dict[str, np.ndarray]:
        """Pose of each lens frame in the flange frame, from the URDF chain (constant)."""
        return {k: v.copy() for k, v in self._T_flange_lens.items()}

    def link_index(self, name: str) -> int:
        """PyBullet link index of a link name (``base_link`` is -1)."""
        try:
            return self._link_index[name]
        except KeyError:
            raise KeyError(f"no link {name!r}; links: {self._link_names}") from None

    def parent_link(self, name: str) -> str | None:
        """Parent link of a link (None for base_link)."""
        return self._parent.get(name)

    def is_fixed_to_parent(self, name: str) -> bool:
        """True if ``name`` hangs on its parent through a fixed joint."""
        return self._fixed_child.get(name, False)

    def moving_ancestor(self, name: str) -> str:
        """The nearest link at or above ``name`` that is the child of a revolute joint (or base_link)."""
        while name != BASE_LINK and self._fixed_child[name]:
            name = self._parent[name]
        return name

    def arm_joint_count_above(self, name: str) -> int:
        """Number of arm joints between base_link and ``name`` (0 for base_link, 6 for link_6 and the rig)."""
        n = 0
        while name != BASE_LINK:
            n += 0 if self._fixed_child[name] else 1
            name = self._parent[name]
        return n

    # ------------------------------------------------------------------ state
    def joint_positions(self) -> np.ndarray:
        """Current joint positions q (rad)."""
        st = p.getJointStates(self._body, self._joint_ids, physicsClientId=self._cid)
        return np.array([s[0] for s in st])

    def joint_velocities(self) -> np.ndarray:
        """Current joint velocities qdot (rad/s)."""
        st = p.getJointStates(self._body, self._joint_ids, physicsClientId=self._cid)
        return np.array([s[1] for s in st])

    def set_joint_positions(self, q) -> None:
        """Reset the joint state to ``q`` (rad) with zero velocity (no physics step)."""
        q = np.asarray(q, dtype=float).reshape(len(self._joint_ids))
        p.resetJointStatesMultiDof(self._body, self._joint_ids, [[float(v)] for v in q],
                                   targetVelocities=[[0.0]] * len(q), physicsClientId=self._cid)

    # ------------------------------------------------------------------ kinematics
    def link_pose(self, name: str) -> np.ndarray:
        """T_world_link (4x4, double precision) of a named link at the current state."""
        li = self.link_index(name)
        if li < 0:
            pos, orn = p.getBasePositionAndOrientation(self._body, physicsClientId=self._cid)
        else:
            s = p.getLinkState(self._body, li, computeForwardKinematics=True, physicsClientId=self._cid)
            pos, orn = s[0], s[1]
        return pose_from_quat(pos, orn) @ self._T_com_link[name]

    def link_poses(self, names) -> np.ndarray:
        """(n, 4, 4) T_world_link of the named links at the current state, in one PyBullet call
        (``link_pose`` per name, up to rounding)."""
        key = tuple(names)
        plan = self._link_pose_plans.get(key)
        if plan is None:
            idx = [self.link_index(nm) for nm in key]
            plan = self._link_pose_plans[key] = (
                [li for li in idx if li >= 0], [k for k, li in enumerate(idx) if li < 0],
                np.stack([self._T_com_link[nm] for nm in key]))
        moving, base_rows, T_com_link = plan
        cid = self._cid
        states = list(p.getLinkStates(self._body, moving, computeForwardKinematics=True, physicsClientId=cid)
                      if moving else [])
        for k in base_rows:
            states.insert(k, p.getBasePositionAndOrientation(self._body, physicsClientId=cid))
        T = np.zeros((len(key), 4, 4))
        T[:, :3, :3] = np.reshape([p.getMatrixFromQuaternion(s[1]) for s in states], (-1, 3, 3))
        T[:, :3, 3] = [s[0] for s in states]
        T[:, 3, 3] = 1.0
        return T @ T_com_link

    def base_pose(self) -> np.ndarray:
        """T_world_base."""
        return self.link_pose(BASE_LINK)

    def flange_pose(self) -> np.ndarray:
        """T_world_flange: pose of link_6 (the flange / rig frame) at the current state."""
        s = p.getLinkState(self._body, self._flange_id, computeForwardKinematics=True, physicsClientId=self._cid)
        return pose_from_quat(s[0], s[1]) @ self._T_com_link[FLANGE_LINK]

    def lens_poses(self) -> dict[str, np.ndarray]:
        """T_world_lens for lenses ``c1`` and ``c2`` at the current state."""
        return {k: self.link_pose(ln) for k, ln in LENS_LINKS.items()}

    def lens_pose_list(self) -> list[np.ndarray]:
        """[T_world_c1, T_world_c2]."""
        lp = self.lens_poses()
        return [lp["c1"], lp["c2"]]

    def _compute_T_flange_lens(self) -> dict[str, np.ndarray]:
        T_flange_world = invert(self.flange_pose())
        return {k: T_flange_world @ self.link_pose(ln) for k, ln in LENS_LINKS.items()}

    def jacobian_base(self, q=None) -> np.ndarray:
        """Geometric Jacobian of the flange, 6x6, in the BASE frame (``calculateJacobian`` as is).

        ``[v; w] = J(q) @ qdot`` with v the velocity of the link_6 origin and w the angular velocity
        of the flange, both in base_link coordinates.

        Args:
            q: joint positions (rad); default the current state (the state is not changed).
        """
        q = self.joint_positions() if q is None else np.asarray(q, dtype=float)
        jl, ja = p.calculateJacobian(self._body, self._flange_id, self._flange_local, q.tolist(),
                                     self._zeros, self._zeros, physicsClientId=self._cid)
        return np.array(jl + ja)

    def jacobian(self, q=None) -> np.ndarray:
        """Geometric Jacobian of the flange, 6x6, in the WORLD frame.

        Computed with ``calculateJacobian`` at the link_6 origin (not its centre of mass) and rotated
        from the base frame: ``[v; w] = J(q) @ qdot`` where v is the velocity of the flange origin
        and w the angular velocity of the flange, both expressed in world coordinates.

        Args:
            q: joint positions (rad); default the current state (the state is not changed).
        """
        J = self.jacobian_base(q)
        if self._base_is_world:
            return J
        R = self._R_world_base
        return np.vstack([R @ J[:3], R @ J[3:]])

    def manipulability(self, q=None, J=None) -> float:
        """Yoshikawa manipulability sqrt(det(J J^T)) of the world-frame flange Jacobian (m^3);
        ``J``: that Jacobian at q when the caller has it already.

        J is square (6 joints), so this is |det J|, computed that way.
        """
        return float(abs(np.linalg.det(self.jacobian(q) if J is None else J)))

    def inverse_kinematics(self, T_world_flange_target, q_seed, rest_q=None, use_limits: bool = True,
                           max_iterations: int = 1000, residual_threshold: float = 1e-7) -> np.ndarray:
        """PyBullet's ``calculateInverseKinematics`` for a flange pose (a first guess; refine it).

        With ``use_limits`` the null-space variant is used (URDF joint limits, ``rest_q``, default
        ``q_seed``, as rest pose; it trades pose accuracy for the rest pose, mm to cm), else the plain
        damped-least-squares variant (exact when it converges); both are seeded at ``q_seed``.
        PyBullet's IK (3.2.7, measured, with ``currentPositions``) takes the target in the base's
        centre-of-mass frame: the position of the link frame origin, but the orientation of the link's
        centre-of-mass (principal-axes) frame; the target is converted accordingly. The robot state
        is not changed.
        """
        T_target = np.asarray(T_world_flange_target, dtype=float)
        T_basecom_target = self._T_basecom_world @ T_target
        R_basecom_com = T_basecom_target[:3, :3] @ invert(self._T_com_link[FLANGE_LINK])[:3, :3]
        rest = np.asarray(q_seed if rest_q is None else rest_q, dtype=float)
        kw = {}
        if use_limits:
            kw = dict(lowerLimits=self._lower.tolist(), upperLimits=self._upper.tolist(),
                      jointRanges=(self._upper - self._lower).tolist(), restPoses=rest.tolist())
        q = p.calculateInverseKinematics(
            self._body, self._flange_id, T_basecom_target[:3, 3].tolist(),
            Rotation.from_matrix(R_basecom_com).as_quat().tolist(), **kw,
            currentPositions=np.asarray(q_seed, dtype=float).tolist(),
            maxNumIterations=int(max_iterations), residualThreshold=float(residual_threshold),
            physicsClientId=self._cid)
        return np.asarray(q, dtype=float)

    # ------------------------------------------------------------------ actuation / stepping
    def set_velocity_targets(self, qdot, max_forces=None) -> None:
        """Velocity motors (VELOCITY_CONTROL) on the six joints; forces default to the URDF efforts."""
        forces = self._eff if max_forces is None else np.broadcast_to(np.asarray(max_forces, dtype=float), (6,))
        p.setJointMotorControlArray(self._body, self._joint_ids, p.VELOCITY_CONTROL,
                                    targetVelocities=np.asarray(qdot, dtype=float).tolist(),
                                    forces=list(map(float, forces)), physicsClientId=self._cid)

    def stop(self) -> None:
        """Stop at once: zero-velocity targets (holding with full effort) and zero joint velocities."""
        self.set_velocity_targets(np.zeros(6))
        self.set_joint_positions(self.joint_positions())

    def configure_physics(self, timestep: float = 1.0 / 240.0, gravity=(0.0, 0.0, -9.81)) -> None:
        """Set the client's physics time step (s) and, unless None, gravity (m/s^2)."""
        p.setTimeStep(float(timestep), physicsClientId=self._cid)
        if gravity is not None:
            p.setGravity(*map(float, gravity), physicsClientId=self._cid)

    def step_physics(self, n: int = 1) -> None:
        """Advance the client's simulation by ``n`` physics steps."""
        for _ in range(int(n)):
            p.stepSimulation(physicsClientId=self._cid)

    # ------------------------------------------------------------------ proximity
    def closest_distance(self, link_a: str, link_b: str, max_dist: float) -> Proximity:
        """Closest points between two links of this robot (collision shapes), within ``max_dist`` m."""
        pts = p.getClosestPoints(self._body, self._body, float(max_dist), linkIndexA=self.link_index(link_a),
                                 linkIndexB=self.link_index(link_b), physicsClientId=self._cid)
        if not pts:
            return Proximity(float("inf"), link_a, link_b)
        c = min(pts, key=lambda r: r[8])
        return Proximity(float(c[8]), link_a, link_b, tuple(c[5]), tuple(c[6]))

    def closest_to_body(self, other_body_id: int, max_dist: float, link: str | None = None,
                        other_name: str | None = None) -> dict[str, Proximity]:
        """Closest points between this robot's links and another body, within ``max_dist`` m.

        Args:
            other_body_id: PyBullet body id of the other body (all its links are considered).
            max_dist: query distance (m); links farther than this are absent from the result.
            link: restrict the query to one link of this robot (default: all links, one query).
            other_name: name to report for the other body (default ``"body:<id>"``).

        Returns:
            {link name: Proximity} for the links that have a point within ``max_dist``.
        """
        kw = {} if link is None else {"linkIndexA": self.link_index(link)}
        pts = p.getClosestPoints(self._body, int(other_body_id), float(max_dist), physicsClientId=self._cid, **kw)
        name = other_name or f"body:{other_body_id}"
        out: dict[str, Proximity] = {}
        for r in pts:
            ln = self._link_names[r[3] + 1]
            if ln not in out or r[8] < out[ln].distance:
                out[ln] = Proximity(float(r[8]), ln, name, tuple(r[5]), tuple(r[6]))
        return out

    def other_body_pose(self, body_id: int) -> tuple:
        """(position, quaternion xyzw) of another body's base in this robot's client (raw tuples)."""
        return p.getBasePositionAndOrientation(int(body_id), physicsClientId=self._cid)

    def collision_geometry(self) -> dict[str, list[tuple[str, tuple, np.ndarray]]]:
        """The URDF's collision elements per link: ``(kind, size, T_link_shape)`` with kind ``box``
        (size: full extents), ``cylinder`` / ``capsule`` (radius, length; axis z of the shape
        frame), ``sphere`` (radius,) or ``mesh`` (size ()), in the URDF link frame."""
        out: dict[str, list] = {nm: [] for nm in self._link_names}
        for link in ET.parse(self._urdf_path).getroot().iter("link"):
            for col in link.findall("collision"):
                o = col.find("origin")
                xyz = [0.0] * 3 if o is None else [float(v) for v in o.get("xyz", "0 0 0").split()]
                rpy = [0.0] * 3 if o is None else [float(v) for v in o.get("rpy", "0 0 0").split()]
                g = next(iter(col.find("geometry")))
                if g.tag == "box":
                    size = tuple(float(v) for v in g.get("size").split())
                elif g.tag in ("cylinder", "capsule"):
                    size = (float(g.get("radius")), float(g.get("length")))
                elif g.tag == "sphere":
                    size = (float(g.get("radius")),)
                else:
                    size = ()
                out.setdefault(link.get("name"), []).append((g.tag, size, make_pose(Rotation.from_euler("xyz", rpy), xyz)))
        return out

    def other_body_poses(self, body_ids) -> list[tuple]:
        """[(position, quaternion xyzw)] of other bodies' bases (raw tuples, as other_body_pose)."""
        return [self.other_body_pose(b) for b in body_ids]

    def other_body_boxes(self, body_id: int) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """The collision boxes of another single-link body: [(half extents, T_basecom_box)] in the
        frame that ``other_body_pose`` gives; None if it has links or a shape that is not a box."""
        cid = self._cid
        if p.getNumJoints(int(body_id), physicsClientId=cid) > 0:
            return None
        out = []
        for s in p.getCollisionShapeData(int(body_id), -1, physicsClientId=cid):
            if s[2] != p.GEOM_BOX:
                return None
            out.append((0.5 * np.asarray(s[3], float), pose_from_quat(s[5], s[6])))
        return out

    def other_body_aabb(self, body_id: int) -> tuple[np.ndarray, np.ndarray]:
        """World-frame AABB (min, max) of another body, all its links included."""
        cid = self._cid
        boxes = [p.getAABB(int(body_id), li, physicsClientId=cid)
                 for li in range(-1, p.getNumJoints(int(body_id), physicsClientId=cid))]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    def link_aabb(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World-frame AABB (min, max) of a link's collision shapes at the current state."""
        lo, hi = p.getAABB(self._body, self.link_index(name), physicsClientId=self._cid)
        return np.asarray(lo), np.asarray(hi)

    # ------------------------------------------------------------------ named configurations
    @staticmethod
    def named_configurations(path=None) -> dict[str, np.ndarray]:
        """All named joint configurations of robots/a0509/configurations.yaml, in rad."""
        path = Path(path) if path is not None else robots_dir() / CONFIGURATIONS_RELATIVE
        with open(path) as f:
            data = yaml.safe_load(f)
        if data.get("units") != "deg":
            raise ValueError(f"{path}: expected 'units: deg'")
        return {k: np.radians(np.asarray(v, dtype=float)) for k, v in data["configurations"].items()}

    def named_configuration(self, name: str) -> np.ndarray:
        """A named joint configuration (``zero``, ``home``, ``ready``) in rad."""
        confs = self.named_configurations(self._urdf_path.parent / CONFIGURATIONS_RELATIVE.name)
        try:
            return confs[name]
        except KeyError:
            raise KeyError(f"no configuration {name!r}; known: {sorted(confs)}") from None


def robot_files(urdf_path=None) -> list[Path]:
    """The files the arm is read from: the URDF (default ``robots_dir() / a0509/a0509.urdf``),
    every file it names (``filename`` attributes: meshes, relative to the URDF) and, for the
    default arm, its named configurations; in a fixed order."""
    urdf = Path(urdf_path) if urdf_path is not None else robots_dir() / URDF_RELATIVE
    named = {e.get("filename") for e in ET.parse(urdf).iter() if e.get("filename")}
    files = [urdf] + sorted(urdf.parent / f.removeprefix("file://") for f in named)
    conf = urdf.parent / CONFIGURATIONS_RELATIVE.name
    return files + ([conf] if urdf_path is None and conf.is_file() else [])
