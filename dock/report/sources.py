"""The report's inputs: what each ``--from PATH`` is, detected from its contents, and loaded.

Kinds (:class:`SourceKind`), each written by another command:

* ``wheelchair-summary`` — the JSON of ``neurehab wheelchair --summary FILE`` (keys ``image``, ``session``,
  ``tasks``, ``bus``, …; see :mod:`firmware_sim.summary`);
* ``wheelchair-state`` — a ``--state-dir`` (the emulated flash): ``telemetry.jsonl`` (one record per RL step)
  and the slot images ``slot-*.img``;
* ``sweep`` — an optimiser output folder (``RUN_DIR/spttq/``: ``sweep.csv``, ``choice.json``,
  ``behaviour.json``, the PNGs of :mod:`dock.spttq.plots`);
* ``training-run`` — a run folder of ``neurehab train`` (``config.yaml`` with env, algo, seed, train; and
  ``metrics.csv``);
* ``store`` — the dock's SQLite database (:class:`dock.station.store.Store`): devices, images, per-step telemetry.

A training-run folder that holds ``spttq/`` is also a sweep. A folder that is none of these but whose direct
children are (the demo's ``--out``) stands for those children. Anything else is a :class:`SourceError`: one
line naming the path and the kinds accepted (exit 2).

The dock never imports the firmware (ARCHITECTURE.md): the wheelchair's files are read here as files.
"""

from __future__ import annotations

import csv
import enum
import hashlib
import json
import math
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dock.report.schemas import CHOICE_SCHEMA, METRICS_COLUMNS, SWEEP_TEXT_COLUMNS, csv_row_fault, schema_fault
from dock.station.store import Store, StoreError
from dock.train.layout import (BEHAVIOUR_FILE, CHOICE_FILE, METRICS_FILE, REQUIRED_KEYS, RUN_CONFIG, SPTTQ_DIR,
                               SWEEP_FILE)
from envs.config import MAX_BLOB_BYTES, ConfigError, UserFileError, read_user_file, read_yaml
from neuromorphic_coproc import CoprocError
from neuromorphic_coproc.image import verify_image
from rehab_link.flash_layout import SLOT_GLOB, TELEMETRY_LOG
from rehab_link.records import INT_FIELDS, LIST_FIELDS, STEP_FIELDS, is_session_record

SQLITE_MAGIC = b"SQLite format 3\x00"
SUMMARY_KEYS = ("image", "session", "tasks", "bus", "coprocessor")


class SourceError(ValueError):
    """A ``--from`` path that cannot be read as any input kind (one line; a usage error)."""


class SourceKind(enum.Enum):
    WHEELCHAIR_SUMMARY = "wheelchair-summary"
    WHEELCHAIR_STATE = "wheelchair-state"
    SWEEP = "sweep"
    TRAINING_RUN = "training-run"
    STORE = "store"


ACCEPTED = (f"a wheelchair --summary JSON, a wheelchair --state-dir, an optimiser folder (RUN_DIR/{SPTTQ_DIR}), "
            f"a training run folder ({RUN_CONFIG} + {METRICS_FILE}), a dock store (SQLite), or a folder of these")


@dataclass
class Telemetry:
    """Per-RL-step records of one wheelchair session, in order (fields of the firmware's ``RLStepRecord``),
    and the image (bytes) that produced them when the inputs hold it (``image_sha256``: the SHA-256 of the
    image file). Without an image, ``image_note`` says why (for the report's Absent).
    ``replayed``: the :class:`dock.report.replay.Replay` of these records on ``image``, once made."""

    label: str
    records: list[dict[str, Any]]
    image: bytes | None = None
    image_sha256: str | None = None
    image_note: str = ""
    replayed: Any = None


@dataclass(frozen=True)
class ImageFile:
    """An actor image some input holds: its bytes, and where (for the report's notes)."""

    data: bytes
    where: str
    version: str = ""


