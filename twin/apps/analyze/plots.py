"""Figures of a run analysis (``twin analyze``): PNG plots drawn headless with matplotlib's Agg backend.

Each ``plot_*`` function takes plain arrays, writes one PNG and returns its path; the functions at
the end turn a :class:`twin.rundir.RunDir` into those arrays. Conventions:

    * x axes are the servo iteration of the trace row; safety signals and joint positions are those
      at the end of that iteration's plant step (twin.servo.StepRecord), so a violation detected
      during iteration k shows at k (the red vertical line).
    * NaN values are gaps; ``inf`` distances (nothing within the query distance) are gaps too, and
      the panel says so when a signal is never finite.
    * Lengths in mm, angles in degrees, manipulability in m^3 (Yoshikawa, world-frame flange Jacobian).
    * Difference images are ``128 + (I - I*) / 2`` (zero error is mid-grey), as in the Rerun recording.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: before pyplot is imported

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twin.fmt import margin_mm, num  # noqa: E402
from twin.rundir import OutputError, RunDir, make_dir, save_figure  # noqa: E402

METHOD_COLORS = {"dhpvs": "tab:blue", "hpvs-c1": "tab:orange", "hpvs-c2": "tab:green"}
METHOD_LABELS = {"dhpvs": "DHPVS", "hpvs-c1": "HPVS c1", "hpvs-c2": "HPVS c2"}
_EXTRA_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
#: three orthogonal projections: (title, horizontal axis, vertical axis)
PROJECTIONS = (("top view (x-y)", 0, 1), ("front view (x-z)", 0, 2), ("side view (y-z)", 1, 2))
DPI = 100


def method_color(method: str, k: int = 0) -> str:
    """A fixed colour per method (the same in every figure of a report)."""
    return METHOD_COLORS.get(method, _EXTRA_COLORS[k % len(_EXTRA_COLORS)])


def _save(fig, path) -> Path:
    path = Path(path)
    try:
        make_dir(path.parent)
    except OutputError:
        plt.close(fig)
        raise
    return save_figure(fig, path, dpi=DPI)


def _finite(a) -> np.ndarray:
    """Float array with inf replaced by NaN (plotted as gaps)."""
    a = np.asarray(a, dtype=float).copy()
    a[~np.isfinite(a)] = np.nan
    return a


def _mark_violation(ax, iteration):
    if iteration is not None:
        ax.axvline(iteration, color="r", lw=1.0, ls="-", alpha=0.7)


def _note(ax, text):
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.35", wrap=True)


# ---------------------------------------------------------------------- trajectory
def plot_trajectory(path, paths, start=None, goal=None, markers=(), title: str = "") -> Path:
    """The rig-origin paths in three orthogonal projections with the straight line start -> goal.

    Args:
        path: output PNG.
        paths: list of dicts {label, points (N, 3) m, color, lw (optional), ls (optional)}.
        start, goal: rig-origin start and desired positions (m), or None.
        markers: list of dicts {label, point (3,), color, marker}: e.g. the violation point.
        title: figure title.
    """
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6))
    pts_all = [np.asarray(p["points"], float).reshape(-1, 3) for p in paths if len(p["points"])]
    pts_all += [np.asarray(x, float).reshape(1, 3) for x in (start, goal) if x is not None]
    pts_all += [np.asarray(m["point"], float).reshape(1, 3) for m in markers]
    allp = np.vstack(pts_all) if pts_all else np.zeros((1, 3))
    allp = allp[np.all(np.isfinite(allp), axis=1)] if np.isfinite(allp).any() else np.zeros((1, 3))
    centre = 0.5 * (allp.min(axis=0) + allp.max(axis=0))
    half = max(0.5 * float(np.max(np.ptp(allp, axis=0))) * 1.12, 0.02)
    for ax, (name, i, j) in zip(axes, PROJECTIONS):
        if start is not None and goal is not None:
            ax.plot([start[i], goal[i]], [start[j], goal[j]], "k--", lw=0.9, label="straight line")
        for p in paths:
            P = np.asarray(p["points"], float).reshape(-1, 3)
            if len(P):
                ax.plot(P[:, i], P[:, j], color=p.get("color", "tab:blue"), lw=p.get("lw", 1.5),
                        ls=p.get("ls", "-"), label=p["label"])
        if start is not None:
            ax.plot(start[i], start[j], "ko", ms=5, label="start")
        if goal is not None:
            ax.plot(goal[i], goal[j], "r*", ms=11, label="desired")
        for m in markers:
            ax.plot(m["point"][i], m["point"][j], marker=m.get("marker", "X"), color=m.get("color", "r"), ms=9,
                    ls="none", label=m["label"])
        ax.set_xlim(centre[i] - half, centre[i] + half)
        ax.set_ylim(centre[j] - half, centre[j] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    h, lab = axes[0].get_legend_handles_labels()
    ncol = min(len(lab), 4)
    fig.legend(h, lab, loc="lower center", ncol=max(ncol, 1), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    legend_rows = 1 + (len(lab) - 1) // max(ncol, 1)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.86, bottom=0.12 + 0.045 * legend_rows, wspace=0.32)
    return _save(fig, path)


# ---------------------------------------------------------------------- joints
def plot_joints(path, iterations, q_deg, names, lower_deg=None, upper_deg=None, margin_deg=None,
                violation_iteration=None, title: str = "") -> Path:
    """Joint positions against their limits, one panel per joint.

    A limit is drawn (solid) with its stop line (limit less the safety margin, dotted) when it lies
    near the motion; otherwise the panel states how far away it is.

    Args:
        iterations: (N,) trace iterations.
        q_deg: (N, n_joints) joint positions (deg).
        names: joint names.
        lower_deg, upper_deg: (n_joints,) URDF limits (deg) or None.
        margin_deg: the safety margin (deg) or None.
    """
    q_deg = np.asarray(q_deg, float)
    n = q_deg.shape[1]
    cols = 3
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(13, 2.9 * rows), squeeze=False, sharex=True)
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        if k >= n:
            ax.axis("off")
            continue
        y = q_deg[:, k]
        ax.plot(iterations, y, color="tab:blue", lw=1.4)
        fin = y[np.isfinite(y)]
        lo_d, hi_d = (float(fin.min()), float(fin.max())) if fin.size else (-1.0, 1.0)
        span = max(hi_d - lo_d, 1.0)
        reach = max(20.0, 0.75 * span)              # draw a limit only when it is this close to the motion
        view_lo, view_hi = lo_d - 0.15 * span, hi_d + 0.15 * span
        far = []
        for lim, sign, word in ((None if lower_deg is None else lower_deg[k], +1, "lower"),
                                (None if upper_deg is None else upper_deg[k], -1, "upper")):
            if lim is None or not np.isfinite(lim):
                continue
            gap = (lo_d - lim) if sign > 0 else (lim - hi_d)
            if gap <= reach:
                ax.axhline(lim, color="r", lw=1.2)
                if margin_deg:
                    ax.axhline(lim + sign * margin_deg, color="r", lw=0.9, ls=":")
                view_lo, view_hi = min(view_lo, lim - 0.05 * span), max(view_hi, lim + 0.05 * span)
            else:
                far.append(f"{word} {lim:.0f}° is {gap:.0f}° away".replace("-", "\u2212"))
        ax.set_ylim(view_lo, view_hi)
        if far:
            ax.text(0.02, 0.04, "; ".join(far), transform=ax.transAxes, fontsize=7, color="0.35")
        _mark_violation(ax, violation_iteration)
        ax.set_title(names[k] if k < len(names) else f"joint {k + 1}", fontsize=9)
        ax.set_ylabel("deg", fontsize=8)
        ax.grid(alpha=0.3)
        if k // cols == rows - 1:
            ax.set_xlabel("iteration")
    legend = "blue: position; red: URDF limit; dotted: limit less the safety margin"
    if violation_iteration is not None:
        legend += f"; red vertical: violation (iteration {violation_iteration})"
    fig.suptitle(f"{title}\n{legend}".strip(), fontsize=10)
    fig.subplots_adjust(left=0.06, right=0.98, top=1 - 0.9 / fig.get_figheight(), bottom=0.45 / fig.get_figheight(),
                        hspace=0.3, wspace=0.22)
    return _save(fig, path)


# ---------------------------------------------------------------------- safety signals
def plot_safety(path, iterations, panels, violation_iteration=None, title: str = "") -> Path:
    """Safety signals over the iterations, one panel per group.

    Args:
        iterations: (N,) trace iterations.
        panels: list of dicts {title, ylabel, series: [{label, values (N,), color}], limits:
            [{label, value}] (horizontal red lines), empty: text when no series has a finite value,
            log (bool)}.
    """
    n = max(len(panels), 1)
    fig, axes = plt.subplots(n, 1, figsize=(11, 2.5 * n), squeeze=False, sharex=True)
    for ax, panel in zip(axes[:, 0], panels):
        any_finite = False
        for s in panel["series"]:
            v = _finite(s["values"])
            if np.isfinite(v).any():
                any_finite = True
                ax.plot(iterations, v, color=s.get("color"), lw=1.4, label=s["label"])
        for lim in panel.get("limits", ()):
            ax.axhline(lim["value"], color="r", lw=1.0, ls="--", label=lim["label"])
        if not any_finite:
            _note(ax, panel.get("empty", "not recorded"))
        elif panel.get("log"):
            ax.set_yscale("log")
        _mark_violation(ax, violation_iteration)
        ax.set_title(panel["title"], fontsize=9)
        ax.set_ylabel(panel.get("ylabel", ""), fontsize=8)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("iteration")
    fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.08, right=0.98, top=1 - 0.75 / fig.get_figheight(), bottom=0.45 / fig.get_figheight(),
                        hspace=0.45)
    return _save(fig, path)


# ---------------------------------------------------------------------- photometric error
def plot_error(path, iterations, cost, t_norm_mm=None, r_norm_deg=None, violation_iteration=None,
               title: str = "") -> Path:
    """The photometric error ||e||^2 (eq. 9) and the pose error norms over the iterations."""
    cost = _finite(cost)
    have_pose = t_norm_mm is not None and r_norm_deg is not None
    fig, axes = plt.subplots(2 if have_pose else 1, 1, figsize=(11, 6.0 if have_pose else 3.2), squeeze=False,
                             sharex=True)
    ax = axes[0, 0]
    ok = np.isfinite(cost)
    if ok.any():
        ax.plot(iterations, cost, color="tab:blue", lw=1.5, label="‖e‖²")
        if np.all(cost[ok] > 0):
            ax.set_yscale("log")
        if (~ok).any():
            ax.plot(np.asarray(iterations)[~ok], np.full((~ok).sum(), np.nanmin(cost[ok])), "rx", ms=6,
                    label="non-finite cost (no twist sent)")
        ax.legend(fontsize=8)
    else:
        _note(ax, "no finite photometric error in the trace")
    _mark_violation(ax, violation_iteration)
    ax.set_ylabel("‖e‖² (grey levels²)", fontsize=8)
    ax.set_title("photometric error (sum of squared differences, eq. 9)", fontsize=9)
    ax.grid(alpha=0.3)
    if have_pose:
        ax = axes[1, 0]
        ax.plot(iterations, _finite(t_norm_mm), color="tab:green", lw=1.4, label="position error (mm)")
        ax.set_ylabel("mm", fontsize=8)
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        ax2.plot(iterations, _finite(r_norm_deg), color="tab:purple", lw=1.2, ls="--", label="orientation error (°)")
        ax2.set_ylabel("deg", fontsize=8)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper right")
        ax.set_title("pose error of the rig in the desired rig frame", fontsize=9)
        _mark_violation(ax, violation_iteration)
    axes[-1, 0].set_xlabel("iteration")
    fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.08, right=0.92, top=1 - 0.5 / fig.get_figheight(), bottom=0.5 / fig.get_figheight(),
                        hspace=0.3)
    return _save(fig, path)


# ---------------------------------------------------------------------- acquisitions
def difference_image(img, ref) -> np.ndarray:
    """128 + (I - I*) / 2 as uint8 (zero difference is mid-grey)."""
    d = 128.0 + 0.5 * (np.asarray(img, np.float32) - np.asarray(ref, np.float32))
    return np.clip(np.round(d), 0, 255).astype(np.uint8)


def plot_acquisitions(path, rows, title: str = "", note: str = "") -> Path:
    """A grid of DH acquisitions (each c1 | c2 side by side) and their differences.

    Args:
        rows: list of rows, each a list of (label, uint8 image or None); a None image is drawn as
            'missing', a short row leaves its last panels empty.
        note: text written in the first empty panel.
    """
    cols = max((len(r) for r in rows), default=1)
    fig, axes = plt.subplots(len(rows) or 1, cols, figsize=(6.2 * cols, 3.4 * max(len(rows), 1)), squeeze=False)
    for r in range(axes.shape[0]):
        for c in range(cols):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            if r >= len(rows) or c >= len(rows[r]):
                ax.axis("off")
                if note:
                    ax.text(0.05, 0.5, note, transform=ax.transAxes, ha="left", va="center", fontsize=10, color="0.25")
                    note = ""
                continue
            label, img = rows[r][c]
            if img is None:
                _note(ax, "missing")
            else:
                img = np.asarray(img)
                ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
                ax.axvline(img.shape[1] / 2 - 0.5, color="y", lw=0.6)
            ax.set_title(label, fontsize=9)
    fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, top=1 - 0.7 / fig.get_figheight(), bottom=0.02, hspace=0.15, wspace=0.03)
    return _save(fig, path)


# ---------------------------------------------------------------------- inputs from a run
def draw(notes: list, fn, *args, **kw):
    """Draw one figure; a failure to draw is reported in the notes (one to write it is raised)."""
    try:
        return fn(*args, **kw)
    except OutputError:
        raise
    except Exception as exc:  # noqa: BLE001 - the report goes on without this figure
        notes.append(f"a figure could not be drawn ({fn.__name__}: {type(exc).__name__}: {exc})")
        return None


def trajectory_inputs(run: RunDir, ref: RunDir | None):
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



def safety_panels(run: RunDir, limits: dict):
    m = run.margin
    mm = lambda a: None if a is None else 1e3 * np.asarray(a, float)  # noqa: E731
    qd = margin_mm(limits.get("query_distance_m"))

    def series(label, a, color):
        return [] if a is None else [{"label": label, "values": a, "color": color}]

    def line(label, key, scale=1.0):
        x = limits.get(key)
        return [{"label": label, "value": scale * float(x)}] if isinstance(x, (int, float)) else []

    jm = m("joint_margin_rad")
    panels = [
        {"title": "closest joint to its URDF limit", "ylabel": "deg",
         "series": series("distance to the nearest joint limit", None if jm is None else np.degrees(jm), "tab:blue"),
         "limits": line(f"margin {num(limits.get('joint_margin_deg'), 'g')}°", "joint_margin_deg"),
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


def acquisition_rows(run: RunDir):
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


