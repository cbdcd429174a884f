"""Run directories: the one writer and reader of what a run leaves on disk.

Layout of a run directory::

    summary.json     RunSummary (format twin-run/1), written atomically; while the run goes on it
                     is a checkpoint with outcome 'incomplete'
    trace.npz        per-iteration arrays (iteration, time_s, T_world_rig, q, cost, cond, v_rig,
                     err_t_mm, err_r_deg, margin/<signal>), written atomically
    images/          desired.png, initial.png, final.png: the acquisitions c1 | c2 (8-bit)
    recording.rrd    the Rerun recording (when recorded); while the run goes on it is a finished
                     recording up to the last checkpoint (:mod:`twin.sinks.rerun_sink`)
    .lock            held (flock) by the process writing the directory

Every file is written to a temporary name and renamed over the old one, so a run killed at any
moment leaves the previous complete version of each file, never half of one. A write that fails
(disk full, a file-size limit, a read-only directory, a name too long) raises
:class:`OutputError` with one line naming the file and the cause. One process at a time writes a
run directory (:func:`own_run_dir`: a second one is refused with the holder's pid); a new run
removes what an earlier run in the same directory left (:data:`RUN_FILES`), so a directory never
mixes the files of two runs.
"""

from __future__ import annotations

import errno
import fcntl
import io
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.records import RecordError, RunSummary
from twin.validate import InputError

SUMMARY = "summary.json"
TRACE = "trace.npz"
IMAGES = "images"
RECORDING = "recording.rrd"
IMAGE_KEYS = ("desired", "initial", "final")
LOCK = ".lock"
#: What a run writes into its directory (removed when a new run takes the directory over).
RUN_FILES = (SUMMARY, TRACE, RECORDING, *(f"{IMAGES}/{k}.png" for k in IMAGE_KEYS))
#: Subdirectories a run (or its analysis) writes, removed with it.
RUN_SUBDIRS = (f"{RECORDING}.d", "analysis", "counterfactual")


class OutputError(InputError):
    """An output cannot be written (no space left, read-only, a file where a directory should be);
    the message is one line naming the path."""


_WHY = {errno.ENOSPC: "no space left on the device", errno.EROFS: "read-only file system",
        errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
        errno.ENOTDIR: "a parent is not a directory", errno.EEXIST: "exists and is not a directory",
        errno.EDQUOT: "disk quota exceeded", errno.EFBIG: "file too large (over the file-size limit)",
        errno.ENAMETOOLONG: "file name too long", errno.EISDIR: "a directory is in the way"}


def output_error(path, exc: OSError) -> OutputError:
    """The one-line :class:`OutputError` of an OSError while writing ``path``."""
    why = _WHY.get(getattr(exc, "errno", None))
    return OutputError(f"{_short(path)}: cannot write: {why or getattr(exc, 'strerror', None) or exc}")


