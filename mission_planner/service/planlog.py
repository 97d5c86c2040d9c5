"""The plan log: every plan (its inputs, the formation, F) and every upload attempt, in SQLite.

The standard library's sqlite3 in WAL mode, so that `status` readers never block the daemon and a
crash loses at most the transaction in flight. One connection per log, guarded by a lock: the
daemon's threads share it. Upload attempts are written when they start and again when they end, so
that after a crash an attempt without an end is visible as such.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from protocol.messages import FormationPlan, decode, encode

__all__ = ["PlanLog", "UploadRecord"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS plans (
    plan_id     TEXT PRIMARY KEY,
    created_at  REAL NOT NULL,
    reason      TEXT NOT NULL,
    objective   REAL,
    executed    INTEGER NOT NULL,
    inputs      TEXT NOT NULL,
    plan        TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS uploads (
    upload_id   INTEGER PRIMARY KEY AUTOINCREMENT,
    plan_id     TEXT NOT NULL REFERENCES plans(plan_id),
    vessel      TEXT NOT NULL,
    attempt     INTEGER NOT NULL,
    started_at  REAL NOT NULL,
    ended_at    REAL,
    result      TEXT,
    detail      TEXT
);
CREATE INDEX IF NOT EXISTS uploads_by_plan ON uploads(plan_id, vessel);
"""


@dataclass(frozen=True)
class UploadRecord:
    """One upload attempt as logged; ``result`` is None while it is in flight."""

    upload_id: int
    plan_id: str
    vessel: str
    attempt: int
    started_at: float
    ended_at: float | None
    result: str | None
    detail: str | None


class PlanLog:
    """Append-only log of plans and uploads in one SQLite file (WAL mode)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)

    def close(self) -> None:
        """Close the database (idempotent)."""
        with self._lock:
            self._db.close()

    def record_plan(
        self, plan: FormationPlan, inputs: dict[str, object], *, executed: bool = True
    ) -> None:
        """Log a plan with the inputs it was computed from (estimates, vessel positions);
        ``executed`` is False for a dry run, which a restart does not resume."""
        with self._lock, self._db:
            self._db.execute(
                "INSERT INTO plans (plan_id, created_at, reason, objective, executed, inputs, plan) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    plan.plan_id,
                    time.time(),
                    plan.reason,
                    plan.objective,
                    int(executed),
                    json.dumps(inputs),
                    encode(plan).decode(),
                ),
            )

    def start_upload(self, plan_id: str, vessel: str, attempt: int) -> int:
        """Log that an upload attempt begins; returns its id for :meth:`end_upload`."""
        with self._lock, self._db:
            cursor = self._db.execute(
                "INSERT INTO uploads (plan_id, vessel, attempt, started_at) VALUES (?, ?, ?, ?)",
                (plan_id, vessel, attempt, time.time()),
            )
            return int(cursor.lastrowid)

    def end_upload(self, upload_id: int, result: str, detail: str = "") -> None:
        """Log how an upload attempt ended (``ok``, ``already_held``, or the cause of failure)."""
        with self._lock, self._db:
            self._db.execute(
                "UPDATE uploads SET ended_at = ?, result = ?, detail = ? WHERE upload_id = ?",
                (time.time(), result, detail, upload_id),
            )

    def last_plan(self) -> FormationPlan | None:
        """The most recent executed plan (not a dry run), or None."""
        with self._lock:
            row = self._db.execute(
                "SELECT plan FROM plans WHERE executed = 1 ORDER BY created_at DESC, rowid DESC LIMIT 1"
            ).fetchone()
        return None if row is None else decode(FormationPlan, row[0])

    def plans(self) -> list[FormationPlan]:
        """Every plan, oldest first."""
        with self._lock:
            rows = self._db.execute("SELECT plan FROM plans ORDER BY created_at, rowid").fetchall()
        return [decode(FormationPlan, row[0]) for row in rows]

    def uploads(self, plan_id: str | None = None) -> list[UploadRecord]:
        """Every upload attempt (of one plan if given), oldest first."""
        query = (
            "SELECT upload_id, plan_id, vessel, attempt, started_at, ended_at, result, detail "
            "FROM uploads"
        )
        parameters: tuple[str, ...] = ()
        if plan_id is not None:
            query += " WHERE plan_id = ?"
            parameters = (plan_id,)
        with self._lock:
            rows = self._db.execute(query + " ORDER BY upload_id", parameters).fetchall()
        return [UploadRecord(*row) for row in rows]
