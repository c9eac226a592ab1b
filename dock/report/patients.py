"""A patient's (or a device's) progress across sessions, from the dock's store: ``neurehab report --db DB
--patient ID`` (or ``--device ID``).

Per session, in the order they started (the chair's session record, :mod:`rehab_link.records`; a session
without one is placed at its first upload and says so), measured from its uploaded RL-step records:

* **range of motion**: the largest arm angle reached (``angle_deg``), degrees;
* **repetitions** completed (reached the target) and timed out, of those asked (the session record);
* **time per repetition**: each flexion's duration from its first RL step to the end of its last (the
  stepper's own delays on KENV, 50 ms control periods on DENV), mean over the session, against the prescribed
  pace — the movement duration D the actor's env prescribes, which the chair writes as ``pace_s``;
* **the patient's own torque** τ_p as the dock reconstructs it for fine-tuning (:mod:`dock.finetune.patient_fit`: KENV from
  the cuff forces and the stepper's delays, DENV from the observation), split into **effort** (mean of τ_p
  where it helps the lift, τ_p > 0) and **resistance** (mean of −τ_p where it opposes it), and τ_p over the arc
  (10° bins) per session;
* **strain**: the cuff's interaction force |F_top − F_bottom| the arm bears, mean and peak, N;
* **protective stops by cause** and faults (the session record);
* which **actor** (image, version) ran the session; and per fine-tune of the devices involved, the **fitted
  profile** (shape and magnitudes, fit RMSE) and whether its image was queued.

Each is a trend plot against the session's date (matplotlib, as the other figures), a table, and
``progress.json``. A one-paragraph verdict opens the document: the newest session against the first and the
previous one. :func:`progress_document` builds the :class:`~dock.report.document.Document` (the dock's web view
renders it with :func:`dock.report.html.to_html`); :func:`write_progress` writes Markdown, one self-contained
HTML file and JSON. Nothing is estimated: a session without records, or without a session record, reads ``-``
where it lacks the figure, and an Absent paragraph says which.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from dock.finetune.patient_fit import Repetition, dynamic_repetitions, repetitions
from dock.report.document import Absent, Document, Figure, Paragraph, Section, Table, fmt
from dock.report.figures import new_figure, save
from dock.report.html import to_html
from dock.report.markdown import to_markdown
from dock.station.store import FinetuneRecord, SessionRow, Store
from dock.train.strict_json import json_safe
from rehab_link.records import RecordError, check_started, parse_started

PROGRESS_MD = "progress.md"
PROGRESS_HTML = "progress.html"
PROGRESS_JSON = "progress.json"
#: width of the arc's bins for τ_p over the arc, degrees
ARC_BIN_DEG = 10.0
#: DENV's observation length (KENV's is 5): which reconstruction of τ_p the records take
DENV_OBS = 7
#: the stages :func:`write_progress` announces
STAGES = 4


class NoSessions(Exception):
    """Nothing in the store matches the patient / device asked for (one line naming it and the known ones)."""


@dataclass
class SessionProgress:
    """One session's figures (None: not measurable from what the dock holds)."""

    device_id: str
    session: int
    date: datetime
    dated_by: str  # "started" (the chair's record), "uploaded" (no session record: the first upload) or BAD_START
    patient: str | None
    exercise: str | None
    actor: str | None
    image_version: str | None
    image_sha256: str | None
    records: int
    docking_id: int | None = None  # the newest docking that uploaded its records (which fine-tunes saw it)
    rom_deg: float | None = None
    repetitions: int | None = None
    repetitions_asked: int | None = None
    timed_out: int | None = None
    rep_time_s: float | None = None
    pace_s: float | None = None
    effort_nm: float | None = None
    resistance_nm: float | None = None
    strain_mean_n: float | None = None
    strain_peak_n: float | None = None
    stops: dict[str, int] | None = None
    faults: int | None = None
    outcome: str | None = None
    arc: list[tuple[float, float]] = field(default_factory=list)  # (bin centre °, mean τ_p N·m)

    def as_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in vars(self).items() if k != "date"}
        d["date"] = self.date.strftime("%Y-%m-%dT%H:%M:%SZ")
        d["arc"] = [list(p) for p in self.arc]
        return json_safe(d)


