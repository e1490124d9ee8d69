"""The run store: SQLite index of runs, batches, models and datasets under the data directory.

One file, ``<data_dir>/piezolab.sqlite3`` (WAL journal, so readers never wait on the worker
threads that write). The backend is its only writer. Opening the store after a restart
marks the runs that were running as ``interrupted``; queued runs stay queued and the
manager takes them up again, in order.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any, Iterator

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    seq       INTEGER PRIMARY KEY AUTOINCREMENT,   -- submission order: the FIFO order of a stage's queue
    id        TEXT NOT NULL UNIQUE,
    kind      TEXT NOT NULL,
    stage     TEXT NOT NULL,
    name      TEXT NOT NULL DEFAULT '',
    status    TEXT NOT NULL,
    progress  REAL NOT NULL DEFAULT 0,
    message   TEXT NOT NULL DEFAULT '',
    reason    TEXT,
    spec      TEXT NOT NULL,
    result    TEXT NOT NULL DEFAULT '{}',          -- metrics, models, datasets, summary (JSON)
    batch     TEXT,
    ref       TEXT,
    created   REAL NOT NULL,
    started   REAL,
    finished  REAL,
    samples   INTEGER NOT NULL DEFAULT 0,
    log       TEXT                                 -- path of the MCAP file, relative to the data directory
);
CREATE INDEX IF NOT EXISTS runs_by_stage ON runs (stage, status);
CREATE INDEX IF NOT EXISTS runs_by_batch ON runs (batch);
CREATE TABLE IF NOT EXISTS batches (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL,
    description TEXT NOT NULL DEFAULT '',
    created     REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS models (
    id      TEXT PRIMARY KEY,                      -- the identification job's id (= the REST model id)
    method  TEXT NOT NULL,
    run_id  TEXT,                                  -- the identification run that produced it, if any
    axis    TEXT,
    name    TEXT NOT NULL DEFAULT '',
    created REAL NOT NULL,
    model_ref TEXT,                                -- the ident service's id of the stored model, once ready
    stage   TEXT,                                  -- the stage its records were played on (null: unknown, e.g. a CSV)
    plant   TEXT                                   -- that stage's plant, when it is simulated
);
CREATE TABLE IF NOT EXISTS datasets (
    id      TEXT PRIMARY KEY,
    name    TEXT NOT NULL DEFAULT '',
    run_id  TEXT,
    axis    TEXT,
    role    TEXT,                                  -- degenerate, sweep, validation, heldout, extra.N
    samples INTEGER NOT NULL,
    fs      REAL NOT NULL,
    created REAL NOT NULL
);
"""

_RUN_COLUMNS = ("id", "kind", "stage", "name", "status", "progress", "message", "reason", "spec", "result", "batch",
                "ref", "created", "started", "finished", "samples", "log")
_UPDATABLE = {"status", "progress", "message", "reason", "result", "started", "finished", "samples", "log"}
# Columns added after the first release of the schema (CREATE TABLE IF NOT EXISTS keeps old tables as they were).
_ADDED_COLUMNS = {"models": (("stage", "TEXT"), ("plant", "TEXT"))}
INTERRUPTED_REASON = "the backend stopped while the run was running"


