"""The dock view's pages, each built from an open :class:`dock.station.store.Store` with its read methods only.

One function per route (``dock.station.web.app`` maps them); each returns the whole page's HTML or raises
:class:`NotFound` for an id the store does not hold. Long lists are cut to their newest :data:`MAX_ROWS` with a
note naming the command that lists them all, so a page stays small however long the dock has run.

A session's id in a URL is ``DEVICE:SESSION`` (:func:`session_key`), since a session number is unique per
device only; the number is split off at the last ``:``, so a device id may hold ``:`` itself.
The identity a session carries (patient, exercise, image, actor, start, outcome) is shown where the store's
rows have it; rows from before the schema recorded it show ``-``.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence
from typing import Any

from dock.station.store import Device, FlashJob, JobState, SessionRow, Store, iso
from dock.station.web.html import Links, Markup, esc, heading, page, para, span, table, with_nav
from neuromorphic_coproc.keys import key_id_hex
from rehab_link.messages import session_ordinal

#: rows kept in a long table (newest first)
MAX_ROWS = 100
#: seconds between the fleet page's reloads (a <meta> refresh: works with JavaScript off)
FLEET_REFRESH_S = 10
#: what a session row says about itself, where the store has it: (attribute, column header)
IDENTITY = (("patient", "patient"), ("exercise", "exercise"), ("image_version", "image"), ("actor", "actor"),
            ("started", "started"), ("repetitions", "repetitions"), ("timed_out", "timed out"), ("stops", "stops"),
            ("faults", "faults"), ("outcome", "outcome"))
_JOB_CLASS = {JobState.CONFIRMED: "ok", JobState.QUEUED: "wait", JobState.INSTALLED: "wait",
              JobState.REVERTED: "bad", JobState.REFUSED: "bad", JobState.FAILED: "bad"}


_NUMBER = re.compile(r"[0-9]{1,20}")


class NotFound(LookupError):
    """An id the store does not hold (a 404 page naming it)."""


def session_key(row: SessionRow) -> str:
    return f"{row.device_id}:{row.session}"


def parse_session_key(key: str) -> tuple[str, int]:
    """``DEVICE:SESSION`` → (device id, session number); :class:`NotFound` for anything else."""
    device, sep, number = key.rpartition(":")
    if not sep or not device or not _NUMBER.fullmatch(number):  # ASCII digits only: "²".isdigit() is True
        raise NotFound(f"{key!r} is not a session id (DEVICE:SESSION, as the sessions page links them)")
    return device, int(number)


def _identity(row: SessionRow, name: str) -> Any:
    # None where a row predates the fields (the schema migration that records a session's identity)
    value = getattr(row, name, None)
    if name == "started":
        return when(value)
    if name == "outcome" and isinstance(value, str):
        return value.replace("_", " ")
    if isinstance(value, dict):  # counts by cause (protective stops): "force_limit 1, stall 2"; {} is none
        return ", ".join(f"{k} {v}" for k, v in sorted(value.items())) or "none"
    return value


def when(stamp: str | None) -> str | None:
    """A store time (ISO-8601 UTC, ``2026-12-24T02:48:00.254Z``) as ``2026-12-24 02:48:00`` (UTC, as the header says)."""
    if not stamp or len(stamp) < 19 or stamp[10] != "T":
        return stamp
    return f"{stamp[:10]} {stamp[11:19]}"


def _short(sha: str | None) -> str | None:
    return None if not sha else f"{sha[:12]}…"


def _job_state(job: FlashJob) -> Markup:
    return span(_JOB_CLASS.get(job.state, ""), job.state.value)


def _newest(rows: Sequence[Any], what: str, command: str | None = None) -> tuple[list[Any], list[Markup]]:
    """The newest :data:`MAX_ROWS` of ``rows`` (oldest first in), newest first out, and a note if some were cut."""
    kept = list(reversed(rows))[:MAX_ROWS]
    if len(rows) <= MAX_ROWS:
        return kept, []
    tail = [" (", Markup(f"<code>{esc(command)}</code>"), " lists them all)"] if command else []
    return kept, [para(f"Showing the newest {MAX_ROWS} of {len(rows)} {what}", *tail, ".", cls="note")]


def _job_rows(jobs: Sequence[FlashJob], links: Links, with_device: bool) -> list[list[object]]:
    return [[j.job_id, *([links.a(j.device_id, "devices", j.device_id)] if with_device else []), j.version,
             _short(j.sha256), _job_state(j), f"{j.acked_offset}/{j.size} B", j.attempts, j.reason or None]
            for j in jobs]


def _job_header(with_device: bool) -> list[str]:
    return ["job", *(["device"] if with_device else []), "version", "image (SHA-256)", "state", "sent", "attempts",
            "reason"]


def _session_rows(rows: Sequence[SessionRow], links: Links, with_device: bool) -> list[list[object]]:
    return [[links.a(f"boot {session_ordinal(r.session)}", "sessions", session_key(r)),
             *([links.a(r.device_id, "devices", r.device_id)] if with_device else []),
             *[_patient_link(r, links) if name == "patient" else _identity(r, name) for name, _ in IDENTITY],
             r.rows, when(r.last_uploaded_at)] for r in rows]


def _patient_link(row: SessionRow, links: Links) -> object:
    patient = _identity(row, "patient")
    return None if patient is None else links.a(patient, "patients", patient)


def _session_header(with_device: bool) -> list[str]:
    return ["session", *(["device"] if with_device else []), *[h for _, h in IDENTITY], "records", "uploaded"]


def _active(d: Device) -> str | None:
    if not d.active_sha256 and not d.active_version:
        return None
    return f"{d.active_version or '?'} ({_short(d.active_sha256) or 'no hash'})"


def fleet_page(store: Store, links: Links, now: Callable[[], float] = time.time) -> str:
    """``/``: every device with its active and pending images, last docking and sessions; the flash jobs."""
    devices = store.devices()
    jobs = store.jobs()
    sessions = store.sessions()
    per_device = {d.device_id: 0 for d in devices}
    for s in sessions:
        per_device[s.device_id] = per_device.get(s.device_id, 0) + 1
    last_docking: dict[str, dict[str, Any]] = {}
    for k in store.dockings():  # oldest first: the last one per device stays
        last_docking[k["device_id"]] = k
    last_job = {j.device_id: j for j in jobs}  # oldest first too: one pass, not one scan of the jobs per device
    rows = []
    for d in devices:
        last = last_docking.get(d.device_id)
        lj = last_job.get(d.device_id)
        rows.append([links.a(d.device_id, "devices", d.device_id), d.label or None, when(d.last_seen_at), _active(d),
                     _short(d.candidate_sha256), d.pending,
                     None if last is None else f"{when(last['started_at'])}: {last['outcome'] or 'in progress'}"
                     + (f", image {last['image_outcome']}" if last.get("image_outcome") else ""),
                     per_device[d.device_id],
                     None if lj is None else Markup(f"{esc(lj.version)} {_job_state(lj)}")])
    queued = sum(1 for j in jobs if j.state is JobState.QUEUED)
    shown, note = _newest(jobs, "flash jobs", "neurehab dock devices --json")
    body = [para(f"{len(devices)} device(s), {len(sessions)} session(s) uploaded, {queued} flash job(s) waiting for "
                 f"a docking. Times are UTC. This page reloads every {FLEET_REFRESH_S} s; read at {when(iso(now()))}.",
                 cls="note"),
            heading(2, "Devices"),
            table(["device", "label", "last seen", "active image", "candidate", "pending", "last docking",
                   "sessions", "last flash job"], rows,
                  "Active: the image the wheelchair reported running at its last docking (version, file SHA-256). "
                  "Candidate and pending: an image in its test slot and the wheelchair's own word on it."),
            heading(2, "Flash jobs"), *note,
            table(_job_header(True), _job_rows(shown, links, True), "Newest first. Sent: bytes the wheelchair "
                  "acknowledged of the image.")]
    return page("Fleet", body, links, refresh_s=FLEET_REFRESH_S)


def device_page(store: Store, links: Links, device_id: str) -> str:
    """``/devices/<id>``: one device's images, keys, dockings, flash jobs, sessions and fine-tunes."""
    d = store.device(device_id)
    if d is None:
        raise NotFound(f"no device {device_id!r} at this dock")
    keys = [key_id_hex(k) for k in store.device_keys(device_id)]
    dockings, dnote = _newest(store.dockings(device_id), "dockings")
    sessions = store.sessions(device_id)
    shown, snote = _newest(sessions, "sessions", f"neurehab dock sessions --db DB --device {device_id}")
    finetunes = store.finetunes(device_id)
    body = [table(["", "this device"], [["label", d.label or None], ["added", when(d.added_at)],
                                         ["last seen", when(d.last_seen_at)],
                             ["active image", _active(d)], ["candidate", _short(d.candidate_sha256)],
                             ["pending", d.pending], ["trusted keys", ", ".join(keys) or None]]),
            para(links.a("Progress across this device's sessions", "devices", device_id, "progress")),
            heading(2, "Sessions"), *snote,
            table(_session_header(False), _session_rows(shown, links, False)),
            heading(2, "Dockings"), *dnote,
            table(["docking", "peer", "started", "ended", "outcome", "records stored", "duplicates", "image",
                   "image outcome"],
                  [[k["docking_id"], k["peer"], when(k["started_at"]), when(k["ended_at"]), k["outcome"], k["rows_stored"],
                    k["rows_duplicate"], _short(k["image_sha256"]), k["image_outcome"]] for k in dockings]),
            heading(2, "Flash jobs"),
            table(_job_header(False), _job_rows(list(reversed(store.jobs(device_id))), links, False)),
            heading(2, "Fine-tunes"),
            table(["fine-tune", "from", "to", "job", "records used", "steps", "seed", "finished"],
                  [[f.finetune_id, _short(f.from_sha256), _short(f.to_sha256), f.job_id, f.rows_used, f.steps, f.seed,
                    when(f.finished_at)] for f in reversed(finetunes)])]
    return page(f"Device {device_id}", body, links)