#: ``dated_by`` of a session whose stored start is no start a record may name (a row from before the check)
BAD_START = "uploaded: start out of range"


def _date(row: SessionRow) -> tuple[datetime, str]:
    if row.started is not None:
        try:  # the record's limits (a year 9999 would put the date axes past matplotlib's calendar)
            return parse_started(check_started(row.started)), "started"
        except RecordError:
            return parse_started(row.first_uploaded_at), BAD_START
    return parse_started(row.first_uploaded_at), "uploaded"


def _reps(records: list[dict[str, Any]]) -> list[Repetition]:
    """The session's repetitions with τ_p reconstructed (dock.finetune.patient_fit, as the fine-tune does)."""
    first = next((r.get("obs") for r in records if r.get("obs") is not None), None)
    obs = json.loads(first) if isinstance(first, str) else first
    dynamic = isinstance(obs, list) and len(obs) == DENV_OBS
    return dynamic_repetitions(records) if dynamic else repetitions(records)


def _measure(p: SessionProgress, records: list[dict[str, Any]]) -> None:
    angles = [float(r["angle_deg"]) for r in records if isinstance(r.get("angle_deg"), (int, float))
              and math.isfinite(r["angle_deg"])]
    p.rom_deg = max(angles) if angles else None
    forces = [abs(float(r["force_top_n"]) - float(r["force_bottom_n"])) for r in records
              if isinstance(r.get("force_top_n"), (int, float)) and isinstance(r.get("force_bottom_n"), (int, float))
              and math.isfinite(r["force_top_n"]) and math.isfinite(r["force_bottom_n"])]
    if forces:
        p.strain_mean_n, p.strain_peak_n = float(np.mean(forces)), float(np.max(forces))
    reps = _reps(records)
    if not reps:
        return
    p.rep_time_s = float(np.mean([float(r.delay_s.sum()) for r in reps]))
    tau = np.concatenate([r.tau_p for r in reps])
    theta = np.degrees(np.concatenate([r.theta for r in reps]))
    ok = np.isfinite(tau) & np.isfinite(theta)
    tau, theta = tau[ok], theta[ok]
    if not len(tau):
        return
    p.effort_nm = float(tau[tau > 0].mean()) if np.any(tau > 0) else 0.0
    p.resistance_nm = float(-tau[tau < 0].mean()) if np.any(tau < 0) else 0.0
    bins = np.floor(theta / ARC_BIN_DEG).astype(int)
    p.arc = [((b + 0.5) * ARC_BIN_DEG, float(tau[bins == b].mean())) for b in sorted(set(bins.tolist()))]


def session_progress(store: Store, rows: Iterable[SessionRow]) -> list[SessionProgress]:
    """The figures of each stored session in ``rows``, oldest first."""
    out = []
    for r in rows:
        date, dated_by = _date(r)
        recs = list(store.telemetry(r.device_id, r.session))  # one session at a time: a year of them is not held
        p = SessionProgress(r.device_id, r.session, date, dated_by, r.patient, r.exercise, r.actor, r.image_version,
                            r.image_sha256, len(recs), repetitions=r.repetitions, repetitions_asked=r.repetitions_asked,
                            timed_out=r.timed_out, pace_s=r.pace_s, stops=r.stops, faults=r.faults, outcome=r.outcome)
        p.docking_id = max((int(x["docking_id"]) for x in recs if x.get("docking_id") is not None), default=None)
        _measure(p, recs)
        out.append(p)
    return sorted(out, key=lambda p: (p.date, p.device_id, p.session))


