"""The dock's store: devices, images, flash jobs, dockings, sessions and per-step telemetry, in SQLite.

One file (``--db FILE``), opened in WAL mode (readers never block the server's writes) with
``synchronous=FULL``: the dock acknowledges telemetry only after the transaction that stored it committed,
and the wheelchair erases what was acknowledged, so a commit must survive a power cut. Every change is one
``BEGIN IMMEDIATE`` … ``COMMIT`` transaction. Foreign keys are on.

Schema versions: table ``schema_version`` holds one row; :data:`MIGRATIONS` lists ``(version, statements)``
applied in order, each in its own transaction with the version bump, so a crash mid-migration leaves the
previous version whole. A database written by a newer neurehab (a version this code does not know) is refused.

Telemetry is stored exactly once: the primary key is ``(device_id, session, seq)`` and a record already
there is counted as a duplicate and left as it was (a batch re-sent after a lost acknowledgement). The
``sessions`` table keeps per-session counts and sequence / time ranges, updated in the same transaction.

``durable=False`` trades that guarantee for speed (``synchronous=NORMAL``): for tests and benchmarks that
cut the link, not the dock's power.

Times are ISO-8601 UTC strings from the injected ``now`` (seconds since the epoch). The store is used from
one thread (the server's event loop); each call is short.
"""

from __future__ import annotations

import enum
import json
import math
import sqlite3
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class StoreError(Exception):
    """The database cannot be used (newer schema, not a dock database) or a request is refused (duplicate id)."""


class JobState(enum.Enum):
    """A flash job's life: queued → installed (candidate written, test boot requested) → confirmed | reverted;
    or refused (by the wheelchair's bootloader), failed (too many corrupt transfers), superseded (a newer
    image was queued for the same device)."""

    QUEUED = "queued"
    INSTALLED = "installed"
    CONFIRMED = "confirmed"
    REVERTED = "reverted"
    REFUSED = "refused"
    FAILED = "failed"
    SUPERSEDED = "superseded"


class EventKind(enum.Enum):
    """What the events log records."""

    AUTH_REFUSED = "auth-refused"
    LINK_ERROR = "link-error"
    IMAGE = "image"


#: Transfers that ended with a hash mismatch before a job is given up (``failed``).
MAX_CORRUPT_ATTEMPTS = 5
#: Telemetry fields with their own column (the wheelchair's RL-step record); any other field goes to ``extra``.
TELEMETRY_FIELDS = ("t_us", "repetition", "step", "obs", "action", "command", "force_top_n", "force_bottom_n",
                    "angle_deg", "latency_us", "spikes", "time_steps", "energy_uj", "response_us")
_LIST_FIELDS = {"obs", "action", "command"}

_V1 = """
CREATE TABLE devices (
    device_id TEXT PRIMARY KEY,
    secret BLOB NOT NULL,
    label TEXT NOT NULL DEFAULT '',
    added_at TEXT NOT NULL,
    last_seen_at TEXT,
    active_sha256 TEXT,
    active_version TEXT,
    candidate_sha256 TEXT,
    pending TEXT
);
CREATE TABLE auth_nonces (
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    nonce TEXT NOT NULL,
    seen_at TEXT NOT NULL,
    PRIMARY KEY (device_id, nonce)
) WITHOUT ROWID;
CREATE TABLE images (
    sha256 TEXT PRIMARY KEY,
    size INTEGER NOT NULL,
    version TEXT NOT NULL,
    key_id TEXT NOT NULL,
    source TEXT NOT NULL DEFAULT '',
    added_at TEXT NOT NULL,
    data BLOB NOT NULL
);
CREATE TABLE flash_jobs (
    job_id INTEGER PRIMARY KEY AUTOINCREMENT,
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    sha256 TEXT NOT NULL REFERENCES images(sha256),
    force INTEGER NOT NULL DEFAULT 0,
    state TEXT NOT NULL,
    acked_offset INTEGER NOT NULL DEFAULT 0,
    attempts INTEGER NOT NULL DEFAULT 0,
    reason TEXT NOT NULL DEFAULT '',
    queued_at TEXT NOT NULL,
    updated_at TEXT NOT NULL
);
CREATE INDEX flash_jobs_device ON flash_jobs (device_id, state);
CREATE TABLE dockings (
    docking_id INTEGER PRIMARY KEY AUTOINCREMENT,
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    peer TEXT NOT NULL,
    started_at TEXT NOT NULL,
    ended_at TEXT,
    outcome TEXT,
    rows_stored INTEGER NOT NULL DEFAULT 0,
    rows_duplicate INTEGER NOT NULL DEFAULT 0,
    image_sha256 TEXT,
    image_outcome TEXT
);
CREATE TABLE sessions (
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    session INTEGER NOT NULL,
    rows INTEGER NOT NULL,
    first_seq INTEGER NOT NULL,
    last_seq INTEGER NOT NULL,
    first_t_us INTEGER,
    last_t_us INTEGER,
    first_uploaded_at TEXT NOT NULL,
    last_uploaded_at TEXT NOT NULL,
    PRIMARY KEY (device_id, session)
) WITHOUT ROWID;
CREATE TABLE telemetry (
    device_id TEXT NOT NULL REFERENCES devices(device_id) ON DELETE CASCADE,
    session INTEGER NOT NULL,
    seq INTEGER NOT NULL,
    docking_id INTEGER NOT NULL,
    t_us INTEGER, repetition INTEGER, step INTEGER, obs TEXT, action TEXT, command TEXT,
    force_top_n REAL, force_bottom_n REAL, angle_deg REAL, latency_us REAL, spikes INTEGER, time_steps INTEGER,
    energy_uj REAL, response_us INTEGER, extra TEXT,
    PRIMARY KEY (device_id, session, seq)
) WITHOUT ROWID;
CREATE TABLE events (
    event_id INTEGER PRIMARY KEY AUTOINCREMENT,
    at TEXT NOT NULL,
    kind TEXT NOT NULL,
    peer TEXT NOT NULL,
    device_id TEXT,
    detail TEXT NOT NULL
)
"""

