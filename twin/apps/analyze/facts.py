"""Facts of a run analysis: the violation as table cells, the run's limits, the closest approach to
every limit, path metrics, and the cross-method comparison of an experiment -- computed from a
:class:`twin.rundir.RunDir`, no text and no figures."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.fmt import margin_mm, mm, num, sig
from twin.metrics import max_deviation, trajectory_length
from twin.resources import URDF_RELATIVE, robots_dir
from twin.rundir import RunDir

METHOD_ORDER = ("dhpvs", "hpvs-c1", "hpvs-c2")
REFERENCE_METHOD = "dhpvs"
#: a reference run starts from "the same start" within these tolerances
SAME_START_MM, SAME_START_DEG = 1.0, 0.1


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
            out["value"] = f"{num(d['value_deg'])}°"
            out["limit"] = f"{num(d['limit_deg'])}°, margin {num(d.get('margin_deg'), 'g')}°"
        elif kind == "workspace":
            b = str(d.get("bound"))
            if b == "manipulability":
                out["where"] = "manipulability (near-singular arm)"
                out["value"] = sig(d["value"], 2)
                out["limit"] = f"minimum {sig(d['limit'], 2)}"
            elif b.startswith("cell_box_"):
                face = b[len("cell_box_"):]
                out["where"] = f"cell box, face {face}"
                out["value"] = f"{face[0]} = {num(d['value'], '.3f')} m (outside by {mm(d['by'])})"
                out["limit"] = f"{face[0]} {'≥' if face.endswith('min') else '≤'} {num(d['limit'], '.3f')} m"
            elif b in ("floor_height", "table_height"):
                surf = "floor" if b == "floor_height" else "table top"
                out["where"] = f"{d.get('point', 'rig point')} above the {surf}"
                out["value"] = f"height {mm(d['value'])}"
                out["limit"] = f"minimum {margin_mm(d['limit'])}"
            else:
                out["where"] = b
                out["value"] = sig(d.get("value"), 3)
                out["limit"] = sig(d.get("limit"), 3)
        elif kind == "self_collision":
            out["where"] = f"{d['link_a']} – {d['link_b']}"
            out["value"] = f"distance {mm(d['distance_m'])}"
            out["limit"] = f"margin {margin_mm(d['margin_m'])}"
        elif kind == "collision":
            out["where"] = f"{d['link']} – {d['object']}"
            out["value"] = f"distance {mm(d['distance_m'])}"
            out["limit"] = f"margin {margin_mm(d['margin_m'])}"
        else:
            out["where"] = json.dumps(d, default=str)
    except (KeyError, TypeError, ValueError):
        out["where"] = json.dumps(d, default=str)
    return out


def urdf_joint_limits(urdf=None, names=("joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6")):
    """Lower and upper position limits (rad) of the named joints, parsed from the URDF.

    Returns:
        (names, lower, upper) as a tuple and two arrays.

    Raises:
        FileNotFoundError, ET.ParseError, KeyError: no URDF, unreadable, or a joint without limits.
    """
    path = Path(urdf) if urdf is not None else robots_dir() / URDF_RELATIVE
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


# ---------------------------------------------------------------------- safety limits of a run
def safety_limits(summary) -> tuple[dict, str]:
    """The run's limits (configuration.world.safety) or twin.safety.SafetyConfig's defaults.

    Returns:
        (limits dict, source) with source 'run configuration' or 'defaults (not in summary.json)'.
    """
    from twin.safety import SafetyConfig

    default = {k: getattr(SafetyConfig(), k) for k in (
        "joint_margin_deg", "manipulability_min", "cell_box_min", "cell_box_max", "min_height_floor_m",
        "min_height_table_m", "self_collision_margin_m", "env_collision_margin_m", "query_distance_m")}
    world = _dict(_dict(summary.configuration).get("world"))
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


def _string_margin(run: RunDir, key: str, k: int):
    """A string-valued margin (closest pair / joint / face) if the trace holds it as a string array."""
    a = run.margin(key)
    if a is not None and a.dtype.kind in "US":
        return str(a[k]) or None
    return None


def closest_approaches(run: RunDir, limits: dict, joint_limits=None) -> list[Approach]:
    """Closest approach to every limit over the trace (joint limits from q and the URDF limits).

    Pair / joint / face names come from the trace when it holds them as strings, else from the
    violation record at its iteration, else (faces) from the rig position and the cell box.
    """
    out = []
    it = run.iterations()
    v = run.violation
    vd = _dict((v or {}).get("detail"))
    q = run.trace.get("q")
    qd_mm = margin_mm(limits.get("query_distance_m"))

    # joint limits
    thr = f"margin {num(limits.get('joint_margin_deg'), 'g')}°"
    jm = run.margin("joint_margin_rad")
    if (q is not None and joint_limits is not None and q.ndim == 2 and q.shape[1] == len(joint_limits[1])
            and np.isfinite(q).any()):
        names, lo, hi = joint_limits
        dlo, dhi = np.degrees(q - lo), np.degrees(hi - q)
        dist = np.where(np.isfinite(np.minimum(dlo, dhi)), np.minimum(dlo, dhi), np.inf)
        k, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        bound = "lower" if dlo[k, j] <= dhi[k, j] else "upper"
        lim = math.degrees(lo[j] if bound == "lower" else hi[j])
        out.append(Approach("joint limit", f"{names[j]} {num(dist[k, j])}° from its {bound} limit {num(lim)}° "
                                           f"(at {num(math.degrees(q[k, j]))}°)", int(it[k]), float(dist[k, j]), thr,
                            f"{names[j]} {num(dist[k, j])}° to {bound}"))
    elif jm is not None and _argmin_finite(jm) is not None:
        a = np.degrees(jm)
        k = _argmin_finite(a)
        name = _string_margin(run, "joint_margin_joint", k)
        out.append(Approach("joint limit", f"{num(a[k])}° ({name or 'joint not recorded'})", int(it[k]), float(a[k]),
                            thr, f"{name + ' ' if name else ''}{num(a[k])}°"))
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
        out.append(Approach(label, f"{mm(a[k])}" + (f" ({who})" if who else ""), int(it[k]), 1e3 * float(a[k]),
                            threshold, (f"{who_short}: " if who_short else "") + mm(a[k])))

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

    distance("self-collision", "self_distance_m", f"margin {margin_mm(limits.get('self_collision_margin_m'))}",
             pair("self_collision", "link_a", "link_b", "self_pair", None),
             f"no checked link pair within the {qd_mm} query distance")

    a = run.margin("manipulability")
    thr_w = f"minimum {sig(limits.get('manipulability_min'), 2)}"
    k = None if a is None else _argmin_finite(a)
    if k is None:
        out.append(Approach("manipulability", "not recorded (free-flying plant)" if q is None else "not recorded",
                            threshold=thr_w))
    else:
        out.append(Approach("manipulability", f"{sig(a[k], 2)} m³", int(it[k]), float(a[k]), thr_w, sig(a[k], 2)))

    def face(k):
        s = _string_margin(run, "cell_box_bound", k)
        lo, hi = limits.get("cell_box_min"), limits.get("cell_box_max")
        P = run.positions()
        if not s and lo is not None and hi is not None and len(P) > k + 1:
            from twin.safety import cell_box_margin

            s = cell_box_margin(P[k + 1], lo, hi)[1]     # the margin is the one after step k
        return (f"face {s}", s) if s else (None, None)

    distance("cell box", "cell_box_margin_m", "0 mm (inside)", face, "no cell box in this run")
    distance("height above floor", "height_above_floor_m", f"minimum {margin_mm(limits.get('min_height_floor_m'))}",
             lambda k: ("lowest rig point", "floor"), "no floor bound in this run")
    distance("height above table", "height_above_table_m", f"minimum {margin_mm(limits.get('min_height_table_m'))}",
             lambda k: ("lowest rig point over the table", "table"), "no table bound (or never above the table)")
    distance("obstacle", "env_distance_m", f"margin {margin_mm(limits.get('env_collision_margin_m'))}",
             pair("collision", "link", "object", "env_link", "env_object"),
             f"no obstacle within the {qd_mm} query distance (or none in the scene)")
    return out


def _same_start(run: RunDir, ref: RunDir) -> tuple[bool, str]:
    a, b = run.pose("T_world_start"), ref.pose("T_world_start")
    if a is None or b is None:
        return False, "a start pose is missing from summary.json"
    dt = 1e3 * float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    c = np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)
    dr = math.degrees(math.acos(c))
    if dt <= SAME_START_MM and dr <= SAME_START_DEG:
        return True, ""
    return False, f"its start differs by {num(dt)} mm / {num(dr, '.2f')}°"


def run_metrics(run: RunDir) -> dict:
    """Path length and largest deviation from the straight line (summary's values, else recomputed)."""
    s = run.summary
    P = run.positions()
    start, goal = run.pose("T_world_start"), run.pose("T_world_desired")
    tl, dev = s.trajectory_length_m, s.max_deviation_m
    tl = None if tl is None or not np.isfinite(tl) else tl
    dev = None if dev is None or not np.isfinite(dev) else dev
    if tl is None and len(P) > 1:
        tl = trajectory_length(P)
    if dev is None and len(P) and start is not None and goal is not None:
        dev = max_deviation(P, start[:3, 3], goal[:3, 3])
    straight = None if start is None or goal is None else float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
    return {"tl": tl, "dev": dev, "straight": straight}


COMPARISON_HEAD = ["method", "outcome", "paper", "iterations", "path length (m)", "largest deviation (m)",
                   "closest joint limit", "closest self-collision", "lowest manipulability", "closest cell-box face",
                   "lowest rig point (above)", "closest obstacle"]
COMPARISON_NOTE = ("Closest approach: the smallest value over the run and its iteration (joint: degrees to the nearest "
                   "URDF limit; distances: mm; manipulability: m³); – where the run has no such limit (a free-flying "
                   "rig has no joints) or did not record it. Link pairs are named when the trace or the violation "
                   "record holds them.")


def _method_key(run: RunDir):
    m = run.method
    return (METHOD_ORDER.index(m) if m in METHOD_ORDER else len(METHOD_ORDER), m, run.name)


def _pick_reference(run: RunDir, group: list[RunDir]):
    """(reference run or None, note) for a run of an experiment group."""
    refs = [r for r in group if r.method == REFERENCE_METHOD]
    if not refs:
        return None, f"No {REFERENCE_METHOD} run of {run.experiment} to compare with."
    ref = refs[0]
    if ref is run:
        return None, ""
    ok, why = _same_start(run, ref)
    return (ref, "") if ok else (None, f"The {REFERENCE_METHOD} run is not drawn: {why}.")


def comparison_rows(group: list[RunDir]) -> list[list]:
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


def _comparison_row(r: RunDir, jl) -> list:
    limits, _ = safety_limits(r.summary)
    a = {x.limit: x for x in closest_approaches(r, limits, jl)}
    m = run_metrics(r)

    def cell(x):
        return "–" if x is None or x.iteration is None else f"{x.short} (it. {x.iteration})"

    heights = [x for x in (a.get("height above floor"), a.get("height above table")) if x and x.iteration is not None]
    low = min(heights, key=lambda x: x.value) if heights else None
    paper = _dict(r.summary.paper).get("outcome", "–")
    out = r.outcome + (f" ({r.violation.get('kind')})" if r.violation else "")
    return [f"[{r.method}]({r.name}/report.md)", out, paper, r.summary.iterations if r.summary.iterations is not None else r.n, num(m["tl"], ".3f"),
            num(m["dev"], ".3f"), cell(a.get("joint limit")), cell(a.get("self-collision")),
            cell(a.get("manipulability")), cell(a.get("cell box")), cell(low), cell(a.get("obstacle"))]


