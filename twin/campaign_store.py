"""A campaign's results on disk: ``DIR/results.sqlite`` (SQLite, WAL mode).

Tables:
    meta(key PRIMARY KEY, value)
        config_hash   sha256 of everything that determines the runs (see
                      :func:`twin.apps.campaign.config_hash`); a directory made by another
                      configuration is refused.
        config_json   the normalised campaign configuration (for ``twin table``: methods,
                      difficulties, the paper's Table I values).
        config_path, name, n_runs, run_order (JSON list of run ids), created_at, twin_version.
        kind          'campaign' (absent in older databases), 'replay-ensemble' or
                      'campaign-ensemble' (``--ensemble``; then ``ensemble``: K, seed, design,
                      the unknowns per experiment), or 'domain' (``twin domain``; then
                      ``domain``: methods, bin edges, starts per bin, seed; a run's difficulty
                      is its bin).
        calibration_rounds  replay ensembles grown by ``twin calibrate --rounds``: per round its
                      number, first sample, size, parents and kernel (their runs follow the
                      design's in the run order).
        store_format  :data:`STORE_FORMAT` (absent: format 1, the columns up to ``error``).
    runs(run_id PRIMARY KEY, seq, pose, difficulty, method, status, outcome, cs, tl_m, ta_m2,
         cn_mean, cn_start, iterations, final_t_mm, final_r_deg, initial_t_mm, initial_r_deg,
         wall_time_s, finished_at, summary_json, error, violation_kind, sample, experiment,
         unknowns_json)
        status 'done'   the run finished (any servo outcome but 'interrupted'); its full
                        summary.json is in summary_json and the metric columns are filled.
        status 'error'  the run raised (the message is in ``error``); ``--resume`` runs it again.
        violation_kind  the violation's kind, or null.
        sample          ensembles: the sample k (1-based) of the design; null in a campaign.
        experiment      replay ensembles: the run file's experiment (there ``pose`` is 1 and
                        ``difficulty`` 'real'); null otherwise.
        unknowns_json   ensembles: the sample's values {field path: value}, JSON.

Format 2 only adds nullable columns: a format-1 database is read as it is (the new columns read as
null) and gains them, empty, when it is resumed. A database of a later format is refused.

Only the campaign's parent process writes, one transaction per finished run, so a campaign killed
at any moment keeps every run already finished and never holds a half-written row. Interrupted
runs are never written: they are simply not finished, and ``--resume`` runs them again.

One writer at a time: a writer holds an exclusive lock on ``DIR/.campaign.lock`` (flock; the
system releases it when the process ends, also when it is killed), and a second campaign on the
same directory is refused (the lock holds also when its pid note cannot be written: a full disk).

Nothing read is trusted unchecked. The meta table must be whole (config_hash, config_json,
n_runs, run_order, and the ensemble's design; its run_order the one its configuration expands
into, :func:`run_index`) and ``store_format`` absent or exactly a known format's text: else the
store is refused in one line. A row is trusted only when every column has its type and range,
its run_id is in the run order with the pose, difficulty, method, sample and experiment of that
run, and, for a 'done' row, its summary parses as a RunSummary and agrees with every metric
column. Other rows are named and left out of every number (:meth:`CampaignStore.invalid_rows`),
and ``--resume`` runs them again. A file that is not a campaign database (corrupt, truncated, a
directory) is refused with one line and never written over; a read-only or full store is called
so, and a finished store is read there all the same (:meth:`CampaignStore.open_read`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import sqlite3
import time
from pathlib import Path

from twin.records import OUTCOMES, RecordError, RunSummary
from twin.validate import InputError
from twin.rundir import json_default

DB_NAME = "results.sqlite"
LOCK_NAME = ".campaign.lock"
#: The store's format: 2 added violation_kind, sample, experiment and unknowns_json to runs.
STORE_FORMAT = 2
#: The kinds of store (meta ``kind``; absent: 'campaign'; 'domain': ``twin domain``).
KINDS = ("campaign", "replay-ensemble", "campaign-ensemble", "domain")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id        TEXT PRIMARY KEY,
    seq           INTEGER NOT NULL,
    pose          INTEGER NOT NULL,
    difficulty    TEXT NOT NULL,
    method        TEXT NOT NULL,
    status        TEXT NOT NULL CHECK (status IN ('done', 'error')),
    outcome       TEXT,
    cs            INTEGER,
    tl_m          REAL,
    ta_m2         REAL,
    cn_mean       REAL,
    cn_start      REAL,
    iterations    INTEGER,
    final_t_mm    REAL,
    final_r_deg   REAL,
    initial_t_mm  REAL,
    initial_r_deg REAL,
    wall_time_s   REAL,
    finished_at   TEXT NOT NULL,
    summary_json  TEXT,
    error         TEXT,
    violation_kind TEXT,
    sample        INTEGER,
    experiment    TEXT,
    unknowns_json TEXT
);
"""
#: Columns of format 2 beyond format 1's, with their SQL types (all nullable).
ADDED_COLUMNS = (("violation_kind", "TEXT"), ("sample", "INTEGER"), ("experiment", "TEXT"), ("unknowns_json", "TEXT"))