def _select(store: Store, patient: str | None, device: str | None) -> list[SessionRow]:
    if patient is None and device is None:
        raise NoSessions("name a patient (--patient ID) or a device (--device ID) whose progress to report")
    if device is not None and not store.has_device(device):
        known = ", ".join(d.device_id for d in store.devices()) or "none yet"
        raise NoSessions(f"unknown device {device!r} in the dock's store; known devices: {known}")
    patients = store.patients() if patient is not None else []
    if patient is not None and patient not in patients:
        known = ", ".join(patients) or ("none yet (give 'neurehab wheelchair --patient-id' or "
                                                "'neurehab dock add-device --patient-id')")
        raise NoSessions(f"unknown patient {patient!r} in the dock's store; known patients: {known}")
    rows = store.sessions(device, patient=patient)
    if not rows:
        who = " and ".join(x for x in (f"patient {patient!r}" if patient else "", f"device {device!r}" if device else "") if x)
        raise NoSessions(f"no sessions stored for {who} yet: dock the wheelchair after a session")
    return rows


def _change(name: str, unit: str, now: float | None, then: float | None, digits: int = 1) -> str | None:
    if now is None or then is None:
        return None
    return f"{name} {_fixed(now, digits)}{unit} ({_signed(now - then, digits)}{unit})"


def _fixed(x: float, digits: int) -> str:
    """``x`` with ``digits`` decimals (as a table cell: :func:`~dock.report.document.fmt`'s limit of them)."""
    return fmt(float(x), f".{digits}f")


def _signed(x: float, digits: int) -> str:
    """``+1.5`` or ``−1.5`` (a minus sign, not a hyphen)."""
    return f"{'+' if x >= 0 else '−'}{_fixed(abs(x), digits)}"


def _describe(p: SessionProgress, ref: SessionProgress) -> str:
    parts = [_change("range of motion", "°", p.rom_deg, ref.rom_deg),
             _change("repetitions completed", "", None if p.repetitions is None else float(p.repetitions),
                     None if ref.repetitions is None else float(ref.repetitions), 0),
             _change("time per repetition", " s", p.rep_time_s, ref.rep_time_s, 2),
             _change("effort", " N·m", p.effort_nm, ref.effort_nm, 2),
             _change("resistance", " N·m", p.resistance_nm, ref.resistance_nm, 2),
             _change("peak strain", " N", p.strain_peak_n, ref.strain_peak_n),
             _change("protective stops", "", None if p.stops is None else float(sum(p.stops.values())),
                     None if ref.stops is None else float(sum(ref.stops.values())), 0)]
    return ", ".join(x for x in parts if x) or "no figure both sessions have"


def verdict(who: str, sessions: list[SessionProgress]) -> str:
    """The one-paragraph verdict: the newest session against the first and the previous (module docstring)."""
    first, last = sessions[0], sessions[-1]
    same_day = len({s.date.date() for s in sessions}) < len(sessions)  # then the time tells them apart
    when = (lambda d: f"{d:%Y-%m-%d %H:%M} UTC") if same_day else (lambda d: f"{d:%Y-%m-%d}")
    devices = sorted({s.device_id for s in sessions})
    head = f"{who}: {len(sessions)} session(s) from {when(first.date)} to {when(last.date)} on {', '.join(devices)}. "
    if len(sessions) == 1:
        return head + "One session so far, so nothing to compare yet: its figures are below."
    pace = ""
    if last.rep_time_s is not None and last.pace_s:
        pace = (f" The last session's flexions took {_fixed(last.rep_time_s, 2)} s against the prescribed "
                f"{_fixed(last.pace_s, 2)} s "
                f"({_signed(100 * (last.rep_time_s / last.pace_s - 1), 0)} %).")
    actors = [s.actor for s in sessions if s.actor]
    ran = f" Actors: {' → '.join(dict.fromkeys(actors))}." if actors else ""
    prev = sessions[-2]
    if prev is first:
        since = f"Since the first (and previous) session ({when(first.date)}), the newest ({when(last.date)}): "
        since += f"{_describe(last, first)}."
    else:
        since = (f"Since the first session ({when(first.date)}), the newest ({when(last.date)}): {_describe(last, first)}. "
                 f"Since the previous one ({when(prev.date)}): {_describe(last, prev)}.")
    return head + since + pace + ran


