"""The tracking store: one sqlite3 file with runs, params, metrics, artifacts and lineage.

Standard library only. WAL journal, a busy timeout and ``BEGIN IMMEDIATE`` write transactions
make it safe for several processes writing at once (the pipeline runner and a CLI command, two
CLI commands in two shells). The schema carries a version (``PRAGMA user_version``) and is
brought forward by the ordered ``MIGRATIONS`` on open.

>>> st = Store()                                  # $PHEVCAL_DB or artifacts/phevcal.db
>>> with st.run("ingest", params={"rate_hz": 10}, argv=sys.argv) as run_id:
...     st.log_metric(run_id, "rows", 12345)
...     st.log_artifact(run_id, "dataset", "artifacts/datasets/camry/v1", sha)
...     st.add_lineage(run_id, artifact_sha256=src_sha, path="logs/udds.txt", kind="source")
# -> finished on success, failed on an exception, interrupted on KeyboardInterrupt.

A run id is an ``int``; every method also accepts it as a string (``"12"``).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import json
import math
import os
import socket
import sqlite3
import subprocess
import time
from pathlib import Path

from phevcal.errors import PhevcalError
from phevcal.paths import default_db_path

STATUSES = ("running", "finished", "failed", "interrupted")

# Each entry brings the schema from version i to i+1. Append; never edit a released entry.
MIGRATIONS: list[str] = [
    # v1: runs, params (as JSON on the run), metrics, artifacts, lineage
    """
    CREATE TABLE runs (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        stage TEXT NOT NULL,
        argv TEXT NOT NULL DEFAULT '[]',
        params TEXT NOT NULL DEFAULT '{}',
        input_hash TEXT,
        status TEXT NOT NULL CHECK (status IN ('running','finished','failed','interrupted')),
        started_at TEXT NOT NULL,
        ended_at TEXT,
        git_rev TEXT,
        host TEXT,
        pid INTEGER,
        error TEXT
    );
    CREATE INDEX runs_stage_input ON runs(stage, input_hash, status);
    CREATE TABLE metrics (
        run_id INTEGER NOT NULL REFERENCES runs(id),
        key TEXT NOT NULL,
        value REAL,
        step INTEGER,
        logged_at TEXT NOT NULL
    );
    CREATE INDEX metrics_run ON metrics(run_id, key);
    CREATE TABLE artifacts (
        run_id INTEGER NOT NULL REFERENCES runs(id),
        kind TEXT NOT NULL,
        path TEXT NOT NULL,
        sha256 TEXT,
        logged_at TEXT NOT NULL
    );
    CREATE INDEX artifacts_run ON artifacts(run_id);
    CREATE INDEX artifacts_sha ON artifacts(sha256);
    CREATE TABLE lineage (
        run_id INTEGER NOT NULL REFERENCES runs(id),
        artifact_sha256 TEXT,
        path TEXT,
        kind TEXT,
        logged_at TEXT NOT NULL
    );
    CREATE INDEX lineage_run ON lineage(run_id);
    CREATE INDEX lineage_sha ON lineage(artifact_sha256);
    """,
]
SCHEMA_VERSION = len(MIGRATIONS)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="microseconds")


@functools.lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The git revision of the phevcal source tree (``+dirty`` when it has changes), or None."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5)
        if rev.returncode != 0:
            return None
        out = rev.stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
        if dirty.returncode == 0 and dirty.stdout.strip():
            out += "+dirty"
        return out
    except (OSError, subprocess.SubprocessError):
        return None


def _rid(run) -> int:
    if isinstance(run, dict):
        run = run["id"]
    try:
        return int(run)
    except (TypeError, ValueError):
        raise PhevcalError(f"'{run}' is not a run id", fix="use a number from 'phevcal runs list'") from None


class Store:
    """The sqlite3 tracking store. ``db_path=None`` means ``phevcal.paths.default_db_path()``.

    ``create=False`` opens an existing store only (raises PhevcalError if there is none);
    read-only commands use :func:`open_existing` so that listing never creates a file.
    """

    BUSY_TIMEOUT_S = 60.0

    def __init__(self, db_path=None, *, create: bool = True):
        self.path = Path(db_path) if db_path is not None else default_db_path()
        if not self.path.exists():
            if not create:
                raise PhevcalError("no tracking store here", file=self.path,
                                   fix="run a stage first, or pass --db / set PHEVCAL_DB")
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._con = sqlite3.connect(str(self.path), timeout=self.BUSY_TIMEOUT_S,
                                        isolation_level=None, check_same_thread=False)
        except sqlite3.Error as e:
            raise PhevcalError(f"cannot open the tracking store: {e}", file=self.path,
                               fix="check the path given by --db / PHEVCAL_DB") from None
        self._con.row_factory = sqlite3.Row
        try:
            self._con.execute(f"PRAGMA busy_timeout = {int(self.BUSY_TIMEOUT_S * 1000)}")
            self._set_wal()
            self._con.execute("PRAGMA foreign_keys = ON")
            self._migrate()
        except sqlite3.DatabaseError as e:
            self._con.close()
            raise PhevcalError(f"not a phevcal tracking store ({e})", file=self.path,
                               fix="point --db / PHEVCAL_DB at a phevcal .db file, or a new path") from None

    # ------------------------------------------------------------------ plumbing
    def _set_wal(self):
        for attempt in range(50):
            try:
                mode = self._con.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                if str(mode).lower() == "wal":
                    return
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) and "busy" not in str(e):
                    raise
            time.sleep(0.05 * (attempt + 1))
        raise PhevcalError("could not switch the tracking store to WAL mode", file=self.path,
                           fix="check that the file is on a local file system")

    @contextlib.contextmanager
    def _tx(self):
        """A write transaction taken up front (BEGIN IMMEDIATE), so writers queue, never deadlock."""
        self._con.execute("BEGIN IMMEDIATE")
        try:
            yield self._con
        except BaseException:
            self._con.execute("ROLLBACK")
            raise
        else:
            self._con.execute("COMMIT")

    def _migrate(self):
        with self._tx() as con:
            ver = con.execute("PRAGMA user_version").fetchone()[0]
            if ver > SCHEMA_VERSION:
                raise PhevcalError(f"tracking store schema v{ver} is newer than this phevcal (v{SCHEMA_VERSION})",
                                   file=self.path, fix="upgrade phevcal, or use another --db")
            for i in range(ver, SCHEMA_VERSION):
                for stmt in MIGRATIONS[i].split(";"):
                    if stmt.strip():
                        con.execute(stmt)
                con.execute(f"PRAGMA user_version = {i + 1}")

    @property
    def schema_version(self) -> int:
        return self._con.execute("PRAGMA user_version").fetchone()[0]

    def close(self):
        with contextlib.suppress(Exception):
            self._con.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ writes
    def start_run(self, stage: str, params: dict | None = None, argv=None, *,
                  input_hash: str | None = None) -> int:
        """Record a new run (status ``running``) and return its id."""
        argv = list(argv) if argv is not None else []
        with self._tx() as con:
            cur = con.execute(
                "INSERT INTO runs(stage, argv, params, input_hash, status, started_at, git_rev, host, pid)"
                " VALUES (?,?,?,?,?,?,?,?,?)",
                (stage, json.dumps([str(a) for a in argv]), json.dumps(params or {}, sort_keys=True, default=str),
                 input_hash, "running", _now(), git_revision(), socket.gethostname(), os.getpid()))
            return int(cur.lastrowid)

    def log_params(self, run, params: dict) -> None:
        """Merge ``params`` into the run's params (JSON)."""
        rid = _rid(run)
        with self._tx() as con:
            row = con.execute("SELECT params FROM runs WHERE id=?", (rid,)).fetchone()
            if row is None:
                raise PhevcalError(f"no run {rid} in the tracking store", file=self.path)
            cur = json.loads(row["params"])
            cur.update(params)
            con.execute("UPDATE runs SET params=? WHERE id=?", (json.dumps(cur, sort_keys=True, default=str), rid))

    def set_input_hash(self, run, input_hash: str) -> None:
        with self._tx() as con:
            con.execute("UPDATE runs SET input_hash=? WHERE id=?", (input_hash, _rid(run)))

    def log_metric(self, run, key: str, value, step: int | None = None) -> None:
        v = None if value is None else float(value)
        if v is not None and not math.isfinite(v):
            v = None
        with self._tx() as con:
            con.execute("INSERT INTO metrics(run_id, key, value, step, logged_at) VALUES (?,?,?,?,?)",
                        (_rid(run), key, v, step, _now()))

    def log_metrics(self, run, metrics: dict, step: int | None = None) -> None:
        rid, now = _rid(run), _now()
        rows = []
        for k, v in metrics.items():
            v = None if v is None else float(v)
            rows.append((rid, k, v if v is None or math.isfinite(v) else None, step, now))
        with self._tx() as con:
            con.executemany("INSERT INTO metrics(run_id, key, value, step, logged_at) VALUES (?,?,?,?,?)", rows)

    def log_artifact(self, run, kind: str, path, sha256: str | None = None) -> None:
        """Record an artifact the run wrote (kind: dataset, plant, agent, report, ...)."""
        with self._tx() as con:
            con.execute("INSERT INTO artifacts(run_id, kind, path, sha256, logged_at) VALUES (?,?,?,?,?)",
                        (_rid(run), kind, str(path), sha256, _now()))

    def add_lineage(self, run, artifact_sha256: str | None = None, path=None, kind: str | None = None) -> None:
        """Record that the run read an artifact (identified by its sha256 and/or path)."""
        if artifact_sha256 is None and path is None:
            raise ValueError("add_lineage needs artifact_sha256 or path")
        with self._tx() as con:
            con.execute("INSERT INTO lineage(run_id, artifact_sha256, path, kind, logged_at) VALUES (?,?,?,?,?)",
                        (_rid(run), artifact_sha256, None if path is None else str(path), kind, _now()))

    def finish_run(self, run, status: str = "finished", error: str | None = None) -> None:
        if status not in STATUSES or status == "running":
            raise ValueError(f"status must be one of finished/failed/interrupted, not {status!r}")
        with self._tx() as con:
            con.execute("UPDATE runs SET status=?, ended_at=?, error=? WHERE id=?",
                        (status, _now(), error, _rid(run)))

    @contextlib.contextmanager
    def run(self, stage: str, params: dict | None = None, argv=None, *, input_hash: str | None = None):
        """Start a run; finish it, or mark it ``failed`` on an exception / ``interrupted`` on Ctrl-C."""
        rid = self.start_run(stage, params, argv, input_hash=input_hash)
        try:
            yield rid
        except KeyboardInterrupt:
            self.finish_run(rid, "interrupted", error="KeyboardInterrupt")
            raise
        except BaseException as e:
            self.finish_run(rid, "failed", error=f"{type(e).__name__}: {e}"[:2000])
            raise
        else:
            self.finish_run(rid, "finished")

    def record_run(self, stage: str, *, params: dict | None = None, argv=None, input_hash=None,
                   started_at: str | None = None, status: str = "finished", metrics: dict | None = None,
                   artifacts=(), lineage=(), error: str | None = None) -> int:
        """Record a whole run in one transaction (for stages that validate everything first, like
        ingest, so that a rejected input leaves the store untouched).

        ``artifacts``: iterable of ``(kind, path, sha256)``; ``lineage``: ``(sha256, path, kind)``.
        """
        if status not in STATUSES or status == "running":
            raise ValueError(f"status must be one of finished/failed/interrupted, not {status!r}")
        now = _now()
        with self._tx() as con:
            cur = con.execute(
                "INSERT INTO runs(stage, argv, params, input_hash, status, started_at, ended_at, git_rev, host, pid,"
                " error) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (stage, json.dumps([str(a) for a in (argv or [])]),
                 json.dumps(params or {}, sort_keys=True, default=str), input_hash, status,
                 started_at or now, now, git_revision(), socket.gethostname(), os.getpid(), error))
            rid = int(cur.lastrowid)
            for k, v in (metrics or {}).items():
                v = None if v is None else float(v)
                con.execute("INSERT INTO metrics(run_id, key, value, step, logged_at) VALUES (?,?,?,?,?)",
                            (rid, k, v if v is None or math.isfinite(v) else None, None, now))
            for kind, path, sha in artifacts:
                con.execute("INSERT INTO artifacts(run_id, kind, path, sha256, logged_at) VALUES (?,?,?,?,?)",
                            (rid, kind, str(path), sha, now))
            for sha, path, kind in lineage:
                con.execute("INSERT INTO lineage(run_id, artifact_sha256, path, kind, logged_at) VALUES (?,?,?,?,?)",
                            (rid, sha, None if path is None else str(path), kind, now))
            return rid

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _run_row(row) -> dict:
        d = dict(row)
        d["argv"] = json.loads(d["argv"])
        d["params"] = json.loads(d["params"])
        return d

    def list_runs(self, stage: str | None = None, status: str | None = None, limit: int | None = None) -> list[dict]:
        """Runs, newest first (id descending)."""
        q, args = "SELECT * FROM runs", []
        conds = []
        if stage:
            conds.append("stage=?")
            args.append(stage)
        if status:
            conds.append("status=?")
            args.append(status)
        if conds:
            q += " WHERE " + " AND ".join(conds)
        q += " ORDER BY id DESC"
        if limit:
            q += " LIMIT ?"
            args.append(int(limit))
        return [self._run_row(r) for r in self._con.execute(q, args).fetchall()]

    def get_run(self, run) -> dict:
        """One run with its ``metrics``, ``artifacts`` and ``lineage``; PhevcalError if unknown."""
        rid = _rid(run)
        row = self._con.execute("SELECT * FROM runs WHERE id=?", (rid,)).fetchone()
        if row is None:
            raise PhevcalError(f"no run {rid} in the tracking store", file=self.path,
                               fix="see 'phevcal runs list' for the run ids")
        d = self._run_row(row)
        d["metrics"] = [dict(r) for r in self._con.execute(
            "SELECT key, value, step, logged_at FROM metrics WHERE run_id=? ORDER BY rowid", (rid,))]
        d["artifacts"] = [dict(r) for r in self._con.execute(
            "SELECT kind, path, sha256, logged_at FROM artifacts WHERE run_id=? ORDER BY rowid", (rid,))]
        d["lineage"] = [dict(r) for r in self._con.execute(
            "SELECT artifact_sha256, path, kind, logged_at FROM lineage WHERE run_id=? ORDER BY rowid", (rid,))]
        return d

    def find_finished(self, stage: str, input_hash: str) -> dict | None:
        """The newest finished run of ``stage`` with this ``input_hash`` (with artifacts), or None."""
        row = self._con.execute(
            "SELECT id FROM runs WHERE stage=? AND input_hash=? AND status='finished' ORDER BY id DESC LIMIT 1",
            (stage, input_hash)).fetchone()
        return None if row is None else self.get_run(row["id"])

    def artifacts(self, kind: str | None = None) -> list[dict]:
        q = "SELECT run_id, kind, path, sha256, logged_at FROM artifacts"
        args = []
        if kind:
            q += " WHERE kind=?"
            args.append(kind)
        return [dict(r) for r in self._con.execute(q + " ORDER BY rowid", args)]

    def runs_reading(self, artifact_sha256: str) -> list[int]:
        """Ids of runs that read the artifact with this hash (downstream lineage)."""
        return [r[0] for r in self._con.execute(
            "SELECT DISTINCT run_id FROM lineage WHERE artifact_sha256=? ORDER BY run_id", (artifact_sha256,))]


def open_existing(db_path=None) -> Store | None:
    """The store at ``db_path`` if the file exists, else None (listing commands never create one)."""
    p = Path(db_path) if db_path is not None else default_db_path()
    return Store(p, create=False) if p.exists() else None
