"""The dock's store: devices, images, flash jobs, dockings, sessions, per-step telemetry, actors and fine-tunes.

One interface, two engines (:mod:`dock.station.backends`): an SQLite file (``--db FILE``, the embedded default)
or a PostgreSQL database (``--db postgresql://USER@HOST:PORT/DB``, psycopg 3) for a clinic that outgrows one
file. Every statement below is written once; the engines' differences (placeholders, DDL types, locking,
error classes) live in that module.

SQLite: one file, opened in WAL mode (readers never block the server's writes) with
``synchronous=FULL``: the dock acknowledges telemetry only after the transaction that stored it committed,
and the wheelchair erases what was acknowledged, so a commit must survive a power cut. Every change is one
``BEGIN IMMEDIATE`` … ``COMMIT`` transaction. Foreign keys are on. PostgreSQL: autocommit reads, one
``BEGIN`` … ``COMMIT`` per change, ``synchronous_commit`` as the server has it (``off`` with ``durable=False``).

Schema versions: table ``schema_version`` holds one row; :data:`MIGRATIONS` lists ``(version, statements)``
applied in order, each in its own transaction with the version bump, so a crash mid-migration leaves the
previous version whole (PostgreSQL's DDL is transactional too; an advisory lock makes two docks opening one
database at once migrate it once). A database written by a newer neurehab (a version this code does not know)
is refused. Version 5 adds what each session was (:mod:`dock.station.sessions`: the wheelchair's session record —
patient, exercise, image, actor, start, outcome — on the session's row) and the device's default patient.
Version 4 adds ``telemetry_refused``. Version 2 adds ``actors`` (the torch actor behind an image: fine-tuning continues it) and
``finetunes`` (what each ``neurehab dock finetune`` used and produced); version 3 keeps an actor's critics
beside it (``actors.critics``), so that a fine-tune continues them.

Telemetry is stored exactly once (:mod:`dock.station.telemetry`: duplicates counted, conflicting or
malformed records kept aside in ``telemetry_refused``, each under its own savepoint).

``durable=False`` trades that guarantee for speed (``synchronous=NORMAL``, PostgreSQL ``synchronous_commit=off``): for tests and benchmarks that
cut the link, not the dock's power.

Times are ISO-8601 UTC strings from the injected ``now`` (seconds since the epoch). The store is used from
one thread (the server's event loop); each call is short. A constraint violation (telemetry for an unknown
device) raises :class:`IntegrityViolation` after rolling its transaction back, whichever the engine.
"""

from __future__ import annotations

import enum
import json
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dock.station.backends import Backend, BackendError, IntegrityViolation, is_postgres, open_backend
from dock.station.schema import MIGRATIONS, SCHEMA_VERSION
from dock.station.sessions import IDENTITY_SCHEMA, SessionRow, SessionStore
from dock.station.telemetry import TelemetryStore
from rehab_link.records import check_patient_id

__all__ = ["Store", "StoreError", "IntegrityViolation", "JobState", "EventKind", "Device", "FlashJob", "SessionRow",
           "ActorRecord", "FinetuneRecord", "MIGRATIONS", "SCHEMA_VERSION", "iso"]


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


#: Rows the events table keeps (the newest).
MAX_EVENTS = 10_000
#: Transfers that ended with a hash mismatch before a job is given up (``failed``).
MAX_CORRUPT_ATTEMPTS = 5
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
    patient: str | None = None  # the default patient of its sessions (schema 5; None: none set)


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
class ActorRecord:
    """The torch actor behind image ``sha256``: its run's ``config.yaml`` text and ``actor.safetensors`` bytes, and
    the run's ``critics.safetensors`` bytes where the dock has them (schema 3; ``None`` otherwise)."""

    sha256: str
    run_config: str
    weights: bytes
    parent_sha256: str | None
    source: str
    added_at: str
    critics: bytes | None = None


@dataclass(frozen=True)
class FinetuneRecord:
    finetune_id: int
    device_id: str
    from_sha256: str
    to_sha256: str
    job_id: int | None
    upto_docking_id: int
    rows_used: int
    steps: int
    seed: int
    finished_at: str
    summary: dict[str, Any]