# ------------------------------------------------------------------------------------------------ figures
def _dated(ax: Any, title: str, ylabel: str) -> None:
    ax.set_title(title, fontsize=10)
    ax.set_ylabel(ylabel)
    ax.set_xlabel("session date (UTC)")
    ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    ax.grid(alpha=0.3)


def _legend(ax: Any, **kw: Any) -> None:
    if ax.get_legend_handles_labels()[1]:  # an axis with nothing drawn gets no empty legend
        ax.legend(fontsize=kw.pop("fontsize", 7), **kw)


def _series(ax: Any, sessions: list[SessionProgress], attr: str, label: str, **kw: Any) -> bool:
    pts = [(s.date, getattr(s, attr)) for s in sessions if getattr(s, attr) is not None]
    if pts:
        ax.plot([d for d, _ in pts], [v for _, v in pts], marker="o", label=label, **kw)
    return bool(pts)


def _figures(sessions: list[SessionProgress], finetunes: list[FinetuneRecord], after: list[datetime], out_dir: Path,
             stem: str) -> list[Figure]:
    """The progress figures; ``after``: each fine-tune's :func:`finetune_dates` place on the time line."""
    figs = []
    fig, (a, b, c, d) = new_figure(2, 2, 5.6, 3.2)
    _series(a, sessions, "rom_deg", "range of motion")
    _dated(a, "Range of motion reached", "angle (°)")
    done = [(s.date, s.repetitions or 0, s.timed_out or 0) for s in sessions if s.repetitions is not None]
    if done:
        b.plot([x[0] for x in done], [x[1] for x in done], marker="o", label="completed")
        b.plot([x[0] for x in done], [x[2] for x in done], marker="x", color="tab:red", label="timed out")
    _legend(b)
    _dated(b, "Repetitions per session", "repetitions")
    _series(c, sessions, "rep_time_s", "time per repetition (mean)")
    _series(c, sessions, "pace_s", "prescribed pace D", color="tab:red", ls="--")
    _legend(c)
    _dated(c, "Time per repetition against the prescribed pace", "s")
    _series(d, sessions, "strain_mean_n", "mean")
    _series(d, sessions, "strain_peak_n", "peak", color="tab:red")
    _legend(d)
    _dated(d, "Strain: cuff interaction force |F_top − F_bottom|", "N")
    figs.append(save(fig, out_dir, f"{stem}-trends", "Trends per session",
                     "Each point is one session at its start date; the red dashed line is the prescribed movement "
                     "duration D of the actor's env (the pace); time per repetition is each flexion's duration, mean."))
    fig, (a, b) = new_figure(1, 2, 5.6, 3.4)
    _series(a, sessions, "effort_nm", "effort (mean τ_p > 0)", color="tab:green")
    _series(a, sessions, "resistance_nm", "resistance (mean −τ_p where τ_p < 0)", color="tab:purple")
    _legend(a)
    _dated(a, "The patient's own torque, reconstructed", "N·m")
    with_arc = [s for s in sessions if s.arc]
    cmap = _colours(len(with_arc))
    for s, colour in zip(with_arc, cmap):
        b.plot([x for x, _ in s.arc], [y for _, y in s.arc], marker=".", color=colour, label=f"{s.date:%Y-%m-%d %H:%M}")
    b.axhline(0.0, color="k", lw=0.8)
    b.set_title(f"τ_p over the arc ({ARC_BIN_DEG:.0f}° bins): > 0 effort, < 0 resistance", fontsize=10)
    b.set_xlabel("arm angle (°)")
    b.set_ylabel("mean τ_p (N·m)")
    _legend(b, fontsize=6, ncols=2)
    figs.append(save(fig, out_dir, f"{stem}-torque", "The patient's torque",
                     "τ_p = r·F_net − τ_pg as the dock reconstructs it for fine-tuning (dock.finetune.patient_fit); the right "
                     "panel's colours go from the oldest session (dark) to the newest (light)."))
    fig, (a, b) = new_figure(1, 2, 5.6, 3.2)
    causes = sorted({c for s in sessions for c in (s.stops or {})})
    bottom = np.zeros(len(sessions))
    x = [s.date for s in sessions]
    width = _bar_width(x)
    for cause in causes:
        v = np.array([(s.stops or {}).get(cause, 0) for s in sessions], float)
        a.bar(x, v, width=width, bottom=bottom, label=cause.replace("_", " "))
        bottom += v
    known = [(s.date, sum(s.stops.values())) for s in sessions if s.stops is not None]
    if known:  # the total as points too, so sessions without a stop show as 0, not as nothing
        a.plot([d for d, _ in known], [n for _, n in known], "ko", ms=4, label="total")
        a.set_ylim(bottom=0, top=max(1.0, max(n for _, n in known) * 1.15))
        _legend(a)
    _dated(a, "Protective stops by cause", "stops")
    pts = [(d, *_magnitude(f)) for d, f in zip(after, finetunes)]
    pts = [p for p in pts if p[1] is not None]
    for label in sorted({p[2] for p in pts}):
        sel = [p for p in pts if p[2] == label]
        b.plot([p[0] for p in sel], [p[1] for p in sel], marker="s", label=label)
    _legend(b)
    _dated(b, "Fitted profile per fine-tune: its magnitude", "N·m")
    b.set_xlabel("date of the newest session it used (UTC)")
    figs.append(save(fig, out_dir, f"{stem}-stops-fits", "Stops and fitted profiles",
                     "Left: protective stops per session, stacked by cause (black: the total). Right: per fine-tune of "
                     "these devices, the fitted patient profile's main magnitude (shape: effort, resistance, ...), at "
                     "the date of the newest session it was fitted from."))
    return figs


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps  # lazy: matplotlib is an optional extra; new_figure has checked for it

    cmap = colormaps["viridis"]
    return [cmap(0.1 + 0.8 * i / max(1, n - 1)) for i in range(n)]


