"""Limit checks for the arm plant: joint limits, workspace, self-collision, environment collision.

The paper's HPVS runs failed on the real arm by reaching the workspace limits or a self-collision
posture (Sec. V-A, real experiments #2 and #3); the twin reproduces these failures as violation records
instead of letting the simulated arm pass through itself or its cell.

Checks, in this order, each giving one :class:`twin.records.Violation` kind:
    * ``joint_limit``: a joint within ``joint_margin_deg`` of its URDF limit (robots/a0509/README.md).
    * ``workspace``: manipulability below ``manipulability_min`` (near-singular), the rig origin
      outside the cell box, or a rig point (flange origin, lens centres) lower than the minimum height
      above the floor or the table top.
    * ``self_collision``: two non-excluded links (Doosan's capsule model, facts sec. 4) closer than
      ``self_collision_margin_m``.
    * ``collision``: a link closer than ``env_collision_margin_m`` to an obstacle body.

Cost. Distances come from PyBullet getClosestPoints with a query distance (0.3 m; ``inf`` beyond),
cached per pair with the joint positions of their query. A pair is queried only when a lower bound
on its distance says it could be inside its margin. Two bounds, both valid for every pair:

    * analytic (:func:`segment_distances`, :func:`convex_gap_bounds`): every collision element of
      the URDF as a capsule or a box (a cylinder inside a capsule), every obstacle as its collision
      boxes (its AABB for other shapes); capsule-capsule distances are exact, the others
      separating-axis lower bounds; less :data:`BOUND_GAP_M` for PyBullet's own rounding;
    * kinematic, between two checks: ``|d(q) - d(q_ref)| <= sum_i |q_i - q_ref,i| * R_i``, where R_i
      bounds the distance of the moving link's collision geometry from joint i's axis (from the
      kinematic chain and the links' AABBs) and the sum runs over the joints between the two links
      (up to the link, for a static obstacle). It lets a substep check stop after one scalar test.

No violation is missed. A *substep* check (``full=False``) stops there; a *full* check (the frame's
last substep), and any check that finds a violation, also queries pairs in the order of their
bounds until the minimum distances it reports are exact. Obstacles may move between camera frames
(scripted occluders): :meth:`SafetyMonitor.sync_obstacles` (called by every full check unless told
otherwise, and by ArmPlant at the start of every frame) forgets the distances of every obstacle
whose base pose changed; within a frame they are static. Obstacles out of the arm's reach plus the
query distance are never queried (their distance is ``inf``). The cell box and the heights have the
same kind of shortcut: a rig point moves by at most ``sum_i |q_i - q_ref,i| * rho_i``, so a substep
check skips the flange pose while that cannot have closed the smallest slack of the last exact
evaluation.

This module does not import pybullet: it talks to the robot through twin.world.robot.A0509's
named methods.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from twin.geometry import pose_from_quat
from twin.records import VIOLATION_KINDS, Violation, cell_box_margin  # noqa: F401 - the records of this module
from twin.validate import FieldError, boolean, choice, number, vector
from twin.world.tiny_shapes import HULL_MARGIN_M

#: Links checked for self-collision by default (the lens frames carry no collision shape).
SELF_COLLISION_LINKS = ("base_link", "link_1", "link_2", "link_3", "link_4", "link_5", "link_6",
                        "camera_mount", "camera_body")

#: Links checked against obstacles by default. base_link is left out: it is bolted to its table.
ENV_COLLISION_LINKS = ("link_1", "link_2", "link_3", "link_4", "link_5", "link_6", "camera_mount", "camera_body")

#: Pairs never checked for self-collision, derived with :func:`derive_self_collision_exclusions`
#: at the zero, home and ready configurations (tests/test_safety.py re-derives them):
#:   * parent/child pairs (adjacent through a joint): base_link-link_1 ... link_5-link_6,
#:     link_6-camera_mount, camera_mount-camera_body;
#:   * rigidly attached (fixed joints only between them): link_6-camera_body;
#:   * in contact in every configuration (the capsule model overlaps by construction):
#:     base_link-link_2 (link_2's shoulder capsule, r 0.100 about the J2 axis, reaches into the base
#:     cylinder for every J1, J2: overlap 0.02 m) and link_5-camera_mount (link_5's wrist capsule
#:     "also covers link6" and reaches 9.5 mm past the flange face, into the bracket plate; the
#:     capsule is symmetric about the J6 axis, so the overlap does not depend on J6).
DEFAULT_SELF_COLLISION_EXCLUDED = (
    ("base_link", "link_1"), ("link_1", "link_2"), ("link_2", "link_3"), ("link_3", "link_4"),
    ("link_4", "link_5"), ("link_5", "link_6"), ("link_6", "camera_mount"), ("camera_mount", "camera_body"),
    ("link_6", "camera_body"),
    ("base_link", "link_2"), ("link_5", "camera_mount"),
)

#: Points of the rig whose height is checked: the rig (flange) origin and the two lens centres.
RIG_POINTS = ("rig_origin", "lens_c1", "lens_c2")


#: PyBullet builds a URDF cylinder as the convex hull of an inscribed 32-gon prism with a 1 mm
#: collision margin around it (measured: distances 1 mm below the nominal cylinder's):
#: ``HULL_MARGIN_M``, the margin the gl renderer's hulls are built with.

#: Slack (m) between an analytic bound and PyBullet's distance: a pair is queried once its bound is
#: within its margin plus this gap. PyBullet's capsule distances agree with the bounds to ~1e-9 m
#: and its boxes and hulls lie inside the proxies (tests/test_safety.py), so 1 mm is headroom.
BOUND_GAP_M = 0.001


# ---------------------------------------------------------------------- analytic distance bounds
def segment_distances(p1, q1, p2, q2) -> np.ndarray:
    """Closest distances between the segments [p1, q1] and [p2, q2], row by row ((n, 3) arrays;
    Ericson, Real-Time Collision Detection, sec. 5.1.9; a zero-length segment is a point)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = (d1 * d1).sum(1), (d2 * d2).sum(1), (d2 * r).sum(1)
    c, b = (d1 * r).sum(1), (d1 * d2).sum(1)
    eps = 1e-18
    pa, pe = a > eps, e > eps
    a_, e_ = np.where(pa, a, 1.0), np.where(pe, e, 1.0)
    denom = a * e - b * b
    clip01 = lambda x: np.minimum(np.maximum(x, 0.0), 1.0)
    s = np.where(denom > 1e-12 * a_ * e_, clip01((b * f - c * e) / np.where(denom > 0, denom, 1.0)), 0.0)
    s = np.where(pe, s, clip01(-c / a_))                                 # second segment a point
    t = np.where(pe, (b * s + f) / e_, 0.0)
    s = np.where(t < 0.0, clip01(-c / a_), np.where(t > 1.0, clip01((b - c) / a_), s))
    t = clip01(t)
    s = np.where(pa, s, 0.0)                                             # first segment a point
    t = np.where(pa, t, clip01(f / e_) * pe)
    w = r + d1 * s[:, None] - d2 * t[:, None]
    return np.sqrt((w * w).sum(1))