RUN_COLUMNS = ("run_id", "seq", "pose", "difficulty", "method", "status", "outcome", "cs", "tl_m", "ta_m2", "cn_mean",
               "cn_start", "iterations", "final_t_mm", "final_r_deg", "initial_t_mm", "initial_r_deg", "wall_time_s",
               "finished_at", "summary_json", "error") + tuple(c for c, _ in ADDED_COLUMNS)
#: the columns that depend only on the run (not on when or how fast it ran): equal across repeats.
METRIC_COLUMNS = ("run_id", "status", "outcome", "cs", "tl_m", "ta_m2", "cn_mean", "cn_start", "iterations",
                  "final_t_mm", "final_r_deg", "initial_t_mm", "initial_r_deg")


class CampaignStoreError(InputError):
    """The results directory cannot be used as asked (exists without --resume, other config...)."""


def _lock(out_dir: Path):
    """An exclusive lock on the directory's lock file, or CampaignStoreError when another holds it."""
    path = out_dir / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise CampaignStoreError(f"{path}: cannot lock the results directory: {_os_why(exc)}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise CampaignStoreError(f"{out_dir}: another campaign is writing this directory ({holder}): wait for it to "
                                 f"end, or choose another --out directory") from None
    try:  # the holder's note for a refused second writer; the lock holds without it (full disk)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} since {time.strftime('%Y-%m-%dT%H:%M:%S')}".encode(), 0)
    except OSError:
        pass
    return fd


_OS_WHY = {errno.ENOSPC: "no space left on the device", errno.EROFS: "read-only file system",
           errno.EACCES: "permission denied", errno.ENAMETOOLONG: "a path component is too long (the limit is 255 "
                                                                "bytes)", errno.EDQUOT: "disk quota exceeded"}


def _os_why(exc: OSError) -> str:
    return _OS_WHY.get(exc.errno) or exc.strerror or str(exc)


def _exists(path: Path) -> bool:
    """Does ``path`` exist (a regular file); CampaignStoreError if it is something else or cannot be looked at."""
    try:
        if not path.exists():
            return False
        regular = path.is_file()
    except OSError as exc:
        raise CampaignStoreError(f"{path}: cannot use this results path: {_os_why(exc)}") from None
    if not regular:
        raise CampaignStoreError(f"{path}: not a campaign results database (it is not a regular file)")
    return True


def _writable(path: Path) -> bool:
    return os.access(path, os.W_OK)


def _sqlite_why(path: Path, exc: sqlite3.Error) -> str:
    """What an SQLite error on ``path`` means, in words: not a database, read-only, no space."""
    msg = str(exc).lower()
    if any(w in msg for w in ("not a database", "malformed", "no such table", "no such column")):
        return f"not a campaign results database ({exc})"
    try:
        st = os.statvfs(path.parent)
        full = st.f_bavail * st.f_frsize < 64 * 1024
    except OSError:
        full = False
    if "readonly" in msg or "read-only" in msg or ("unable to open" in msg and not _writable(path.parent)):
        where = "its directory" if not _writable(path.parent) else "the file"
        return f"read-only ({where} cannot be written; SQLite writes the database and its -wal and -shm files)"
    if "full" in msg or (full and ("i/o" in msg or "unable to open" in msg)):
        return "no space left on the device"
    return f"SQLite: {exc}"


