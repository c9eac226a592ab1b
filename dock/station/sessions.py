"""What each stored session was: the wheelchair's session record (:mod:`rehab_link.records`) kept on the
session's row (schema 5), and the queries by patient and device.

:class:`SessionStore` is mixed into :class:`dock.station.store.Store` (it uses the store's statement helpers and runs
inside :meth:`~dock.station.store.Store.store_telemetry`'s transaction): one concept, kept out of the store's file.

* A session record is stored on its session's row (created with ``rows`` 0 if no step record came before it),
  with its ``seq`` as ``info_seq``. The same record again (a re-sent batch) is a duplicate; a different one for
  a session that already has one is kept aside with the reason, as any conflicting record is.
* The patient: the record's, or else the device's default (``add-device --patient-id``) as it was when the
  session's first record arrived, so re-assigning a device later does not rewrite history.
* The link's key names one record: a session record whose ``(session, seq)`` is a stored step record's, or a step
  record whose key is its session's ``info_seq``, is kept aside (the first stands), as a reused key is.
* Old rows, and sessions of chairs that send no session record, read None for every identity field.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rehab_link.records import SESSION_COUNT_FIELDS, SESSION_NUMBER_FIELDS, SESSION_TEXT_FIELDS, stop_causes

#: The schema version that added the identity columns (dock.station.schema's _V5).
IDENTITY_SCHEMA = 5
#: The identity / outcome columns of ``sessions`` (schema 5), in :class:`SessionRow`'s order after the counts.
IDENTITY_COLUMNS: tuple[str, ...] = ("patient", "exercise", "image_sha256", "image_version", "actor", "started",
                                     "pace_s", "repetitions_asked", "repetitions", "timed_out", "stops",
                                     "stop_causes", "faults", "outcome")
_BASE_COLUMNS = ("device_id", "session", "rows", "first_seq", "last_seq", "first_t_us", "last_t_us",
                 "first_uploaded_at", "last_uploaded_at")
assert set(IDENTITY_COLUMNS) == {*SESSION_TEXT_FIELDS, *SESSION_COUNT_FIELDS, *SESSION_NUMBER_FIELDS, "stop_causes"}


@dataclass(frozen=True)
class SessionRow:
    """One stored session: its counts, and what it was (None where an old row or an old chair lacks it).

    ``stops``: protective stops by cause (``{"force_limit": 1}``; ``{}``: none), ``started``: ISO-8601 UTC."""

    device_id: str
    session: int
    rows: int
    first_seq: int
    last_seq: int
    first_t_us: int | None
    last_t_us: int | None
    first_uploaded_at: str
    last_uploaded_at: str
    patient: str | None = None
    exercise: str | None = None
    image_sha256: str | None = None
    image_version: str | None = None
    actor: str | None = None
    started: str | None = None
    pace_s: float | None = None
    repetitions_asked: int | None = None
    repetitions: int | None = None
    timed_out: int | None = None
    stops: dict[str, int] | None = None
    faults: int | None = None
    outcome: str | None = None

    @property
    def stop_count(self) -> int | None:
        return None if self.stops is None else sum(self.stops.values())

    @classmethod
    def from_row(cls, r: tuple) -> SessionRow:
        base, ident = r[:len(_BASE_COLUMNS)], dict(zip(IDENTITY_COLUMNS, r[len(_BASE_COLUMNS):]))
        causes = ident.pop("stop_causes")
        total = ident.pop("stops")
        stops = json.loads(causes) if causes else ({} if total == 0 else None)
        if stops is not None and total and sum(stops.values()) < total:  # stops the chair counted but did not name
            stops = {**stops, "unnamed": total - sum(stops.values())}
        return cls(*base, **ident, stops=stops)


_SELECT = f"SELECT {', '.join(_BASE_COLUMNS + IDENTITY_COLUMNS)} FROM sessions"
_SELECT_BASE = f"SELECT {', '.join(_BASE_COLUMNS)}, {', '.join(['NULL'] * len(IDENTITY_COLUMNS))} FROM sessions"


def _values(rec: Mapping[str, Any]) -> dict[str, Any]:
    """The identity columns of a session record (stop causes as sorted JSON)."""
    out = {c: rec.get(c) for c in IDENTITY_COLUMNS if c != "stop_causes"}
    if out.get("pace_s") is not None:
        out["pace_s"] = float(out["pace_s"])
    causes = stop_causes(rec)
    out["stop_causes"] = json.dumps(causes, sort_keys=True, separators=(",", ":")) if causes or rec.get("stops") is not None else None
    return out


class SessionStore:
    """The session half of :class:`dock.station.store.Store` (module docstring)."""

    # provided by Store
    _one: Any
    _all: Any
    _x: Any
    _tx: Any
    identity: bool  # the database has the identity columns (schema >= IDENTITY_SCHEMA)

    def _store_session_record(self, device_id: str, session: int, seq: int, rec: Mapping[str, Any],
                              stamp: str) -> str | None:
        """Store one (checked) session record in the open transaction: ``"stored"``, ``"duplicate"``, or why it
        is kept aside (a line)."""
        values = _values(rec)
        cols = ", ".join(IDENTITY_COLUMNS)
        if self._one("SELECT 1 FROM telemetry WHERE device_id = ? AND session = ? AND seq = ?", (device_id, session, seq)):
            return (f"(session {session}, seq {seq}) is already a step record: a key reused by the wheelchair (lost "
                    "counters?), kept aside, the step record stands")
        row = self._one(f"SELECT info_seq, {cols} FROM sessions WHERE device_id = ? AND session = ?", (device_id, session))
        if row is not None and row[0] is not None:
            stored = dict(zip(IDENTITY_COLUMNS, row[1:]))
            same = int(row[0]) == seq and all(v is None or stored[c] == v for c, v in values.items())
            if same:
                return "duplicate"
            return (f"session {session} already has its session record (seq {row[0]}) with other content: kept aside, "
                    "the stored one stands")
        patient_default = "(SELECT d.patient FROM devices d WHERE d.device_id = ?)"
        sets = ", ".join(f"{c} = excluded.{c}" for c in IDENTITY_COLUMNS if c != "patient")
        self._x(
            f"INSERT INTO sessions (device_id, session, rows, first_seq, last_seq, first_t_us, last_t_us, "
            f"first_uploaded_at, last_uploaded_at, info_seq, {cols}) VALUES (?, ?, 0, ?, ?, NULL, NULL, ?, ?, ?, "
            f"coalesce(?, {patient_default}), {', '.join('?' * (len(IDENTITY_COLUMNS) - 1))}) "
            f"ON CONFLICT (device_id, session) DO UPDATE SET info_seq = excluded.info_seq, "
            f"patient = coalesce(?, sessions.patient), {sets}, last_uploaded_at = excluded.last_uploaded_at",
            (device_id, session, seq, seq, stamp, stamp, seq, values["patient"], device_id,
             *(values[c] for c in IDENTITY_COLUMNS if c != "patient"), values["patient"]))
        return "stored"

    def _session_record_seq(self, device_id: str, session: int) -> int | None:
        """The ``seq`` of the session's stored session record (None: none, or no identity columns)."""
        if not self.identity:
            return None
        row = self._one("SELECT info_seq FROM sessions WHERE device_id = ? AND session = ?", (device_id, session))
        return None if row is None or row[0] is None else int(row[0])

    def sessions(self, device_id: str | None = None, patient: str | None = None) -> list[SessionRow]:
        """Stored sessions, by device and session id; only the device's and / or the patient's when given."""
        where, args = [], []
        if device_id is not None:
            where.append("device_id = ?")
            args.append(device_id)
        if patient is not None:
            where.append("patient = ?")
            args.append(patient)
        if patient is not None and not self.identity:
            return []
        sql = (_SELECT if self.identity else _SELECT_BASE) + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY device_id, session"
        return [SessionRow.from_row(r) for r in self._all(sql, tuple(args))]

    def patients(self) -> list[str]:
        """Every pseudonymous patient id the dock knows: of stored sessions and devices' defaults, sorted."""
        if not self.identity:
            return []
        rows = self._all("SELECT patient FROM sessions WHERE patient IS NOT NULL UNION "
                         "SELECT patient FROM devices WHERE patient IS NOT NULL")
        return sorted({r[0] for r in rows})

    def set_device_patient(self, device_id: str, patient: str | None) -> None:
        """The device's default patient (its later sessions that name none are filed under it)."""
        with self._tx():
            self._x("UPDATE devices SET patient = ? WHERE device_id = ?", (patient, device_id))