#: ``(version, SQL)``: applied in order to bring a database up to :data:`SCHEMA_VERSION`.
MIGRATIONS: tuple[tuple[int, str], ...] = ((1, _V1),)
SCHEMA_VERSION = MIGRATIONS[-1][0]


@dataclass(frozen=True)
class Device:
    device_id: str
    label: str
    added_at: str
    last_seen_at: str | None
    active_sha256: str | None
    active_version: str | None
    candidate_sha256: str | None
    pending: str | None


@dataclass(frozen=True)
class FlashJob:
    job_id: int
    device_id: str
    sha256: str
    size: int
    version: str
    force: bool
    state: JobState
    acked_offset: int
    attempts: int
    reason: str


@dataclass(frozen=True)
class SessionRow:
    device_id: str
    session: int
    rows: int
    first_seq: int
    last_seq: int
    first_t_us: int | None
    last_t_us: int | None
    first_uploaded_at: str
    last_uploaded_at: str


def iso(t: float) -> str:
    """Seconds since the epoch as ``YYYY-MM-DDTHH:MM:SS.mmmZ``."""
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t * 1000) % 1000:03d}Z"


def _scalar(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None  # SQLite has no NaN; the CSV shows an empty cell
    if isinstance(v, (list, dict)):
        return json.dumps(v, separators=(",", ":"))
    return v


def _list(v: Any) -> Any:
    if v is None:
        return None
    if isinstance(v, list):
        v = [None if isinstance(x, float) and not math.isfinite(x) else x for x in v]
    return json.dumps(v, separators=(",", ":"))


class Store:
    """The dock database at ``path`` (created and migrated on open; ``":memory:"`` for a throw-away one)."""

    def __init__(self, path: str | Path, now: Callable[[], float] = time.time, *, create: bool = True,
                 durable: bool = True) -> None:
        self.path = str(path)
        self.now = now
        if not create and self.path != ":memory:" and not Path(self.path).is_file():
            raise StoreError(f"no dock database at {self.path!r}; create it with 'neurehab dock add-device --db {self.path} --id ID'")
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, timeout=10.0)
            self.db.row_factory = sqlite3.Row
            self.db.execute("PRAGMA foreign_keys = ON")
            self.db.execute("PRAGMA busy_timeout = 10000")
            self.journal_mode = str(self.db.execute("PRAGMA journal_mode = WAL").fetchone()[0])
            # FULL: a commit is on disk before the dock acknowledges it. durable=False (NORMAL: in WAL mode a
            # power cut may lose the last commits, never corrupt) is for tests that do not cut the dock's power.
            self.db.execute(f"PRAGMA synchronous = {'FULL' if durable else 'NORMAL'}")
            self._migrate()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path!r} is not a usable dock database: {exc}") from None

    # ------------------------------------------------------------------ plumbing
    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: committed on success, rolled back on any exception."""
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def _stamp(self) -> str:
        return iso(self.now())

    @property
    def schema_version(self) -> int:
        row = self.db.execute("SELECT version FROM schema_version").fetchone()
        return int(row[0]) if row else 0

    def _migrate(self) -> None:
        with self._tx() as db:
            db.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)")
            if db.execute("SELECT count(*) FROM schema_version").fetchone()[0] == 0:
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                if tables - {"schema_version", "sqlite_sequence"}:
                    raise StoreError(f"{self.path!r} is an SQLite file but not a dock database (it has tables "
                                     f"{', '.join(sorted(tables - {'schema_version'}))}); choose another --db")
                db.execute("INSERT INTO schema_version (version) VALUES (0)")
        current = self.schema_version
        if current > SCHEMA_VERSION:
            raise StoreError(f"{self.path!r} has schema version {current}, newer than this neurehab's "
                             f"{SCHEMA_VERSION}: upgrade neurehab")
        for version, sql in MIGRATIONS:
            if version <= current:
                continue
            with self._tx() as db:
                for statement in (s.strip() for s in sql.split(";")):
                    if statement:
                        db.execute(statement)
                db.execute("UPDATE schema_version SET version = ?", (version,))

    # ------------------------------------------------------------------ devices and authentication
    def add_device(self, device_id: str, secret: bytes, label: str = "") -> None:
        with self._tx() as db:
            if db.execute("SELECT 1 FROM devices WHERE device_id = ?", (device_id,)).fetchone():
                raise StoreError(f"device {device_id!r} already exists; choose another --id")
            db.execute("INSERT INTO devices (device_id, secret, label, added_at) VALUES (?, ?, ?, ?)",
                       (device_id, secret, label, self._stamp()))

    def remove_device(self, device_id: str) -> None:
        """Forget a device and everything stored for it (its telemetry, sessions, dockings and jobs)."""
        with self._tx() as db:
            db.execute("DELETE FROM devices WHERE device_id = ?", (device_id,))

    def device_secret(self, device_id: str) -> bytes | None:
        row = self.db.execute("SELECT secret FROM devices WHERE device_id = ?", (device_id,)).fetchone()
        return bytes(row[0]) if row else None

    def has_device(self, device_id: str) -> bool:
        return self.db.execute("SELECT 1 FROM devices WHERE device_id = ?", (device_id,)).fetchone() is not None

    def devices(self) -> list[Device]:
        rows = self.db.execute("SELECT device_id, label, added_at, last_seen_at, active_sha256, active_version, "
                               "candidate_sha256, pending FROM devices ORDER BY device_id").fetchall()
        return [Device(*tuple(r)) for r in rows]

    def nonce_seen(self, device_id: str, nonce: str) -> bool:
        return self.db.execute("SELECT 1 FROM auth_nonces WHERE device_id = ? AND nonce = ?",
                               (device_id, nonce)).fetchone() is not None

    def use_nonce(self, device_id: str, nonce: str) -> bool:
        """Record a wheelchair's handshake nonce; False if it was seen before (a replayed HELLO)."""
        with self._tx() as db:
            cur = db.execute("INSERT OR IGNORE INTO auth_nonces (device_id, nonce, seen_at) VALUES (?, ?, ?)",
                             (device_id, nonce, self._stamp()))
            return cur.rowcount == 1

    def log_event(self, kind: EventKind, peer: str, device_id: str | None, detail: str) -> None:
        with self._tx() as db:
            db.execute("INSERT INTO events (at, kind, peer, device_id, detail) VALUES (?, ?, ?, ?, ?)",
                       (self._stamp(), kind.value, peer, device_id, detail))

    def events(self, kind: EventKind | None = None) -> list[dict[str, Any]]:
        sql = "SELECT at, kind, peer, device_id, detail FROM events"
        rows = self.db.execute(sql + (" WHERE kind = ?" if kind else "") + " ORDER BY event_id",
                               (kind.value,) if kind else ()).fetchall()
        return [dict(r) for r in rows]

    # ------------------------------------------------------------------ dockings and status
    def begin_docking(self, device_id: str, peer: str) -> int:
        with self._tx() as db:
            stamp = self._stamp()
            cur = db.execute("INSERT INTO dockings (device_id, peer, started_at) VALUES (?, ?, ?)", (device_id, peer, stamp))
            db.execute("UPDATE devices SET last_seen_at = ? WHERE device_id = ?", (stamp, device_id))
            return int(cur.lastrowid or 0)

    def end_docking(self, docking_id: int, outcome: str, *, image_sha256: str | None = None,
                    image_outcome: str | None = None) -> None:
        with self._tx() as db:
            db.execute("UPDATE dockings SET ended_at = ?, outcome = ?, image_sha256 = coalesce(?, image_sha256), "
                       "image_outcome = coalesce(?, image_outcome) WHERE docking_id = ?",
                       (self._stamp(), outcome, image_sha256, image_outcome, docking_id))

    def dockings(self, device_id: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT * FROM dockings" + (" WHERE device_id = ?" if device_id else "") + " ORDER BY docking_id"
        return [dict(r) for r in self.db.execute(sql, (device_id,) if device_id else ()).fetchall()]

    def update_status(self, device_id: str, active_sha256: str | None, active_version: str | None,
                      candidate_sha256: str | None, pending: str) -> None:
        """What the wheelchair reported at docking; moves installed jobs to confirmed / reverted."""
        with self._tx() as db:
            db.execute("UPDATE devices SET active_sha256 = ?, active_version = ?, candidate_sha256 = ?, pending = ? "
                       "WHERE device_id = ?", (active_sha256, active_version, candidate_sha256, pending, device_id))
            stamp = self._stamp()
            for job_id, sha in db.execute("SELECT job_id, sha256 FROM flash_jobs WHERE device_id = ? AND state = ?",
                                          (device_id, JobState.INSTALLED.value)).fetchall():
                if sha == active_sha256:
                    new, why = JobState.CONFIRMED, "the test boot confirmed it; it is the active image"
                elif pending == "none":
                    new, why = JobState.REVERTED, "the test boot did not confirm it; the wheelchair reverted"
                else:
                    continue
                db.execute("UPDATE flash_jobs SET state = ?, reason = ?, updated_at = ? WHERE job_id = ?",
                           (new.value, why, stamp, job_id))

    # ------------------------------------------------------------------ telemetry
    def store_telemetry(self, device_id: str, docking_id: int, records: Sequence[dict[str, Any]]) -> tuple[int, int]:
        """Store a batch in one transaction; returns (stored, duplicates). Records already there are left alone."""
        cols = ("device_id", "session", "seq", "docking_id", *TELEMETRY_FIELDS, "extra")
        sql = f"INSERT OR IGNORE INTO telemetry ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})"
        stored = duplicates = 0
        per_session: dict[int, list[tuple[int, Any]]] = {}
        with self._tx() as db:
            for rec in records:
                session, seq = int(rec["session"]), int(rec["seq"])
                values = [_list(rec.get(f)) if f in _LIST_FIELDS else _scalar(rec.get(f)) for f in TELEMETRY_FIELDS]
                extra = {k: v for k, v in rec.items() if k not in TELEMETRY_FIELDS and k not in ("seq", "session")}
                cur = db.execute(sql, (device_id, session, seq, docking_id, *values,
                                       json.dumps(extra, separators=(",", ":"), sort_keys=True) if extra else None))
                if cur.rowcount == 1:
                    stored += 1
                    per_session.setdefault(session, []).append((seq, _scalar(rec.get("t_us"))))
                else:
                    duplicates += 1
            stamp = self._stamp()
            for session, items in per_session.items():
                seqs = [s for s, _ in items]
                times = [t for _, t in items if isinstance(t, int)]
                db.execute(
                    "INSERT INTO sessions (device_id, session, rows, first_seq, last_seq, first_t_us, last_t_us, "
                    "first_uploaded_at, last_uploaded_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) "
                    "ON CONFLICT (device_id, session) DO UPDATE SET rows = rows + excluded.rows, "
                    "first_seq = min(first_seq, excluded.first_seq), last_seq = max(last_seq, excluded.last_seq), "
                    "first_t_us = coalesce(min(first_t_us, excluded.first_t_us), first_t_us, excluded.first_t_us), "
                    "last_t_us = coalesce(max(last_t_us, excluded.last_t_us), last_t_us, excluded.last_t_us), "
                    "last_uploaded_at = excluded.last_uploaded_at",
                    (device_id, session, len(items), min(seqs), max(seqs), min(times) if times else None,
                     max(times) if times else None, stamp, stamp))
            db.execute("UPDATE dockings SET rows_stored = rows_stored + ?, rows_duplicate = rows_duplicate + ? "
                       "WHERE docking_id = ?", (stored, duplicates, docking_id))
        return stored, duplicates

    def sessions(self, device_id: str | None = None) -> list[SessionRow]:
        sql = ("SELECT device_id, session, rows, first_seq, last_seq, first_t_us, last_t_us, first_uploaded_at, "
               "last_uploaded_at FROM sessions" + (" WHERE device_id = ?" if device_id else "") + " ORDER BY device_id, session")
        return [SessionRow(*tuple(r)) for r in self.db.execute(sql, (device_id,) if device_id else ()).fetchall()]

    def telemetry(self, device_id: str | None = None) -> Iterator[dict[str, Any]]:
        """Stored rows (columns as in the table), ordered by device, session, seq."""
        sql = "SELECT * FROM telemetry" + (" WHERE device_id = ?" if device_id else "") + " ORDER BY device_id, session, seq"
        for row in self.db.execute(sql, (device_id,) if device_id else ()):
            yield dict(row)

    def telemetry_keys(self, device_id: str) -> list[tuple[int, int]]:
        return [(int(a), int(b)) for a, b in self.db.execute(
            "SELECT session, seq FROM telemetry WHERE device_id = ? ORDER BY session, seq", (device_id,))]

    # ------------------------------------------------------------------ images and flash jobs
    def add_image(self, sha256: str, data: bytes, version: str, key_id: str, source: str = "") -> None:
        with self._tx() as db:
            db.execute("INSERT OR IGNORE INTO images (sha256, size, version, key_id, source, added_at, data) "
                       "VALUES (?, ?, ?, ?, ?, ?, ?)", (sha256, len(data), version, key_id, source, self._stamp(), data))

    def image_data(self, sha256: str) -> bytes | None:
        row = self.db.execute("SELECT data FROM images WHERE sha256 = ?", (sha256,)).fetchone()
        return bytes(row[0]) if row else None

    def queue_flash(self, device_id: str, sha256: str, force: bool = False) -> int:
        """Queue an image for the device's next docking; any job still queued for it is superseded."""
        with self._tx() as db:
            if not db.execute("SELECT 1 FROM devices WHERE device_id = ?", (device_id,)).fetchone():
                raise StoreError(f"unknown device {device_id!r}; add it with 'neurehab dock add-device --id {device_id}'")
            stamp = self._stamp()
            db.execute("UPDATE flash_jobs SET state = ?, reason = 'a newer image was queued', updated_at = ? "
                       "WHERE device_id = ? AND state = ?", (JobState.SUPERSEDED.value, stamp, device_id, JobState.QUEUED.value))
            cur = db.execute("INSERT INTO flash_jobs (device_id, sha256, force, state, queued_at, updated_at) "
                             "VALUES (?, ?, ?, ?, ?, ?)", (device_id, sha256, int(force), JobState.QUEUED.value, stamp, stamp))
            return int(cur.lastrowid or 0)

    def jobs(self, device_id: str | None = None) -> list[FlashJob]:
        sql = ("SELECT j.job_id, j.device_id, j.sha256, i.size, i.version, j.force, j.state, j.acked_offset, j.attempts, "
               "j.reason FROM flash_jobs j JOIN images i ON i.sha256 = j.sha256"
               + (" WHERE j.device_id = ?" if device_id else "") + " ORDER BY j.job_id")
        return [FlashJob(r[0], r[1], r[2], r[3], r[4], bool(r[5]), JobState(r[6]), r[7], r[8], r[9])
                for r in self.db.execute(sql, (device_id,) if device_id else ()).fetchall()]

    def next_job(self, device_id: str) -> FlashJob | None:
        queued = [j for j in self.jobs(device_id) if j.state is JobState.QUEUED]
        return queued[-1] if queued else None

    def job_progress(self, job_id: int, acked_offset: int) -> None:
        with self._tx() as db:
            db.execute("UPDATE flash_jobs SET acked_offset = ?, updated_at = ? WHERE job_id = ?",
                       (acked_offset, self._stamp(), job_id))

    def job_result(self, job_id: int, state: JobState, reason: str, *, attempt: bool = False) -> None:
        with self._tx() as db:
            db.execute("UPDATE flash_jobs SET state = ?, reason = ?, attempts = attempts + ?, updated_at = ? "
                       "WHERE job_id = ?", (state.value, reason, int(attempt), self._stamp(), job_id))
