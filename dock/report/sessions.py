"""Which telemetry records are which wheelchair session's, and which image ran them.

A state dir's ``telemetry.jsonl`` and a dock store hold the records of every session a wheelchair ran since
they were last emptied, each tagged with its ``session`` number and a sequence number ``seq`` that never
repeats on one wheelchair (:mod:`firmware_sim.tasks.telemetry`). :func:`record_sets` groups them into one
:class:`RecordSet` per (input, device, session), in ``seq`` order.

A session summary claims the sets of its own session:

* a summary that names its records (``telemetry.session``, ``first_seq``, ``last_seq``; see
  :mod:`firmware_sim.summary`): every set with that session number whose sequence numbers all lie in
  ``first_seq … last_seq``;
* an older summary, without ``telemetry.session``: every set whose records are exactly the summary's RL steps
  — as many records as the summary's inferences, with the summary's min / mean / max of spikes, time steps
  and latency per RL step (the summary computes them over the same steps).

The claimed sets of one session in two inputs (the state dir's unacknowledged tail, the store's uploaded
head) are merged by ``seq``. Where two of them disagree on a record, or hold more records than the session
made (``telemetry.recorded``), the pairing is ambiguous: nothing is paired, and the note says why.

The image that ran a paired session is the one its summary names (the SHA-256 of the image file), looked up
among every image the inputs hold: a state dir's slots (after an update the previous
image stays in the other slot) and every image a store flashed, fine-tuned or holds as a device's slot
(:func:`dock.report.sources.image_digest`, the same SHA-256 the store keys it by). A set no summary claims
(loose telemetry) is given the one image among the inputs whose replay (:func:`dock.report.replay.replay`)
reproduces every record's spikes and time steps — the emulator is deterministic, so that identifies it —
or none, with the reason. Nothing is guessed: without the image the per-layer figures are absent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dock.report.replay import replay
from dock.report.sources import ImageFile, Source, SourceKind, Telemetry, finite

#: record fields two copies of one record (same ``seq``) must agree on to be merged
COMPARED = ("t_us", "repetition", "step", "spikes", "time_steps")
#: (summary ``coprocessor`` key, record field) compared for a summary that does not name its records
FINGERPRINT = (("spikes_per_rl_step", "spikes"), ("time_steps_per_rl_step", "time_steps"), ("latency_us", "latency_us"))


@dataclass
class RecordSet:
    """The records of one session in one input (``origin``: the input, and the device for a store)."""

    origin: str
    session: int
    records: list[dict[str, Any]]

    @property
    def label(self) -> str:
        return f"{self.origin}, session {self.session}"


@dataclass
class Session:
    """A wheelchair summary, its telemetry (None: not paired, ``note`` says why) and the record sets it is from."""

    source: Source
    telemetry: Telemetry | None
    note: str = ""
    where: str = ""


@dataclass
class Pairing:
    """Every summary's :class:`Session`, and the telemetry no summary claims."""

    sessions: list[Session] = field(default_factory=list)
    loose: list[Telemetry] = field(default_factory=list)


def _int(v: Any, default: int = 0) -> int:
    return v if isinstance(v, int) and not isinstance(v, bool) else default


def record_sets(sources: list[Source]) -> list[RecordSet]:
    """One set per (state dir or store device, session number), records in ``seq`` order."""
    out = []
    for s in sources:
        if s.kind is SourceKind.WHEELCHAIR_STATE:
            groups = [(s.label, s.data["records"])]
        elif s.kind is SourceKind.STORE:
            groups = [(f"{s.label}, device {d['device'].device_id}", d["records"]) for d in s.data["devices"]]
        else:
            continue
        for origin, recs in groups:
            by: dict[int, list[dict[str, Any]]] = {}
            for r in recs:
                by.setdefault(_int(r.get("session")), []).append(r)
            out.extend(RecordSet(origin, n, sorted(by[n], key=lambda r: _int(r.get("seq")))) for n in sorted(by))
    return out


def image_catalogue(sources: list[Source]) -> dict[str, ImageFile]:
    """Every intact image the inputs hold, by its SHA-256 (the first input that holds one names it)."""
    out: dict[str, ImageFile] = {}
    for s in sources:
        if s.kind in (SourceKind.WHEELCHAIR_STATE, SourceKind.STORE):
            for digest, f in s.data["images"].items():
                out.setdefault(digest, f)
    return out


def _same_steps(cop: dict[str, Any], records: list[dict[str, Any]]) -> bool:
    """The records are exactly the summary's RL steps (module docstring, older summaries)."""
    if not records or cop.get("inferences") != len(records):
        return False
    for key, name in FINGERPRINT:
        st, v = cop.get(key), finite([r.get(name) for r in records])
        if not isinstance(st, dict) or len(v) != len(records):
            return False
        if min(v) != st.get("min") or max(v) != st.get("max") or not math.isclose(
                float(np.mean(v)), float(st.get("mean", math.nan)), rel_tol=1e-9, abs_tol=1e-9):
            return False
    return True


def _claims(summary: dict[str, Any], rs: RecordSet) -> bool:
    tel = summary.get("telemetry") or {}
    n = tel.get("session")
    if isinstance(n, int) and not isinstance(n, bool):
        lo, hi = tel.get("first_seq"), tel.get("last_seq")
        return (rs.session == n and isinstance(lo, int) and isinstance(hi, int) and bool(rs.records)
                and all(lo <= _int(r.get("seq"), -1) <= hi for r in rs.records))
    return _same_steps(summary.get("coprocessor") or {}, rs.records)