def image_digest(data: bytes) -> str | None:
    """The image's identity — the SHA-256 of the whole file (hex), as the wheelchair's summary, the store and
    ``dock flash`` all name it (:attr:`neuromorphic_coproc.LoadedImage.sha256`) — or None when ``data`` is no
    intact image."""
    try:
        verify_image(data, None)
    except (CoprocError, ValueError):
        return None
    return hashlib.sha256(data).hexdigest()


@dataclass
class Source:
    """One loaded input."""

    kind: SourceKind
    path: Path
    label: str
    data: dict[str, Any] = field(default_factory=dict)


def _is_summary(doc: Any) -> bool:
    return isinstance(doc, dict) and all(k in doc for k in SUMMARY_KEYS)


#: (summary key, how the label names it) of a session's own identity, in the label's order
IDENTITY = (("device", "device {}"), ("patient", "patient {}"), ("exercise", "{}"), ("started_at", "started {}"),
            ("date", "{}"))


def summary_label(doc: dict[str, Any], path: Path) -> str:
    """A session summary's label: its own identity (device, patient, exercise, start — those the summary holds),
    then the file it was read from; the file's name alone when the summary names none of them."""
    ident = [how.format(doc[key]) for key, how in IDENTITY if isinstance(doc.get(key), (str, int)) and doc[key] != ""]
    if ident:
        return f"session {', '.join(ident)} ({path.name})"
    return path.stem if "session" in path.stem.lower() else f"session {path.stem}"


def clean_record(rec: dict[str, Any]) -> dict[str, Any]:
    """A step record as the report's sections may read it: each field of :data:`rehab_link.records.STEP_FIELDS`
    holds what its kind allows — an integer, a finite number, a list of finite numbers — or None (a hostile or
    damaged value becomes None, as the store keeps a NaN; the record itself is kept); ``seq`` an integer or None."""
    out = dict(rec)
    for key in (*STEP_FIELDS, "seq"):
        v = out.get(key)
        if v is None:
            continue
        if key in LIST_FIELDS:
            ok = isinstance(v, list) and all(_finite_number(x) for x in v)
        elif key in INT_FIELDS or key == "seq":
            ok = isinstance(v, int) and not isinstance(v, bool)
        else:
            ok = _finite_number(v)
        if not ok:
            out[key] = None
    return out


def _finite_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def read_telemetry_log(path: Path) -> list[dict[str, Any]]:
    """The step records of a ``telemetry.jsonl`` (:func:`clean_record`): its complete lines (a torn or unreadable
    line is skipped, as the firmware does) but the session records (:mod:`rehab_link.records`: what a session
    was, not an RL step)."""
    out = []
    for line in path.read_bytes().splitlines():
        try:
            rec = json.loads(line)
        except (ValueError, RecursionError):
            continue
        if isinstance(rec, dict) and "seq" in rec and not is_session_record(rec):
            out.append(clean_record(rec))
    return out


def _slot_images(state_dir: Path, label: str) -> dict[str, ImageFile]:
    """The intact slot images, by their SHA-256 (a torn slot is no usable image, so it is left out)."""
    out = {}
    for p in sorted(state_dir.glob(SLOT_GLOB)):
        data = p.read_bytes()
        digest = image_digest(data)
        if digest is not None:
            out[digest] = ImageFile(data, f"{label}, {p.name}")
    return out


def _load_state(path: Path) -> Source:
    log = path / TELEMETRY_LOG
    records = read_telemetry_log(log) if log.is_file() else []
    label = f"state dir {path.name}"
    return Source(SourceKind.WHEELCHAIR_STATE, path, label, {"records": records, "images": _slot_images(path, label)})


def _load_sweep(path: Path) -> Source:
    rerun = "the file is damaged; rerun 'neurehab optimize'"
    rows = _read_table(path / SWEEP_FILE, rerun, text=SWEEP_TEXT_COLUMNS)
    data: dict[str, Any] = {"rows": rows, "pngs": sorted(path.glob("*.png"))}
    for name, file in (("choice", CHOICE_FILE), ("behaviour", BEHAVIOUR_FILE)):
        p = path / file
        if p.is_file():
            try:
                data[name] = json.loads(p.read_text(encoding="utf-8"))
            except (ValueError, RecursionError) as exc:
                raise SourceError(f"{str(p)!r} is not valid JSON ({exc}); rerun 'neurehab optimize'") from None
    fault = schema_fault(data["choice"], CHOICE_SCHEMA) if "choice" in data else None
    if fault is not None:
        raise SourceError(f"{str(path / CHOICE_FILE)!r}: {fault.replace('the summary', 'the document')}; {rerun}")
    label = f"sweep {path.parent.name}/{path.name}" if path.name == SPTTQ_DIR else f"sweep {path.name}"
    return Source(SourceKind.SWEEP, path, label, data)


