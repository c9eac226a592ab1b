"""The store's per-step telemetry: storing a wheelchair's batch exactly once, and reading it back.

Telemetry is stored exactly once: the primary key is ``(device_id, session, seq)`` and a record already
there with the same content is counted as a duplicate and left as it was (a batch re-sent after a lost
acknowledgement). A record is kept aside in ``telemetry_refused`` with its reason instead (schema 4), in the
same transaction, when its key already holds *different* content (a wheelchair that lost its counters), when
it breaks the protocol's per-record limits (:func:`rehab_link.messages.record_problem`, e.g. an integer
beyond 64 bits) or when a known column gets a value of another kind (text for ``step``); each record is
inserted under its own savepoint, so whatever the engine refuses costs that record, never the batch. The
``sessions`` table keeps per-session counts and sequence / time ranges, updated in the same transaction.

:class:`TelemetryStore` is mixed into :class:`dock.station.store.Store` (it uses the store's statement helpers
and transactions, and :class:`~dock.station.sessions.SessionStore` for session records): one concept, kept
out of the store's file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from dock.station.backends import BackendError, IntegrityViolation
from rehab_link.messages import record_problem
from rehab_link.records import INT_FIELDS, LIST_FIELDS, STEP_FIELDS, is_session_record, session_problem

T = TypeVar("T")

#: Telemetry fields with their own column (the wheelchair's RL-step record, declared in rehab_link.records); any
#: other field of a step record goes to ``extra``.
TELEMETRY_FIELDS = STEP_FIELDS
#: Of these, rehab_link.records.LIST_FIELDS are JSON lists, INT_FIELDS INTEGER columns, the others REAL.
#: The ``telemetry`` table's columns, in order (what ``neurehab dock export-telemetry`` writes too).
TELEMETRY_COLUMNS: tuple[str, ...] = ("device_id", "session", "seq", "docking_id", *TELEMETRY_FIELDS, "extra")


class StoredBatch(tuple):
    """What :meth:`Store.store_telemetry` did with a batch: ``(stored, duplicates)`` as a pair (new rows, identical
    rows already there), and ``refused``: records kept aside in ``telemetry_refused`` (``reasons``: one line each,
    in batch order)."""

    stored: int
    duplicates: int
    refused: int
    reasons: tuple[str, ...]

    def __new__(cls, stored: int, duplicates: int, reasons: tuple[str, ...] = ()) -> StoredBatch:
        self = super().__new__(cls, (stored, duplicates))
        self.stored, self.duplicates, self.refused, self.reasons = stored, duplicates, len(reasons), tuple(reasons)
        return self


def column_problem(rec: dict[str, Any]) -> str | None:
    """Why a record's value does not fit its column's kind (None: every known field fits)."""
    for f in TELEMETRY_FIELDS:
        v = rec.get(f)
        if v is None:
            continue
        if f in LIST_FIELDS:
            ok = isinstance(v, list)
        elif f in INT_FIELDS:
            ok = type(v) is int
        else:
            ok = type(v) in (int, float)
        if not ok:
            kind = "a list of numbers" if f in LIST_FIELDS else "an integer" if f in INT_FIELDS else "a number"
            return f"field {f} must be {kind} or null, got {type(v).__name__}"
    return None


def _scalar(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None  # SQLite has no NaN (and both engines store the same); the CSV shows an empty cell
    if isinstance(v, (list, dict)):
        return json.dumps(v, separators=(",", ":"))
    return v


def _same_row(stored: tuple | None, new: tuple) -> bool:
    """Whether a stored row holds the same record as ``new`` (both as the columns hold them; REAL columns
    compare 1 and 1.0 equal, as the engine stores them)."""
    return stored is not None and len(stored) == len(new) and all(a == b for a, b in zip(stored, new))


def _list(v: Any) -> Any:
    if v is None:
        return None
    if isinstance(v, list):
        v = [None if isinstance(x, float) and not math.isfinite(x) else x for x in v]
    return json.dumps(v, separators=(",", ":"))


class TelemetryStore:
    """The telemetry half of :class:`dock.station.store.Store` (module docstring)."""

    def store_telemetry(self, device_id: str, docking_id: int, records: Sequence[dict[str, Any]]) -> StoredBatch:
        """Store a batch in one transaction (module docstring): new rows, identical ones counted as duplicates and
        left alone, the others kept aside in ``telemetry_refused`` with their reason (``reasons``: the step
        records' in batch order, then the session records')."""
        cols = TELEMETRY_COLUMNS
        sql = (f"INSERT INTO telemetry ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))}) "
               "ON CONFLICT DO NOTHING")
        same = f"SELECT {', '.join(cols[4:])} FROM telemetry WHERE device_id = ? AND session = ? AND seq = ?"
        stored = duplicates = 0
        reasons: list[str] = []
        per_session: dict[int, list[tuple[int, Any]]] = {}
        infos: list[tuple[int, int, dict[str, Any]]] = []  # session records, stored once the steps' rows are
        info_seqs: dict[int, int | None] = {}  # each session's stored session record's seq

        def refuse(session: int, seq: int, rec: dict[str, Any], why: str) -> None:
            reasons.append(f"session {session} seq {seq}: {why}")
            self._x("INSERT INTO telemetry_refused (device_id, docking_id, session, seq, reason, record, received_at) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (device_id, docking_id, session, seq, why,
                     json.dumps(rec, separators=(",", ":"), sort_keys=True, default=str), stamp))

        with self._tx():
            if not self.has_device(device_id):
                raise IntegrityViolation(f"telemetry for unknown device {device_id!r}")
            stamp = self._stamp()
            for rec in records:
                session, seq = int(rec["session"]), int(rec["seq"])
                if self.identity and is_session_record(rec):  # what the session was: onto its row, after the steps
                    why = record_problem(rec) or session_problem(rec)
                    if why is None:
                        infos.append((session, seq, rec))
                        continue
                else:
                    why = record_problem(rec) or column_problem(rec)
                    if why is None:
                        if session not in info_seqs:  # once per session of the batch, not per record
                            info_seqs[session] = self._session_record_seq(device_id, session)
                        if info_seqs[session] == seq:
                            why = (f"(session {session}, seq {seq}) is already its session record: a key reused by "
                                   "the wheelchair (lost counters?), kept aside, the session record stands")
                if why is None:
                    values = [_list(rec.get(f)) if f in LIST_FIELDS else _scalar(rec.get(f)) for f in TELEMETRY_FIELDS]
                    extra = {k: v for k, v in rec.items() if k not in TELEMETRY_FIELDS and k not in ("seq", "session")}
                    row = (*values, json.dumps(extra, separators=(",", ":"), sort_keys=True) if extra else None)
                    inserted, why = self._in_savepoint(
                        lambda: self._x(sql, (device_id, session, seq, docking_id, *row)).rowcount == 1)
                    if why is None:
                        if inserted:
                            stored += 1
                            per_session.setdefault(session, []).append((seq, _scalar(rec.get("t_us"))))
                            continue
                        if _same_row(self._one(same, (device_id, session, seq)), row):
                            duplicates += 1
                            continue
                        why = (f"(session {session}, seq {seq}) is already stored with different content: a key "
                               "reused by the wheelchair (lost counters?), kept aside, not counted as a duplicate")
                refuse(session, seq, rec, why)
            for session, items in per_session.items():
                seqs = [s for s, _ in items]
                times = [t for _, t in items if isinstance(t, int)]
                # CASE, not min()/LEAST(): the engines disagree on two-argument min and on NULLs in LEAST
                self._x(
                    "INSERT INTO sessions (device_id, session, rows, first_seq, last_seq, first_t_us, last_t_us, "
                    "first_uploaded_at, last_uploaded_at" + (", patient" if self.identity else "") + ") "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?" + (", (SELECT d.patient FROM devices d WHERE d.device_id = ?)"
                                                           if self.identity else "") + ") "
                    "ON CONFLICT (device_id, session) DO UPDATE SET rows = sessions.rows + excluded.rows, "
                    "first_seq = CASE WHEN excluded.first_seq < sessions.first_seq THEN excluded.first_seq "
                    "ELSE sessions.first_seq END, "
                    "last_seq = CASE WHEN excluded.last_seq > sessions.last_seq THEN excluded.last_seq "
                    "ELSE sessions.last_seq END, "
                    "first_t_us = CASE WHEN sessions.first_t_us IS NULL OR excluded.first_t_us < sessions.first_t_us "
                    "THEN excluded.first_t_us ELSE sessions.first_t_us END, "
                    "last_t_us = CASE WHEN sessions.last_t_us IS NULL OR excluded.last_t_us > sessions.last_t_us "
                    "THEN excluded.last_t_us ELSE sessions.last_t_us END, "
                    "last_uploaded_at = excluded.last_uploaded_at",
                    (device_id, session, len(items), min(seqs), max(seqs), min(times) if times else None,
                     max(times) if times else None, stamp, stamp, *((device_id,) if self.identity else ())))
            for session, seq, rec in infos:  # dock.station.sessions; under its own savepoint, as a step record is
                done, refused = self._in_savepoint(
                    lambda: self._store_session_record(device_id, session, seq, rec, stamp))
                done = refused or done
                if done in ("stored", "duplicate"):
                    stored, duplicates = stored + (done == "stored"), duplicates + (done == "duplicate")
                else:
                    refuse(session, seq, rec, done)
            self._x("UPDATE dockings SET rows_stored = rows_stored + ?, rows_duplicate = rows_duplicate + ? "
                    "WHERE docking_id = ?", (stored, duplicates, docking_id))
        return StoredBatch(stored, duplicates, tuple(reasons))

    def _in_savepoint(self, write: Callable[[], T]) -> tuple[T | None, str | None]:
        """``write()`` under a savepoint: (its result, None), or (None, why the store refused it) with only this
        record's write rolled back, not the batch's."""
        self._x("SAVEPOINT rec")
        try:
            result = write()
            self._x("RELEASE SAVEPOINT rec")
        except (BackendError, IntegrityViolation, OverflowError) as exc:
            self._x("ROLLBACK TO SAVEPOINT rec")
            self._x("RELEASE SAVEPOINT rec")
            return None, f"the store refused it: {str(exc)[:200]}"
        return result, None

    def refused_telemetry(self, device_id: str | None = None) -> list[dict[str, Any]]:
        """Records kept aside (``telemetry_refused``), oldest first, each with ``reason`` and the ``record`` JSON."""
        sql = ("SELECT device_id, docking_id, session, seq, reason, record, received_at FROM telemetry_refused"
               + (" WHERE device_id = ?" if device_id else "") + " ORDER BY refused_id")
        return list(self._dicts(sql, (device_id,) if device_id else ()))

    def telemetry(self, device_id: str | None = None, session: int | None = None) -> Iterator[dict[str, Any]]:
        """Stored rows (columns as in the table), ordered by device, session, seq; only one session's with
        ``session`` (and ``device_id``: the primary key's prefix)."""
        if session is not None and device_id is None:
            raise ValueError("a session is one device's: give device_id with session")
        where = (" WHERE device_id = ?" if device_id else "") + (" AND session = ?" if session is not None else "")
        args = (device_id,) if device_id else ()
        yield from self._dicts("SELECT * FROM telemetry" + where + " ORDER BY device_id, session, seq",
                               args + ((session,) if session is not None else ()))

    def telemetry_keys(self, device_id: str) -> list[tuple[int, int]]:
        return [(int(a), int(b)) for a, b in self._all(
            "SELECT session, seq FROM telemetry WHERE device_id = ? ORDER BY session, seq", (device_id,))]

    def last_telemetry_docking(self, device_id: str) -> int:
        """The newest docking that stored telemetry for the device (0: none)."""
        row = self._one("SELECT max(docking_id) FROM telemetry WHERE device_id = ?", (device_id,))
        return int(row[0]) if row and row[0] is not None else 0

    def devices_with_new_telemetry(self) -> list[str]:
        """Devices with telemetry stored after their last fine-tune's (every device with telemetry if none)."""
        rows = self._all(
            "SELECT t.device_id FROM telemetry t GROUP BY t.device_id HAVING max(t.docking_id) > "
            "coalesce((SELECT max(f.upto_docking_id) FROM finetunes f WHERE f.device_id = t.device_id), 0) "
            "ORDER BY t.device_id")
        return [r[0] for r in rows]