def iso(t: float) -> str:
    """Seconds since the epoch as ``YYYY-MM-DDTHH:MM:SS.mmmZ``."""
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int(t * 1000) % 1000:03d}Z"


class Store(SessionStore, TelemetryStore):
    """The dock database ``db``: an SQLite path (``":memory:"`` for a throw-away one) or a ``postgresql://`` URL;
    created and migrated on open. ``create=False``: refuse a database that does not exist (or is empty)."""

    def __init__(self, path: str | Path, now: Callable[[], float] = time.time, *, create: bool = True,
                 durable: bool = True) -> None:
        self.now = now
        text = str(path)
        postgres = is_postgres(text)
        if not postgres and text != ":memory:" and Path(text).exists() and (
                not Path(text).is_file() or Path(text).stat().st_size == 0):
            raise StoreError(f"--db {text!r} exists but is {'empty' if Path(text).is_file() else 'not a file'}: not a "
                             "dock database; remove it or choose another --db")
        if not create and not postgres and text != ":memory:" and not Path(text).is_file():
            raise StoreError(f"no dock database at {text!r}; create it with 'neurehab dock add-device --db {text} --id ID'")
        try:
            self.backend: Backend = open_backend(text, durable)
        except BackendError as exc:
            raise StoreError(str(exc)) from None
        self.path = self.backend.label  # a URL's password is never shown
        self.db = self.backend.conn  # the driver's connection, for engine-specific tests and tools
        self.journal_mode = self.backend.journal_mode
        try:
            if not create and postgres and "schema_version" not in self.backend.tables():
                raise StoreError(f"no dock database at {self.path}; create it with "
                                 f"'neurehab dock add-device --db {self.path} --id ID'")
            self._migrate()
            # what each session was (schema 5): a store held at an older version (tests of migrations) goes without
            self.identity = self.schema_version >= IDENTITY_SCHEMA
        except (BackendError, IntegrityViolation) as exc:
            self.backend.close()
            raise StoreError(f"{self.path!r} is not a usable dock database: {exc}") from None
        except StoreError:
            self.backend.close()
            raise

    # ------------------------------------------------------------------ plumbing
    @property
    def engine(self) -> str:
        """``"sqlite"`` or ``"postgresql"``."""
        return self.backend.name

    def close(self) -> None:
        self.backend.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _x(self, sql: str, params: Sequence[Any] = ()) -> Any:
        return self.backend.execute(sql, params)

    def _one(self, sql: str, params: Sequence[Any] = ()) -> tuple | None:
        row = self._x(sql, params).fetchone()
        return None if row is None else tuple(row)

    def _all(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        return [tuple(r) for r in self._x(sql, params).fetchall()]

    def _dicts(self, sql: str, params: Sequence[Any] = ()) -> Iterator[dict[str, Any]]:
        cur = self._x(sql, params)
        names = [d[0] for d in cur.description]
        for row in cur:
            yield dict(zip(names, row))

    @contextmanager
    def _tx(self, migration: bool = False) -> Iterator[Store]:
        """One write transaction: committed on success, rolled back on any exception."""
        with self.backend.transaction(migration):
            yield self

    def _stamp(self) -> str:
        return iso(self.now())

    @property
    def schema_version(self) -> int:
        row = self._one("SELECT version FROM schema_version")
        return int(row[0]) if row else 0

    def _migrate(self) -> None:
        be = self.backend
        with self._tx(migration=True):
            self._x("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)")
            if self._one("SELECT count(*) FROM schema_version")[0] == 0:
                tables = be.tables() - {"schema_version"}
                if tables:
                    raise StoreError(f"{self.path!r} is an {be.name} database but not a dock database (it has tables "
                                     f"{', '.join(sorted(tables))}); choose another --db")
                self._x("INSERT INTO schema_version (version) VALUES (0)")
        current = self.schema_version
        if current > SCHEMA_VERSION:
            raise StoreError(f"{self.path!r} has schema version {current}, newer than this neurehab's "
                             f"{SCHEMA_VERSION}: upgrade neurehab")
        for version, sql in MIGRATIONS:
            if version <= current:
                continue
            with self._tx(migration=True):
                if self.schema_version >= version:  # another dock migrated it while we waited for the lock
                    continue
                for statement in (s.strip() for s in sql.split(";")):
                    if statement:
                        self._x(be.ddl(statement))
                self._x("UPDATE schema_version SET version = ?", (version,))

    # ------------------------------------------------------------------ devices and authentication
    def add_device(self, device_id: str, secret: bytes, label: str = "", trusted_keys: Sequence[bytes] = (),
                   patient: str | None = None) -> None:
        """Register a device with the public keys provisioned into it (what 'dock flash' checks images by) and
        its default patient (checked by :func:`rehab_link.records.check_patient_id`)."""
        if patient is not None:
            check_patient_id(patient, "patient")
        with self._tx():
            if self.has_device(device_id):
                raise StoreError(f"device {device_id!r} already exists; choose another --id")
            self._x("INSERT INTO devices (device_id, secret, label, added_at) VALUES (?, ?, ?, ?)",
                    (device_id, bytes(secret), label, self._stamp()))
            if trusted_keys:  # schema 4's column (left NULL without keys, as rows older than it have)
                self._x("UPDATE devices SET trusted_keys = ? WHERE device_id = ?",
                        (",".join(k.hex() for k in trusted_keys), device_id))
            if patient is not None and self.identity:
                self._x("UPDATE devices SET patient = ? WHERE device_id = ?", (patient, device_id))

    def device_keys(self, device_id: str) -> list[bytes]:
        """The public keys provisioned into the device at add-device ([] if none, or an unknown device)."""
        row = self._one("SELECT trusted_keys FROM devices WHERE device_id = ?", (device_id,))
        return [bytes.fromhex(k) for k in (row[0] or "").split(",") if k] if row else []

    def remove_device(self, device_id: str) -> None:
        """Forget a device and everything stored for it (its telemetry, sessions, dockings, jobs and fine-tunes)."""
        with self._tx():
            self._x("DELETE FROM devices WHERE device_id = ?", (device_id,))

    def device_secret(self, device_id: str) -> bytes | None:
        row = self._one("SELECT secret FROM devices WHERE device_id = ?", (device_id,))
        return bytes(row[0]) if row else None

    def has_device(self, device_id: str) -> bool:
        return self._one("SELECT 1 FROM devices WHERE device_id = ?", (device_id,)) is not None

    def devices(self, device_id: str | None = None) -> list[Device]:
        """Every registered device, by id; only ``device_id``'s (one or none) when given."""
        rows = self._all("SELECT device_id, label, added_at, last_seen_at, active_sha256, active_version, "
                         f"candidate_sha256, pending{', patient' if self.identity else ''} FROM devices"
                         + (" WHERE device_id = ?" if device_id is not None else "") + " ORDER BY device_id",
                         (device_id,) if device_id is not None else ())
        return [Device(*r) for r in rows]

    def device(self, device_id: str) -> Device | None:
        found = self.devices(device_id)  # its row by the key, not every device's read and searched
        return found[0] if found else None

    def nonce_seen(self, device_id: str, nonce: str) -> bool:
        return self._one("SELECT 1 FROM auth_nonces WHERE device_id = ? AND nonce = ?", (device_id, nonce)) is not None

    def use_nonce(self, device_id: str, nonce: str) -> bool:
        """Record a wheelchair's handshake nonce; False if it was seen before (a replayed HELLO)."""
        with self._tx():
            cur = self._x("INSERT INTO auth_nonces (device_id, nonce, seen_at) VALUES (?, ?, ?) ON CONFLICT DO NOTHING",
                          (device_id, nonce, self._stamp()))
            return cur.rowcount == 1

    def log_event(self, kind: EventKind, peer: str, device_id: str | None, detail: str) -> None:
        """Append an event; the table keeps the newest :data:`MAX_EVENTS` (older rows are deleted in the same
        transaction, so a flood of refusals cannot grow the database without bound)."""
        with self._tx():
            row = self._one("INSERT INTO events (at, kind, peer, device_id, detail) VALUES (?, ?, ?, ?, ?) "
                            "RETURNING event_id", (self._stamp(), kind.value, peer[:200], device_id, detail[:1000]))
            if row is not None and int(row[0]) > MAX_EVENTS:
                self._x("DELETE FROM events WHERE event_id <= ?", (int(row[0]) - MAX_EVENTS,))

    def events(self, kind: EventKind | None = None) -> list[dict[str, Any]]:
        sql = "SELECT at, kind, peer, device_id, detail FROM events"
        return list(self._dicts(sql + (" WHERE kind = ?" if kind else "") + " ORDER BY event_id",
                                (kind.value,) if kind else ()))

    # ------------------------------------------------------------------ dockings and status
    def begin_docking(self, device_id: str, peer: str) -> int:
        with self._tx():
            stamp = self._stamp()
            row = self._one("INSERT INTO dockings (device_id, peer, started_at) VALUES (?, ?, ?) RETURNING docking_id",
                            (device_id, peer, stamp))
            self._x("UPDATE devices SET last_seen_at = ? WHERE device_id = ?", (stamp, device_id))
            return int(row[0])

    def end_docking(self, docking_id: int, outcome: str, *, image_sha256: str | None = None,
                    image_outcome: str | None = None) -> None:
        with self._tx():
            self._x("UPDATE dockings SET ended_at = ?, outcome = ?, image_sha256 = coalesce(?, image_sha256), "
                    "image_outcome = coalesce(?, image_outcome) WHERE docking_id = ?",
                    (self._stamp(), outcome, image_sha256, image_outcome, docking_id))

    def dockings(self, device_id: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT * FROM dockings" + (" WHERE device_id = ?" if device_id else "") + " ORDER BY docking_id"
        return list(self._dicts(sql, (device_id,) if device_id else ()))

    def update_status(self, device_id: str, active_sha256: str | None, active_version: str | None,
                      candidate_sha256: str | None, pending: str) -> None:
        """What the wheelchair reported at docking; moves installed jobs to confirmed / reverted."""
        with self._tx():
            self._x("UPDATE devices SET active_sha256 = ?, active_version = ?, candidate_sha256 = ?, pending = ? "
                    "WHERE device_id = ?", (active_sha256, active_version, candidate_sha256, pending, device_id))
            stamp = self._stamp()
            for job_id, sha in self._all("SELECT job_id, sha256 FROM flash_jobs WHERE device_id = ? AND state = ?",
                                         (device_id, JobState.INSTALLED.value)):
                if sha == active_sha256:
                    new, why = JobState.CONFIRMED, "the test boot confirmed it; it is the active image"
                elif pending == "none":
                    new, why = JobState.REVERTED, "the test boot did not confirm it; the wheelchair reverted"
                else:
                    continue
                self._x("UPDATE flash_jobs SET state = ?, reason = ?, updated_at = ? WHERE job_id = ?",
                        (new.value, why, stamp, job_id))

    # ------------------------------------------------------------------ images and flash jobs
    def add_image(self, sha256: str, data: bytes, version: str, key_id: str, source: str = "") -> None:
        with self._tx():
            self._x("INSERT INTO images (sha256, size, version, key_id, source, added_at, data) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                    (sha256, len(data), version, key_id, source, self._stamp(), bytes(data)))

    def image_data(self, sha256: str) -> bytes | None:
        row = self._one("SELECT data FROM images WHERE sha256 = ?", (sha256,))
        return bytes(row[0]) if row else None

    def queue_flash(self, device_id: str, sha256: str, force: bool = False) -> int:
        """Queue an image for the device's next docking; any job still queued for it is superseded. ``force`` is
        only recorded (the ``force`` column): the link never sends it, since nothing a dock says overrides a
        wheelchair's anti-rollback."""
        with self._tx():
            if not self._one("SELECT 1 FROM devices WHERE device_id = ?", (device_id,)):
                raise StoreError(f"unknown device {device_id!r}; add it with 'neurehab dock add-device --id {device_id}'")
            stamp = self._stamp()
            self._x("UPDATE flash_jobs SET state = ?, reason = 'a newer image was queued', updated_at = ? "
                    "WHERE device_id = ? AND state = ?", (JobState.SUPERSEDED.value, stamp, device_id, JobState.QUEUED.value))
            row = self._one("INSERT INTO flash_jobs (device_id, sha256, force, state, queued_at, updated_at) "
                            "VALUES (?, ?, ?, ?, ?, ?) RETURNING job_id",
                            (device_id, sha256, int(force), JobState.QUEUED.value, stamp, stamp))
            return int(row[0])

    def jobs(self, device_id: str | None = None) -> list[FlashJob]:
        sql = ("SELECT j.job_id, j.device_id, j.sha256, i.size, i.version, j.force, j.state, j.acked_offset, j.attempts, "
               "j.reason FROM flash_jobs j JOIN images i ON i.sha256 = j.sha256"
               + (" WHERE j.device_id = ?" if device_id else "") + " ORDER BY j.job_id")
        return [FlashJob(r[0], r[1], r[2], r[3], r[4], bool(r[5]), JobState(r[6]), r[7], r[8], r[9])
                for r in self._all(sql, (device_id,) if device_id else ())]

    def next_job(self, device_id: str) -> FlashJob | None:
        queued = [j for j in self.jobs(device_id) if j.state is JobState.QUEUED]
        return queued[-1] if queued else None

    def job_progress(self, job_id: int, acked_offset: int) -> None:
        with self._tx():
            self._x("UPDATE flash_jobs SET acked_offset = ?, updated_at = ? WHERE job_id = ?",
                    (acked_offset, self._stamp(), job_id))

    def job_result(self, job_id: int, state: JobState, reason: str, *, attempt: bool = False) -> None:
        with self._tx():
            self._x("UPDATE flash_jobs SET state = ?, reason = ?, attempts = attempts + ?, updated_at = ? "
                    "WHERE job_id = ?", (state.value, reason, int(attempt), self._stamp(), job_id))

    # ------------------------------------------------------------------ actors and fine-tunes
    def add_actor(self, sha256: str, run_config: str, weights: bytes, *, parent_sha256: str | None = None,
                  source: str = "", critics: bytes | None = None) -> None:
        """Record the torch actor image ``sha256`` was exported from, with its run's critics if known (a later
        record for it replaces it)."""
        with self._tx():
            self._x("INSERT INTO actors (sha256, run_config, weights, parent_sha256, source, added_at, critics) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT (sha256) DO UPDATE SET run_config = excluded.run_config, "
                    "weights = excluded.weights, parent_sha256 = excluded.parent_sha256, source = excluded.source, "
                    "added_at = excluded.added_at, critics = excluded.critics",
                    (sha256, run_config, bytes(weights), parent_sha256, source, self._stamp(),
                     None if critics is None else bytes(critics)))

    def actor(self, sha256: str) -> ActorRecord | None:
        row = self._one("SELECT sha256, run_config, weights, parent_sha256, source, added_at, critics FROM actors "
                        "WHERE sha256 = ?", (sha256,))
        return None if row is None else ActorRecord(row[0], row[1], bytes(row[2]), row[3], row[4], row[5],
                                                    None if row[6] is None else bytes(row[6]))

    def record_finetune(self, device_id: str, from_sha256: str, to_sha256: str, job_id: int | None,
                        upto_docking_id: int, rows_used: int, steps: int, seed: int, summary: dict[str, Any]) -> int:
        with self._tx():
            row = self._one("INSERT INTO finetunes (device_id, from_sha256, to_sha256, job_id, upto_docking_id, rows_used, "
                            "steps, seed, finished_at, summary) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING finetune_id",
                            (device_id, from_sha256, to_sha256, job_id, upto_docking_id, rows_used, steps, seed,
                             self._stamp(), json.dumps(summary, sort_keys=True, allow_nan=False)))
            return int(row[0])

    def finetunes(self, device_id: str | None = None) -> list[FinetuneRecord]:
        sql = ("SELECT finetune_id, device_id, from_sha256, to_sha256, job_id, upto_docking_id, rows_used, steps, seed, "
               "finished_at, summary FROM finetunes" + (" WHERE device_id = ?" if device_id else "") + " ORDER BY finetune_id")
        return [FinetuneRecord(*r[:10], json.loads(r[10])) for r in self._all(sql, (device_id,) if device_id else ())]
