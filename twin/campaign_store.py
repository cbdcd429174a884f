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
                      the unknowns per experiment).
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
same directory is refused. ``--resume`` trusts a 'done' row only when it is whole (its summary
parses as a RunSummary and agrees with its metric columns): other rows are run again. A file that
is not a campaign database (corrupt, truncated, a directory) is refused with one line and never
written over.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import sqlite3
import time
from pathlib import Path

from twin.records import RecordError, RunSummary
from twin.validate import InputError
from twin.rundir import json_default

DB_NAME = "results.sqlite"
LOCK_NAME = ".campaign.lock"
#: The store's format: 2 added violation_kind, sample, experiment and unknowns_json to runs.
STORE_FORMAT = 2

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
        raise CampaignStoreError(f"{path}: cannot lock the results directory: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise CampaignStoreError(f"{out_dir}: another campaign is writing this directory ({holder}): wait for it to "
                                 f"end, or choose another --out directory") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} since {time.strftime('%Y-%m-%dT%H:%M:%S')}".encode(), 0)
    return fd


def _check_file(path: Path) -> None:
    if path.exists() and not path.is_file():
        raise CampaignStoreError(f"{path}: not a campaign results database (it is not a regular file)")


def _row_problem(row, summary_reader) -> str | None:
    """Why a 'done' row cannot be trusted, or None."""
    try:
        s = summary_reader(row)
    except (RecordError, ValueError, TypeError) as exc:
        return f"its summary does not follow the schema ({str(exc)[:120]})"
    checks = {"outcome": s.outcome, "cs": int(bool(s.converged)), "iterations": s.iterations,
              "tl_m": s.trajectory_length_m, "ta_m2": s.trajectory_area_m2}
    for col, want in checks.items():
        got = row[col]
        if got is None or (isinstance(want, float) and not (math.isfinite(got) and abs(got - want) <= 1e-9 * max(1, abs(want))))\
                or (not isinstance(want, float) and got != want):
            return f"column {col} ({got!r}) disagrees with its summary ({want!r})"
    return None


def _format_of(meta: dict) -> int:
    try:
        return int(meta.get("store_format", 1))
    except (TypeError, ValueError):
        return -1


def _check_format(path: Path, meta: dict) -> None:
    f = _format_of(meta)
    if not 1 <= f <= STORE_FORMAT:
        raise CampaignStoreError(f"{path}: a results database of store format {meta.get('store_format')!r}; this twin "
                                 f"reads formats 1..{STORE_FORMAT} (use the twin that made it)")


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


