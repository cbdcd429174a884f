"""A campaign's results on disk: ``DIR/results.sqlite`` (SQLite, WAL mode).

Tables:
    meta(key PRIMARY KEY, value)
        config_hash   sha256 of everything that determines the runs (see
                      :func:`twin.apps.campaign.config_hash`); a directory made by another
                      configuration is refused.
        config_json   the normalised campaign configuration (for ``twin table``: methods,
                      difficulties, the paper's Table I values).
        config_path, name, n_runs, run_order (JSON list of run ids), created_at, twin_version.
    runs(run_id PRIMARY KEY, seq, pose, difficulty, method, status, outcome, cs, tl_m, ta_m2,
         cn_mean, cn_start, iterations, final_t_mm, final_r_deg, initial_t_mm, initial_r_deg,
         wall_time_s, finished_at, summary_json, error)
        status 'done'   the run finished (any servo outcome but 'interrupted'); its full
                        summary.json is in summary_json and the metric columns are filled.
        status 'error'  the run raised (the message is in ``error``); ``--resume`` runs it again.

Only the campaign's parent process writes, one transaction per finished run, so a campaign killed
at any moment keeps every run already finished and never holds a half-written row. Interrupted
runs are never written: they are simply not finished, and ``--resume`` runs them again.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from twin.records import RunSummary
from twin.validate import InputError
from twin.rundir import json_default

DB_NAME = "results.sqlite"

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
    error         TEXT
);
"""

RUN_COLUMNS = ("run_id", "seq", "pose", "difficulty", "method", "status", "outcome", "cs", "tl_m", "ta_m2", "cn_mean",
               "cn_start", "iterations", "final_t_mm", "final_r_deg", "initial_t_mm", "initial_r_deg", "wall_time_s",
               "finished_at", "summary_json", "error")
#: the columns that depend only on the run (not on when or how fast it ran): equal across repeats.
METRIC_COLUMNS = ("run_id", "status", "outcome", "cs", "tl_m", "ta_m2", "cn_mean", "cn_start", "iterations",
                  "final_t_mm", "final_r_deg", "initial_t_mm", "initial_r_deg")


class CampaignStoreError(InputError):
    """The results directory cannot be used as asked (exists without --resume, other config...)."""



def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


class CampaignStore:
    """The results database of one campaign directory.

    Use :meth:`create` for a new campaign, :meth:`resume` to continue one and :meth:`open_read`
    for reading (``twin table``).
    """

    def __init__(self, path: Path, conn: sqlite3.Connection):
        self.path = Path(path)
        self.conn = conn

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
        if path.exists():
            raise CampaignStoreError(
                f"{path} already exists: pass --resume to continue that campaign, or choose another --out directory")

    @classmethod
    def create(cls, out_dir, meta: dict) -> "CampaignStore":
        """A new ``out_dir/results.sqlite``; refuses if one exists (use :meth:`resume`)."""
        out_dir = Path(out_dir)
        path = out_dir / DB_NAME
        cls.check_new(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        conn = cls._connect(path)
        conn.executescript(_SCHEMA)
        with conn:
            conn.execute("BEGIN")
            for k, v in meta.items():
                conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                             (k, v if isinstance(v, str) else json.dumps(v, default=json_default)))
            conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('created_at', ?)", (_now(),))
        return cls(path, conn)

    @classmethod
    def resume(cls, out_dir, config_hash: str, update_meta: dict | None = None) -> "CampaignStore":
        """An existing ``out_dir/results.sqlite`` made by the same configuration (same hash)."""
        path = Path(out_dir) / DB_NAME
        if not path.exists():
            raise CampaignStoreError(f"{path}: nothing to resume (no results database); run without --resume to start")
        store = cls(path, cls._connect(path))
        try:
            theirs = store.meta().get("config_hash")
        except sqlite3.DatabaseError as exc:
            store.close()
            raise CampaignStoreError(f"{path}: not a campaign results database ({exc})") from None
        if theirs != config_hash:
            src = store.meta().get("config_path", "?")
            store.close()
            raise CampaignStoreError(
                f"{path} was made by a different campaign configuration (its config hash {str(theirs)[:12]}… from "
                f"{src}; this one is {config_hash[:12]}…, which includes --width): resume with the same file and "
                f"options, or choose another --out directory")
        if update_meta:
            with store.conn:
                store.conn.execute("BEGIN")
                for k, v in update_meta.items():
                    store.conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)",
                                       (k, v if isinstance(v, str) else json.dumps(v, default=json_default)))
        return store

    @classmethod
    def open_read(cls, out_dir) -> "CampaignStore":
        path = Path(out_dir) / DB_NAME
        if not path.exists():
            raise CampaignStoreError(f"{path}: no results database (run `twin campaign CONFIG --out {out_dir}` first)")
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
        conn.row_factory = sqlite3.Row
        store = cls(path, conn)
        try:
            store.meta()
        except sqlite3.DatabaseError as exc:
            store.close()
            raise CampaignStoreError(f"{path}: not a campaign results database ({exc})") from None
        return store

    def close(self) -> None:
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- reading ---------------------------------------------------------------------------
    def meta(self) -> dict:
        out = {}
        for k, v in self.conn.execute("SELECT key, value FROM meta"):
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out

    def done_ids(self) -> set[str]:
        return {r[0] for r in self.conn.execute("SELECT run_id FROM runs WHERE status = 'done'")}

    def rows(self, status: str | None = "done") -> list[dict]:
        q = "SELECT * FROM runs" + (" WHERE status = ?" if status else "") + " ORDER BY seq"
        return [dict(r) for r in self.conn.execute(q, (status,) if status else ())]

    def count(self, status: str = "done") -> int:
        return self.conn.execute("SELECT COUNT(*) FROM runs WHERE status = ?", (status,)).fetchone()[0]

    # -- writing (the campaign's parent process only) ----------------------------------------
    def record_done(self, run_id: str, seq: int, pose: int, difficulty: str, method: str, summary: RunSummary) -> None:
        """Commit one finished run (one transaction)."""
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
        )
        self._write(row)

    def summary(self, row: dict) -> RunSummary:
        """The RunSummary of a 'done' row (RecordError if its summary does not follow the schema)."""
        return RunSummary.from_dict(json.loads(row["summary_json"]))

    def record_error(self, run_id: str, seq: int, pose: int, difficulty: str, method: str, error: str) -> None:
        """Commit a run that raised; ``--resume`` runs it again."""
        self._write(dict(run_id=run_id, seq=seq, pose=pose, difficulty=difficulty, method=method, status="error",
                         finished_at=_now(), error=error))

    def _write(self, row: dict) -> None:
        cols = [c for c in RUN_COLUMNS if c in row]
        with self.conn:
            self.conn.execute("BEGIN IMMEDIATE")
            self.conn.execute(f"INSERT OR REPLACE INTO runs({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                              [row[c] for c in cols])