def _short(path, n: int = 200) -> str:
    """A path for a message: cut in the middle when very long (ENAMETOOLONG)."""
    s = str(path)
    return s if len(s) <= n else s[: n // 2 - 1] + "…" + s[-n // 2:]


def make_dir(path) -> Path:
    """``path`` as a directory (made with its parents); refusals are one line."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not path.is_dir():
            raise OutputError(f"{_short(path)}: cannot write: exists and is not a directory")
    except OSError as exc:
        raise output_error(path, exc) from None
    return path


def json_default(o):
    """``json.dumps(default=...)`` for numpy values."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _atomic(path: Path, write) -> None:
    """``write(f)`` into a temporary file beside ``path``, then renamed over it: ``path`` is either
    its old content or the whole new one. Any failure (also an interrupt) removes the temporary."""
    path = Path(path)
    tmp = path.with_name(f".{path.name[:200]}.tmp")
    try:
        try:
            with open(tmp, "wb") as f:
                write(f)
            os.replace(tmp, path)
        except BaseException:
            try:
                tmp.unlink()
            except OSError:
                pass
            raise
    except OSError as exc:
        raise output_error(path, exc) from None


def write_bytes(path, data: bytes) -> Path:
    """``data`` at ``path``, atomically."""
    path = Path(path)
    _atomic(path, lambda f: f.write(data))
    return path


def write_png(path, img) -> Path:
    """An 8-bit image as a PNG at ``path``, atomically."""
    import cv2

    path = Path(path)
    ok, buf = cv2.imencode(".png", np.asarray(img))
    if not ok:
        raise OutputError(f"{_short(path)}: cannot encode the PNG")
    return write_bytes(path, buf.tobytes())


def save_figure(fig, path, **savefig_kw) -> Path:
    """A matplotlib figure rendered in memory and written atomically (closed afterwards)."""
    import matplotlib.pyplot as plt

    path = Path(path)
    try:
        buf = io.BytesIO()
        fig.savefig(buf, format=path.suffix.lstrip(".") or "png", **savefig_kw)
    finally:
        plt.close(fig)
    return write_bytes(path, buf.getvalue())


def write_json_atomic(path, doc) -> None:
    """``doc`` as JSON at ``path``, atomically."""
    data = json.dumps(doc, indent=2, default=json_default, allow_nan=True).encode()
    _atomic(Path(path), lambda f: f.write(data))


def write_text(path, text: str) -> Path:
    """A text file, atomically."""
    path = Path(path)
    data = text.encode()
    _atomic(path, lambda f: f.write(data))
    return path


def write_summary(run_dir, summary: RunSummary) -> Path:
    path = Path(run_dir) / SUMMARY
    write_json_atomic(path, summary.to_dict())
    return path


def write_trace(run_dir, arrays: dict) -> Path:
    path = Path(run_dir) / TRACE
    _atomic(path, lambda f: np.savez_compressed(f, **arrays))
    return path


def write_images(run_dir, key: str, images) -> Path:
    """The acquisition ``images`` (c1, c2) side by side as ``images/<key>.png`` (8-bit)."""
    import cv2

    path = Path(run_dir) / IMAGES / f"{key}.png"
    make_dir(path.parent)
    return write_png(path, np.hstack([np.clip(np.asarray(i), 0, 255).astype(np.uint8) for i in images]))


class RunDirBusy(OutputError):
    """Another process writes the run directory."""


class RunDirLock:
    """The exclusive ownership of a run directory: ``flock`` on ``DIR/.lock`` (released when the
    process ends, also by SIGKILL), which holds the owner's pid for the refusal's message."""

    def __init__(self, run_dir):
        self.dir = Path(run_dir)
        self.path = self.dir / LOCK
        self._fd = None
        self.made = False     #: the directory did not exist before

    def acquire(self) -> "RunDirLock":
        try:
            self.made = not self.dir.is_dir()
        except OSError as exc:
            raise output_error(self.dir, exc) from None
        make_dir(self.dir)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise output_error(self.path, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            except OSError:
                pid = "unknown"
            os.close(fd)
            raise RunDirBusy(f"{_short(self.dir)}: another twin process (pid {pid}) is writing this run directory")
        except OSError as exc:
            os.close(fd)
            raise output_error(self.path, exc) from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass                      # a full disk: the lock holds all the same, the pid is unknown
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)        # closing drops the flock
            self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def clear_run_files(run_dir) -> list[str]:
    """Remove what an earlier run left in ``run_dir`` (:data:`RUN_FILES`, :data:`RUN_SUBDIRS`,
    temporaries); other files are kept. Returns the names removed."""
    d = Path(run_dir)
    gone = []
    for name in RUN_FILES:
        p = d / name
        try:
            if p.is_file() or p.is_symlink():
                p.unlink()
                gone.append(name)
        except OSError as exc:
            raise output_error(p, exc) from None
    for name in RUN_SUBDIRS:
        p = d / name
        if p.is_dir():
            try:
                shutil.rmtree(p)
            except OSError as exc:
                raise output_error(p, exc) from None
            gone.append(name + "/")
    for p in [*d.glob(".*.tmp"), *d.glob(f"{IMAGES}/.*.tmp")]:
        try:
            p.unlink()
        except OSError:
            pass
    return gone


def own_run_dir(run_dir) -> RunDirLock:
    """Take ``run_dir`` for a new run: made if needed, locked (:class:`RunDirBusy` names the pid of
    another writer) and cleared of an earlier run's files. Release the returned lock at the end."""
    lock = RunDirLock(run_dir).acquire()
    try:
        clear_run_files(run_dir)
    except BaseException:
        lock.release()
        raise
    return lock


def read_summary(run_dir) -> RunSummary:
    """The run's summary, strictly (a RecordError names what is wrong)."""
    path = Path(run_dir) / SUMMARY
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RecordError(f"{path}: unreadable ({exc})") from None
    try:
        return RunSummary.from_dict(doc)
    except RecordError as exc:
        raise RecordError(f"{path}: {exc}") from None


# ---------------------------------------------------------------------------------- reading for analysis
@dataclass
class RunDir:
    """A run directory as read from disk, whatever state it is in (see ``notes``).

    Attributes:
        dir: the directory.
        summary: its RunSummary; fields that could not be read are None (``notes`` says why).
        raw: summary.json as parsed.
        trace: the arrays of trace.npz that have one row per iteration.
        images: desired / initial / final acquisitions (uint8 c1 | c2) or None.
        notes: what was missing or unreadable.
    """

    dir: Path
    summary: RunSummary
    raw: dict = field(default_factory=dict)
    trace: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.dir.name

    @property
    def experiment(self) -> str:
        return str(self.summary.experiment or self.dir.name)

    @property
    def method(self) -> str:
        return str(self.summary.method or self.dir.name)

    @property
    def outcome(self) -> str:
        return str(self.summary.outcome or "unknown")

    @property
    def violation(self) -> dict | None:
        """The violation record as a dict: the summary's, or, when it does not follow the schema,
        what summary.json holds (a report still says what it can)."""
        v = self.summary.violation
        if v is not None:
            return v.to_dict()
        raw = self.raw.get("violation")
        return raw if isinstance(raw, dict) else None

    @property
    def n(self) -> int:
        return len(self.trace.get("iteration", ()))

    def iterations(self) -> np.ndarray:
        return np.asarray(self.trace.get("iteration", np.arange(self.n)))

    def pose(self, key: str):
        """T_world_desired / T_world_start / T_world_final (4x4, finite) or None."""
        T = getattr(self.summary, key, None)
        return T if T is not None and np.all(np.isfinite(T)) else None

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


def read_run(run_dir) -> RunDir:
    """Read summary.json (tolerantly), trace.npz and images/ of a run directory; missing or broken
    parts become notes. Raises FileNotFoundError when there is no summary.json at all."""
    d = Path(run_dir)
    sp = d / SUMMARY
    if not sp.is_file():
        raise FileNotFoundError(f"{d}: no summary.json")
    notes = []
    try:
        doc = json.loads(sp.read_text())
    except (OSError, ValueError) as exc:
        notes.append(f"summary.json unreadable ({exc}): outcome and metrics unknown")
        doc = {}
    summary, problems = RunSummary.from_dict(doc, strict=False)
    if doc and problems:
        notes.append("summary.json: " + "; ".join(problems))
    run = RunDir(d, summary, raw=doc if isinstance(doc, dict) else {}, notes=notes)
    tp = d / TRACE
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
        notes.append("trace.npz missing" + (" (the run recorded no iteration)" if summary.iterations == 0 else "")
                     + ": no per-iteration plots (trajectory from start and final poses only)")
    for key in IMAGE_KEYS:
        ip = d / IMAGES / f"{key}.png"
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


def _check_trace(run: RunDir) -> None:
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


def find_run_dirs(root) -> tuple[list[Path], list[Path]]:
    """Run directories under ``root`` (depth <= 2) and incomplete ones (outputs but no summary.json)."""
    root = Path(root)
    runs = sorted(p.parent for p in root.glob(f"*/{SUMMARY}"))
    if not runs:
        runs = sorted(p.parent for p in root.glob(f"*/*/{SUMMARY}"))
    found = set(runs)
    incomplete = sorted(p for p in root.iterdir() if p.is_dir() and p not in found
                        and ((p / IMAGES).is_dir() or (p / TRACE).is_file() or (p / RECORDING).is_file()))
    return runs, incomplete
