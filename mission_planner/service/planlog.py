"""The plan log: every plan (its inputs, the formation, F) and every upload attempt, in SQLite.

The standard library's sqlite3 in WAL mode, so that `status` readers never block the daemon and a
crash loses at most the transaction in flight. One connection per log, guarded by a lock: the
daemon's threads share it. Upload attempts are written when they start and again when they end, so
that after a crash an attempt without an end is visible as such. Dry runs are kept too, the newest
``dry_runs_kept`` of them.

One daemon per plan log: the log is locked (``fcntl.flock`` on ``PATH.lock``, released by the
kernel however the process ends) and the lock file names the process that holds it, so that a
second daemon says who has it. A path that is not a regular file, or a file that is not an SQLite
database (corrupt, or something else), is refused with PlanLogError. A log refused, or discarded
by a daemon that stopped before it started, leaves nothing of what opening it made (directories,
the database, the lock file).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sqlite3
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from protocol.console import BAD_INPUT
from protocol.messages import DecodeError, FormationPlan, decode, encode

__all__ = ["PlanLog", "PlanLogError", "UploadRecord"]

CANNOT_USE = 1


class PlanLogError(RuntimeError):
    """A plan log that cannot be used, in one line; ``code`` 2 when the file is not a plan log
    (bad input), 1 when it cannot be opened or another process holds it."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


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


