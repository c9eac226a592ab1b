"""One uploaded session's report, as ``neurehab report`` writes it, for the dock's web view.

The report is :func:`dock.report.write_report` itself, given a store source that holds only that session's
records and the device's images (:func:`dock.report.sources.store_source`), so the page and a report made
from the command line cannot differ. It is written into a temporary folder and its self-contained
``report.html`` (figures embedded as ``data:`` URIs) is what the page serves. Building one replays the
records on the image and simulates an exercise (seconds), so :class:`ReportCache` keeps the newest few by
the session's identity and size: a session that received more records since is built again.
"""

from __future__ import annotations

import tempfile
import threading
from collections import OrderedDict
from pathlib import Path

from dock.store import Store


def session_report_html(store: Store, device_id: str, session: int) -> str:
    """The report of ``device_id``'s session ``session`` (HTML text); ``OSError`` if the temporary folder fails."""
    # the report is imported here, at the first report page, not with the view: it brings the training stack
    # (torch, gymnasium), which the station runs without (tests/test_dock_view.py checks it)
    from dock.report import write_report
    from dock.report.sources import store_source

    path = Path(str(store.path))  # labelled as `neurehab report --from DB` labels a store; the sets add device, session
    src = store_source(store, path, f"store {path.name}", device_id=device_id, session=session)
    with tempfile.TemporaryDirectory(prefix="neurehab-view-") as tmp:
        result = write_report([src], Path(tmp))
        return result.html.read_text(encoding="utf-8")


class ReportCache:
    """The newest ``size`` session reports, keyed by (device, session, records, last upload). Thread-safe: the
    view builds reports in worker threads."""

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self._items: OrderedDict[tuple, str] = OrderedDict()
        self._lock = threading.Lock()

    def render(self, store: Store, device_id: str, session: int) -> str:
        row = next(s for s in store.sessions(device_id) if s.session == session)
        key = (device_id, session, row.rows, row.last_uploaded_at)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        html = session_report_html(store, device_id, session)
        with self._lock:
            self._items[key] = html
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return html