def _bar_width(dates: list[datetime]) -> float:
    """Bar width in days: a fraction of the smallest gap between sessions (a week of daily sessions or a
    minute's emulation alike)."""
    gaps = [(b - a).total_seconds() / 86400 for a, b in zip(dates, dates[1:]) if b > a]
    return 0.6 * min(gaps) if gaps else 0.5


def finetune_dates(finetunes: list[FinetuneRecord], sessions: list[SessionProgress]) -> list[datetime]:
    """Each fine-tune's place on the sessions' time line: the date of the newest of these sessions it used (its
    device's, uploaded by a docking up to its ``upto_docking_id``); its own finishing time where it used none of
    them. The chair's clock dates the sessions and the dock's the fine-tunes; this keeps one clock per plot."""
    out = []
    for f in finetunes:
        used = [s.date for s in sessions if s.device_id == f.device_id and s.docking_id is not None
                and s.docking_id <= f.upto_docking_id]
        out.append(max(used) if used else parse_started(f.finished_at))
    return out


def _magnitude(f: FinetuneRecord) -> tuple[float | None, str]:
    prof = ((f.summary.get("fit") or {}).get("profile")) or {}
    kind = str(prof.get("kind", "?"))
    first = {"resistance": "resistance_nm", "sinusoidal": "amplitude_nm"}.get(kind, "effort_nm")  # the shape's own
    for key in (first, "effort_nm", "resistance_nm", "amplitude_nm"):
        v = prof.get(key)
        if isinstance(v, (int, float)) and math.isfinite(v):
            return float(v), f"{kind}: {key}"
    return None, kind