def _prepare(db: sqlite3.Connection) -> None:
    """WAL, the schema, and a quick check that the file is a sound database."""
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=NORMAL")
    db.executescript(_SCHEMA)
    (verdict,) = db.execute("PRAGMA quick_check").fetchone()
    if verdict != "ok":
        raise sqlite3.DatabaseError(verdict)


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
        if self.path.exists() and not self.path.is_file():
            raise PlanLogError(f"plan log {self.path} is not a regular file", BAD_INPUT)
        self._lock_path = Path(f"{self.path}.lock")
        # What opening the log makes (the directories, outermost first, the lock file, the
        # database), for _let_go: a failed start leaves nothing behind.
        folders = [*reversed(self.path.parent.parents), self.path.parent]
        self._made_dirs = [folder for folder in folders if not folder.exists()]
        self._made_lock = not self._lock_path.exists()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._holder = _hold(self._lock_path)
        except OSError as exc:
            self._remove_made_dirs()
            raise PlanLogError(
                f"cannot open plan log {self.path}: {exc.strerror}", CANNOT_USE
            ) from None
        # Only the lock's holder makes the database: whether it is there is known from now on.
        self._made_db = not self.path.exists()
        self._lock = threading.Lock()
        try:
            db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
            try:
                _prepare(db)
            except sqlite3.Error:
                db.close()  # else its file stays open until the garbage collector finds it
                raise
        except sqlite3.OperationalError as exc:
            self._let_go()
            raise PlanLogError(f"cannot open plan log {self.path}: {exc}", CANNOT_USE) from None
        except sqlite3.DatabaseError as exc:
            self._let_go()
            raise PlanLogError(
                f"plan log {self.path} is not a usable SQLite plan log: {exc}", BAD_INPUT
            ) from None
        self._db = db

    def _let_go(self) -> None:
        """Remove what opening the log made (the database and its WAL files, the lock file, the
        directories made for them), then unlock: the lock is held until the files are gone, so
        that no other daemon opens them meanwhile."""
        if self._made_db:
            for suffix in ("", "-wal", "-shm"):
                Path(f"{self.path}{suffix}").unlink(missing_ok=True)
        if self._made_lock:
            self._lock_path.unlink(missing_ok=True)
        self._remove_made_dirs()
        self._holder.close()

    def _remove_made_dirs(self) -> None:
        for directory in reversed(self._made_dirs):
            with contextlib.suppress(OSError):  # not empty: something else is there now
                directory.rmdir()

    def close(self) -> None:
        """Close the database and let the log go (idempotent)."""
        with self._lock:
            self._db.close()
            self._holder.close()

    def discard(self) -> None:
        """Close the log and remove what opening it made, as if it had never been opened: for a
        daemon that stops before it started (a rival daemon, a port in use). A database that
        was made but has had plans or uploads written since is kept, and its lock file with it."""
        with self._lock:
            if self._made_db:
                (written,) = self._db.execute(
                    "SELECT (SELECT count(*) FROM plans) + (SELECT count(*) FROM uploads)"
                ).fetchone()
                if written:
                    self._made_db = self._made_lock = False
                    self._made_dirs = []
            self._db.close()
            self._let_go()

    def record_plan(
        self,
        plan: FormationPlan,
        inputs: dict[str, object],
        *,
        executed: bool = True,
        dry_runs_kept: int = 100,
    ) -> None:
        """Log a plan with the inputs it was computed from (estimates, vessel positions);
        ``executed`` is False for a dry run, which a restart does not resume, and of which only
        the newest ``dry_runs_kept`` stay."""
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
            if not executed:
                self._db.execute(
                    "DELETE FROM plans WHERE executed = 0 AND rowid NOT IN "
                    "(SELECT rowid FROM plans WHERE executed = 0 ORDER BY rowid DESC LIMIT ?)",
                    (dry_runs_kept,),
                )

    def start_upload(self, plan_id: str, vessel: str, attempt: int) -> int:
        """Log that an upload attempt begins; returns its id for :meth:`end_upload`."""
        with self._lock, self._db:
            cursor = self._db.execute(
                "INSERT INTO uploads (plan_id, vessel, attempt, started_at) VALUES (?, ?, ?, ?)",
                (plan_id, vessel, attempt, time.time()),
            )
            upload_id = cursor.lastrowid
        assert upload_id is not None  # an INSERT always sets it
        return upload_id

    def end_upload(self, upload_id: int, result: str, detail: str = "") -> None:
        """Log how an upload attempt ended (``ok``, ``already_held``, or the cause of failure)."""
        with self._lock, self._db:
            self._db.execute(
                "UPDATE uploads SET ended_at = ?, result = ?, detail = ? WHERE upload_id = ?",
                (time.time(), result, detail, upload_id),
            )

    def last_plan(self) -> FormationPlan | None:
        """The executed plan (not a dry run) written last, or None; PlanLogError if it does not
        decode (a log written by something else, or edited). The order is the rows' (the table
        only grows), not their ``created_at``: a boat's clock set from GPS after boot can step
        back, and the newest plan would then look older than the one before."""
        with self._lock:
            row = self._db.execute(
                "SELECT plan FROM plans WHERE executed = 1 ORDER BY rowid DESC LIMIT 1"
            ).fetchone()
        if row is None:
            return None
        try:
            return decode(FormationPlan, row[0])
        except DecodeError as exc:
            raise PlanLogError(
                f"plan log {self.path}: its last plan is unreadable: {exc}", BAD_INPUT
            ) from None

    def plans(self) -> list[FormationPlan]:
        """Every plan, in the order written."""
        with self._lock:
            rows = self._db.execute("SELECT plan FROM plans ORDER BY rowid").fetchall()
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


def _hold(lock_path: Path) -> IO[str]:
    """The lock file, locked and naming this process; PlanLogError naming the holder if taken."""
    handle = lock_path.open("a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        plan_log = str(lock_path)[: -len(".lock")]
        raise PlanLogError(
            f"plan log {plan_log} is held by {holder}: one daemon per plan log", CANNOT_USE
        ) from None
    handle.seek(0)
    handle.truncate()
    command = " ".join(os.path.basename(arg) if i == 0 else arg for i, arg in enumerate(sys.argv))
    handle.write(
        f"process {os.getpid()} on {socket.gethostname()} ({command[:200]}), "
        f"since {time.strftime('%Y-%m-%d %H:%M:%S')}\n"
    )
    handle.flush()
    return handle