class RunStore:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(SCHEMA)
        self._add_missing_columns()
        self.interrupted = self._interrupt_running()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _add_missing_columns(self) -> None:
        """A store written by an older version lacks the newer columns: add them (null for old rows)."""
        with self._lock:
            for table, columns in _ADDED_COLUMNS.items():
                have = {row["name"] for row in self._db.execute(f"PRAGMA table_info({table})")}
                for name, sql_type in columns:
                    if name not in have:
                        self._db.execute(f"ALTER TABLE {table} ADD COLUMN {name} {sql_type}")

    def _interrupt_running(self) -> list[str]:
        with self._lock:
            ids = [row["id"] for row in self._db.execute("SELECT id FROM runs WHERE status = 'running'")]
            self._db.execute("UPDATE runs SET status = 'interrupted', reason = ?, finished = ? WHERE status = 'running'",
                             (INTERRUPTED_REASON, time.time()))
        return ids

    # -- runs ---------------------------------------------------------------------------
    def add_run(self, run: dict[str, Any]) -> None:
        row = {**run, "spec": json.dumps(run["spec"]), "result": json.dumps(run.get("result") or {})}
        names = [name for name in _RUN_COLUMNS if name in row]
        with self._lock:
            self._db.execute(f"INSERT INTO runs ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})",
                             [row[name] for name in names])

    def update_run(self, run_id: str, **fields: Any) -> None:
        unknown = set(fields) - _UPDATABLE
        if unknown:
            raise ValueError(f"run fields {sorted(unknown)} cannot be updated")
        if "result" in fields:
            fields["result"] = json.dumps(fields["result"])
        with self._lock:
            self._db.execute(f"UPDATE runs SET {', '.join(f'{name} = ?' for name in fields)} WHERE id = ?",
                             [*fields.values(), run_id])

    def run(self, run_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return _run(row) if row else None

    def runs(self, *, status: str | None = None, kind: str | None = None, stage: str | None = None,
             batch: str | None = None, oldest_first: bool = False, limit: int | None = None) -> list[dict[str, Any]]:
        where, args = [], []
        for column, value in (("status", status), ("kind", kind), ("stage", stage), ("batch", batch)):
            if value is not None:
                where.append(f"{column} = ?")
                args.append(value)
        sql = "SELECT * FROM runs" + (f" WHERE {' AND '.join(where)}" if where else "")
        sql += " ORDER BY seq " + ("ASC" if oldest_first else "DESC")
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        with self._lock:
            return [_run(row) for row in self._db.execute(sql, args)]

    # -- batches ------------------------------------------------------------------------
    def add_batch(self, batch_id: str, name: str, description: str) -> float:
        created = time.time()
        with self._lock:
            self._db.execute("INSERT INTO batches (id, name, description, created) VALUES (?, ?, ?, ?)",
                             (batch_id, name, description, created))
        return created

    def batch(self, batch_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM batches WHERE id = ?", (batch_id,)).fetchone()
        return dict(row) if row else None

    def batches(self) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(row) for row in self._db.execute("SELECT * FROM batches ORDER BY created DESC")]

    def batch_run_by_ref(self, batch_id: str, ref: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM runs WHERE batch = ? AND ref = ?", (batch_id, ref)).fetchone()
        return _run(row) if row else None

    # -- models and datasets ------------------------------------------------------------
    def add_model(self, model_id: str, method: str, *, run_id: str | None = None, axis: str | None = None,
                  name: str = "", stage: str | None = None, plant: str | None = None) -> None:
        """Remember a model job and where its records came from (stage, axis, plant, source run)."""
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO models (id, method, run_id, axis, name, created, stage, plant) "
                             "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                             (model_id, method, run_id, axis, name, time.time(), stage, plant))

    def set_model_ref(self, model_id: str, model_ref: str) -> None:
        """The ident service keeps jobs in memory but models on disk: remember which model a job made."""
        with self._lock:
            self._db.execute("UPDATE models SET model_ref = ? WHERE id = ?", (model_ref, model_id))

    def model(self, model_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM models WHERE id = ?", (model_id,)).fetchone()
        return dict(row) if row else None

    def models(self) -> Iterator[dict[str, Any]]:
        with self._lock:
            rows = [dict(row) for row in self._db.execute("SELECT * FROM models ORDER BY created DESC")]
        return iter(rows)

    def add_dataset(self, dataset_id: str, *, name: str, samples: int, fs: float, run_id: str | None = None,
                    axis: str | None = None, role: str | None = None) -> None:
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO datasets (id, name, run_id, axis, role, samples, fs, created) "
                             "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                             (dataset_id, name, run_id, axis, role, samples, fs, time.time()))

    def datasets(self) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(row) for row in self._db.execute("SELECT * FROM datasets ORDER BY created DESC")]


def _run(row: sqlite3.Row) -> dict[str, Any]:
    run = {name: row[name] for name in _RUN_COLUMNS}
    run["spec"] = json.loads(run["spec"])
    run["result"] = json.loads(run["result"])
    return run