def convex_gap_bounds(A, B, iterations: int = 2) -> np.ndarray:
    """Lower bounds on the distances between convex primitives, row by row.

    A primitive is a box core (centre c (n, 3), axes R (n, 3, 3) as columns, half extents E
    (n, 3)) grown by a radius r (n,): a box has r = 0, a capsule a core of extents (0, 0, a).
    Any unit axis n bounds the distance from below by the gap of the two projections,
    ``|n . (c_A - c_B)| - rho_A(n) - rho_B(n)`` with ``rho(n) = sum_i E_i |n . R_i| + r``; the bound
    is the largest gap over B's face normals and the direction between the cores' points after
    ``iterations`` alternating projections (exact when those are the closest points). Negative
    when the primitives may overlap.
    """
    cA, RA, EA, rA = A
    cB, RB, EB, rB = B
    cr = (RB * (cA - cB)[:, :, None]).sum(1)                        # A's centre in B's frame
    Rr = (RB[:, :, :, None] * RA[:, :, None, :]).sum(1)             # A's axes in B's frame
    gap = (np.abs(cr) - EB - (np.abs(Rr) * EA[:, None, :]).sum(2)).max(1)
    x = np.minimum(np.maximum(cr, -EB), EB)                          # B's point closest to A's centre
    for _ in range(iterations):
        loc = np.minimum(np.maximum((Rr * (x - cr)[:, :, None]).sum(1), -EA), EA)
        y = cr + (Rr * loc[:, None, :]).sum(2)                      # A's core point closest to x
        x = np.minimum(np.maximum(y, -EB), EB)                       # B's point closest to y
    n = y - x
    nn = np.sqrt((n * n).sum(1))
    ok = nn > 1e-12
    n = n / np.where(ok, nn, 1.0)[:, None]
    g = (np.abs((n * cr).sum(1)) - (np.abs((Rr * n[:, :, None]).sum(1)) * EA).sum(1)
         - (np.abs(n) * EB).sum(1))
    return np.maximum(gap, np.where(ok, g, -np.inf)) - rA - rB


