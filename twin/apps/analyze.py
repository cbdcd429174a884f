"""`twin analyze DIR`: a Markdown failure-analysis report, with PNG plots, of one run or a replay.

DIR is either
    * one run directory (it holds ``summary.json``, as written by ``twin servo`` or by
      twin.sinks.summary.SummarySink), or
    * a replay directory (``twin replay``'s layout DIR/<experiment>-<method>/summary.json): every run
      is analysed and the runs are grouped by experiment, the DHPVS run of an experiment being the
      comparison trajectory of the others.

Output (default DIR/analysis/): ``report.md`` and its PNGs; for a replay directory the top report
holds the cross-method comparison per experiment and every run has its own report in
``<run name>/report.md``. A run's report gives

    * the cause: the violation record in plain words (kind, iteration, time, joint / link pair /
      bound, value or distance, limit and margin), or that no limit was hit and why the run ended;
    * the closest approach to each limit over the run (joint limits, self-collision, manipulability,
      cell box, floor / table height, obstacles);
    * the rig-origin ("camera") trajectory in three orthogonal projections with the straight line to
      the goal and the DHPVS trajectory of the same experiment from the same start;
    * joint positions against their URDF limits; the safety signals over the iterations;
    * the photometric error ||e||^2 (eq. 9) and the pose error over the iterations;
    * the desired, initial and final (for a violation: last, at-violation) acquisitions and their
      differences with the desired one;
    * what was missing from the run directory (trace.npz, images, joint positions...).

Whatever the run's outcome, and with parts of the run directory missing, a report is written; only
a DIR without any summary.json is refused (:class:`AnalyzeError`, exit code 2 on the command line).

Python: ``analyze(path, out=None) -> Path`` (the report.md written).
"""

from __future__ import annotations

import json
import math
import os
import traceback
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import click
import numpy as np

from twin.metrics import max_deviation, trajectory_length

MINUS = "\u2212"
METHOD_ORDER = ("dhpvs", "hpvs-c1", "hpvs-c2")
REFERENCE_METHOD = "dhpvs"
#: a reference run starts from "the same start" within these tolerances
SAME_START_MM, SAME_START_DEG = 1.0, 0.1
#: margin keys of twin.safety.empty_margins that the trace stores as numbers
DISTANCE_KEYS = ("self_distance_m", "env_distance_m", "cell_box_margin_m", "height_above_floor_m",
                 "height_above_table_m")


