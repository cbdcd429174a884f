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
cached per pair with the joint positions of their query. A pair is re-queried only if its distance
could have fallen below its margin since, by the bound
``|d(q) - d(q_ref)| <= sum_i |q_i - q_ref,i| * R_i``, where R_i bounds the distance of the moving
link's collision geometry from joint i's axis (from the kinematic chain and the links' AABBs) and
the sum runs over the joints between the two links (up to the link, for a static obstacle). No
violation is missed. A *substep* check (``full=False``) stops there; a *full* check (the frame's last
substep) also queries pairs until the minimum distances it reports are exact. Obstacles may move
between camera frames (scripted occluders): :meth:`SafetyMonitor.sync_obstacles` (called by every
full check and by ArmPlant at the start of every frame) re-queries the pairs of every obstacle whose
base pose changed; within a frame they are static.

This module does not import pybullet: it talks to the robot through twin.world.robot.A0509's
named methods.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from twin.records import VIOLATION_KINDS, Violation, cell_box_margin  # noqa: F401 - the records of this module
from twin.validate import FieldError, boolean, choice, number, vector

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
        self._lo, self._hi = robot.lower + m, robot.upper - m
        self._lo_hard, self._hi_hard = robot.lower, robot.upper
        self._joint_names = tuple(robot.joint_names)
        self._box_lo = None if cfg.cell_box_min is None else np.asarray(cfg.cell_box_min, float)
        self._box_hi = None if cfg.cell_box_max is None else np.asarray(cfg.cell_box_max, float)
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
        """Weights W (pairs x 6): |d(q) - d(q_ref)| <= W @ |q - q_ref| (see the module docstring)."""
        r = self.robot
        chain = ["base_link"] + [f"link_{i}" for i in range(1, 7)]
        o = np.array([r.link_pose(n)[:3, 3] for n in chain])      # joint i's axis passes through o[i]
        seg = np.linalg.norm(np.diff(o, axis=0), axis=1)            # |o[k+1] - o[k]|, configuration-free
        links = set(self.config.self_collision_links) | set(self.config.env_collision_links)
        depth = {ln: r.arm_joint_count_above(ln) for ln in links}
        R = {}
        for ln in links:
            k = depth[ln]
            lo, hi = r.link_aabb(ln)
            corners = np.array(list(itertools.product(*zip(lo, hi))))
            ext = float(np.max(np.linalg.norm(corners - o[k], axis=1)))
            # R[ln][i-1] bounds the distance of ln's geometry from joint i's axis, i = 1..k
            R[ln] = np.array([seg[i:k].sum() + ext if i <= k else 0.0 for i in range(1, 7)])
        self._depth = depth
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

    def sync_obstacles(self) -> list[str]:
        """Re-query the pairs of every obstacle whose base pose changed since the last sync.

        Returns:
            names of the obstacles that moved.
        """
        moved = []
        if not self.env_pairs:
            return moved
        qd = self.config.query_distance_m
        q = None
        links = self.config.env_collision_links
        for k, (ob, bid) in enumerate(self.obstacles.items()):
            pose = self.robot.other_body_pose(bid)
            if pose == self._obstacle_pose.get(ob):
                continue
            moved.append(ob)
            self._obstacle_pose[ob] = pose
            q = self.robot.joint_positions() if q is None else q
            res = self.robot.closest_to_body(bid, qd, other_name=ob)          # one query, every link
            n0 = self._ns + k * len(links)                                   # env_pairs: obstacle-major
            for j, ln in enumerate(links):
                self._d[n0 + j] = res[ln].distance if ln in res else math.inf
                self._Q[n0 + j] = q
        if moved:
            self._slack = -math.inf                                          # the scalar shortcut is stale
        return moved

    def check_configuration(self, q):
        """Full check of the robot at joint positions ``q`` (the robot is left there):
        (violation or None, margins), with every cached distance forgotten first."""
        self.robot.set_joint_positions(q)
        self.invalidate()
        return self.check(0, 0.0, full=True)

    def invalidate(self) -> None:
        """Forget every cached distance: the next check re-queries every pair."""
        self._obstacle_pose: dict = {}
        n = len(self._query_body)
        self._d = np.full(n, -math.inf)       # last queried distance of each pair (inf beyond the query distance)
        self._Q = np.zeros((n, 6))            # joint positions at that query
        self._slack = -math.inf               # min over pairs of (lower bound - margin) at q = self._q_slack
        self._q_slack = np.zeros(6)

    def _query(self, n, q):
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

    def _refresh(self, q, full):
        """Re-query every pair that could be inside its margin now; with ``full``, also as many as
        needed to make each group's minimum exact (no unqueried pair can be closer)."""
        qd = self.config.query_distance_m
        dq = np.abs(q - self._q_slack)
        if not full and self._slack - float(self._W_colmax @ dq) > 0.0:
            return                                     # no pair can have entered its margin
        d = self._d
        bound = (self._W * np.abs(q - self._Q)).sum(axis=1)
        lb = np.minimum(d, qd) - bound                 # lower bound of each pair's distance now
        need = np.nonzero(lb <= self._pair_margin)[0]
        for n in need:
            self._query(n, q)
        lb[need] = np.minimum(d[need], qd)
        # lb_n(q') >= lb_n(q) - W_n |q' - q| >= lb_n(q) - W_colmax |q' - q|: one scalar test next time
        self._slack = float(np.min(lb - self._pair_margin)) if len(lb) else math.inf
        self._q_slack = q.copy()
        if not full:
            return
        fresh = bound == 0.0
        fresh[need] = True
        for g0, g1 in ((0, self._ns), (self._ns, len(d))):
            fr, lbg = fresh[g0:g1], lb[g0:g1]       # views
            while g1 > g0 and not fr.all():
                best = float(np.min(d[g0:g1][fr])) if fr.any() else math.inf
                k = int(np.argmin(np.where(fr, math.inf, lbg)))
                if lbg[k] >= min(best, qd):
                    break
                self._query(g0 + k, q)
                fr[k] = True
                lbg[k] = min(d[g0 + k], qd)

    # ------------------------------------------------------------------ the check
    def check(self, iteration: int = 0, time: float = 0.0, full: bool = True) -> tuple[Violation | None, dict]:
        """Check every limit at the robot's current state.

        Every violation is detected in both modes (the distance bound never skips a pair that could
        be inside its margin). ``full`` also makes the reported minimum distances exact (it queries
        pairs until no unqueried pair can be closer); without it (the substep check) they may be
        stale upper values.

        Args:
            iteration: servo iteration, for the record.
            time: plant time (s), for the record.
            full: exact margins (the frame-end check) or violations only (substeps).

        Returns:
            (the first violation found or None, the margins dict of :func:`empty_margins`).
        """
        cfg, r = self.config, self.robot
        q = r.joint_positions()
        T = r.flange_pose()
        mg = empty_margins()
        found: list[tuple[str, dict]] = []

        # joint limits (plain floats: 6 values)
        ql = q.tolist()
        dists = [min(a - lo, hi - a) for a, lo, hi in zip(ql, self._lo_hard_l, self._hi_hard_l)]
        j = min(range(len(dists)), key=dists.__getitem__)
        mg["joint_margin_rad"], mg["joint_margin_joint"] = dists[j], self._joint_names[j]
        if dists[j] < self._margin_rad:
            j = next(k for k, a in enumerate(ql) if a < self._lo[k] or a > self._hi[k])
            upper = bool(ql[j] > self._hi[j])
            lim = float(self._hi_hard[j] if upper else self._lo_hard[j])
            beyond = float(ql[j] - self._hi[j] if upper else self._lo[j] - ql[j])
            found.append(("joint_limit", {
                "joint": self._joint_names[j], "value_rad": ql[j], "value_deg": math.degrees(ql[j]),
                "bound": "upper" if upper else "lower", "limit_rad": lim, "limit_deg": math.degrees(lim),
                "margin_deg": cfg.joint_margin_deg, "beyond_margin_rad": beyond}))

        # workspace: singularity, cell box, heights
        w = r.manipulability(q)
        mg["manipulability"] = w
        if w < cfg.manipulability_min:
            found.append(("workspace", {"bound": "manipulability", "value": w, "limit": cfg.manipulability_min,
                                        "by": cfg.manipulability_min - w}))
        Tl = T.tolist()
        x, y, z = Tl[0][3], Tl[1][3], Tl[2][3]
        if self._box_lo is not None:
            m_box, face = cell_box_margin((x, y, z), self._box_lo, self._box_hi)
            mg["cell_box_margin_m"], mg["cell_box_bound"] = m_box, face
            if m_box < 0:
                found.append(("workspace", Violation.cell_box((x, y, z), self._box_lo, self._box_hi, iteration,
                                                              time).detail))
        if self.floor_z is not None or self.table_top_z is not None:
            pts = [(x, y, z)] + [
                tuple(Tl[i][0] * a + Tl[i][1] * b + Tl[i][2] * c + Tl[i][3] for i in range(3))
                for a, b, c in self._rig_points_flange_l[1:]]
            if self.floor_z is not None:
                h = [pt[2] - self.floor_z for pt in pts]
                k = min(range(len(h)), key=h.__getitem__)
                mg["height_above_floor_m"] = h[k]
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
                if h[k] < cfg.min_height_table_m:
                    found.append(("workspace", {"bound": "table_height", "point": RIG_POINTS[k], "value": h[k],
                                                "limit": cfg.min_height_table_m, "by": cfg.min_height_table_m - h[k]}))

        # collisions: self pairs, then (link, obstacle) pairs
        if self._query_body:
            if full:
                self.sync_obstacles()
            self._refresh(q, full)
            d_all, ns = self._d, self._ns
            if ns:
                n = int(np.argmin(d_all[:ns]))
                d = float(d_all[n])
                mg["self_distance_m"] = d
                if math.isfinite(d):
                    mg["self_pair"] = list(self.self_pairs[n])
                if d < cfg.self_collision_margin_m:
                    a, b = self.self_pairs[n]
                    found.append(("self_collision", {"link_a": a, "link_b": b, "distance_m": d,
                                                     "margin_m": cfg.self_collision_margin_m}))
            if len(d_all) > ns:
                n = int(np.argmin(d_all[ns:]))
                d = float(d_all[ns + n])
                ln, ob = self.env_pairs[n]
                mg["env_distance_m"] = d
                if math.isfinite(d):
                    mg["env_link"], mg["env_object"] = ln, ob
                if d < cfg.env_collision_margin_m:
                    found.append(("collision", {"link": ln, "object": ob, "distance_m": d,
                                                "margin_m": cfg.env_collision_margin_m}))

        if not found:
            return None, mg
        kind, detail = found[0]
        v = Violation(kind=kind, iteration=int(iteration), time=float(time), detail=detail,
                      q=[float(v) for v in q], T_world_flange=T.tolist())
        return v, mg