def _pair(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a <= b else (b, a)


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the arm plant.

    Attributes:
        joint_margin_deg: stop this close to a URDF joint limit (deg).
        manipulability_min: stop below this Yoshikawa manipulability (m^3, world-frame flange
            Jacobian). 0.005 ~ 7 % of the ready value 0.074: reached with the elbow within ~3 deg
            of straight (J3 -> 0) or the wrist within ~4 deg of J5 = 0 (measured, README).
        cell_box_min, cell_box_max: world-frame bounds (m) on the rig origin; None = no cell box.
        min_height_floor_m: minimum height of the rig points above ``floor_z``.
        min_height_table_m: minimum height of the rig points above ``table_top_z`` when over the table.
        self_collision_margin_m: minimum distance between two checked links.
        env_collision_margin_m: minimum distance between a link and an obstacle.
        query_distance_m: getClosestPoints query distance; distances beyond are reported as inf.
        check_self_collision: check self-collision at all (also requires robot.use_self_collision).
        self_collision_links: links taking part in self-collision checks.
        self_collision_excluded: link pairs never checked (see DEFAULT_SELF_COLLISION_EXCLUDED).
        env_collision_links: links checked against the obstacles.
        enforce: a violation stops the plant (default). False: the limits-off counterfactual --
            every limit is still checked, the first violation is recorded
            (:attr:`twin.plants.ArmPlant.would_have_stopped`) and the arm moves on.
    """
    joint_margin_deg: float = 2.0
    manipulability_min: float = 0.005
    cell_box_min: tuple[float, float, float] | None = None
    cell_box_max: tuple[float, float, float] | None = None
    min_height_floor_m: float = 0.05
    min_height_table_m: float = 0.05
    self_collision_margin_m: float = 0.005
    env_collision_margin_m: float = 0.005
    query_distance_m: float = 0.3
    check_self_collision: bool = True
    self_collision_links: tuple[str, ...] = SELF_COLLISION_LINKS
    self_collision_excluded: tuple[tuple[str, str], ...] = DEFAULT_SELF_COLLISION_EXCLUDED
    env_collision_links: tuple[str, ...] = ENV_COLLISION_LINKS
    enforce: bool = True

    def __post_init__(self):
        def put(name, v):
            object.__setattr__(self, name, v)

        if (self.cell_box_min is None) != (self.cell_box_max is None):
            raise FieldError("cell_box_max" if self.cell_box_max is None else "cell_box_min",
                             "cell_box_min and cell_box_max given together", None)
        if self.cell_box_min is not None:
            put("cell_box_min", vector(self.cell_box_min, "cell_box_min", 3, lo=-100.0, hi=100.0, unit="m"))
            put("cell_box_max", vector(self.cell_box_max, "cell_box_max", 3, lo=-100.0, hi=100.0, unit="m"))
            if any(a >= b for a, b in zip(self.cell_box_min, self.cell_box_max)):
                raise FieldError("cell_box_max", f"above cell_box_min {list(self.cell_box_min)} on every axis",
                                 list(self.cell_box_max))
        put("joint_margin_deg", number(self.joint_margin_deg, "joint_margin_deg", lo=0.0, hi=45.0, unit="deg"))
        put("manipulability_min", number(self.manipulability_min, "manipulability_min", lo=0.0, hi=1.0, unit="m^3"))
        for k in ("min_height_floor_m", "min_height_table_m"):
            put(k, number(getattr(self, k), k, lo=-10.0, hi=10.0, unit="m"))
        for k in ("self_collision_margin_m", "env_collision_margin_m"):
            put(k, number(getattr(self, k), k, lo=0.0, hi=1.0, unit="m"))
        put("query_distance_m", number(self.query_distance_m, "query_distance_m", lo=0.0, lo_open=True, hi=10.0, unit="m"))
        if self.query_distance_m <= max(self.self_collision_margin_m, self.env_collision_margin_m):
            raise FieldError("query_distance_m", "more than the collision margins", self.query_distance_m)
        put("check_self_collision", boolean(self.check_self_collision, "check_self_collision"))
        put("enforce", boolean(self.enforce, "enforce"))
        for k in ("self_collision_links", "env_collision_links"):
            v = getattr(self, k)
            if isinstance(v, str) or not hasattr(v, "__iter__"):
                raise FieldError(k, f"a list of link names ({', '.join(SELF_COLLISION_LINKS)})", v)
            put(k, tuple(choice(x, f"{k}[{i}]", SELF_COLLISION_LINKS) for i, x in enumerate(v)))
        pairs = []
        for i, pr in enumerate(self.self_collision_excluded):
            if isinstance(pr, str) or len(pr) != 2:
                raise FieldError(f"self_collision_excluded[{i}]", "a pair of link names", pr)
            pairs.append(tuple(choice(x, f"self_collision_excluded[{i}][{j}]", SELF_COLLISION_LINKS)
                               for j, x in enumerate(pr)))
        put("self_collision_excluded", tuple(pairs))

    def to_dict(self) -> dict:
        """JSON-able: tuples as lists."""
        return {k: (_listify(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _listify(v):
    return [_listify(x) if isinstance(x, tuple) else x for x in v]


def empty_margins() -> dict:
    """The margins dict with every signal unknown (inf / None)."""
    return {
        "joint_margin_rad": math.inf, "joint_margin_joint": None,
        "manipulability": math.inf,
        "self_distance_m": math.inf, "self_pair": None,
        "env_distance_m": math.inf, "env_link": None, "env_object": None,
        "cell_box_margin_m": math.inf, "cell_box_bound": None,
        "height_above_floor_m": math.inf, "height_above_table_m": math.inf,
    }


def derive_self_collision_exclusions(robot, configurations, links=SELF_COLLISION_LINKS, contact_m: float = 0.0):
    """Derive the self-collision exclusions (see DEFAULT_SELF_COLLISION_EXCLUDED).

    A pair is excluded if adjacent (parent/child), rigidly attached (same moving ancestor), or in
    contact (distance <= ``contact_m``) in every one of ``configurations`` (rad). The robot state
    is restored.

    Returns:
        dict with sorted lists of pairs: ``adjacent``, ``rigid``, ``always_in_contact``.
    """
    q_saved = robot.joint_positions()
    adjacent, rigid, contact = set(), set(), None
    pairs = list(itertools.combinations(links, 2))
    for a, b in pairs:
        if robot.parent_link(a) == b or robot.parent_link(b) == a:
            adjacent.add(_pair(a, b))
        elif robot.moving_ancestor(a) == robot.moving_ancestor(b):
            rigid.add(_pair(a, b))
    try:
        for q in configurations:
            robot.set_joint_positions(q)
            here = {_pair(a, b) for a, b in pairs
                    if robot.closest_distance(a, b, 0.05).distance <= contact_m}
            contact = here if contact is None else contact & here
    finally:
        robot.set_joint_positions(q_saved)
    contact = (contact or set()) - adjacent - rigid
    return {"adjacent": sorted(adjacent), "rigid": sorted(rigid), "always_in_contact": sorted(contact)}


class SafetyMonitor:
    """Checks the limits of one robot in its scene.

    Args:
        robot: a twin.world.robot.A0509.
        config: the limits.
        obstacles: {name: PyBullet body id} of the environment (table, walls, occluders).
        floor_z: world height of the floor (m), None = no floor-height check.
        table_top_z: world height of the table top (m), None = no table-height check.
        table_xy_box: ((x_min, y_min), (x_max, y_max)) of the table top in the world; the table
            height applies to rig points above it (None: everywhere).
    """

    def __init__(self, robot, config: SafetyConfig | None = None, obstacles: dict | None = None,
                 floor_z: float | None = None, table_top_z: float | None = None, table_xy_box=None):
        self.robot = robot
        self.config = config or SafetyConfig()
        self.obstacles = dict(obstacles or {})
        self.floor_z = floor_z
        self.table_top_z = table_top_z
        self.table_xy_box = None if table_xy_box is None else np.asarray(table_xy_box, float).reshape(2, 2)
        cfg = self.config
        m = math.radians(cfg.joint_margin_deg)
        self._margin_rad = m
        self._lo_hard, self._hi_hard = robot.lower, robot.upper
        self._joint_names = tuple(robot.joint_names)
        self._box_lo = None if cfg.cell_box_min is None else np.asarray(cfg.cell_box_min, float)
        self._box_hi = None if cfg.cell_box_max is None else np.asarray(cfg.cell_box_max, float)
        self._box_lo_l = None if self._box_lo is None else self._box_lo.tolist()
        self._box_hi_l = None if self._box_hi is None else self._box_hi.tolist()
        #: (q, T_world_flange, world Jacobian) of the robot at the last check (not copies: read only).
        self.last_state = None
        lens = robot.T_flange_lens
        self._rig_points_flange = np.array([[0.0, 0.0, 0.0], lens["c1"][:3, 3], lens["c2"][:3, 3]])
        self._rig_points_flange_l = self._rig_points_flange.tolist()
        self._lo_hard_l, self._hi_hard_l = self._lo_hard.tolist(), self._hi_hard.tolist()
        self._table_xy_l = None if self.table_xy_box is None else self.table_xy_box.reshape(4).tolist()
        excluded = {_pair(*e) for e in cfg.self_collision_excluded}
        self._self_on = bool(cfg.check_self_collision and getattr(robot, "use_self_collision", True))
        self.self_pairs = [(a, b) for a, b in itertools.combinations(cfg.self_collision_links, 2)
                           if _pair(a, b) not in excluded] if self._self_on else []
        self.env_pairs = [(ln, ob) for ob in self.obstacles for ln in cfg.env_collision_links]
        self._build_bounds()
        self.invalidate()

    # ------------------------------------------------------------------ distance bounds
    def _build_bounds(self):
        """Weights W (pairs x 6) of the kinematic bound ``|d(q) - d(q_ref)| <= W @ |q - q_ref|``
        (module docstring), each link's reach from the J1 axis point, and the analytic proxies."""
        r = self.robot
        chain = ["base_link"] + [f"link_{i}" for i in range(1, 7)]
        o = np.array([r.link_pose(n)[:3, 3] for n in chain])      # joint i's axis passes through o[i]
        seg = np.linalg.norm(np.diff(o, axis=0), axis=1)            # |o[k+1] - o[k]|, configuration-free
        links = set(self.config.self_collision_links) | set(self.config.env_collision_links)
        depth = {ln: r.arm_joint_count_above(ln) for ln in links}
        R, reach = {}, {}
        for ln in links:
            k = depth[ln]
            lo, hi = r.link_aabb(ln)
            corners = np.array(list(itertools.product(*zip(lo, hi))))
            ext = float(np.max(np.linalg.norm(corners - o[k], axis=1)))
            # R[ln][i-1] bounds the distance of ln's geometry from joint i's axis, i = 1..k
            R[ln] = np.array([seg[i:k].sum() + ext if i <= k else 0.0 for i in range(1, 7)])
            # every point of ln lies within reach[ln] of o[1] (on the J1 axis, fixed in the world)
            reach[ln] = float(seg[1:k].sum() + ext) if k >= 1 else ext + float(seg[0])
        self._depth = depth
        # a rig point (flange origin, lens centres) lies within this of joint i's axis
        p_max = float(np.max(np.linalg.norm(self._rig_points_flange, axis=1)))
        self._rig_reach = np.array([seg[i:6].sum() + p_max for i in range(1, 7)])
        ns, ne = len(self.self_pairs), len(self.env_pairs)
        W = np.zeros((ns + ne, 6))
        for n, (a, b) in enumerate(self.self_pairs):
            lo_d, hi_d = sorted((depth[a], depth[b]))
            far = b if depth[b] >= depth[a] else a
            W[n, lo_d:hi_d] = R[far][lo_d:hi_d]
        for n, (ln, _) in enumerate(self.env_pairs):
            W[ns + n, :depth[ln]] = R[ln][:depth[ln]]
        # one array over all pairs: self pairs first, then (link, obstacle) pairs
        self._W = W
        self._W_colmax = W.max(axis=0) if len(W) else np.zeros(6)
        self._ns = ns
        self._pair_margin = np.array([self.config.self_collision_margin_m] * ns + [self.config.env_collision_margin_m] * ne)
        self._query_body = [None] * ns + [self.obstacles[ob] for _, ob in self.env_pairs]   # None: self pair
        self._build_proxies(o[1], reach)

    def _build_proxies(self, o1, reach):
        """The arm's collision elements as capsules and boxes (module docstring), the obstacles'
        boxes, and the rows (primitive, primitive, pair) of the analytic bounds."""
        r, cfg = self.robot, self.config
        geo = r.collision_geometry()
        used = set(cfg.self_collision_links) | set(cfg.env_collision_links)
        links = [ln for ln in r.link_names if ln in used]
        owner, local, ext, rad, prims, unbounded = [], [], [], [], {ln: [] for ln in links}, set()
        for li, ln in enumerate(links):
            for kind, size, T in geo.get(ln, []):
                e, rr = np.zeros(3), 0.0                # core half extents in the shape frame, radius
                if kind == "box":
                    e = 0.5 * np.asarray(size, float)
                elif kind == "capsule":
                    rr, e[2] = size[0], 0.5 * size[1]
                elif kind == "cylinder":       # inside the capsule of least protrusion, + PyBullet's margin
                    rc, hc = size[0], 0.5 * size[1]
                    u = min(rc, hc)
                    rr, e[2] = math.hypot(rc, u) + HULL_MARGIN_M, hc - u
                elif kind == "sphere":
                    rr = size[0]
                else:
                    unbounded.add(ln)
                    continue
                prims[ln].append(len(owner))
                owner.append(li), local.append(T), ext.append(e), rad.append(rr)
        self._prim_links = links
        self._prim_owner = np.array(owner, int)
        self._prim_local = np.array(local).reshape(-1, 4, 4)
        self._prim_e = np.array(ext).reshape(-1, 3)
        self._prim_r = np.array(rad, float)
        is_cap = np.array([not np.any(e[:2]) for e in ext], bool)     # a segment (or point) core
        # self rows: capsule-capsule (exact) and the others (box second when there is one)
        cc, gen = [], []
        for n, (a, b) in enumerate(self.self_pairs):
            for i in prims[a]:
                for j in prims[b]:
                    if is_cap[i] and is_cap[j]:
                        cc.append((i, j, n))
                    else:
                        gen.append((j, i, n) if is_cap[j] else (i, j, n))
        self._cc = np.array(cc, int).reshape(-1, 3).T
        self._gen = np.array(gen, int).reshape(-1, 3).T
        # obstacles: boxes in their base frame (None: their world AABB is used), one block each
        self._o1 = np.asarray(o1, float)
        self._ob_ids = list(self.obstacles.values())
        self._ob_local, blocks, nb = [], [], 0
        for bid in self._ob_ids:
            boxes = r.other_body_boxes(bid)
            self._ob_local.append(boxes)
            k = 1 if boxes is None else len(boxes)
            blocks.append(np.arange(nb, nb + k))
            nb += k
        self._ob_blocks = blocks
        self._ob_c, self._ob_R, self._ob_e = np.zeros((nb, 3)), np.tile(np.eye(3), (nb, 1, 1)), np.zeros((nb, 3))
        self._ob_o1 = np.full(nb, np.inf)            # distance of o1 to each box (m)
        env = []
        nl = len(cfg.env_collision_links)
        for k in range(len(self._ob_ids)):
            for jl, ln in enumerate(cfg.env_collision_links):
                for i in prims[ln]:
                    for j in blocks[k]:
                        env.append((i, j, self._ns + k * nl + jl, reach[ln]))
        env = np.array(env, float).reshape(-1, 4).T
        self._env_all = env[:3].astype(int)
        self._env_reach = env[3]
        pair_links = self.self_pairs + [(ln, None) for ln, _ in self.env_pairs]
        self._unbounded = np.array([a in unbounded or b in unbounded for a, b in pair_links], bool)
        self._rows_from_culling()

    def _rows_from_culling(self):
        """Active env rows (obstacle boxes within the arm's reach plus the query distance) and the
        order that reduces all rows to one bound per pair."""
        keep = self._ob_o1[self._env_all[1]] - self._env_reach <= self.config.query_distance_m + BOUND_GAP_M
        self._env = self._env_all[:, keep]
        self._gen_env = np.concatenate([self._gen, self._env], axis=1)
        pairs = np.concatenate([self._cc[2], self._gen[2], self._env[2]])
        self._row_order = np.argsort(pairs, kind="stable")
        sp = pairs[self._row_order]
        self._row_starts = np.flatnonzero(np.r_[True, sp[1:] != sp[:-1]]) if len(sp) else np.zeros(0, int)
        self._row_pairs = sp[self._row_starts]
        # pairs in reach: every self pair, the env pairs with a row or without a bound
        act = np.ones(len(self._query_body), bool)
        act[self._ns:] = False
        act[self._env[2]] = True
        act |= self._unbounded
        self._act = np.flatnonzero(act)
        self._W_act, self._margin_act = self._W[self._act], self._pair_margin[self._act]

    def _place_obstacles(self, ks, poses):
        """World boxes of obstacles ``ks`` at their base ``poses`` (raw (position, quaternion))."""
        for k, pose in zip(ks, poses):
            blk, boxes = self._ob_blocks[k], self._ob_local[k]
            if not len(blk):                                    # no collision shape: never within reach
                continue
            if boxes is None:
                lo, hi = self.robot.other_body_aabb(self._ob_ids[k])
                self._ob_c[blk], self._ob_R[blk], self._ob_e[blk] = 0.5 * (lo + hi), np.eye(3), 0.5 * (hi - lo)
            else:
                T = pose_from_quat(*pose) @ np.array([Tb for _, Tb in boxes])
                self._ob_c[blk], self._ob_R[blk] = T[:, :3, 3], T[:, :3, :3]
                self._ob_e[blk] = [he for he, _ in boxes]
            loc = np.einsum("kji,kj->ki", self._ob_R[blk], self._o1 - self._ob_c[blk])
            self._ob_o1[blk] = np.linalg.norm(np.maximum(np.abs(loc) - self._ob_e[blk], 0.0), axis=1)

    def _bounds(self) -> np.ndarray:
        """Analytic lower bounds (m) of every pair's distance at the current state, less
        BOUND_GAP_M; +inf for pairs out of reach, -inf for pairs without a bound."""
        if self._ob_poses is None:
            self.sync_obstacles()
        T = self.robot.link_poses(self._prim_links)[self._prim_owner] @ self._prim_local
        c, R, E, rr = T[:, :3, 3], T[:, :3, :3], self._prim_e, self._prim_r
        parts = []
        if self._cc.shape[1]:
            i, j = self._cc[0], self._cc[1]
            hi, hj = R[i, :, 2] * E[i, 2:], R[j, :, 2] * E[j, 2:]
            parts.append(segment_distances(c[i] - hi, c[i] + hi, c[j] - hj, c[j] + hj) - rr[i] - rr[j])
        if self._gen.shape[1] or self._env.shape[1]:
            ge, ns = self._gen_env, self._gen.shape[1]
            i, j = ge[0], ge[1]
            cB = np.concatenate([c[j[:ns]], self._ob_c[j[ns:]]])
            RB = np.concatenate([R[j[:ns]], self._ob_R[j[ns:]]])
            EB = np.concatenate([E[j[:ns]], self._ob_e[j[ns:]]])
            rB = np.concatenate([rr[j[:ns]], np.zeros(len(j) - ns)])
            parts.append(convex_gap_bounds((c[i], R[i], E[i], rr[i]), (cB, RB, EB, rB)))
        lb = np.full(len(self._query_body), np.inf)
        if parts:
            rows = np.concatenate(parts)[self._row_order]
            lb[self._row_pairs] = np.minimum.reduceat(rows, self._row_starts)
        lb[self._unbounded] = -np.inf
        return lb - BOUND_GAP_M

    def sync_obstacles(self) -> list[str]:
        """Forget the distances of every obstacle whose base pose changed since the last sync.

        Returns:
            names of the obstacles that moved.
        """
        moved = []
        if not self.env_pairs:
            return moved
        poses = self.robot.other_body_poses(self._ob_ids)
        old = self._ob_poses
        if poses == old:
            return moved
        ks = [k for k, pose in enumerate(poses) if old is None or pose != old[k]]
        self._ob_poses = poses
        self._place_obstacles(ks, [poses[k] for k in ks])
        nl = len(self.config.env_collision_links)
        names = list(self.obstacles)
        for k in ks:
            moved.append(names[k])
            self._d[self._ns + k * nl:self._ns + (k + 1) * nl] = -math.inf
            self._lbx[self._ns + k * nl:self._ns + (k + 1) * nl] = -math.inf
        self._rows_from_culling()
        self._slack = -math.inf                                          # the scalar shortcut is stale
        self._version += 1
        return moved

    def check_configuration(self, q):
        """Full check of the robot at joint positions ``q`` (the robot is left there):
        (violation or None, margins), with every cached distance forgotten first."""
        self.robot.set_joint_positions(q)
        self.invalidate()
        return self.check(0, 0.0, full=True)

    def invalidate(self) -> None:
        """Forget every cached distance: the next check re-queries what it needs."""
        self._ob_poses = None                 # obstacle poses of the last sync (None: re-read them all)
        self._ws_ref = None                   # (q, slack to the cell box and heights) of the last exact evaluation
        n = len(self._query_body)
        self._d = np.full(n, -math.inf)       # last queried distance of each pair (inf beyond the query distance)
        self._Q = np.zeros((n, 6))            # joint positions at that query
        self._slack = -math.inf               # min over pairs of (lower bound - margin) at q = self._q_slack
        self._q_slack = np.zeros(6)
        self._lbx = np.full(n, -math.inf)     # lower bounds of the distances at q = self._q_lbx
        self._q_lbx = np.zeros(6)
        self._version = getattr(self, "_version", 0) + 1    # counts changes of self._d
        self._report_version = -1

    #: Queries a check makes on the kinematic bounds alone before it recomputes the analytic ones
    #: (a query costs ~10 us, the analytic bounds of every pair ~0.35 ms; over the recorded real
    #: experiments 12 costs ~20 % less than 6, and larger budgets no less).
    QUERY_BUDGET = 12

    def _query(self, n, q) -> float:
        self._version += 1
        body = self._query_body[n]
        qd = self.config.query_distance_m
        if body is None:
            dist = self.robot.closest_distance(self.self_pairs[n][0], self.self_pairs[n][1], qd).distance
        else:
            ln, ob = self.env_pairs[n - self._ns]
            res = self.robot.closest_to_body(body, qd, link=ln, other_name=ob)
            dist = res[ln].distance if ln in res else math.inf
        self._d[n] = dist
        self._Q[n] = q
        return dist

    def _refresh(self, q, exact):
        """Query every pair that could be inside its margin now; with ``exact``, also, per group,
        the pairs in the order of their bounds until no unqueried pair can be closer than the
        group's minimum. Returns the mask over the pairs in reach (``self._act``) of those whose
        distance is known at ``q``, or None when one scalar test shows that no pair can be inside
        its margin (nothing queried).

        The bounds are the kinematic ones from the last analytic bounds and from each pair's last
        query; the analytic bounds are recomputed (:meth:`_bounds`) before more than
        :attr:`QUERY_BUDGET` queries would be made on the kinematic ones alone."""
        qd = self.config.query_distance_m
        if not exact and self._slack - float(self._W_colmax @ np.abs(q - self._q_slack)) > 0.0:
            return None
        if self._ob_poses is None:
            self.sync_obstacles()                    # first use after invalidate(): place the obstacles
        act, W, margin = self._act, self._W_act, self._margin_act
        d = self._d[act]
        moved = (W * np.abs(q - self._Q[act])).sum(axis=1)
        known = (d > -math.inf) & (moved == 0.0)                         # no relative motion since its query
        lb = np.maximum(self._lbx[act] - W @ np.abs(q - self._q_lbx), np.minimum(d, qd) - moved)
        stale_close = (d < margin) & (d > -math.inf)                     # never report a stale value below a margin
        fresh = False

        def recompute():
            nonlocal lb, fresh
            full = self._bounds()
            lb = np.where(known, lb, np.maximum(lb, full[act]))
            full[act] = lb
            self._lbx, self._q_lbx, fresh = full, q.copy(), True

        def query(k):
            d[k] = self._query(int(act[k]), q)
            known[k] = True
            lb[k] = min(float(d[k]), qd)

        need = np.flatnonzero(~known & ((lb <= margin) | stale_close))
        if len(need) > self.QUERY_BUDGET:
            recompute()
            need = np.flatnonzero(~known & ((lb <= margin) | stale_close))
        for k in need:
            query(k)
        spent = len(need)
        if exact:
            for g0, g1 in ((0, self._ns), (self._ns, len(act))):
                if g1 == g0:
                    continue
                kg = known[g0:g1]
                best = min(float(np.min(np.where(kg, d[g0:g1], math.inf))), qd)
                lbg = np.where(kg, math.inf, lb[g0:g1])                 # bounds of the pairs not known yet
                while True:
                    k = int(np.argmin(lbg))
                    if lbg[k] >= best:
                        break
                    if spent >= self.QUERY_BUDGET and not fresh:
                        recompute()
                        lbg = np.where(known[g0:g1], math.inf, lb[g0:g1])
                        continue
                    query(g0 + k)
                    lbg[k] = math.inf
                    best = min(best, float(d[g0 + k]))
                    spent += 1
        # lb_n(q') >= lb_n(q) - W_n |q' - q| >= lb_n(q) - W_colmax |q' - q|: one scalar test next time
        self._slack = float(np.min(lb - margin)) if len(lb) else math.inf
        self._q_slack = q.copy()
        return known

    def _group_minima(self, known):
        """((index, distance) of the self group, same of the env group): over the pairs known at
        this state when ``known`` is given, else over the last queried distances (memoised)."""
        if known is None:
            if self._report_version == self._version:
                return self._report
        act, ns = self._act, self._ns
        d = self._d[act]
        d = np.where(known, d, math.inf) if known is not None else np.where(d > -math.inf, d, math.inf)
        out = []
        for g0, g1, present in ((0, ns, ns > 0), (ns, len(act), len(self._query_body) > ns)):
            if g1 > g0:
                k = int(np.argmin(d[g0:g1]))
                out.append((int(act[g0 + k]), float(d[g0 + k])))
            else:                                   # none in reach: every distance is inf
                out.append((ns, math.inf) if present else None)
        if known is None:
            self._report, self._report_version = out, self._version
        return out

    # ------------------------------------------------------------------ the check
    def _workspace(self, q, T, mg, found, iteration, time) -> None:
        """Cell box and rig-point heights at flange pose T: into ``mg`` and ``found``; keeps the
        smallest slack to those bounds (self._ws_ref) for the substep shortcut."""
        cfg = self.config
        Tl = T.tolist()
        x, y, z = Tl[0][3], Tl[1][3], Tl[2][3]
        slack = math.inf
        if self._box_lo is not None:
            m_box, face = cell_box_margin((x, y, z), self._box_lo_l, self._box_hi_l)
            mg["cell_box_margin_m"], mg["cell_box_bound"] = m_box, face
            slack = m_box
            if m_box < 0:
                found.append(("workspace", Violation.cell_box((x, y, z), self._box_lo, self._box_hi, iteration,
                                                              time).detail))
        if self.floor_z is not None or self.table_top_z is not None:
            pts = [(x, y, z)] + [
                tuple(Tl[i][0] * a + Tl[i][1] * b + Tl[i][2] * c + Tl[i][3] for i in range(3))
                for a, b, c in self._rig_points_flange_l[1:]]
            z_min = min(pt[2] for pt in pts)
            if self.floor_z is not None:
                h = [pt[2] - self.floor_z for pt in pts]
                k = min(range(len(h)), key=h.__getitem__)
                mg["height_above_floor_m"] = h[k]
                slack = min(slack, z_min - self.floor_z - cfg.min_height_floor_m)
                if h[k] < cfg.min_height_floor_m:
                    found.append(("workspace", {"bound": "floor_height", "point": RIG_POINTS[k], "value": h[k],
                                                "limit": cfg.min_height_floor_m, "by": cfg.min_height_floor_m - h[k]}))
            if self.table_top_z is not None:
                box = self._table_xy_l
                h = [pt[2] - self.table_top_z
                     if box is None or (box[0] <= pt[0] <= box[2] and box[1] <= pt[1] <= box[3]) else math.inf
                     for pt in pts]
                k = min(range(len(h)), key=h.__getitem__)
                mg["height_above_table_m"] = h[k]
                slack = min(slack, z_min - self.table_top_z - cfg.min_height_table_m)   # on the table or not
                if h[k] < cfg.min_height_table_m:
                    found.append(("workspace", {"bound": "table_height", "point": RIG_POINTS[k], "value": h[k],
                                                "limit": cfg.min_height_table_m, "by": cfg.min_height_table_m - h[k]}))
        # a rig point moves by at most self._rig_reach @ |q - q_ref| (the module docstring's bound)
        self._ws_ref = (q.copy(), slack)

    def check(self, iteration: int = 0, time: float = 0.0, full: bool = True,
              sync: bool = True) -> tuple[Violation | None, dict]:
        """Check every limit at the robot's current state.

        Every violation is detected in both modes (the bounds never skip a pair or a rig point that
        could be inside its margin). ``full`` also makes every reported margin exact (it queries
        pairs until no unqueried pair can be closer), and so does a check that finds a violation;
        otherwise (a substep check) the distances are the last queried ones, which may be stale
        (none of them is below its margin), and the cell-box and height margins are left unknown
        while the rig points provably stay clear of those bounds.

        Args:
            iteration: servo iteration, for the record.
            time: plant time (s), for the record.
            full: exact margins (the frame-end check) or violations only (substeps).
            sync: with ``full``, first :meth:`sync_obstacles` (False: the caller did since the
                obstacles last moved).

        Returns:
            (the first violation found or None, the margins dict of :func:`empty_margins`).
        """
        cfg, r = self.config, self.robot
        q = r.joint_positions()
        mg = empty_margins()
        found: list[tuple[str, dict]] = []

        # joint limits (plain floats: 6 values)
        ql = q.tolist()
        dists = [min(a - lo, hi - a) for a, lo, hi in zip(ql, self._lo_hard_l, self._hi_hard_l)]
        j = min(range(len(dists)), key=dists.__getitem__)
        mg["joint_margin_rad"], mg["joint_margin_joint"] = dists[j], self._joint_names[j]
        if dists[j] < self._margin_rad:            # one comparison decides, and it names the joint
            upper = bool(self._hi_hard_l[j] - ql[j] < ql[j] - self._lo_hard_l[j])
            lim = float(self._hi_hard[j] if upper else self._lo_hard[j])
            beyond = float(self._margin_rad - dists[j])
            found.append(("joint_limit", {
                "joint": self._joint_names[j], "value_rad": ql[j], "value_deg": math.degrees(ql[j]),
                "bound": "upper" if upper else "lower", "limit_rad": lim, "limit_deg": math.degrees(lim),
                "margin_deg": cfg.joint_margin_deg, "beyond_margin_rad": beyond}))

        # workspace: singularity, then cell box and heights (skipped on a substep while the rig
        # points cannot have reached a bound since the last exact evaluation)
        J = r.jacobian(q)
        w = r.manipulability(q, J=J)              # the Jacobian is kept below for the next frame's DLS
        mg["manipulability"] = w
        if w < cfg.manipulability_min:
            found.append(("workspace", {"bound": "manipulability", "value": w, "limit": cfg.manipulability_min,
                                        "by": cfg.manipulability_min - w}))
        T = None
        ref = self._ws_ref
        if full or ref is None or ref[1] - float(self._rig_reach @ np.abs(q - ref[0])) <= 0.0:
            T = r.flange_pose()
            self._workspace(q, T, mg, found, iteration, time)

        # collisions: self pairs, then (link, obstacle) pairs
        if self._query_body:
            if full and sync:
                self.sync_obstacles()
            known = self._refresh(q, full)
            if not full and (found or known is not None and bool(np.any(
                    (self._d[self._act] < self._margin_act) & (self._d[self._act] > -math.inf)))):
                known, full = self._refresh(q, True), True            # a violation: exact margins
            mins = self._group_minima(known if full else None)
            if mins[0] is not None:
                n, d = mins[0]
                mg["self_distance_m"] = d
                if math.isfinite(d):
                    mg["self_pair"] = list(self.self_pairs[n])
                if d < cfg.self_collision_margin_m:
                    a, b = self.self_pairs[n]
                    found.append(("self_collision", {"link_a": a, "link_b": b, "distance_m": d,
                                                     "margin_m": cfg.self_collision_margin_m}))
            if mins[1] is not None:
                n, d = mins[1]
                ln, ob = self.env_pairs[n - self._ns]
                mg["env_distance_m"] = d
                if math.isfinite(d):
                    mg["env_link"], mg["env_object"] = ln, ob
                if d < cfg.env_collision_margin_m:
                    found.append(("collision", {"link": ln, "object": ob, "distance_m": d,
                                                "margin_m": cfg.env_collision_margin_m}))

        if found and T is None:                                        # a violation: exact margins
            T = r.flange_pose()
            self._workspace(q, T, mg, found, iteration, time)
        self.last_state = (q, T, J)
        if not found:
            return None, mg
        kind, detail = found[0]
        v = Violation(kind=kind, iteration=int(iteration), time=float(time), detail=detail,
                      q=[float(v) for v in q], T_world_flange=T.tolist())
        return v, mg