def _type_problem(row, col: str, kind, lo=None, hi=None, null: bool = False) -> str | None:
    """Why column ``col`` of ``row`` is not a value of ``kind`` ('int', 'real', 'text') in [lo, hi]."""
    v = row[col]
    if v is None:
        return None if null else f"column {col} is null"
    if kind == "text":
        return None if isinstance(v, str) else f"column {col} ({v!r:.40}) is not text"
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind == "int" and not isinstance(v, int)):
        return f"column {col} ({v!r:.40}) is not {'an integer' if kind == 'int' else 'a number'}"
    if math.isnan(v) or (lo is not None and v < lo) or (hi is not None and v > hi) \
            or (hi is None and math.isinf(v) and col not in ("cn_mean", "cn_start")):
        return f"column {col} ({v!r}) is outside [{lo}, {'inf' if hi is None else hi}]"
    return None


def _close(got, want) -> bool:
    if want is None or got is None:
        return got is None and want is None
    if isinstance(want, float) or isinstance(got, float):
        if math.isinf(want) or math.isinf(got):
            return got == want
        return abs(got - want) <= 1e-9 * max(1.0, abs(want))
    return got == want


#: the columns of a 'done' row: (column, kind, lo, hi, nullable).
_DONE_COLUMNS = (("cs", "int", 0, 1, False), ("iterations", "int", 0, None, False), ("tl_m", "real", 0, None, False),
                 ("ta_m2", "real", 0, None, False), ("cn_mean", "real", 1 - 1e-9, None, True),
                 ("cn_start", "real", 1 - 1e-9, None, True), ("final_t_mm", "real", 0, None, False),
                 ("final_r_deg", "real", 0, 360, False), ("initial_t_mm", "real", 0, None, True),
                 ("initial_r_deg", "real", 0, 360, True), ("wall_time_s", "real", 0, None, True),
                 ("outcome", "text", None, None, False), ("finished_at", "text", None, None, False),
                 ("violation_kind", "text", None, None, True), ("unknowns_json", "text", None, None, True))


def _row_problem(row, index: dict, summary_reader) -> str | None:
    """Why a row cannot be trusted, or None: every column is checked for its type and range, the
    run's identity (seq, pose, difficulty, method, sample, experiment) against the run order's
    (``index``: :func:`run_index`), and a 'done' row's metric columns against its summary."""
    rid = row["run_id"]
    if not isinstance(rid, str) or rid not in index:
        return "its run_id is not in the campaign's run order"
    for col, want in zip(("seq", "pose", "difficulty", "method", "sample", "experiment"), index[rid]):
        got = row[col]
        if got != want or type(got) is not type(want):
            return f"column {col} ({got!r:.40}) disagrees with its run id (expected {want!r})"
    if row["status"] == "error":
        return _type_problem(row, "error", "text") or _type_problem(row, "finished_at", "text")
    if row["status"] != "done":
        return f"column status ({row['status']!r:.40}) is neither 'done' nor 'error'"
    for col, kind, lo, hi, null in _DONE_COLUMNS:
        if (why := _type_problem(row, col, kind, lo, hi, null)) is not None:
            return why
    if row["outcome"] not in OUTCOMES or row["outcome"] in ("interrupted", "incomplete"):
        return f"column outcome ({row['outcome']!r:.40}) is not the outcome of a finished run"
    if row["unknowns_json"] is not None:
        try:
            if not isinstance(json.loads(row["unknowns_json"]), dict):
                raise ValueError
        except ValueError:
            return "column unknowns_json is not a JSON object"
    try:
        s = summary_reader(row)
    except (RecordError, ValueError, TypeError, AttributeError, KeyError) as exc:
        return f"its summary does not follow the schema ({str(exc)[:120]})"
    fe, ie = s.final_error, s.initial_error
    checks = {"method": s.method, "outcome": s.outcome, "cs": int(bool(s.converged)), "iterations": s.iterations,
              "tl_m": s.trajectory_length_m, "ta_m2": s.trajectory_area_m2, "cn_mean": s.condition_number_mean,
              "cn_start": s.condition_number_start, "final_t_mm": fe.t_norm_mm, "final_r_deg": fe.r_norm_deg,
              "initial_t_mm": None if ie is None else ie.t_norm_mm, "initial_r_deg": None if ie is None else ie.r_norm_deg,
              "violation_kind": None if s.violation is None else s.violation.kind}
    for col, want in checks.items():
        if not _close(row[col], want):
            return f"column {col} ({row[col]!r:.40}) disagrees with its summary ({want!r:.40})"
    return None