def _read_table(path: Path, fix: str, text: tuple[str, ...] = (), required: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """A CSV table's rows, numbers parsed (:func:`_num`), every cell checked here once (:func:`csv_row_fault`):
    :class:`SourceError` naming the file, the row and the column otherwise (``fix``: what to do)."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise SourceError(f"{str(path)!r} is not a CSV table ({exc}); {fix}") from None
    for i, row in enumerate(rows):
        fault = csv_row_fault(row, f"row {i + 1}", text, required)
        if fault is not None:
            raise SourceError(f"{str(path)!r}: {fault}; {fix}")
    return rows


def _num(v: str | None) -> Any:
    if v is None or v == "":
        return None
    if not isinstance(v, str):  # the list of cells beyond the header (csv.DictReader's restkey)
        return v
    try:
        x = float(v)
    except ValueError:
        return v
    return int(x) if x.is_integer() and "." not in v and "e" not in v.lower() else x


def _load_run(path: Path, meta: dict[str, Any]) -> Source:
    rows = _read_table(path / METRICS_FILE, "the file is damaged; restore it or train again", required=METRICS_COLUMNS)
    return Source(SourceKind.TRAINING_RUN, path, f"run {path.name}", {"meta": meta, "metrics": rows})


def _load_store(path: Path) -> Source:
    # look first, read-only, so that an SQLite file that is not a dock database is never migrated by Store()
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise SourceError(f"{str(path)!r} is an SQLite file that cannot be read: {exc}") from None
    if not {"schema_version", "telemetry", "devices"} <= tables:
        raise SourceError(f"{str(path)!r} is an SQLite file but not a dock store (no devices/telemetry tables)")
    try:
        with Store(path, create=False) as store:
            return store_source(store, path, f"store {path.name}")
    except StoreError as exc:
        raise SourceError(str(exc)) from None


def store_source(store: Any, path: Path, label: str, *, device_id: str | None = None,
                 session: int | None = None) -> Source:
    """A :class:`Source` of kind ``store`` read from an open :class:`dock.station.store.Store`: every device, or only
    ``device_id`` and, with ``session``, only that session's records (the dock's web view reports one session
    this way). Its images are those the store holds for the devices read."""
    devices = store.devices() if device_id is None else [d for d in [store.device(device_id)] if d is not None]
    # one session's records read by the store's key (device, session), not every record of the device filtered here
    per_device = [{"device": d, "records": [_decode_row(r) for r in store.telemetry(d.device_id, session)]}
                  for d in devices]
    sessions = [s for s in store.sessions(device_id) if session is None or s.session == session]
    jobs, finetunes = store.jobs(device_id), store.finetunes(device_id)
    images = _store_images(store, devices, label, jobs, finetunes)
    return Source(SourceKind.STORE, path, label, {"devices": per_device, "sessions": sessions, "images": images,
                                                  "jobs": jobs, "finetunes": finetunes})


def _store_images(store: Any, devices: list[Any], label: str, jobs: list[Any], finetunes: list[Any]
                  ) -> dict[str, ImageFile]:
    """Every intact image the store flashed (``jobs``), fine-tuned (``finetunes``) or holds as a slot of one of
    ``devices``, by its SHA-256 (the store's own key; each is re-read to leave out one that no longer verifies)."""
    shas = {j.sha256: j.version for j in jobs}
    for d in devices:
        for sha, version in ((d.active_sha256, d.active_version), (d.candidate_sha256, "")):
            if sha:
                shas.setdefault(sha, version or "")
    for f in finetunes:
        shas.setdefault(f.from_sha256, "")
        shas.setdefault(f.to_sha256, "")
    out = {}
    for sha, version in sorted(shas.items()):
        data = store.image_data(sha)
        digest = image_digest(data) if data else None
        if digest is not None:
            out.setdefault(digest, ImageFile(data, f"{label}, image {sha[:12]}", version))
    return out


def _decode_row(row: dict[str, Any]) -> dict[str, Any]:
    out = dict(row)
    for k in LIST_FIELDS:
        if isinstance(out.get(k), str):
            try:
                out[k] = json.loads(out[k])
            except (ValueError, RecursionError):
                out[k] = None
    return clean_record(out)


def _detect(path: Path) -> list[Source]:
    """The sources ``path`` holds (empty: none of the kinds)."""
    if path.is_file():
        head = path.open("rb").read(len(SQLITE_MAGIC))
        if head == SQLITE_MAGIC:
            return [_load_store(path)]
        if path.suffix == ".json":
            try:  # bounded, as every file a user names: a summary is kilobytes
                doc = json.loads(read_user_file(path, "--from", MAX_BLOB_BYTES).decode("utf-8"))
            except UserFileError as exc:
                raise SourceError(str(exc)) from None
            except (ValueError, UnicodeDecodeError, RecursionError):
                return []
            if _is_summary(doc):
                fault = schema_fault(doc)  # every field the sections read, checked here once
                if fault is not None:
                    raise SourceError(f"summary {str(path)!r}: {fault}; the file is damaged or not from "
                                      "'neurehab wheelchair --summary' (write it again)")
                return [Source(SourceKind.WHEELCHAIR_SUMMARY, path, summary_label(doc, path), {"summary": doc})]
        return []
    if not path.is_dir():
        return []
    found: list[Source] = []
    if (path / RUN_CONFIG).is_file() and (path / METRICS_FILE).is_file():
        try:
            meta = read_yaml(path / RUN_CONFIG)
        except ConfigError:
            meta = None
        if isinstance(meta, dict) and all(k in meta for k in REQUIRED_KEYS):
            found.append(_load_run(path, meta))
    if (path / SWEEP_FILE).is_file():
        found.append(_load_sweep(path))
    elif (path / SPTTQ_DIR / SWEEP_FILE).is_file():
        found.append(_load_sweep(path / SPTTQ_DIR))
    if (path / TELEMETRY_LOG).is_file() or any(path.glob(SLOT_GLOB)):
        found.append(_load_state(path))
    return found


def load_sources(paths: list[Path]) -> list[Source]:
    """Detect and load every path (see the module docstring); :class:`SourceError` for the first one that is
    none of the kinds."""
    out: list[Source] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise SourceError(f"--from {str(path)!r} does not exist")
        try:
            found = _detect(path)
            if not found and path.is_dir():
                for child in sorted(path.iterdir()):
                    found.extend(_detect(child))
        except OSError as exc:
            raise SourceError(f"--from {str(path)!r} cannot be read: {exc.strerror or exc}") from None
        if not found:
            raise SourceError(f"--from {str(path)!r} is none of the inputs a report reads; give {ACCEPTED}")
        out.extend(found)
    return _unique(out)


def _unique(sources: list[Source]) -> list[Source]:
    """Each input once: a run folder and its ``spttq/`` both given, or one path given twice, name the same
    sweep; it is kept where it first appears (by its resolved path and kind). Labels stay distinct: two
    summaries with the same identity (one patient's exercise on two days) are told apart by their path."""
    seen: set[tuple[SourceKind, Path]] = set()
    out: list[Source] = []
    for s in sources:
        key = (s.kind, s.path.resolve())
        if key not in seen:
            seen.add(key)
            out.append(s)
    labels = [s.label for s in out]
    for s in out:
        if labels.count(s.label) > 1:
            s.label = f"{s.label} [{s.path}]"
    return out


def finite(values: list[Any]) -> list[float]:
    """The finite numbers among ``values`` (None and NaN dropped)."""
    return [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