def _merge(sets: list[RecordSet]) -> tuple[list[dict[str, Any]] | None, str]:
    by_seq: dict[int, tuple[dict[str, Any], RecordSet]] = {}
    for rs in sets:
        for r in rs.records:
            q = _int(r.get("seq"))
            if q in by_seq:
                prev, where = by_seq[q]
                bad = next((k for k in COMPARED if prev.get(k) != r.get(k)), None)
                if bad is not None:
                    return None, (f"{where.label} and {rs.label} both claim record {q} but differ in {bad!r} (records "
                                  "of two wheelchairs?); give only the session's own state dir or store")
            else:
                by_seq[q] = (r, rs)
    return [by_seq[q][0] for q in sorted(by_seq)], ""


def _describe(summary: dict[str, Any]) -> str:
    img = summary.get("image") or {}
    sha = img.get("sha256") or ""
    return f"{sha[:12]}…, version {img.get('version')}"


def _unclaimed_note(summary: dict[str, Any]) -> str:
    tel = summary.get("telemetry") or {}
    if isinstance(tel.get("session"), int):
        if tel.get("first_seq") is None:
            return f"its session {tel['session']} made no telemetry record"
        return (f"no input holds the records of its session {tel['session']} (seq {tel['first_seq']} … "
                f"{tel['last_seq']}); give the session's --state-dir or the dock store they were uploaded to")
    n = (summary.get("coprocessor") or {}).get("inferences")
    return (f"the summary does not name its records (written before summaries carried telemetry.session), and no "
            f"input holds exactly its {n} RL steps; give the session's --state-dir or the dock store")


def _paired(src: Source, sets: list[RecordSet], images: dict[str, ImageFile]) -> Session:
    summary = src.data["summary"]
    if not sets:
        return Session(src, None, _unclaimed_note(summary))
    records, why = _merge(sets)
    if records is None:
        return Session(src, None, why)
    recorded = (summary.get("telemetry") or {}).get("recorded")
    if isinstance(recorded, int) and len(records) > recorded:
        return Session(src, None, f"{' and '.join(rs.label for rs in sets)} hold {len(records)} records that match "
                                  f"this summary, more than the {recorded} its session made; give only the session's "
                                  "own state dir or store")
    where = " + ".join(rs.label for rs in sets)
    label = f"{src.label}: {where}"
    sha = (summary.get("image") or {}).get("sha256")
    if not sha:
        return Session(src, Telemetry(label, records, image_note="the summary names no image that ran (refused)"), "", where)
    found = images.get(sha)
    if found is None:
        held = ", ".join(f"{d[:12]}…" for d in images) or "none"
        note = (f"the image that ran them ({_describe(summary)}) is in none of the inputs (images held: {held}); "
                "give the state dir or the dock store that holds it")
        return Session(src, Telemetry(label, records, image_sha256=sha, image_note=note), "", where)
    return Session(src, Telemetry(label, records, found.data, sha), "", where)


def _identify(rs: RecordSet, images: dict[str, ImageFile]) -> Telemetry:
    """Loose records with the one image whose replay reproduces them (module docstring), else none."""
    if not images:
        return Telemetry(rs.label, rs.records, image_note="no input holds an image (a state dir's slots or a store's "
                                                          "images) to replay these records on")
    agree = []
    for digest, f in images.items():
        rp = replay(rs.records, f.data)
        if rp.spikes_per_layer is not None:
            agree.append((digest, f, rp))
    if not agree:
        return Telemetry(rs.label, rs.records, image_note=f"none of the {len(images)} image(s) among the inputs reproduces "
                                                          "them on replay, so the image that ran them is not among the inputs")
    first = agree[0][2]
    if any(not (np.array_equal(rp.spikes_per_layer, first.spikes_per_layer) and np.array_equal(rp.synops, first.synops))
           for _, _, rp in agree[1:]):
        names = ", ".join(f"{d[:12]}…" for d, _, _ in agree)
        return Telemetry(rs.label, rs.records, image_note=f"{len(agree)} images ({names}) reproduce them with different "
                                                          "per-layer spikes, so which one ran is not known")
    digest, f, rp = agree[0]
    return Telemetry(f"{rs.label} (image {digest[:12]}…, identified by replay)", rs.records, f.data, digest, replayed=rp)


def pair(sources: list[Source]) -> Pairing:
    """Every summary with its own records and image, and the records no summary claims (module docstring)."""
    sets = record_sets(sources)
    images = image_catalogue(sources)
    out = Pairing()
    used: set[int] = set()
    for s in sources:
        if s.kind is SourceKind.WHEELCHAIR_SUMMARY:
            claimed = [rs for rs in sets if _claims(s.data["summary"], rs)]
            ses = _paired(s, claimed, images)
            if ses.telemetry is not None:
                used |= {id(rs) for rs in claimed}
            out.sessions.append(ses)
    out.loose = [_identify(rs, images) for rs in sets if id(rs) not in used and rs.records]
    return out


def wheelchair_sessions(sources: list[Source]) -> list[Session]:
    """Every wheelchair summary with its telemetry (see :func:`pair`)."""
    return pair(sources).sessions


def loose_telemetry(sources: list[Source]) -> list[Telemetry]:
    """Telemetry no summary claims, one per (state dir or store device, session) (see :func:`pair`)."""
    return pair(sources).loose