class AnalyzeError(ValueError):
    """DIR cannot be analysed (no such directory, no summary.json anywhere). ``path`` names it."""

    def __init__(self, path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


# ---------------------------------------------------------------------- formatting
def _num(x, fmt: str = ".1f") -> str:
    """A number with a true minus sign; '–' for None / NaN."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return "–"
    if math.isnan(x):
        return "–"
    if math.isinf(x):
        return "∞" if x > 0 else f"{MINUS}∞"
    s = format(x, fmt)
    if s.startswith("-"):
        s = s[1:] if float(s) == 0.0 else MINUS + s[1:]      # no "-0.0"
    return s


def _sig(x, digits: int = 2) -> str:
    """Significant digits (manipulability, costs)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return "–"
    if not math.isfinite(x):
        return _num(x)
    if x == 0:
        return "0"
    if abs(x) < 1e-4 or abs(x) >= 1e5:
        return _num(x, f".{digits - 1}e")
    d = max(digits - 1 - int(math.floor(math.log10(abs(x)))), 0)
    return _num(x, f".{d}f")


def _mm(x_m, fmt: str = ".1f") -> str:
    try:
        return f"{_num(1e3 * float(x_m), fmt)} mm"
    except (TypeError, ValueError):
        return "–"


def _margin_mm(x_m) -> str:
    """A safety margin in mm without trailing zeros (5 mm, 2.5 mm)."""
    try:
        return f"{1e3 * float(x_m):g} mm"
    except (TypeError, ValueError):
        return "–"


def _err(e) -> str:
    if not isinstance(e, dict):
        return "–"
    try:
        t = e.get("t_norm_mm", float(np.linalg.norm(e["t_mm"])))
        r = e.get("r_norm_deg", float(np.linalg.norm(e["r_deg"])))
    except (KeyError, TypeError, ValueError):
        return "–"
    return f"{_num(t)} mm / {_num(r, '.2f')}°"


def _at(v: dict) -> str:
    it, t = v.get("iteration"), v.get("time")
    s = f" at iteration {it}" if it is not None else ""
    if t is not None:
        s += f" (t = {_num(t, '.2f')} s)"
    return s


# ---------------------------------------------------------------------- the cause in words
def violation_facts(v: dict) -> dict:
    """The violation record as table cells: kind, iteration, time, where (joint / link pair / bound),
    value (value or distance) and limit (limit and margin). Detail keys: twin.safety.SafetyMonitor.check
    and twin.plants.FreeFlyingPlant.step."""
    d = v.get("detail") or {}
    kind = v.get("kind")
    out = {"kind": kind, "iteration": v.get("iteration"), "time": v.get("time"), "where": "–", "value": "–",
           "limit": "–"}
    try:
        if kind == "joint_limit":
            out["where"] = f"{d['joint']} ({d.get('bound', '?')} limit)"
            out["value"] = f"{_num(d['value_deg'])}°"
            out["limit"] = f"{_num(d['limit_deg'])}°, margin {_num(d.get('margin_deg'), 'g')}°"
        elif kind == "workspace":
            b = str(d.get("bound"))
            if b == "manipulability":
                out["where"] = "manipulability (near-singular arm)"
                out["value"] = _sig(d["value"], 2)
                out["limit"] = f"minimum {_sig(d['limit'], 2)}"
            elif b.startswith("cell_box_"):
                face = b[len("cell_box_"):]
                out["where"] = f"cell box, face {face}"
                out["value"] = f"{face[0]} = {_num(d['value'], '.3f')} m (outside by {_mm(d['by'])})"
                out["limit"] = f"{face[0]} {'≥' if face.endswith('min') else '≤'} {_num(d['limit'], '.3f')} m"
            elif b in ("floor_height", "table_height"):
                surf = "floor" if b == "floor_height" else "table top"
                out["where"] = f"{d.get('point', 'rig point')} above the {surf}"
                out["value"] = f"height {_mm(d['value'])}"
                out["limit"] = f"minimum {_margin_mm(d['limit'])}"
            else:
                out["where"] = b
                out["value"] = _sig(d.get("value"), 3)
                out["limit"] = _sig(d.get("limit"), 3)
        elif kind == "self_collision":
            out["where"] = f"{d['link_a']} – {d['link_b']}"
            out["value"] = f"distance {_mm(d['distance_m'])}"
            out["limit"] = f"margin {_margin_mm(d['margin_m'])}"
        elif kind == "collision":
            out["where"] = f"{d['link']} – {d['object']}"
            out["value"] = f"distance {_mm(d['distance_m'])}"
            out["limit"] = f"margin {_margin_mm(d['margin_m'])}"
        else:
            out["where"] = json.dumps(d, default=str)
    except (KeyError, TypeError, ValueError):
        out["where"] = json.dumps(d, default=str)
    return out


def cause_sentence(v: dict | None) -> str:
    """The violation in plain words, e.g. 'self-collision between link_2 and camera_body (distance
    3.9 mm, margin 5 mm) at iteration 12 (t = 0.41 s)'. Falls back to the raw detail for an unknown
    kind or missing keys (never raises)."""
    if not v:
        return "no violation"
    d = v.get("detail") or {}
    kind = v.get("kind")
    try:
        if kind == "joint_limit":
            s = (f"joint limit: {d['joint']} at {_num(d['value_deg'])}° ({d.get('bound', '?')} limit "
                 f"{_num(d['limit_deg'])}°, margin {_num(d.get('margin_deg'), 'g')}°)")
        elif kind == "workspace":
            b = str(d.get("bound"))
            if b == "manipulability":
                s = (f"workspace: manipulability {_sig(d['value'], 2)} < {_sig(d['limit'], 2)} "
                     f"(the arm is near a singularity)")
            elif b.startswith("cell_box_"):
                face = b[len("cell_box_"):]
                s = (f"workspace: rig left the cell box at {face} by {_mm(d['by'])} "
                     f"({face[0]} = {_num(d['value'], '.3f')} m, bound {_num(d['limit'], '.3f')} m)")
            elif b in ("floor_height", "table_height"):
                surf = "floor" if b == "floor_height" else "table top"
                s = (f"workspace: {d.get('point', 'a rig point')} {_mm(d['value'])} above the {surf} "
                     f"(minimum {_margin_mm(d['limit'])})")
            else:
                s = f"workspace: {b} {_sig(d.get('value'), 3)} vs limit {_sig(d.get('limit'), 3)}"
        elif kind == "self_collision":
            s = (f"self-collision between {d['link_a']} and {d['link_b']} (distance {_mm(d['distance_m'])}, "
                 f"margin {_margin_mm(d['margin_m'])})")
        elif kind == "collision":
            s = (f"collision: {d['link']} with {d['object']} (distance {_mm(d['distance_m'])}, "
                 f"margin {_margin_mm(d['margin_m'])})")
        else:
            s = f"{kind}: {json.dumps(d, default=str)}"
    except (KeyError, TypeError, ValueError):
        s = f"{kind}: {json.dumps(d, default=str)}"
    return s + _at(v)


OUTCOME_WORDS = {
    "converged": "the image error stalled at the desired pose, within the CS criterion",
    "local_minimum": "the image error stalled away from the desired pose (a local minimum)",
    "max_iterations": "the iteration budget ran out",
    "degenerate": "the interaction matrix was degenerate: no twist was sent",
    "interrupted": "the run was interrupted",
    "error": "an exception ended the run",
}


def outcome_sentence(summary: dict) -> str:
    """Why a run ended, in words (for the violation itself see :func:`cause_sentence`)."""
    o = summary.get("outcome")
    if o == "violation":
        return cause_sentence(summary.get("violation"))
    words = OUTCOME_WORDS.get(o, "the outcome is unknown" if o is None else f"outcome {o!r}")
    reason = summary.get("reason")
    return f"{o} ({words}" + (f"; {reason})" if reason else ")")


# ---------------------------------------------------------------------- joint limits
def _robots_urdf() -> Path:
    """robots/a0509/a0509.urdf as twin.world.robot.robots_dir finds it (TWIN_ROBOTS_DIR, then the
    checkout), without importing PyBullet."""
    env = os.environ.get("TWIN_ROBOTS_DIR")
    if env and (Path(env).expanduser() / "a0509" / "a0509.urdf").is_file():
        return Path(env).expanduser() / "a0509" / "a0509.urdf"
    import twin

    return Path(twin.__file__).resolve().parent.parent / "robots" / "a0509" / "a0509.urdf"


def urdf_joint_limits(urdf=None, names=("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")):
    """Lower and upper position limits (rad) of the named joints, parsed from the URDF.

    Returns:
        (names, lower, upper) as a tuple and two arrays.

    Raises:
        FileNotFoundError, ET.ParseError, KeyError: no URDF, unreadable, or a joint without limits.
    """
    path = Path(urdf) if urdf is not None else _robots_urdf()
    root = ET.parse(path).getroot()
    lim = {}
    for j in root.iter("joint"):
        el = j.find("limit")
        if el is not None and "lower" in el.attrib and "upper" in el.attrib:
            lim[j.get("name")] = (float(el.get("lower")), float(el.get("upper")))
    missing = [n for n in names if n not in lim]
    if missing:
        raise KeyError(f"{path}: no limits for {missing}")
    return tuple(names), np.array([lim[n][0] for n in names]), np.array([lim[n][1] for n in names])


# ---------------------------------------------------------------------- loading
@dataclass
class Run:
    """One run directory as read from disk (parts may be missing: see ``notes``)."""

    dir: Path
    summary: dict
    trace: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.dir.name

    @property
    def experiment(self) -> str:
        return str(self.summary.get("experiment") or self.dir.name)

    @property
    def method(self) -> str:
        m = self.summary.get("method")
        if m:
            return str(m)
        return next((k for k in METHOD_ORDER if self.dir.name.endswith(k)), self.dir.name)

    @property
    def outcome(self) -> str:
        return str(self.summary.get("outcome", "unknown"))

    @property
    def violation(self) -> dict | None:
        v = self.summary.get("violation")
        return v if isinstance(v, dict) else None

    @property
    def n(self) -> int:
        return len(self.trace.get("iteration", ()))

    def iterations(self) -> np.ndarray:
        return np.asarray(self.trace.get("iteration", np.arange(self.n)))

    def pose(self, key: str):
        T = self.summary.get(key)
        try:
            T = np.asarray(T, dtype=float)
        except (TypeError, ValueError):
            return None
        return T if T.shape == (4, 4) and np.all(np.isfinite(T)) else None

    def positions(self) -> np.ndarray:
        """Rig-origin path (N, 3): the trace's acquisition poses, then the final pose."""
        pts = []
        if "T_world_rig" in self.trace:
            pts.append(self.trace["T_world_rig"][:, :3, 3])
        Tf = self.pose("T_world_final")
        if Tf is not None:
            pts.append(Tf[None, :3, 3])
        if not pts:
            Ts = self.pose("T_world_start")
            if Ts is not None:
                pts.append(Ts[None, :3, 3])
        return np.vstack(pts) if pts else np.zeros((0, 3))

    def margin(self, key: str):
        return self.trace.get(f"margin/{key}")


def load_run(run_dir) -> Run:
    """Read summary.json, trace.npz and images/ of a run directory; never raises on missing parts
    (except a missing summary.json, :class:`AnalyzeError`)."""
    d = Path(run_dir)
    notes = []
    sp = d / "summary.json"
    if not sp.is_file():
        raise AnalyzeError(d, "no summary.json")
    try:
        summary = json.loads(sp.read_text())
        if not isinstance(summary, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        notes.append(f"summary.json unreadable ({exc}): outcome and metrics unknown")
        summary = {}
    run = Run(d, summary, notes=notes)
    tp = d / "trace.npz"
    if tp.is_file():
        try:
            with np.load(tp, allow_pickle=False) as z:
                for k in z.files:
                    try:
                        run.trace[k] = np.asarray(z[k])
                    except ValueError as exc:   # an object array (pickled) is skipped
                        notes.append(f"trace.npz: {k} skipped ({exc})")
        except Exception as exc:  # noqa: BLE001 - a corrupt or truncated archive is reported
            notes.append(f"trace.npz unreadable ({type(exc).__name__}: {exc}): no per-iteration plots")
            run.trace = {}
        _check_trace(run)
    else:
        it = summary.get("iterations")
        notes.append("trace.npz missing" + (" (the run recorded no iteration)" if it == 0 else "")
                     + ": no per-iteration plots (trajectory from start and final poses only)")
    for key in ("desired", "initial", "final"):
        ip = d / "images" / f"{key}.png"
        img = None
        if ip.is_file():
            import cv2

            img = cv2.imread(str(ip), cv2.IMREAD_GRAYSCALE)
            if img is None:
                notes.append(f"images/{key}.png unreadable")
        else:
            notes.append(f"images/{key}.png missing")
        run.images[key] = img
    return run


def _check_trace(run: Run) -> None:
    tr = run.trace
    if not tr:
        return
    n = len(tr["iteration"]) if "iteration" in tr else (len(tr["T_world_rig"]) if "T_world_rig" in tr else None)
    if n is None:
        run.notes.append("trace.npz has neither 'iteration' nor 'T_world_rig': ignored")
        run.trace = {}
        return
    if "iteration" not in tr:
        tr["iteration"] = np.arange(n)
    for k in list(tr):
        a = tr[k]
        if a.ndim == 0 or a.shape[0] != n:
            run.notes.append(f"trace.npz: {k} has shape {a.shape}, not {n} rows: ignored")
            del tr[k]
    if "T_world_rig" in tr and tr["T_world_rig"].shape[1:] != (4, 4):
        run.notes.append(f"trace.npz: T_world_rig has shape {tr['T_world_rig'].shape}: ignored")
        del tr["T_world_rig"]
    if n == 0:
        run.notes.append("trace.npz holds no iteration")


def find_runs(path: Path) -> tuple[list[Path], list[Path]]:
    """Run directories under a replay directory (depth <= 2) and incomplete ones (no summary.json)."""
    runs = sorted(p.parent for p in path.glob("*/summary.json"))
    if not runs:
        runs = sorted(p.parent for p in path.glob("*/*/summary.json"))
    found = set(runs)
    incomplete = sorted(p for p in path.iterdir() if p.is_dir() and p not in found
                        and ((p / "images").is_dir() or (p / "trace.npz").is_file() or (p / "recording.rrd").is_file()))
    return runs, incomplete


# ---------------------------------------------------------------------- safety limits of a run
def safety_limits(summary: dict) -> tuple[dict, str]:
    """The run's limits (configuration.world.safety) or twin.safety.SafetyConfig's defaults.

    Returns:
        (limits dict, source) with source 'run configuration' or 'defaults (not in summary.json)'.
    """
    from twin.safety import SafetyConfig

    default = {k: getattr(SafetyConfig(), k) for k in (
        "joint_margin_deg", "manipulability_min", "cell_box_min", "cell_box_max", "min_height_floor_m",
        "min_height_table_m", "self_collision_margin_m", "env_collision_margin_m", "query_distance_m")}
    world = _dict(_dict(summary.get("configuration")).get("world"))
    cfg = world.get("safety")
    if isinstance(cfg, dict):
        out = dict(default)
        out.update({k: v for k, v in cfg.items() if k in default})
        src = "run configuration"
    else:
        out, src = default, "defaults (not in summary.json)"
    if out.get("cell_box_min") is None:          # the free plant takes the scene's cell box
        box = _dict(world.get("scene")).get("cell_box")
        if isinstance(box, list) and len(box) == 2:
            out["cell_box_min"], out["cell_box_max"] = box
    return out, src


def _dict(x) -> dict:
    return x if isinstance(x, dict) else {}


# ---------------------------------------------------------------------- closest approaches
@dataclass
class Approach:
    """The closest approach to one limit over a run."""

    limit: str                   # "joint limit", "self-collision", ...
    text: str                    # e.g. "joint_3 2.1° from its upper limit 160.0° (at 157.9°)"
    iteration: int | None = None
    value: float | None = None   # in the unit of ``text`` (deg, mm, m^3)
    threshold: str = "–"
    short: str = "–"             # a table cell, e.g. "joint_3 2.1° (upper)"


def _argmin_finite(a):
    a = np.asarray(a, float)
    ok = np.isfinite(a)
    if not ok.any():
        return None
    return int(np.argmin(np.where(ok, a, np.inf)))


def _string_margin(run: Run, key: str, k: int):
    """A string-valued margin (closest pair / joint / face) if the trace holds it as a string array."""
    a = run.margin(key)
    if a is not None and a.dtype.kind in "US":
        return str(a[k]) or None
    return None


def closest_approaches(run: Run, limits: dict, joint_limits=None) -> list[Approach]:
    """Closest approach to every limit over the trace (joint limits from q and the URDF limits).

    Pair / joint / face names come from the trace when it holds them as strings, else from the
    violation record at its iteration, else (faces) from the rig position and the cell box.
    """
    out = []
    it = run.iterations()
    v = run.violation
    vd = _dict((v or {}).get("detail"))
    q = run.trace.get("q")
    qd_mm = _margin_mm(limits.get("query_distance_m"))

    # joint limits
    thr = f"margin {_num(limits.get('joint_margin_deg'), 'g')}°"
    jm = run.margin("joint_margin_rad")
    if (q is not None and joint_limits is not None and q.ndim == 2 and q.shape[1] == len(joint_limits[1])
            and np.isfinite(q).any()):
        names, lo, hi = joint_limits
        dlo, dhi = np.degrees(q - lo), np.degrees(hi - q)
        dist = np.where(np.isfinite(np.minimum(dlo, dhi)), np.minimum(dlo, dhi), np.inf)
        k, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        bound = "lower" if dlo[k, j] <= dhi[k, j] else "upper"
        lim = math.degrees(lo[j] if bound == "lower" else hi[j])
        out.append(Approach("joint limit", f"{names[j]} {_num(dist[k, j])}° from its {bound} limit {_num(lim)}° "
                                           f"(at {_num(math.degrees(q[k, j]))}°)", int(it[k]), float(dist[k, j]), thr,
                            f"{names[j]} {_num(dist[k, j])}° to {bound}"))
    elif jm is not None and _argmin_finite(jm) is not None:
        a = np.degrees(jm)
        k = _argmin_finite(a)
        name = _string_margin(run, "joint_margin_joint", k)
        out.append(Approach("joint limit", f"{_num(a[k])}° ({name or 'joint not recorded'})", int(it[k]), float(a[k]),
                            thr, f"{name + ' ' if name else ''}{_num(a[k])}°"))
    else:
        out.append(Approach("joint limit", "no joints (free-flying plant)" if q is None else "not recorded",
                            threshold=thr))

    def distance(label, key, threshold, name_fn, far_text):
        a = run.margin(key)
        if a is None:
            out.append(Approach(label, "not recorded", threshold=threshold))
            return
        k = _argmin_finite(a)
        if k is None:
            out.append(Approach(label, far_text if np.isinf(np.asarray(a, float)).any() else "not recorded",
                                threshold=threshold))
            return
        who, who_short = name_fn(k)
        out.append(Approach(label, f"{_mm(a[k])}" + (f" ({who})" if who else ""), int(it[k]), 1e3 * float(a[k]),
                            threshold, (f"{who_short}: " if who_short else "") + _mm(a[k])))

    def pair(kind, key_a, key_b, trace_a, trace_b):
        def name(k):
            if trace_b is None:
                s = _string_margin(run, trace_a, k)
                s = s.replace("|", " – ") if s else None
            else:
                x, y = _string_margin(run, trace_a, k), _string_margin(run, trace_b, k)
                s = f"{x} – {y}" if x and y else None
            if s is None and v and v.get("kind") == kind and int(it[k]) == v.get("iteration"):
                s = f"{vd.get(key_a)} – {vd.get(key_b)}"
            return (s, s) if s else ("pair not recorded in trace.npz", None)
        return name

    distance("self-collision", "self_distance_m", f"margin {_margin_mm(limits.get('self_collision_margin_m'))}",
             pair("self_collision", "link_a", "link_b", "self_pair", None),
             f"no checked link pair within the {qd_mm} query distance")

    a = run.margin("manipulability")
    thr_w = f"minimum {_sig(limits.get('manipulability_min'), 2)}"
    k = None if a is None else _argmin_finite(a)
    if k is None:
        out.append(Approach("manipulability", "not recorded (free-flying plant)" if q is None else "not recorded",
                            threshold=thr_w))
    else:
        out.append(Approach("manipulability", f"{_sig(a[k], 2)} m³", int(it[k]), float(a[k]), thr_w, _sig(a[k], 2)))

    def face(k):
        s = _string_margin(run, "cell_box_bound", k)
        lo, hi = limits.get("cell_box_min"), limits.get("cell_box_max")
        P = run.positions()
        if not s and lo is not None and hi is not None and len(P) > k + 1:
            from twin.safety import cell_box_margin

            s = cell_box_margin(P[k + 1], lo, hi)[1]     # the margin is the one after step k
        return (f"face {s}", s) if s else (None, None)

    distance("cell box", "cell_box_margin_m", "0 mm (inside)", face, "no cell box in this run")
    distance("height above floor", "height_above_floor_m", f"minimum {_margin_mm(limits.get('min_height_floor_m'))}",
             lambda k: ("lowest rig point", "floor"), "no floor bound in this run")
    distance("height above table", "height_above_table_m", f"minimum {_margin_mm(limits.get('min_height_table_m'))}",
             lambda k: ("lowest rig point over the table", "table"), "no table bound (or never above the table)")
    distance("obstacle", "env_distance_m", f"margin {_margin_mm(limits.get('env_collision_margin_m'))}",
             pair("collision", "link", "object", "env_link", "env_object"),
             f"no obstacle within the {qd_mm} query distance (or none in the scene)")
    return out


# ---------------------------------------------------------------------- figures of one run
def _same_start(run: Run, ref: Run) -> tuple[bool, str]:
    a, b = run.pose("T_world_start"), ref.pose("T_world_start")
    if a is None or b is None:
        return False, "a start pose is missing from summary.json"
    dt = 1e3 * float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    c = np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)
    dr = math.degrees(math.acos(c))
    if dt <= SAME_START_MM and dr <= SAME_START_DEG:
        return True, ""
    return False, f"its start differs by {_num(dt)} mm / {_num(dr, '.2f')}°"


def _safety_panels(run: Run, limits: dict):
    m = run.margin
    mm = lambda a: None if a is None else 1e3 * np.asarray(a, float)  # noqa: E731
    qd = _margin_mm(limits.get("query_distance_m"))

    def series(label, a, color):
        return [] if a is None else [{"label": label, "values": a, "color": color}]

    def line(label, key, scale=1.0):
        x = limits.get(key)
        return [{"label": label, "value": scale * float(x)}] if isinstance(x, (int, float)) else []

    jm = m("joint_margin_rad")
    panels = [
        {"title": "closest joint to its URDF limit", "ylabel": "deg",
         "series": series("distance to the nearest joint limit", None if jm is None else np.degrees(jm), "tab:blue"),
         "limits": line(f"margin {_num(limits.get('joint_margin_deg'), 'g')}°", "joint_margin_deg"),
         "empty": "no joints (free-flying plant)" if "q" not in run.trace else "not recorded"},
        {"title": "minimum self-collision distance (capsule model)", "ylabel": "mm",
         "series": series("closest checked link pair", mm(m("self_distance_m")), "tab:blue"),
         "limits": line("margin", "self_collision_margin_m", 1e3),
         "empty": f"no checked pair within the {qd} query distance" if m("self_distance_m") is not None
         else "not recorded"},
        {"title": "manipulability (Yoshikawa, world-frame flange Jacobian)", "ylabel": "m³",
         "series": series("manipulability", m("manipulability"), "tab:blue"),
         "limits": line("minimum", "manipulability_min"),
         "empty": "not recorded (free-flying plant)"},
        {"title": "distance to the workspace bounds", "ylabel": "mm",
         "series": series("rig origin to the nearest cell-box face", mm(m("cell_box_margin_m")), "tab:blue")
         + series("lowest rig point above the floor", mm(m("height_above_floor_m")), "tab:green")
         + series("lowest rig point above the table top", mm(m("height_above_table_m")), "tab:brown"),
         "limits": line("minimum height", "min_height_floor_m", 1e3),
         "empty": "no workspace bound in this run"},
        {"title": "minimum distance to an obstacle", "ylabel": "mm",
         "series": series("closest link to an obstacle", mm(m("env_distance_m")), "tab:blue"),
         "limits": line("margin", "env_collision_margin_m", 1e3),
         "empty": f"no obstacle within the {qd} query distance (or none)"},
    ]
    shown = [p for p in panels if any(np.isfinite(np.asarray(s["values"], float)).any() for s in p["series"])]
    return panels, shown


def _acq_rows(run: Run):
    from twin.report import difference_image

    des, ini, fin = run.images.get("desired"), run.images.get("initial"), run.images.get("final")
    v = run.violation
    last = (run.n - 1) if run.n else None
    if v is not None:
        fin_label = (f"last acquisition (iteration {v.get('iteration', last)}: the frame whose step hit the limit)")
    else:
        fin_label = "final acquisition" + (f" (iteration {int(run.iterations()[-1])})" if run.n else "")

    def diff(a, b):
        if a is None or b is None or a.shape != b.shape:
            return None
        return difference_image(a, b)

    rows = [[("desired I*", des)],
            [("initial I (iteration 0)", ini), ("initial − desired: 128 + (I − I*)/2", diff(ini, des))],
            [(fin_label, fin), ("final − desired: 128 + (I − I*)/2", diff(fin, des))]]
    stats = {}
    for key, img in (("initial", ini), ("final", fin)):
        if img is not None and des is not None and img.shape == des.shape:
            w = img.shape[1] // 2
            a, b = img.astype(float), des.astype(float)
            stats[key] = (float(np.mean(np.abs(a[:, :w] - b[:, :w]))), float(np.mean(np.abs(a[:, w:] - b[:, w:]))))
    return rows, stats


def _title(run: Run) -> str:
    from twin.report import METHOD_LABELS

    return f"{run.experiment} — {METHOD_LABELS.get(run.method, run.method)}: {run.outcome}"


def _plot(notes: list, fn, *args, **kw):
    """Draw one figure; a failure is reported in the notes, never raised."""
    try:
        return fn(*args, **kw)
    except Exception as exc:  # noqa: BLE001 - the report goes on without this figure
        notes.append(f"a figure could not be drawn ({fn.__name__}: {type(exc).__name__}: {exc})")
        return None


def _trajectory_inputs(run: Run, ref: Run | None):
    from twin.report import method_color

    start = run.pose("T_world_start")
    goal = run.pose("T_world_desired")
    P = run.positions()
    paths = [{"label": f"{run.method} ({run.outcome})", "points": P, "color": method_color(run.method), "lw": 1.8}]
    if ref is not None:
        paths.insert(0, {"label": f"{ref.method} ({ref.outcome}), same start", "points": ref.positions(),
                         "color": method_color(ref.method) if run.method != ref.method else "0.5", "lw": 1.2,
                         "ls": "-"})
    markers = []
    v = run.violation
    if v is not None:
        try:
            pv = np.asarray(v["T_world_flange"], float)[:3, 3]
            markers.append({"label": f"violation ({v.get('kind')})", "point": pv, "color": "r", "marker": "X"})
        except (KeyError, TypeError, ValueError, IndexError):
            pass
    return paths, (None if start is None else start[:3, 3]), (None if goal is None else goal[:3, 3]), markers


def run_metrics(run: Run) -> dict:
    """Path length and largest deviation from the straight line (summary's values, else recomputed)."""
    s = run.summary
    P = run.positions()
    start, goal = run.pose("T_world_start"), run.pose("T_world_desired")
    tl, dev = s.get("trajectory_length_m"), s.get("max_deviation_m")
    if tl is None and len(P) > 1:
        tl = trajectory_length(P)
    if dev is None and len(P) and start is not None and goal is not None:
        dev = max_deviation(P, start[:3, 3], goal[:3, 3])
    straight = None if start is None or goal is None else float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
    return {"tl": tl, "dev": dev, "straight": straight}


# ---------------------------------------------------------------------- one run's report
def _md_table(head, rows) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return out


def run_report(run: Run, out_dir: Path, ref: Run | None = None, ref_note: str = "") -> str:
    """Write out_dir/report.md (and its PNGs) for one run; returns the Markdown."""
    from twin import report as fig

    out_dir.mkdir(parents=True, exist_ok=True)
    s = run.summary
    notes = list(run.notes)
    limits, lim_src = safety_limits(s)
    try:
        jl = urdf_joint_limits()
    except Exception as exc:  # noqa: BLE001 - the plots go on without limits
        jl = None
        if "q" in run.trace:
            notes.append(f"joint limits unavailable ({type(exc).__name__}: {exc}): joint plot without limits")
    v = run.violation
    v_it = None if v is None else v.get("iteration")
    q_none = "q" not in run.trace
    md = [f"# {_title(run)}", ""]
    facts = [f"Run directory `{run.dir}`", f"plant {s.get('plant', '?')}", f"scene {s.get('scene', '?')}",
             f"{s.get('iterations', run.n)} iterations"]
    md += [" · ".join(facts) + ".", ""]
    md += [f"Final pose error {_err(s.get('final_error'))} (initial {_err(s.get('initial_error'))}); "
           f"CS criterion (< 1 cm and < 1°) {'met' if s.get('converged') else 'not met'}.", ""]
    paper = s.get("paper")
    if isinstance(paper, dict) and paper.get("outcome"):
        md += [f"Paper: {paper['outcome']}" + (f" — {paper['note']}" if paper.get("note") else "") + ".", ""]

    # --- cause
    if v is not None:
        f = violation_facts(v)
        md += ["## Cause", "", f"**{cause_sentence(v)}.**", ""]
        md += _md_table(["kind", "iteration", "time (s)", "joint / link pair / bound", "value / distance",
                         "limit / margin"],
                        [[f["kind"], f["iteration"], _num(f["time"], ".3f"), f["where"], f["value"], f["limit"]]])
        extra = []
        if v.get("q") is not None:
            try:
                extra.append("joint positions at detection: [" + ", ".join(_num(math.degrees(x)) for x in v["q"]) + "]°")
            except (TypeError, ValueError):
                pass
        try:
            p = np.asarray(v["T_world_flange"], float)[:3, 3]
            extra.append("rig origin at detection: (" + ", ".join(_num(x, ".3f") for x in p) + ") m")
        except (KeyError, TypeError, ValueError, IndexError):
            pass
        md += [""] + ([("; ".join(extra)) + "."] if extra else []) + [""]
    else:
        md += ["## Cause", "", f"No limit was hit. The run ended {outcome_sentence(s)}.", ""]

    # --- closest approaches
    md += ["## Closest approach to each limit", ""]
    appr = closest_approaches(run, limits, jl)
    if any(a.iteration is not None for a in appr):
        md += _md_table(["limit", "closest approach", "iteration", "threshold"],
                        [[a.limit, a.text, "–" if a.iteration is None else a.iteration, a.threshold] for a in appr])
        md += ["", f"Thresholds: {lim_src}. Safety signals are those at the end of each iteration's plant step.", ""]
    else:
        md += ["No safety signal was recorded: "
               + ("a free-flying rig has no joints, links or workspace bound here" if s.get("plant") == "free" or q_none
                  else "every margin is unknown") + ".", ""]

    # --- trajectory
    md += ["## Camera trajectory", ""]
    paths, start, goal, markers = _trajectory_inputs(run, ref)
    png = _plot(notes, fig.plot_trajectory, out_dir / "trajectory.png", paths, start, goal, markers,
                title=f"{_title(run)}: rig-origin path")
    if png:
        md += ["![camera trajectory in three orthogonal projections](trajectory.png)", ""]
    m = run_metrics(run)
    line = (f"Rig-origin (flange, F_Θ) path length {_num(m['tl'], '.3f')} m for a straight-line distance of "
            f"{_num(m['straight'], '.3f')} m; largest deviation from the straight line {_num(m['dev'], '.3f')} m.")
    if ref is not None:
        rm = run_metrics(ref)
        line += (f" {ref.method} from the same start: {_num(rm['tl'], '.3f')} m long, largest deviation "
                 f"{_num(rm['dev'], '.3f')} m ({ref.outcome}).")
    elif ref_note:
        line += f" {ref_note}"
    md += [line, ""]

    # --- joints
    md += ["## Joint positions against their limits", ""]
    q = run.trace.get("q")
    if q is not None and np.isfinite(q).any():
        names = jl[0] if jl else tuple(f"joint_{k + 1}" for k in range(q.shape[1]))
        png = _plot(notes, fig.plot_joints, out_dir / "joints.png", run.iterations(), np.degrees(q), names,
                    None if jl is None else np.degrees(jl[1]), None if jl is None else np.degrees(jl[2]),
                    limits.get("joint_margin_deg"), v_it, title=_title(run))
        if png:
            md += ["![joint positions against their limits](joints.png)", ""]
    else:
        why = "free-flying plant" if s.get("plant") == "free" or "q" not in run.trace else "no finite value"
        md += [f"No joint positions in the trace ({why}): no joint plot.", ""]

    # --- safety signals
    md += ["## Safety signals", ""]
    panels, shown = _safety_panels(run, limits)
    if shown:
        png = _plot(notes, fig.plot_safety, out_dir / "safety.png", run.iterations(), panels, v_it,
                    title=f"{_title(run)}: safety signals")
        if png:
            md += ["![safety signals over the iterations](safety.png)", ""]
    else:
        md += ["No safety signal has a finite value in the trace (a free-flying rig without a cell box, or no "
               "trace): no safety plot.", ""]

    # --- photometric error
    md += ["## Photometric error", ""]
    if "cost" in run.trace and run.n:
        et, er = run.trace.get("err_t_mm"), run.trace.get("err_r_deg")
        png = _plot(notes, fig.plot_error, out_dir / "error.png", run.iterations(), run.trace["cost"],
                    None if et is None else np.linalg.norm(et, axis=1), None if er is None else np.linalg.norm(er, axis=1),
                    v_it, title=_title(run))
        if png:
            md += ["![photometric error over the iterations](error.png)", ""]
        c = np.asarray(run.trace["cost"], float)
        ok = np.isfinite(c)
        if ok.any():
            c0, c1 = c[ok][0], c[ok][-1]
            red = f", a {_num(100 * (1 - c1 / c0), '.1f')} % reduction" if c0 > 0 else ""
            md += [f"‖e‖² from {_sig(c0, 3)} to {_sig(c1, 3)}{red}."
                   + (f" {int((~ok).sum())} iteration(s) with a non-finite cost (no twist sent)." if (~ok).any() else ""),
                   ""]
        else:
            md += ["No finite photometric error in the trace.", ""]
    else:
        c0, c1 = s.get("cost_initial"), s.get("cost_final")
        md += [f"No per-iteration cost (trace missing); summary.json: initial {_sig(c0, 3)}, final {_sig(c1, 3)}.", ""]

    # --- acquisitions
    md += ["## Acquisitions", ""]
    rows, stats = _acq_rows(run)
    if any(img is not None for row in rows for _, img in row):
        png = _plot(notes, fig.plot_acquisitions, out_dir / "acquisitions.png", rows,
                    title=f"{_title(run)}: DH acquisitions (c1 | c2)",
                    note="Each image: lens c1 | lens c2.\nDifferences 128 + (I − I*)/2: mid-grey where I = I*,\n"
                         "brighter where the current image is brighter.")
        if png:
            md += ["![desired, initial and final acquisitions and their differences](acquisitions.png)", ""]
        if stats:
            md += ["Mean |I − I*| (grey levels, c1 / c2): " + "; ".join(
                f"{k} {_num(a)} / {_num(b)}" for k, (a, b) in stats.items()) + ".", ""]
    else:
        md += ["No acquisition images in the run directory.", ""]

    # --- missing
    md += ["## Missing or incomplete", ""]
    md += [f"- {n}" for n in notes] if notes else ["Nothing: summary.json, trace.npz and the three acquisitions "
                                                   "were all read."]
    md.append("")
    text = "\n".join(md)
    (out_dir / "report.md").write_text(text)
    return text


def safe_run_report(run: Run, out_dir: Path, ref: Run | None = None, ref_note: str = "") -> str:
    """:func:`run_report`, or, if the analysis itself fails on unexpected data, a short report with
    the cause and the error (the command never crashes on a run directory it can read)."""
    try:
        return run_report(run, out_dir, ref, ref_note)
    except Exception as exc:  # noqa: BLE001 - reported in the file
        out_dir.mkdir(parents=True, exist_ok=True)
        cause = cause_sentence(run.violation) if run.violation else f"no limit was hit; {outcome_sentence(run.summary)}"
        text = (f"# {_title(run)}\n\nRun directory `{run.dir}`.\n\n## Cause\n\n{cause}.\n\n"
                f"## Analysis failed\n\n{type(exc).__name__}: {exc}\n\n```\n{traceback.format_exc()}```\n")
        (out_dir / "report.md").write_text(text)
        return text


# ---------------------------------------------------------------------- replay directory
def _method_key(run: Run):
    m = run.method
    return (METHOD_ORDER.index(m) if m in METHOD_ORDER else len(METHOD_ORDER), m, run.name)


def _pick_reference(run: Run, group: list[Run]):
    """(reference run or None, note) for a run of an experiment group."""
    refs = [r for r in group if r.method == REFERENCE_METHOD]
    if not refs:
        return None, f"No {REFERENCE_METHOD} run of {run.experiment} to compare with."
    ref = refs[0]
    if ref is run:
        return None, ""
    ok, why = _same_start(run, ref)
    return (ref, "") if ok else (None, f"The {REFERENCE_METHOD} run is not drawn: {why}.")


def comparison_rows(group: list[Run]) -> list[list]:
    """Cross-method table rows of one experiment: outcome, path length, largest deviation from the
    straight line and the closest approach to each limit (value, iteration)."""
    try:
        jl = urdf_joint_limits()
    except Exception:  # noqa: BLE001 - the joint column falls back to the trace's joint margin
        jl = None
    rows = []
    for r in group:
        try:
            rows.append(_comparison_row(r, jl))
        except Exception as exc:  # noqa: BLE001 - one unreadable run does not hide the others
            rows.append([f"[{r.method}]({r.name}/report.md)", r.outcome] + [f"analysis failed: {type(exc).__name__}"]
                        + ["–"] * (len(COMPARISON_HEAD) - 3))
    return rows


def _comparison_row(r: Run, jl) -> list:
    limits, _ = safety_limits(r.summary)
    a = {x.limit: x for x in closest_approaches(r, limits, jl)}
    m = run_metrics(r)

    def cell(x):
        return "–" if x is None or x.iteration is None else f"{x.short} (it. {x.iteration})"

    heights = [x for x in (a.get("height above floor"), a.get("height above table")) if x and x.iteration is not None]
    low = min(heights, key=lambda x: x.value) if heights else None
    paper = _dict(r.summary.get("paper")).get("outcome", "–")
    out = r.outcome + (f" ({r.violation.get('kind')})" if r.violation else "")
    return [f"[{r.method}]({r.name}/report.md)", out, paper, r.summary.get("iterations", r.n), _num(m["tl"], ".3f"),
            _num(m["dev"], ".3f"), cell(a.get("joint limit")), cell(a.get("self-collision")),
            cell(a.get("manipulability")), cell(a.get("cell box")), cell(low), cell(a.get("obstacle"))]


COMPARISON_HEAD = ["method", "outcome", "paper", "iterations", "path length (m)", "largest deviation (m)",
                   "closest joint limit", "closest self-collision", "lowest manipulability", "closest cell-box face",
                   "lowest rig point (above)", "closest obstacle"]
COMPARISON_NOTE = ("Closest approach: the smallest value over the run and its iteration (joint: degrees to the nearest "
                   "URDF limit; distances: mm; manipulability: m³); – where the run has no such limit (a free-flying "
                   "rig has no joints) or did not record it. Link pairs are named when the trace or the violation "
                   "record holds them.")


def replay_report(root: Path, runs: list[Run], incomplete: list[Path], out: Path) -> str:
    from twin import report as fig

    groups: dict[str, list[Run]] = {}
    for r in runs:
        groups.setdefault(r.experiment, []).append(r)
    md = [f"# Analysis of `{root}`", "",
          f"{len(runs)} run(s) in {len(groups)} experiment(s): "
          + ", ".join(f"{e} ({', '.join(r.method for r in sorted(g, key=_method_key))})" for e, g in groups.items())
          + ".", ""]
    for exp, group in groups.items():
        group.sort(key=_method_key)
        md += [f"## {exp}", ""]
        notes = []
        ref = next((r for r in group if r.method == REFERENCE_METHOD), None)
        paths, drawn = [], []
        start = goal = None
        for k, r in enumerate(group):
            if ref is not None and r is not ref and not _same_start(r, ref)[0]:
                notes.append(f"{r.method} starts elsewhere than {REFERENCE_METHOD} ({_same_start(r, ref)[1]})")
            paths.append({"label": f"{r.method} ({r.outcome})", "points": r.positions(),
                          "color": fig.method_color(r.method, k), "lw": 1.8 if r.method == REFERENCE_METHOD else 1.4})
            drawn.append(r)
        base = ref or group[0]
        if base.pose("T_world_start") is not None:
            start = base.pose("T_world_start")[:3, 3]
        if base.pose("T_world_desired") is not None:
            goal = base.pose("T_world_desired")[:3, 3]
        markers = []
        for r in group:
            v = r.violation
            if v is not None:
                try:
                    markers.append({"label": f"{r.method}: {v.get('kind')}", "point": np.asarray(v["T_world_flange"], float)[:3, 3],
                                    "color": fig.method_color(r.method), "marker": "X"})
                except (KeyError, TypeError, ValueError, IndexError):
                    pass
        name = f"{exp}-trajectories.png"
        png = _plot(notes, fig.plot_trajectory, out / name, paths, start, goal, markers,
                    title=f"{exp}: rig-origin paths of every method")
        if png:
            md += [f"![{exp}: camera trajectories of every method]({name})", ""]
        md += _md_table(COMPARISON_HEAD, comparison_rows(group))
        md += ["", COMPARISON_NOTE, "", "Causes:", ""]
        for r in group:
            md.append(f"- **{r.method}**: " + (cause_sentence(r.violation) if r.violation
                                               else f"no limit was hit; {outcome_sentence(r.summary)}") + ".")
        md.append("")
        if notes:
            md += [f"Note: {n}." for n in notes] + [""]
    if incomplete:
        md += ["## Not analysed", ""]
        md += [f"- `{p.name}`: no summary.json (the run did not finish writing its outputs)" for p in incomplete]
        md.append("")
    md += ["Each method's own report (cause, closest approaches, trajectory, joints, safety signals, photometric "
           "error, acquisitions) is linked from the method column.", ""]
    text = "\n".join(md)
    (out / "report.md").write_text(text)
    return text


# ---------------------------------------------------------------------- entry point
def analyze(path, out=None) -> Path:
    """Analyse a run directory or a replay directory; returns the path of the report.md written.

    Args:
        path: a run directory (holds summary.json) or a directory of run directories.
        out: report directory (default ``path/analysis``).

    Raises:
        AnalyzeError: ``path`` is not a directory, or holds no summary.json at any depth <= 2.
    """
    root = Path(path)
    if not root.is_dir():
        raise AnalyzeError(root, "no such directory")
    out = Path(out) if out is not None else root / "analysis"
    if (root / "summary.json").is_file():
        run = load_run(root)
        ref, note = None, ""
        sib = root.parent / f"{run.experiment}-{REFERENCE_METHOD}"
        if run.method != REFERENCE_METHOD and (sib / "summary.json").is_file() and sib.resolve() != root.resolve():
            try:
                cand = load_run(sib)
                ok, why = _same_start(run, cand)
                ref, note = (cand, "") if ok else (None, f"The {REFERENCE_METHOD} run `{sib.name}` is not drawn: {why}.")
            except AnalyzeError:
                pass
        elif run.method != REFERENCE_METHOD:
            note = f"No {REFERENCE_METHOD} run of {run.experiment} next to this one (`{sib.name}`) to compare with."
        safe_run_report(run, out, ref, note)
        return out / "report.md"
    runs_dirs, incomplete = find_runs(root)
    if not runs_dirs:
        found = [p.name for p in (root / "images", root / "trace.npz", root / "recording.rrd") if p.exists()]
        hint = (f" (found {', '.join(found)}: the run did not finish writing its outputs)" if found else
                " (expected a run directory written by twin servo / twin replay, or a directory of them)")
        raise AnalyzeError(root, "no summary.json here or in its subdirectories" + hint)
    out.mkdir(parents=True, exist_ok=True)
    runs = [load_run(d) for d in runs_dirs]
    groups: dict[str, list[Run]] = {}
    for r in runs:
        groups.setdefault(r.experiment, []).append(r)
    for r in runs:
        ref, note = _pick_reference(r, groups[r.experiment])
        safe_run_report(r, out / r.name, ref, note)
    replay_report(root, runs, incomplete, out)
    return out / "report.md"


@click.command("analyze")
@click.argument("path", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--out", default=None, type=click.Path(file_okay=False), help="report directory [default: DIR/analysis]")
def analyze_command(path, out):
    """Failure analysis of a run directory or a replay directory: report.md with PNG plots."""
    from twin.cli import fail

    try:
        report = analyze(path, out)
    except AnalyzeError as exc:
        fail(str(exc))
    click.echo(str(report))