# -- run ids: one place for the expansions' names (twin.apps.campaign, twin.apps.ensemble) --------
def campaign_run_id(pose: int, difficulty: str, method: str) -> str:
    """The run id of a campaign run: ``p<pose:02d>-<difficulty>-<method>``."""
    return f"p{pose:02d}-{difficulty}-{method}"


def sample_run_id(sample: int, run_id: str) -> str:
    """A campaign ensemble's run id: ``k<sample:03d>-<campaign run id>``."""
    return f"k{sample:03d}-{run_id}"


def replay_run_id(experiment: str, sample: int, method: str, round_no: int | None = None) -> str:
    """A replay ensemble's run id: ``<experiment>-k<sample:03d>-<method>``; a calibration round's
    sample: ``<experiment>-k<sample:03d>r<round>-<method>``."""
    return f"{experiment}-k{sample:03d}{'' if round_no is None else f'r{round_no}'}-{method}"


def domain_bin(i: int, j: int) -> str:
    """A convergence domain's bin name (its runs' difficulty): ``t<i+1>r<j+1>``, translation bin i,
    rotation bin j (0-based)."""
    return f"t{i + 1}r{j + 1}"


def domain_run_id(bin_name: str, start: int, method: str) -> str:
    """A convergence domain's run id: ``<bin>-n<start:03d>-<method>`` (start 1-based)."""
    return f"{bin_name}-n{start:03d}-{method}"


def _meta_error(path, fld, expected, got) -> CampaignStoreError:
    return CampaignStoreError(f"{path}: its meta table is not whole (field {fld!r}: expected {expected}, got "
                              f"{got!r:.60}); it is left as it is")


def _need(path, meta, key, typ, what):
    v = meta.get(key)
    if not isinstance(v, typ) or isinstance(v, bool):
        raise _meta_error(path, key, what, v)
    return v


