"""Writing a report: :func:`write_report` — load the inputs, build the three sections, check the budget,
write ``report.md``, ``report.html``, ``report.json`` and the figures into one folder.

``report.json`` is the machine-readable verdict (what ``neurehab dock flash --report DIR`` reads): the inputs,
the images the wheelchair sessions ran (SHA-256 of the image file, the one identity everywhere), the
budget file (its path as given), whether it passed, the over-budget figures and the limits no input measured,
what is absent, and the one-line ``verdict`` that also opens the report. Its numbers keep the budget file's
units (bus load a fraction of the bit rate); the Markdown and HTML show bus load in % throughout.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from dock.spttq.budget import Budget, Limit, Metric, load_budget
from dock.report.behaviour import behaviour_section
from dock.report.budget_check import BUS_LOAD_UNIT, Finding, check, measurements, shown, shown_unit
from dock.report.document import Document, Paragraph, Section, Table, fmt
from dock.report.html import to_html
from dock.report.markdown import to_markdown
from dock.report.sessions import pair
from dock.report.sources import Source, SourceKind, load_sources
from dock.report.spikes import spike_section
from dock.report.timing import timing_section

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
REPORT_JSON = "report.json"


@dataclass
class ReportResult:
    """What :func:`write_report` wrote and found. ``exit_code``: 0, or 1 when a budget was given and a figure
    is over it."""

    out_dir: Path
    markdown: Path
    html: Path
    json: Path
    figures: list[Path]
    sources: list[Source]
    budget: Budget | None = None
    findings: list[Finding] = field(default_factory=list)
    unchecked: list[Limit] = field(default_factory=list)
    absent: list[str] = field(default_factory=list)
    verdict: str = ""

    @property
    def passed(self) -> bool | None:
        """True / False when a budget was checked, None without one."""
        return None if self.budget is None else not self.findings

    @property
    def exit_code(self) -> int:
        return 1 if self.passed is False else 0


def _budgeted_rows(budget: Budget, measured: dict[str, dict[Limit, float]]) -> list[tuple[str, Limit, float, float]]:
    """(input, limit, measured, bound) of every measured figure the budget bounds."""
    return [(label, key, m[key], bound) for label, m in measured.items() for key, bound in budget.limits.items()
            if key in m]


def _budget_sentence(budget: Budget, findings: list[Finding], measured: dict[str, dict[Limit, float]]) -> str:
    rows = _budgeted_rows(budget, measured)
    inputs = len({r[0] for r in rows})
    return (f"{'FAILS' if findings else 'passes'} budget {budget.path or budget.source}: {len(findings)} of the "
            f"{len(rows)} budgeted figure(s) measured from {inputs} input(s) over their limit")


def _budget_section(budget: Budget, findings: list[Finding], unchecked: list[Limit],
                    measured: dict[str, dict[Limit, float]]) -> Section:
    sec = Section("Budget check")
    sec.add(Paragraph(f"These inputs {'fail' if findings else 'pass'} budget {budget.path or budget.source}: "
                      f"{len(findings)} of the {len(_budgeted_rows(budget, measured))} budgeted figure(s) measured "
                      f"are over their limit (a limit is an inclusive upper bound)."))
    if any(m is Metric.BUS_LOAD for m, _ in budget.limits):
        sec.add(Paragraph(f"Bus load is in {BUS_LOAD_UNIT} throughout this report (the budget file writes it as a "
                          "fraction of the bit rate: 0.6 there is 60 % here)."))
    if findings:
        sec.add(Table(("input", "figure", "measured", "budget", "unit"),
                      tuple((f.source, f.figure, shown(f.metric, f.measured), shown(f.metric, f.limit), shown_unit(f.metric))
                            for f in findings),
                      "Over budget: each figure that exceeds its limit."))
    rows = [(label, f"{metric.value} ({stat.value})", shown(metric, v), shown(metric, bound), shown_unit(metric),
             "over" if v > bound or math.isnan(v) else "ok")
            for label, (metric, stat), v, bound in _budgeted_rows(budget, measured)]
    if rows:
        sec.add(Table(("input", "figure", "measured", "budget", "unit", "verdict"), tuple(rows),
                      "Every budgeted figure measured."))
    if unchecked:
        sec.add(Paragraph("Not checked (no input measures them): " + ", ".join(f"{m.value} ({s.value})" for m, s in unchecked) + "."))
    return sec


def verdict(sources: list[Source], sessions: list, budget: Budget | None, findings: list[Finding],
            measured: dict[str, dict[Limit, float]], absent: list[str]) -> str:
    """The report's one-line verdict (its first line): the budget's pass or fail, and per wheelchair session
    whether the analysis found it schedulable, its deadline misses and how the session ended."""
    parts = []
    if budget is not None:
        parts.append(_budget_sentence(budget, findings, measured))
    for ses in sessions:
        s = ses.source.data["summary"]
        a, c = s.get("analysis") or {}, s.get("control") or {}
        done = (s.get("session") or {}).get("repetitions_done")
        target = (s.get("session") or {}).get("repetitions_target")
        outcome = (s.get("outcome") or {}).get("name", "?").replace("_", " ")
        parts.append(f"{ses.source.label}: {'schedulable' if a.get('schedulable') else 'NOT schedulable'}, "
                     f"{c.get('deadline_misses')} deadline miss(es), {done} of {target} repetitions reached the "
                     f"target, ended by {outcome}")
    if not parts:
        parts.append(f"{len(sources)} input(s), no wheelchair session and no budget to judge")
    parts.append(f"{len(absent)} part(s) absent" if absent else "nothing absent")
    return "Verdict: " + "; ".join(parts) + "."


def _intro(sources: list[Source]) -> list:
    rows = tuple((s.kind.value, s.label, str(s.path)) for s in sources)
    out = [Paragraph("Every figure below is measured from these inputs; where an input lacks something the report "
                     "says so (Absent) instead of estimating it."),
           Table(("kind", "input", "path"), rows, "The inputs (--from), detected by their contents.")]
    for s in sources:
        table = _store_table(s) if s.kind is SourceKind.STORE else None
        if table is not None and table.rows:
            out.append(table)
    return out


def _store_table(src: Source) -> Table:
    """Per device of a dock store: the sessions uploaded, the images flashed and the fine-tunes, in order."""
    rows = []
    for d in src.data["devices"]:
        dev = d["device"].device_id
        for ses in src.data["sessions"]:
            if ses.device_id == dev:
                what = "".join(f", {label} {v}" for label, v in (("patient", ses.patient), ("started", ses.started),
                                                                     ("exercise", ses.exercise), ("actor", ses.actor))
                               if v is not None)
                rows.append((dev, "session", str(ses.session), (f"{ses.rows} RL-step records, seq {ses.first_seq} … "
                             f"{ses.last_seq}, uploaded {ses.last_uploaded_at}{what}")))
        for j in src.data["jobs"]:
            if j.device_id == dev:
                rows.append((dev, "flash job", str(j.job_id), f"image {j.sha256[:12]}… (file SHA-256), version "
                             f"{j.version}: {j.state.value}" + (f" ({j.reason})" if j.reason else "")))
        for f in src.data["finetunes"]:
            if f.device_id == dev:
                rows.append((dev, "fine-tune", str(f.finetune_id), (f"{f.from_sha256[:12]}… → {f.to_sha256[:12]}… from "
                             f"{f.rows_used} records, {f.steps} steps, seed {f.seed}")))
    return Table(("device", "what", "#", "detail"), tuple(rows),
                 f"{src.label}: what the dock holds per device (sessions uploaded, images flashed, fine-tunes).")


#: the stages :func:`write_report` announces to ``on_stage``
STAGES = 5


def write_report(sources: list[Path | Source], out_dir: Path, budget: Path | None = None,
                 on_stage: Callable[[str], None] | None = None) -> ReportResult:
    """Read ``sources`` (paths; see :mod:`dock.report.sources`; an already loaded :class:`Source`, such as
    :func:`~dock.report.sources.store_source`'s one session, is taken as it is), write the report into
    ``out_dir`` (created).
    ``on_stage(what)`` is told each of the :data:`STAGES` stages as it starts, once the inputs are read and
    ``out_dir`` is made (so a bad input is still one line alone); the replay and the simulation take seconds.

    Raises :class:`dock.report.sources.SourceError` for a path that is no input, :class:`dock.spttq.budget.BudgetError`
    for a malformed budget file, :class:`dock.report.figures.FiguresUnavailable` without matplotlib, and
    ``OSError`` when ``out_dir`` cannot be written."""
    bud = load_budget(budget) if budget is not None else None
    paths = [Path(p) for p in sources if not isinstance(p, Source)]
    loaded = (load_sources(paths) if paths else []) + [s for s in sources if isinstance(s, Source)]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stage = on_stage or (lambda _what: None)
    stage(f"pairing the {len(loaded)} input(s): sessions with their telemetry and images")
    paired = pair(loaded)
    sessions, loose = paired.sessions, paired.loose
    telemetry = [s.telemetry for s in sessions if s.telemetry is not None] + loose
    doc = Document("NeuRehab report", _intro(loaded))
    findings: list[Finding] = []
    unchecked: list[Limit] = []
    measured = measurements(loaded, loose)
    if bud is not None:
        findings, unchecked = check(bud, measured)
        doc.sections.append(_budget_section(bud, findings, unchecked, measured))
    stage(f"timing of {len(sessions)} session(s)")
    doc.sections.append(timing_section(sessions, out))
    stage(f"spike budget of {len(telemetry)} telemetry set(s), replayed on their images")
    doc.sections.append(spike_section(telemetry, [s for s in loaded if s.kind is SourceKind.SWEEP], bud, out))
    stage("behaviour: an exercise in simulation per actor, training curves, the optimiser")
    doc.sections.append(behaviour_section(loaded, telemetry, out))
    absent = [a for s in doc.sections for a in s.absences()]
    line = verdict(loaded, sessions, bud, findings, measured, absent)
    doc.intro.insert(0, Paragraph(line))
    stage(f"writing {REPORT_MD}, {REPORT_HTML} and {REPORT_JSON} into {out}")
    md, html = out / REPORT_MD, out / REPORT_HTML
    md.write_text(to_markdown(doc), encoding="utf-8")
    html.write_text(to_html(doc), encoding="utf-8")
    result = ReportResult(out, md, html, out / REPORT_JSON, [f.path for f in doc.figures()], loaded, bud,
                          findings, unchecked, absent, line)
    images = sorted({s.data["summary"]["image"]["sha256"] for s in loaded if s.kind is SourceKind.WHEELCHAIR_SUMMARY
                     and s.data["summary"].get("image", {}).get("sha256")})
    result.json.write_text(json.dumps({
        "sources": [{"kind": s.kind.value, "label": s.label, "path": str(s.path)} for s in loaded],
        "images": images,
        "budget": None if bud is None else {
            "file": bud.path or bud.source, "passed": not findings, "over": [f.as_dict() for f in findings],
            "unchecked": [f"{m.value} ({s.value})" for m, s in unchecked], "limits": bud.as_dict()},
        "verdict": line,
        "figures": [p.name for p in result.figures],
        "absent": absent,
    }, indent=2) + "\n", encoding="utf-8")
    return result
