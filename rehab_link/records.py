"""The telemetry record, declared once: what the wheelchair writes per RL step and per session, and what the dock
stores of it. Standard library only (both sides import it; neither imports the other).

**Step record** (one per RL step, :data:`STEP_FIELDS` in this order, beside the link's key ``seq`` and
``session``): ``t_us`` (kernel time of the observation), ``repetition``, ``step`` (RL step within the
repetition, from 0), ``obs`` (the actor's observation), ``action`` (the actor's output, env units),
``command`` (``[steps, interval_us]`` sent), ``force_top_n``, ``force_bottom_n``, ``angle_deg``,
``latency_us`` (modelled inference latency), ``spikes``, ``time_steps``, ``energy_uj``, ``response_us``
(release or step → command sent). :data:`LIST_FIELDS` are lists of numbers, :data:`INT_FIELDS` integers, the
rest numbers.

**Session record** (one per session, written when the session ends, after its last step record, with the next
``seq`` and the same ``session``): ``kind`` = :data:`SESSION_KIND` and what the session was —

* identity: ``patient`` (a pseudonymous id, :func:`check_patient_id`, or absent: the dock then keeps the device's
  default patient from ``neurehab dock add-device --patient-id``), ``exercise`` (its name), ``image_sha256``
  (64 lowercase hex), ``image_version`` (``MAJOR.MINOR.PATCH[+BUILD]``), ``actor`` (the run the image was exported
  from, its metadata's ``run``), ``started`` (ISO-8601 UTC, ``YYYY-MM-DDTHH:MM:SS[.fff]Z``: the chair's clock
  at start), ``pace_s`` (the prescribed movement duration of one flexion, the env's D);
* outcome: ``repetitions_asked``, ``repetitions`` (reached the target), ``timed_out``, ``stops`` (protective
  stops) and one ``stops_<cause>`` per cause that occurred (counts), ``faults``, ``outcome`` (the session's
  outcome name).

Every field but ``kind`` may be absent or null (a chair that does not know it). Nothing here changes the link's
frames or messages: the session record is a telemetry record like the others, so it is acknowledged, erased
and stored exactly once by the same machinery, a dock of an older version stores it as a row with extra
fields, and a chair of an older version simply sends none (the dock's session then has no identity, None).
:func:`session_problem` is the one statement of a session record's limits: a dock keeps a record that breaks
them aside with that line as the reason, as it does any bad record.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from datetime import datetime, timezone
from typing import Any

from rehab_link.messages import _HEX64, _show

#: The step record: ``(field, Python type on the wheelchair, what it is)`` in the order the wheelchair writes them.
#: The firmware's ``RLStepRecord`` is made from it and the dock's columns follow it; a ``tuple`` travels as a
#: JSON list of numbers, an ``int`` is an INTEGER column, a ``float`` a REAL one.
STEP_RECORD: tuple[tuple[str, Any, str], ...] = (
    ("t_us", int, "kernel time of the observation, µs"),
    ("repetition", int, "the repetition, from 1"),
    ("step", int, "RL step within the repetition, from 0"),
    ("obs", tuple[float, ...], "the actor's observation"),
    ("action", tuple[float, ...], "the actor's output, env units"),
    ("command", tuple[int, int], "[steps, interval_us] sent to the stepper"),
    ("force_top_n", float, "top cuff force, N"),
    ("force_bottom_n", float, "bottom cuff force, N"),
    ("angle_deg", float, "arm angle, degrees"),
    ("latency_us", float, "modelled inference latency, µs"),
    ("spikes", int, "spikes of the inference"),
    ("time_steps", int, "time steps the inference ran"),
    ("energy_uj", float, "modelled energy of the inference, µJ"),
    ("response_us", int, "release or step → command sent, µs"),
)
#: Per-RL-step fields, in the order the wheelchair writes them (each has its own column at the dock).
STEP_FIELDS: tuple[str, ...] = tuple(name for name, _, _ in STEP_RECORD)
#: Step fields that hold a list of numbers.
LIST_FIELDS: frozenset[str] = frozenset(name for name, kind, _ in STEP_RECORD if getattr(kind, "__origin__", None) is tuple)
#: Step fields that hold an integer (the others outside :data:`LIST_FIELDS` hold a number).
INT_FIELDS: frozenset[str] = frozenset(name for name, kind, _ in STEP_RECORD if kind is int)
#: The link's key of every record (rehab_link.messages.record checks it).
KEY_FIELDS: tuple[str, ...] = ("seq", "session")

#: The field that marks a session record, and its value.
KIND_FIELD = "kind"
SESSION_KIND = "session"
#: Text fields of a session record.
SESSION_TEXT_FIELDS: tuple[str, ...] = ("patient", "exercise", "image_sha256", "image_version", "actor", "started",
                                        "outcome")
#: Count fields of a session record (non-negative integers).
SESSION_COUNT_FIELDS: tuple[str, ...] = ("repetitions_asked", "repetitions", "timed_out", "stops", "faults")
#: Number fields of a session record (finite, ≥ 0).
SESSION_NUMBER_FIELDS: tuple[str, ...] = ("pace_s",)
#: Prefix of the per-cause stop counts (``stops_force_limit``: 2).
STOP_CAUSE_PREFIX = "stops_"
SESSION_FIELDS: tuple[str, ...] = (*SESSION_TEXT_FIELDS, *SESSION_COUNT_FIELDS, *SESSION_NUMBER_FIELDS)

#: A patient id: what a pseudonym needs, nothing that could carry a name's accents, a path or markup.
PATIENT_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_VERSION = re.compile(r"^\d{1,5}\.\d{1,5}\.\d{1,5}(\+\d{1,10})?$")
_STARTED = re.compile(r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d{1,6})?Z$")
_CAUSE = re.compile(r"^[a-z][a-z0-9_]{0,40}$")
#: Longest text of a session record's name-like fields (exercise, actor, outcome).
MAX_NAME = 120
#: The years a session's ``started`` may name: from the epoch (a chair whose clock was never set reads 1970) to
#: 2999; a year beyond is a broken clock, and would put the progress report's date axes past what they can draw.
STARTED_YEARS: tuple[int, int] = (1970, 2999)
#: Highest count a session record may hold (a session of more repetitions is no session).
MAX_COUNT = 1_000_000


class RecordError(ValueError):
    """A session identity value is unusable (one line naming it and what would do)."""


def check_patient_id(value: Any, where: str = "patient id") -> str:
    """``value`` if it is a pseudonymous patient id (1–64 of ``A-Z a-z 0-9 _ . -``), else :class:`RecordError`."""
    if not isinstance(value, str) or not PATIENT_ID.match(value):
        if isinstance(value, str) and len(value) > 64:
            why = f"is {len(value)} characters long, at most 64 allowed"
        elif isinstance(value, str) and any(ord(c) < 32 or ord(c) == 127 for c in value):
            why = "holds control characters"
        elif isinstance(value, str) and not value.isascii():
            why = "holds non-ASCII characters"
        elif isinstance(value, str) and not value:
            why = "is empty"
        elif isinstance(value, str):
            why = "holds characters other than A-Z a-z 0-9 _ . -"
        else:
            why = f"must be a string, got {type(value).__name__}"
        raise RecordError(f"{where} {_show(value)} {why}: use a pseudonym of 1-64 of A-Z a-z 0-9 _ . - "
                          "(never the patient's name)")
    return value


def check_started(value: Any, where: str = "started") -> str:
    """An ISO-8601 UTC time ``YYYY-MM-DDTHH:MM:SS[.fff]Z`` that is a real date in :data:`STARTED_YEARS`, else
    :class:`RecordError`."""
    if not isinstance(value, str) or not _STARTED.match(value):
        raise RecordError(f"{where} {_show(value)} is not an ISO-8601 UTC time like 2026-12-24T09:30:00Z")
    try:
        year = parse_started(value).year
    except ValueError:
        raise RecordError(f"{where} {_show(value)} is not a real date and time") from None
    if not STARTED_YEARS[0] <= year <= STARTED_YEARS[1]:
        raise RecordError(f"{where} {_show(value)} is outside the years {STARTED_YEARS[0]}-{STARTED_YEARS[1]}: "
                          "set the chair's clock")
    return value


def parse_started(value: str) -> datetime:
    """A session's ``started`` as an aware UTC datetime."""
    return datetime.strptime(value.rstrip("Z").split(".")[0], "%Y-%m-%dT%H:%M:%S").replace(tzinfo=timezone.utc)