def sessions_page(store: Store, links: Links) -> str:
    """``/sessions``: every uploaded session, newest upload first, each linking to its report."""
    rows = sorted(store.sessions(), key=lambda r: (r.last_uploaded_at, r.device_id, r.session))
    shown, note = _newest(rows, "sessions", "neurehab dock sessions --db DB")
    body = [para("Each session is one wheelchair boot that recorded telemetry; its report is built from the "
                 "records the dock holds, on first view (seconds: the records are replayed on the image).",
                 cls="note"), *note, table(_session_header(True), _session_rows(shown, links, True))]
    return page("Sessions", body, links)


def patients_page(store: Store, links: Links) -> str:
    """``/patients``: every pseudonymous patient id the sessions carry, with their sessions and devices."""
    by_patient: dict[str, list[SessionRow]] = {}
    for r in store.sessions():  # one query, grouped here, not one per patient
        if r.patient is not None:
            by_patient.setdefault(r.patient, []).append(r)
    rows = []
    for p in store.patients():
        own = by_patient.get(p, [])
        started = [r.started for r in own if r.started]
        rows.append([links.a(p, "patients", p), len(own), ", ".join(sorted({r.device_id for r in own})) or None,
                     when(max(started)) if started else None])
    body = [para("Patients are pseudonymous ids set at the chair or at add-device; the dock holds no names.",
                 cls="note"), table(["patient", "sessions", "devices", "last session"], rows)]
    return page("Patients", body, links)


