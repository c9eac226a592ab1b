"""The report pages of the dock's web view (:mod:`dock.station.web`), made by the report's own code.

The view belongs to the station, which imports no report (the reports bring the training stack, the
station runs without it); ``neurehab dock serve --http`` hands it these two functions
(:class:`dock.station.web.reports.Reports`). So a page and a report made from the command line cannot differ:

* :func:`session_report_html` — one uploaded session's report: :func:`dock.report.write_report` itself, given
  a store source that holds only that session's records and the device's images
  (:func:`dock.report.sources.store_source`), written into a temporary folder; its self-contained
  ``report.html`` (figures embedded as ``data:`` URIs) is the page;
* :func:`progress_html` — a patient's or a device's progress across sessions, ``to_html`` of
  :func:`dock.report.patients.progress_document` (what ``neurehab report --db --patient/--device`` writes).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from dock.report.html import to_html
from dock.report.patients import NoSessions, progress_document
from dock.report.report import write_report
from dock.report.sources import store_source


def session_report_html(store: Any, device_id: str, session: int) -> str:
    """The report of ``device_id``'s session ``session`` (HTML text) from the open
    :class:`dock.station.store.Store` ``store``; ``OSError`` if the temporary folder fails."""
    path = Path(str(store.path))  # labelled as `neurehab report --from DB` labels a store; the sets add device, session
    src = store_source(store, path, f"store {path.name}", device_id=device_id, session=session)
    with tempfile.TemporaryDirectory(prefix="neurehab-view-") as tmp:
        return write_report([src], Path(tmp)).html.read_text(encoding="utf-8")


def progress_html(store: Any, *, patient: str | None = None, device: str | None = None) -> str | None:
    """The progress report of ``patient``'s or ``device``'s sessions (HTML text), or None when they have none."""
    try:
        return to_html(progress_document(store, patient=patient, device=device))
    except NoSessions:
        return None