# ------------------------------------------------------------------------------------------------ document
def _tables(sessions: list[SessionProgress]) -> list[Table]:
    rows = tuple((f"{s.date:%Y-%m-%d %H:%M}" + ("" if s.dated_by == "started" else " (uploaded)"), s.device_id,
                  s.patient or "-", s.exercise or "-", s.actor or "-", s.image_version or "-", fmt(s.rom_deg, ".1f"),
                  "-" if s.repetitions is None else f"{s.repetitions}/{s.repetitions_asked}", fmt(s.timed_out),
                  fmt(s.rep_time_s, ".2f"), fmt(s.pace_s, ".2f"), fmt(s.effort_nm, ".2f"), fmt(s.resistance_nm, ".2f"),
                  fmt(s.strain_peak_n, ".1f"),
                  "-" if s.stops is None else (", ".join(f"{k} {v}" for k, v in s.stops.items()) or "none"),
                  fmt(s.faults), str(s.records)) for s in sessions)
    return [Table(("date", "device", "patient", "exercise", "actor", "version", "ROM (°)", "reps done", "timed out",
                   "s / rep", "pace D (s)", "effort (N·m)", "resistance (N·m)", "peak strain (N)", "stops", "faults",
                   "records"), rows, "Every session, oldest first: what it was and what it measured.")]


def _finetune_table(finetunes: list[FinetuneRecord], dates: list[datetime]) -> Table:
    rows = []
    for f, after in zip(finetunes, dates):
        fit = f.summary.get("fit") or {}
        prof = fit.get("profile") or {}
        params = ", ".join(f"{k} {v:.3g}" for k, v in prof.items() if k != "kind" and isinstance(v, (int, float)))
        gate = f.summary.get("gate") or {}
        rows.append((f.finished_at[:16].replace("T", " "), f"{after:%Y-%m-%d %H:%M}", f.device_id,
                     str(prof.get("kind", "-")), params or "-",
                     fmt(fit.get("rmse_nm"), ".3f"), str(f.rows_used),
                     "queued" if gate.get("accepted") else "not queued", f"{f.to_sha256[:12]}…"))
    return Table(("finished", "after the session of", "device", "fitted shape", "parameters", "fit RMSE (N·m)", "records used", "image",
                  "image SHA-256"), tuple(rows), "Per fine-tune of these devices: the patient profile fitted from "
                 "the uploaded telemetry (dock.finetune.patient_fit) and whether the tuned image was queued.")


def progress_document(store: Store, *, patient: str | None = None, device: str | None = None,
                      out_dir: Path | None = None, stage: Callable[[str], None] | None = None) -> Document:
    """The progress document of ``patient`` and / or ``device`` (module docstring). Its figures are written into
    ``out_dir``; without one, into one folder per patient / device under the system's temporary folder, rewritten
    at each call (so a web view asking again and again keeps one set of files), which
    :func:`dock.report.html.to_html` embeds, so the HTML stands alone. Raises :class:`NoSessions` when nothing
    matches."""
    return _build(store, patient, device, out_dir, stage)[0]


def _scratch(patient: str | None, device: str | None) -> Path:
    key = hashlib.sha256(f"{patient}\0{device}".encode()).hexdigest()[:16]  # ids are [A-Za-z0-9_.-]: still no path
    return Path(tempfile.gettempdir()) / f"neurehab-progress-{os.getuid() if hasattr(os, 'getuid') else 0}" / key