def format_started(t: float) -> str:
    """Seconds since the epoch as a session's ``started`` (millisecond precision)."""
    dt = datetime.fromtimestamp(t, timezone.utc)
    return dt.strftime("%Y-%m-%dT%H:%M:%S") + f".{dt.microsecond // 1000:03d}Z"


def is_session_record(rec: Mapping[str, Any]) -> bool:
    """Whether a telemetry record is a session record (not an RL step)."""
    return rec.get(KIND_FIELD) == SESSION_KIND


def stop_causes(rec: Mapping[str, Any]) -> dict[str, int]:
    """The per-cause stop counts of a session record (``{"force_limit": 2}``)."""
    return {k[len(STOP_CAUSE_PREFIX):]: int(v) for k, v in rec.items()
            if k.startswith(STOP_CAUSE_PREFIX) and isinstance(v, int) and not isinstance(v, bool)}


def _is_count(v: Any) -> bool:
    """Whether ``v`` is a session record's count: an integer (not a bool) in [0, MAX_COUNT]."""
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_COUNT


def session_problem(rec: Mapping[str, Any]) -> str | None:
    """Why a session record breaks its limits (module docstring), or None: one line naming the field and value."""
    known = {*KEY_FIELDS, KIND_FIELD, *SESSION_FIELDS}
    for key, value in rec.items():
        if key in known or value is None:
            continue
        if key.startswith(STOP_CAUSE_PREFIX):
            cause = key[len(STOP_CAUSE_PREFIX):]
            if not _CAUSE.match(cause):
                return f"field {key}: {_show(cause)} is not a stop cause name ([a-z][a-z0-9_]*)"
            if not _is_count(value):
                return f"field {key}: a stop count must be an integer in [0, {MAX_COUNT}], got {_show(value)}"
            continue
        return f"field {key} is not a session record field ({', '.join(SESSION_FIELDS)}, {STOP_CAUSE_PREFIX}<cause>)"
    try:
        for key in SESSION_TEXT_FIELDS:
            v = rec.get(key)
            if v is None:
                continue
            if key == "patient":
                check_patient_id(v, "field patient")
            elif key == "started":
                check_started(v, "field started")
            elif not isinstance(v, str):
                return f"field {key} must be text, got {type(v).__name__}"
            elif key == "image_sha256" and not _HEX64.match(v):
                return f"field image_sha256 {_show(v)} is not 64 lowercase hex digits"
            elif key == "image_version" and not _VERSION.match(v):
                return f"field image_version {_show(v)} is not MAJOR.MINOR.PATCH[+BUILD]"
            elif not v or len(v) > MAX_NAME or not v.isprintable():
                return f"field {key} {_show(v)} must be 1 to {MAX_NAME} printable characters"
    except RecordError as exc:
        return str(exc)
    for key in SESSION_COUNT_FIELDS:
        v = rec.get(key)
        if v is not None and not _is_count(v):
            return f"field {key} must be an integer in [0, {MAX_COUNT}], got {_show(v)}"
    for key in SESSION_NUMBER_FIELDS:
        v = rec.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1e6):
            return f"field {key} must be a finite number in [0, 1e6], got {_show(v)}"
    causes = stop_causes(rec)
    if isinstance(rec.get("stops"), int) and sum(causes.values()) > rec["stops"]:
        return f"stops by cause add up to {sum(causes.values())}, more than stops {rec['stops']}"
    return None