def session_report_page(store: Store, links: Links, key: str, render: Callable[[Store, str, int], str]) -> str:
    """``/sessions/<DEVICE:SESSION>``: that session's report, ``render(store, device, session)`` → the report's
    HTML (:class:`dock.station.web.reports.Reports`), with the view's bar on top."""
    device, number = parse_session_key(key)
    if not any(s.session == number for s in store.sessions(device)):
        raise NotFound(f"no session {key!r} at this dock")
    return with_nav(render(store, device, number), links)


def progress_page(store: Store, links: Links, render: Callable[..., str | None], *, patient: str | None = None,
                  device: str | None = None) -> str:
    """``/patients/<id>`` and ``/devices/<id>/progress``: the progress report across that patient's or device's
    sessions, ``render(store, patient=…, device=…)`` → its HTML or None for no sessions (as
    ``neurehab report --patient/--device`` writes it), with the view's bar on top."""
    if patient is not None and patient not in store.patients():
        raise NotFound(f"no patient {patient!r} in this dock's sessions")
    if device is not None and not store.has_device(device):
        raise NotFound(f"no device {device!r} at this dock")
    html = render(store, patient=patient, device=device)
    if html is None:
        who = f"patient {patient}" if patient is not None else f"device {device}"
        return page(f"Progress of {who}", [para("No sessions to show yet.")], links)
    return with_nav(html, links)