def run_index(meta: dict, path="results.sqlite") -> dict:
    """{run_id: (seq, pose, difficulty, method, sample, experiment)} of every run of the store's
    configuration, in the expansion's order (module docstrings of :mod:`twin.apps.campaign` and
    :mod:`twin.apps.ensemble`), once the meta is whole and its ``run_order`` is that order;
    else CampaignStoreError naming the field."""
    kind = meta.get("kind", "campaign")
    if kind not in KINDS:
        raise _meta_error(path, "kind", f"one of {list(KINDS)}", kind)
    h = _need(path, meta, "config_hash", str, "a sha256 (64 hex digits)")
    if len(h) != 64 or any(c not in "0123456789abcdef" for c in h):
        raise _meta_error(path, "config_hash", "a sha256 (64 hex digits)", h)
    cfg = _need(path, meta, "config_json", dict, "the campaign's configuration (a JSON object)")
    order = _need(path, meta, "run_order", list, "the list of run ids")
    n = _need(path, meta, "n_runs", int, f"the number of runs ({len(order)})")
    if n != len(order):
        raise _meta_error(path, "n_runs", f"the number of runs of run_order ({len(order)})", n)
    runs = []
    try:
        if kind == "domain":  # bin-major, then start (round the desired poses), then method
            dom = _need(path, meta, "domain", dict, "the domain's bins")
            n_poses = int(cfg["n_poses"])
            bins = [domain_bin(i, j) for i in range(len(dom["translation_m"]) - 1)
                    for j in range(len(dom["rotation_deg"]) - 1)]
            runs = [(domain_run_id(b, k, m), (k - 1) % n_poses + 1, b, m, None, None) for b in bins
                    for k in range(1, int(dom["per_bin"]) + 1) for m in dom["methods"]]
        elif kind == "replay-ensemble":
            ens = _need(path, meta, "ensemble", dict, "the ensemble's design")
            exps = [(e["experiment"], list(e["methods"])) for e in ens["experiments"]]
            for k in range(1, int(ens["k"]) + 1):
                runs += [(replay_run_id(e, k, m), 1, "real", m, k, e) for e, ms in exps for m in ms]
            for r in meta.get("calibration_rounds") or []:   # `twin calibrate --rounds`: samples appended after
                for k in range(int(r["first"]), int(r["first"]) + int(r["n"])):
                    runs += [(replay_run_id(e, k, m, int(r["round"])), 1, "real", m, k, e) for e, ms in exps for m in ms]
        else:
            poses = range(1, int(cfg["n_poses"]) + 1)
            diffs, methods = list(cfg["difficulties"]), list(cfg["methods"])
            one = [(campaign_run_id(p, d, m), p, d, m) for p in poses for d in diffs for m in methods]
            if kind == "campaign":
                runs = [(*r, None, None) for r in one]
            else:
                ens = _need(path, meta, "ensemble", dict, "the ensemble's design")
                runs = [(sample_run_id(k, r[0]), *r[1:], k, None) for k in range(1, int(ens["k"]) + 1) for r in one]
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise _meta_error(path, {"replay-ensemble": "ensemble", "domain": "domain"}.get(kind, "config_json"),
                          "the configuration its runs were expanded from", f"{type(exc).__name__}: {exc}") from None
    if [r[0] for r in runs] != order:
        raise _meta_error(path, "run_order", f"the {len(runs)} runs its configuration expands into", order[:3])
    return {rid: (seq, *rest) for seq, (rid, *rest) in enumerate(runs)}


def _format_of(raw) -> int:
    """The store format of the meta's raw ``store_format`` text (absent: 1; anything but a known
    format's exact text: -1)."""
    return 1 if raw is None else {str(f): f for f in range(1, STORE_FORMAT + 1)}.get(raw, -1)


def _check_format(path: Path, raw) -> None:
    if _format_of(raw) < 0:
        raise CampaignStoreError(f"{path}: a results database of store format {raw}; this twin reads formats "
                                 f"1..{STORE_FORMAT}, written exactly so (use the twin that made it)")


def _add_columns(conn: sqlite3.Connection) -> None:
    """Bring a format-1 runs table to the current format (nullable columns only)."""
    have = {r[1] for r in conn.execute("PRAGMA table_info(runs)").fetchall()}
    for col, typ in ADDED_COLUMNS:
        if col not in have:
            conn.execute(f"ALTER TABLE runs ADD COLUMN {col} {typ}")
    conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('store_format', ?)", (str(STORE_FORMAT),))


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _ensemble_columns(sample, experiment, unknowns) -> dict:
    return {"sample": sample, "experiment": experiment,
            "unknowns_json": None if unknowns is None else json.dumps(unknowns, default=json_default, sort_keys=True)}


def left_out(invalid: list) -> str:
    """The account of the rows a table leaves out (:meth:`CampaignStore.invalid_rows`): their count,
    the first five with why; '' when there are none."""
    if not invalid:
        return ""
    first = "; ".join(f"{r}: {w}" for r, w in invalid[:5])
    return (f"{len(invalid)} rows left out as not whole ({first}{' …' if len(invalid) > 5 else ''}; "
            f"`--resume` runs again those of the run order)")


