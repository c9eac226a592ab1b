"""The session record the wheelchair writes when a session ends: what the session was (patient, exercise, image,
actor, start time) and how it went (repetitions, time-outs, protective stops by cause, faults).

The fields are :mod:`rehab_link.records`' session record; :func:`session_info` reads them off the wheelchair
and its summary (:func:`firmware_sim.summary.summarise`), :func:`close_session` appends the record to the
telemetry log after the session's step records, so the next docking uploads it with them.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from typing import Any

from firmware_sim.wheelchair import Wheelchair
from rehab_link.errors import escape_controls
from rehab_link.records import MAX_NAME, STOP_CAUSE_PREFIX, format_started, session_problem


def session_info(w: Wheelchair, summary: dict[str, Any], *, patient: str | None, started: str) -> dict[str, Any]:
    """The session record's fields (:mod:`rehab_link.records`) of a finished session; None where unknown."""
    image = summary.get("image") or {}
    session = summary.get("session") or {}
    data = w.boot.data if image.get("runs") and not w.refused else None
    info: dict[str, Any] = {
        "patient": patient,
        "exercise": summary.get("exercise"),
        # the image file's SHA-256: the identity the dock's images, flash jobs and STATUS use
        "image_sha256": hashlib.sha256(data).hexdigest() if data is not None else None,
        "image_version": image.get("version") if data is not None else None,
        "actor": ((image.get("metadata") or {}).get("run") or None) if data is not None else None,
        "started": started,
        "pace_s": float(w.plant.cfg.exercise_duration_s),
        "repetitions_asked": session.get("repetitions_target"),
        "repetitions": session.get("repetitions_done"),
        "timed_out": sum(1 for r in session.get("repetitions", []) if r.get("outcome") == "timeout"),
        "stops": len(summary.get("protective_stops", [])),
        "faults": len(summary.get("faults", [])),
        "outcome": (summary.get("outcome") or {}).get("name"),
    }
    for cause, n in sorted((summary.get("stop_causes") or {}).items()):
        info[STOP_CAUSE_PREFIX + str(cause)] = int(n)
    if isinstance(info["actor"], str):
        info["actor"] = printable_name(info["actor"])
    return info


def printable_name(name: str) -> str | None:
    """A name an image carries (its ``metadata.run``: any text a signer wrote), as a session record's text field:
    each character that is not printable as its escape (a newline as ``\\n``), cut to ``MAX_NAME``; None if
    empty. The image is signed, so the name is the dock's word, but a record the dock refuses is a session lost."""
    shown = escape_controls(name)[:MAX_NAME]
    return shown or None


def close_session(w: Wheelchair, summary: dict[str, Any], *, patient: str | None = None,
                  started: str | None = None, now: Callable[[], float] = time.time) -> dict[str, Any]:
    """Write the session record into the wheelchair's telemetry log (flushed to its flash) and return it.
    ``started``: the session's start as the chair's clock read it (default: ``now()``)."""
    info = session_info(w, summary, patient=patient, started=started or format_started(now()))
    why = session_problem(info)
    if why is not None:  # the chair's own values: a bug, never something to send
        w.firmware.telemetry.flush()  # but the session's step records are not lost with it
        raise ValueError(f"session record: {why}")
    w.firmware.telemetry.close_session(info)
    return info