def _build(store: Store, patient: str | None, device: str | None, out_dir: Path | None,
           stage: Callable[[str], None] | None) -> tuple[Document, dict[str, Any]]:
    say = stage or (lambda _what: None)
    rows = _select(store, patient, device)
    who = " on ".join(x for x in (f"patient {patient}" if patient else "", f"device {device}" if device else "") if x)
    say(f"measuring {len(rows)} session(s) of {who} from their telemetry")
    sessions = session_progress(store, rows)
    devices = sorted({s.device_id for s in sessions})
    finetunes = sorted((f for d in devices for f in store.finetunes(d)), key=lambda f: f.finished_at)
    after_dates = finetune_dates(finetunes, sessions)  # once: the figures, the table and the JSON place them alike
    say(f"drawing the trends of {len(sessions)} session(s) and {len(finetunes)} fine-tune(s)")
    folder = Path(out_dir) if out_dir is not None else _scratch(patient, device)
    folder.mkdir(parents=True, exist_ok=True)
    line = verdict(who[0].upper() + who[1:], sessions)
    doc = Document(f"NeuRehab progress: {who}", [Paragraph(line)])
    table = Section("Sessions")
    table.blocks.extend(_tables(sessions))
    unrecorded = [s for s in sessions if s.dated_by == "uploaded"]
    badly = [s for s in sessions if s.dated_by == BAD_START]
    if badly:
        table.add(Absent(f"{len(badly)} session(s) hold a start time outside the years a session record may name "
                         "(a chair's clock that was not set): dated by their first upload."))
    if unrecorded:
        table.add(Absent(f"{len(unrecorded)} session(s) came without a session record (a chair from before session "
                         "records, or a session cut by a power loss): dated by their first upload; their repetitions, "
                         "pace, stops and actor are not known."))
    empty = [s for s in sessions if not s.records]
    if empty:
        table.add(Absent(f"{len(empty)} session(s) have no RL-step records at the dock (a session that did not "
                         "start, or whose records were refused): no range of motion, torque or strain."))
    doc.sections.append(table)
    plots = Section("Trends")
    for f in _figures(sessions, finetunes, after_dates, folder, "progress"):
        plots.add(f)
    doc.sections.append(plots)
    fits = Section("Fitted profile per fine-tune")
    fits.add(_finetune_table(finetunes, after_dates) if finetunes else
             Absent("no fine-tune of these devices yet ('neurehab dock finetune')."))
    doc.sections.append(fits)
    data = {"patient": patient, "device": device, "verdict": line, "sessions": [s.as_dict() for s in sessions],
            "finetunes": [json_safe({"finetune_id": f.finetune_id, "device_id": f.device_id, "finished_at": f.finished_at,
                                   "after_session_of": after.strftime("%Y-%m-%dT%H:%M:%SZ"),
                                   "fit": f.summary.get("fit") or {},
                                   "accepted": bool((f.summary.get("gate") or {}).get("accepted")),
                                   "to_sha256": f.to_sha256})
                          for f, after in zip(finetunes, after_dates)]}
    return doc, data


@dataclass
class ProgressResult:
    """What :func:`write_progress` wrote."""

    out_dir: Path
    markdown: Path
    html: Path
    json: Path
    figures: list[Path]
    verdict: str
    sessions: int


def write_progress(store: Store, out_dir: Path, *, patient: str | None = None, device: str | None = None,
                   on_stage: Callable[[str], None] | None = None) -> ProgressResult:
    """Write ``progress.md``, a self-contained ``progress.html``, ``progress.json`` and the PNGs into ``out_dir``
    (created). ``on_stage(what)`` is told each of the :data:`STAGES` stages. Raises :class:`NoSessions`."""
    out = Path(out_dir)
    say = on_stage or (lambda _w: None)
    say("reading the dock's store")
    doc, data = _build(store, patient, device, out, on_stage)
    say(f"writing {PROGRESS_MD}, {PROGRESS_HTML} and {PROGRESS_JSON} into {out}")
    md, html, js = out / PROGRESS_MD, out / PROGRESS_HTML, out / PROGRESS_JSON
    md.write_text(to_markdown(doc), encoding="utf-8")
    html.write_text(to_html(doc), encoding="utf-8")
    figures = [f.path for f in doc.figures()]
    js.write_text(json.dumps({**data, "figures": [p.name for p in figures]}, indent=2, allow_nan=False) + "\n",
                  encoding="utf-8")
    return ProgressResult(out, md, html, js, figures, data["verdict"], len(data["sessions"]))