class CampaignStore:
    """The results database of one campaign directory.

    Use :meth:`create` for a new campaign, :meth:`resume` to continue one and :meth:`open_read`
    for reading (``twin table``).
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, lock_fd: int | None = None):
        self.path = Path(path)
        self.conn = conn
        self._lock_fd = lock_fd
        self._index: dict | None = None    # run_id -> (seq, pose, difficulty, method, sample, experiment)
        self._sorted = None                # (whole rows by status, [(run_id, why)] of the others)

    # -- opening ---------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(str(path), timeout=30.0, isolation_level=None)  # explicit transactions
        conn.row_factory = sqlite3.Row
        try:
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: a committed row survives a process kill
        except BaseException:
            conn.close()
            raise
        return conn

    @staticmethod
    def check_new(out_dir) -> None:
        """Raise if ``out_dir`` already holds a results database (a new campaign needs --resume or another --out)."""
        path = Path(out_dir) / DB_NAME
        if _exists(path):
            raise CampaignStoreError(
                f"{path} already exists: pass --resume to continue that campaign, or choose another --out directory")

    @classmethod
    def create(cls, out_dir, meta: dict) -> "CampaignStore":
        """A new ``out_dir/results.sqlite``; refuses if one exists (use :meth:`resume`)."""
        from twin.rundir import make_dir

        out_dir = make_dir(out_dir)
        path = out_dir / DB_NAME
        fd = _lock(out_dir)
        conn = None
        try:
            cls.check_new(out_dir)
            conn = cls._connect(path)
            conn.executescript(_SCHEMA)
            with conn:
                conn.execute("BEGIN")
                for k, v in meta.items():
                    conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                                 (k, v if isinstance(v, str) else json.dumps(v, default=json_default)))
                conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('created_at', ?)", (_now(),))
                conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('store_format', ?)", (str(STORE_FORMAT),))
        except sqlite3.Error as exc:
            os.close(fd)
            if conn is not None:
                conn.close()
            why = _sqlite_why(path, exc)
            for f in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):   # made here, hold nothing yet
                f.unlink(missing_ok=True)
            raise CampaignStoreError(f"{path}: cannot create the results database: {why}") from None
        except BaseException:
            os.close(fd)
            if conn is not None:
                conn.close()
            raise
        return cls(path, conn, fd)

    @classmethod
    def resume(cls, out_dir, config_hash: str, update_meta: dict | None = None,
               expected: dict | None = None) -> "CampaignStore":
        """An existing ``out_dir/results.sqlite`` made by the same configuration (same hash).
        ``expected``: the expansion's {run_id: (seq, pose, difficulty, method, sample, experiment)},
        which the rows are checked against (default: :func:`run_index` of the updated meta)."""
        path = Path(out_dir) / DB_NAME
        if not _exists(path):
            raise CampaignStoreError(f"{path}: nothing to resume (no results database); run without --resume to start")
        if not _writable(path) or not _writable(path.parent):
            raise CampaignStoreError(f"{path}: cannot resume: {_sqlite_why(path, sqlite3.OperationalError('readonly'))}"
                                     f"; it is left as it is (copy the directory somewhere writable to continue it)")
        fd = _lock(Path(out_dir))
        try:
            store = cls(path, cls._connect(path), fd)
        except sqlite3.Error as exc:
            os.close(fd)
            raise CampaignStoreError(f"{path}: cannot resume: {_sqlite_why(path, exc)}; it is left as it is") from None
        meta = store._checked_meta("; it is left as it is")
        theirs = meta.get("config_hash")
        if theirs != config_hash:
            src = meta.get("config_path", "?")
            store.close()
            raise CampaignStoreError(
                f"{path} was made by a different campaign configuration (its config hash {str(theirs)[:12]}… from "
                f"{src}; this one is {config_hash[:12]}…, which includes --width and the contents of the calibration, "
                f"scene and robot files): resume with the same file, options and inputs, or choose another --out "
                f"directory")
        try:
            with store.conn:
                store.conn.execute("BEGIN")
                _add_columns(store.conn)
                for k, v in (update_meta or {}).items():
                    store.conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                                       (k, v if isinstance(v, str) else json.dumps(v, default=json_default)))
            store._index = run_index(store.meta(), path)
        except (sqlite3.Error, CampaignStoreError) as exc:
            store.close()
            why = _sqlite_why(path, exc) if isinstance(exc, sqlite3.Error) else str(exc)
            raise CampaignStoreError(f"{path}: cannot resume: {why}") from None
        if expected is not None:
            store._index = dict(expected)
        return store

    @classmethod
    def open_read(cls, out_dir) -> "CampaignStore":
        """The store for reading. Where SQLite cannot make or grow the WAL's -shm file (a read-only
        directory, a full disk), a store without a pending write-ahead log (its writer ended: the
        -wal is gone or empty) is read as immutable (the database file alone); one with a pending
        log in a read-only directory is refused with what to do."""
        from urllib.parse import quote

        path = Path(out_dir) / DB_NAME
        if not _exists(path):
            raise CampaignStoreError(f"{path}: no results database (run `twin campaign CONFIG --out {out_dir}` first)")
        uri = f"file:{quote(str(path))}?mode=ro"
        wal, shm = Path(f"{path}-wal"), Path(f"{path}-shm")
        try:
            pending = wal.exists() and wal.stat().st_size > 0
        except OSError:
            pending = True
        if not _writable(path.parent) and pending and not shm.exists():
            raise CampaignStoreError(
                f"{path}: cannot read it in a read-only directory: its write-ahead log ({wal.name}) holds runs "
                f"not yet in the database, and SQLite needs to create {shm.name} to read them; copy the directory "
                f"somewhere writable and read the copy")
        try:
            conn = sqlite3.connect(uri, uri=True, timeout=30.0)
            try:
                conn.execute("SELECT count(*) FROM sqlite_master").fetchall()
            except sqlite3.Error:
                conn.close()
                raise
        except sqlite3.Error as exc:
            if pending or "not a database" in str(exc):
                raise CampaignStoreError(f"{path}: cannot read it: {_sqlite_why(path, exc)}") from None
            # no pending log (the writer ended): read the database file alone, without -shm
            # (a read-only directory, or a full disk where -shm cannot grow)
            conn = sqlite3.connect(uri + "&immutable=1", uri=True, timeout=30.0)
        conn.row_factory = sqlite3.Row
        store = cls(path, conn)
        meta = store._checked_meta()
        store._index = run_index(meta, path)
        return store

    def _checked_meta(self, refused_suffix: str = "") -> dict:
        """The store's meta, once the file has shown it is a campaign store of a known format with a
        whole meta table (:func:`run_index`); else the store is closed and the error names the file
        (``refused_suffix`` appended)."""
        try:
            raw = dict(self.conn.execute("SELECT key, value FROM meta").fetchall())
            self.conn.execute("SELECT run_id, status, summary_json FROM runs LIMIT 1").fetchall()
            meta = self.meta()
        except sqlite3.DatabaseError as exc:
            self.close()
            raise CampaignStoreError(f"{self.path}: {_sqlite_why(self.path, exc)}{refused_suffix}") from None
        try:
            _check_format(self.path, raw.get("store_format"))
            run_index(meta, self.path)
        except CampaignStoreError:
            self.close()
            raise
        return meta

    def close(self) -> None:
        self.conn.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)         # releases the lock
            self._lock_fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- reading ---------------------------------------------------------------------------
    def meta(self) -> dict:
        out = {}
        for k, v in self._query("SELECT key, value FROM meta"):
            try:
                out[k] = json.loads(v)
            except (TypeError, ValueError):
                out[k] = v
        return out

    @property
    def index(self) -> dict:
        """{run_id: (seq, pose, difficulty, method, sample, experiment)} the rows are checked against."""
        if self._index is None:
            self._index = run_index(self.meta(), self.path)
        return self._index

    def _sort(self):
        """(whole rows by status, [(run_id, why)] of the rows that cannot be trusted), read once
        (again after a write)."""
        if self._sorted is None:
            good: dict = {"done": [], "error": []}
            bad = []
            for r in self._query("SELECT * FROM runs ORDER BY seq, run_id"):
                row = {c: None for c, _ in ADDED_COLUMNS} | dict(r)
                why = _row_problem(row, self.index, self.summary)
                if why is None:
                    good[row["status"]].append(row)
                else:
                    bad.append((row["run_id"] if isinstance(row["run_id"], str) else repr(row["run_id"]), why))
            self._sorted = (good, bad)
        return self._sorted

    def done_ids(self) -> set[str]:
        """The runs whose 'done' rows are whole (:meth:`invalid_rows` are not among them)."""
        return {r["run_id"] for r in self._sort()[0]["done"]}

    def invalid_rows(self) -> list[tuple[str, str]]:
        """[(run_id, why)] of the rows that cannot be trusted: a column of the wrong type or out of
        range, an identity that disagrees with the run order, a summary that disagrees with the
        columns (run again on --resume, left out of tables)."""
        return list(self._sort()[1])

    def rows(self, status: str | None = "done") -> list[dict]:
        """The whole rows of a status ('done', 'error'; None: both), in run order."""
        good = self._sort()[0]
        if status is None:
            return sorted(good["done"] + good["error"], key=lambda r: r["seq"])
        return list(good.get(status, []))

    def _query(self, q: str, args=()):
        try:
            return self.conn.execute(q, args).fetchall()
        except sqlite3.DatabaseError as exc:
            raise CampaignStoreError(f"{self.path}: {_sqlite_why(self.path, exc)}") from None

    def count(self, status: str = "done") -> int:
        return len(self.rows(status))

    # -- writing (the campaign's parent process only) ----------------------------------------
    def record_done(self, run_id: str, seq: int, pose: int, difficulty: str, method: str, summary: RunSummary,
                    sample: int | None = None, experiment: str | None = None, unknowns: dict | None = None) -> None:
        """Commit one finished run (one transaction); ``sample``, ``experiment``, ``unknowns``: an
        ensemble's run."""
        fe, ie = summary.final_error, summary.initial_error
        row = dict(
            run_id=run_id, seq=seq, pose=pose, difficulty=difficulty, method=method, status="done",
            outcome=summary.outcome, cs=int(bool(summary.converged)),
            tl_m=summary.trajectory_length_m, ta_m2=summary.trajectory_area_m2,
            cn_mean=summary.condition_number_mean, cn_start=summary.condition_number_start,
            iterations=summary.iterations, final_t_mm=fe.t_norm_mm, final_r_deg=fe.r_norm_deg,
            initial_t_mm=None if ie is None else ie.t_norm_mm, initial_r_deg=None if ie is None else ie.r_norm_deg,
            wall_time_s=summary.wall_time_s, finished_at=_now(),
            summary_json=json.dumps(summary.to_dict(), default=json_default, allow_nan=True), error=None,
            violation_kind=None if summary.violation is None else summary.violation.kind,
            **_ensemble_columns(sample, experiment, unknowns),
        )
        self._write(row)

    @staticmethod
    def summary(row) -> RunSummary:
        """The RunSummary of a 'done' row (RecordError if its summary does not follow the schema)."""
        if row["summary_json"] is None:
            raise RecordError("no summary")
        return RunSummary.from_dict(json.loads(row["summary_json"]))

    def record_error(self, run_id: str, seq: int, pose: int, difficulty: str, method: str, error: str,
                     sample: int | None = None, experiment: str | None = None, unknowns: dict | None = None) -> None:
        """Commit a run that raised; ``--resume`` runs it again."""
        self._write(dict(run_id=run_id, seq=seq, pose=pose, difficulty=difficulty, method=method, status="error",
                         finished_at=_now(), error=error, **_ensemble_columns(sample, experiment, unknowns)))

    def _write(self, row: dict) -> None:
        self._sorted = None
        cols = [c for c in RUN_COLUMNS if c in row]
        try:
            with self.conn:
                self.conn.execute("BEGIN IMMEDIATE")
                self.conn.execute(f"INSERT OR REPLACE INTO runs({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                                  [row[c] for c in cols])
        except sqlite3.Error as exc:
            raise CampaignStoreError(f"{self.path}: cannot record run {row['run_id']}: {_sqlite_why(self.path, exc)} (the runs recorded so "
                                     f"far are kept; continue with --resume)") from None