class CampaignStore:
    """The results database of one campaign directory.

    Use :meth:`create` for a new campaign, :meth:`resume` to continue one and :meth:`open_read`
    for reading (``twin table``).
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, lock_fd: int | None = None):
        self.path = Path(path)
        self.conn = conn
        self._lock_fd = lock_fd

    # -- opening ---------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(str(path), timeout=30.0, isolation_level=None)  # explicit transactions
        conn.row_factory = sqlite3.Row
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: a committed row survives a process kill
        return conn

    @staticmethod
    def check_new(out_dir) -> None:
        """Raise if ``out_dir`` already holds a results database (a new campaign needs --resume or another --out)."""
        path = Path(out_dir) / DB_NAME
        _check_file(path)
        if path.exists():
            raise CampaignStoreError(
                f"{path} already exists: pass --resume to continue that campaign, or choose another --out directory")

    @classmethod
    def create(cls, out_dir, meta: dict) -> "CampaignStore":
        """A new ``out_dir/results.sqlite``; refuses if one exists (use :meth:`resume`)."""
        from twin.rundir import make_dir

        out_dir = make_dir(out_dir)
        path = out_dir / DB_NAME
        fd = _lock(out_dir)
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
        except BaseException:
            os.close(fd)
            raise
        return cls(path, conn, fd)

    @classmethod
    def resume(cls, out_dir, config_hash: str, update_meta: dict | None = None) -> "CampaignStore":
        """An existing ``out_dir/results.sqlite`` made by the same configuration (same hash)."""
        path = Path(out_dir) / DB_NAME
        _check_file(path)
        if not path.exists():
            raise CampaignStoreError(f"{path}: nothing to resume (no results database); run without --resume to start")
        fd = _lock(Path(out_dir))
        try:
            store = cls(path, cls._connect(path), fd)
        except sqlite3.DatabaseError as exc:
            os.close(fd)
            raise CampaignStoreError(f"{path}: not a campaign results database ({exc})") from None
        meta = store._checked_meta("; it is left as it is")
        theirs = meta.get("config_hash")
        if theirs != config_hash:
            src = meta.get("config_path", "?")
            store.close()
            raise CampaignStoreError(
                f"{path} was made by a different campaign configuration (its config hash {str(theirs)[:12]}… from "
                f"{src}; this one is {config_hash[:12]}…, which includes --width): resume with the same file and "
                f"options, or choose another --out directory")
        with store.conn:
            store.conn.execute("BEGIN")
            _add_columns(store.conn)
            for k, v in (update_meta or {}).items():
                store.conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                                   (k, v if isinstance(v, str) else json.dumps(v, default=json_default)))
        return store

    @classmethod
    def open_read(cls, out_dir) -> "CampaignStore":
        path = Path(out_dir) / DB_NAME
        _check_file(path)
        if not path.exists():
            raise CampaignStoreError(f"{path}: no results database (run `twin campaign CONFIG --out {out_dir}` first)")
        try:
            conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
        except sqlite3.DatabaseError as exc:
            raise CampaignStoreError(f"{path}: not a campaign results database ({exc})") from None
        conn.row_factory = sqlite3.Row
        store = cls(path, conn)
        store._checked_meta()
        return store

    def _checked_meta(self, refused_suffix: str = "") -> dict:
        """The store's meta, once the file has shown it is a campaign store of a readable format;
        else the store is closed and the error names the file (``refused_suffix`` appended)."""
        try:
            meta = self.meta()
            self.conn.execute("SELECT run_id, status, summary_json FROM runs LIMIT 1").fetchall()
        except sqlite3.DatabaseError as exc:
            self.close()
            raise CampaignStoreError(f"{self.path}: not a campaign results database ({exc}){refused_suffix}") from None
        try:
            _check_format(self.path, meta)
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
        for k, v in self.conn.execute("SELECT key, value FROM meta").fetchall():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out

    def done_ids(self) -> set[str]:
        """The runs whose 'done' rows are whole (:meth:`invalid_rows` are not among them)."""
        bad = {rid for rid, _ in self.invalid_rows()}
        return {r[0] for r in self._query("SELECT run_id FROM runs WHERE status = 'done'") if r[0] not in bad}

    def invalid_rows(self) -> list[tuple[str, str]]:
        """[(run_id, why)] of the 'done' rows that cannot be trusted (run again on --resume, left out of
        tables)."""
        return [(r["run_id"], why) for r in self._query("SELECT * FROM runs WHERE status = 'done' ORDER BY seq")
                if (why := _row_problem(r, self.summary)) is not None]

    def rows(self, status: str | None = "done") -> list[dict]:
        """Rows of a status ('done': the whole ones only), in run order."""
        q = "SELECT * FROM runs" + (" WHERE status = ?" if status else "") + " ORDER BY seq"
        rows = [{c: None for c, _ in ADDED_COLUMNS} | dict(r) for r in self._query(q, (status,) if status else ())]
        if status == "done":
            bad = {rid for rid, _ in self.invalid_rows()}
            rows = [r for r in rows if r["run_id"] not in bad]
        return rows

    def _query(self, q: str, args=()):
        try:
            return self.conn.execute(q, args).fetchall()
        except sqlite3.DatabaseError as exc:
            raise CampaignStoreError(f"{self.path}: not a campaign results database ({exc})") from None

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
        cols = [c for c in RUN_COLUMNS if c in row]
        try:
            with self.conn:
                self.conn.execute("BEGIN IMMEDIATE")
                self.conn.execute(f"INSERT OR REPLACE INTO runs({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                                  [row[c] for c in cols])
        except sqlite3.Error as exc:
            raise CampaignStoreError(f"{self.path}: cannot record run {row['run_id']}: {exc} (the runs recorded so "
                                     f"far are kept; continue with --resume)") from None
