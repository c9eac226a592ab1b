"""How the dock's web view builds its report pages, and the cache that keeps the newest few.

The station imports no report: the reports bring the training stack, which the station runs without. The
command that serves the view hands it :class:`Reports` — in ``neurehab dock serve --http``, the functions of
:mod:`dock.report.web_pages` — so the view's pages are made by the report's own code.

A session's report replays its records on the image and simulates an exercise (seconds), so
:class:`ReportCache` keeps the newest few by the session's identity and size: a session that received more
records since is built again.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from dock.station.store import Store


@dataclass(frozen=True)
class Reports:
    """``session(store, device_id, session) -> HTML`` (one session's report) and
    ``progress(store, patient=…, device=…) -> HTML | None`` (None: no sessions to show); each may raise
    ``ImportError`` for a report this build lacks (a 501 page)."""

    session: Callable[[Store, str, int], str]
    progress: Callable[..., str | None]


class ReportCache:
    """The newest ``size`` session reports, keyed by (device, session, records, last upload). Thread-safe: the
    view builds reports in worker threads."""

    def __init__(self, build: Callable[[Store, str, int], str], size: int = 8) -> None:
        self.build, self.size = build, size
        self._items: OrderedDict[tuple, str] = OrderedDict()
        self._lock = threading.Lock()

    def render(self, store: Store, device_id: str, session: int) -> str:
        row = next(s for s in store.sessions(device_id) if s.session == session)
        key = (device_id, session, row.rows, row.last_uploaded_at)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        html = self.build(store, device_id, session)
        with self._lock:
            self._items[key] = html
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return html
