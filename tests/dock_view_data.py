"""A dock store for the web-view tests: one real wheelchair session uploaded as the link would store it, a
device whose id and label are hostile markup, an image queued, a docking, a fine-tune-free history.

``build(tmp)`` runs ``neurehab wheelchair --seconds 2`` (virtual time: about a second), then writes what a
docking stores — the device's status and active image, the session's telemetry, a queued flash job — through
:class:`dock.station.store.Store`'s own methods, so the view reads exactly what a served dock would hold.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import sys
import threading
import types
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from dock.station.store import Store
from neurehab.cli import main
from neuromorphic_coproc.image import verify_image
from neuromorphic_coproc.keys import key_id_hex
from rehab_link import new_secret

#: ids and labels that are markup: the view must show them as text
HOSTILE_ID = '<script>alert("id")</script>'
HOSTILE_LABEL = '<img src=x onerror=alert(1)>&amp;'
CHAIR = "chair-01"


@dataclass(frozen=True)
class ViewData:
    db: str
    chair_session: int          # the real session of CHAIR
    hostile_session: int        # a two-record session of HOSTILE_ID
    image_sha256: str


def _records(state: Path) -> list[dict]:
    return [json.loads(line) for line in (state / "telemetry.jsonl").read_text().splitlines() if line.strip()]


def build(tmp: Path, *, hostile: bool = True, patient: str | None = None) -> ViewData:
    """The store (module docstring); ``hostile=False`` leaves the hostile device out (the docs' screenshots);
    ``patient``: the chair's session is that patient's (``neurehab wheelchair --patient-id``)."""
    state = tmp / "chair"
    who = ["--patient-id", patient] if patient is not None else []
    assert main(["wheelchair", "--seconds", "2", "--quiet", "--state-dir", str(state), *who]) == 0
    records = _records(state)
    data = (state / "slot-active.img").read_bytes()
    header, _digest, public_key = verify_image(data, None)  # inspection only: its own key
    sha = hashlib.sha256(data).hexdigest()
    db = str(tmp / "dock.db")
    with Store(db) as store:
        store.add_device(CHAIR, new_secret(), "ward 3")
        if hostile:
            store.add_device(HOSTILE_ID, new_secret(), HOSTILE_LABEL)
        docking = store.begin_docking(CHAIR, "127.0.0.1:50000")
        store.update_status(CHAIR, sha, str(header.version), None, "none")
        assert store.store_telemetry(CHAIR, docking, records)[0] == len(records)
        store.add_image(sha, data, str(header.version), key_id_hex(public_key), str(state / "slot-active.img"))
        store.queue_flash(CHAIR, sha)
        store.end_docking(docking, "completed")
        if hostile:
            other = store.begin_docking(HOSTILE_ID, '<b>peer</b>')
            store.store_telemetry(HOSTILE_ID, other, [{**r, "session": 5} for r in records[:2]])
            store.end_docking(other, '<i>outcome</i>')
    return ViewData(db, int(records[0]["session"]), 5, sha)


class ServedView:
    """The view of ``db`` served on 127.0.0.1 (a free port) by a :class:`dock.station.web.app.WebView` in an event
    loop of its own thread, wired to the reports as ``neurehab dock serve --http`` runs it; ``url`` is its root. A context manager:
    leaving it stops the server and joins the thread (bounded waits)."""

    def __init__(self, db: str, token: str | None = None) -> None:
        self.db, self.token = db, token
        self.url = ""
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> ServedView:
        from dock.report.web_pages import progress_html, session_report_html
        from dock.station.web.app import WebView, make_app
        from dock.station.web.reports import Reports

        ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        view = WebView(make_app(self.db, reports=Reports(session_report_html, progress_html), token=self.token))

        def run() -> None:
            asyncio.set_event_loop(self._loop)
            host, port = self._loop.run_until_complete(view.start("127.0.0.1", 0))
            self.url = f"http://{host}:{port}/"
            ready.set()
            self._loop.run_forever()
            self._loop.run_until_complete(view.close())
            self._loop.close()

        self._view = view
        self._thread = threading.Thread(target=run, name="dock-view", daemon=True)
        self._thread.start()
        assert ready.wait(30), "the dock view did not start within 30 s"
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._loop is not None and self._thread is not None
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(30)

    def get(self, path: str, *, headers: dict[str, str] | None = None, method: str = "GET",
            timeout: float = 120) -> tuple[int, dict[str, str], str]:
        """(status, headers, body) of one request (errors included), with a timeout."""
        req = urllib.request.Request(self.url.rstrip("/") + path, headers=headers or {}, method=method)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as resp:
                return resp.status, dict(resp.headers), resp.read().decode("utf-8")
        except urllib.error.HTTPError as err:
            return err.code, dict(err.headers), err.read().decode("utf-8")


#: the patients the fake progress module knows: pseudonymous ids, one of them markup
PATIENTS = {"P-001": CHAIR, '<script>alert("patient")</script>': HOSTILE_ID}


def install_fake_progress(monkeypatch, tmp: Path) -> None:
    """A stand-in for ``dock.report.patients`` (the progress report, built on another branch) and the two store
    methods it comes with (``Store.patients()``, ``Store.sessions(patient=…)``), as the interface agreed for them
    says: ``progress_document(store, *, patient=None, device=None) -> Document`` (a PNG figure included, so
    the browser tests check that its image loads) and ``NoSessions``. At merge these tests switch to the real
    module (the lead's note in the report)."""
    from PIL import Image

    from dock.report.document import Document, Figure, Paragraph, Section

    png = tmp / "fake-progress.png"
    Image.new("RGB", (120, 60), (40, 120, 200)).save(png)
    mod = types.ModuleType("dock.report.patients")

    class NoSessions(Exception):
        pass

    def progress_document(store, *, patient=None, device=None):
        who = patient if patient is not None else device
        if who not in PATIENTS and who not in PATIENTS.values():
            raise NoSessions(f"no sessions of {who!r}")
        sec = Section("Trend", [Figure(png, "Range of motion per session", "a stand-in figure")])
        return Document(f"Progress of {who}", [Paragraph(f"Verdict: sessions of {who}.")], [sec])

    mod.NoSessions, mod.progress_document = NoSessions, progress_document
    monkeypatch.setitem(sys.modules, "dock.report.patients", mod)
    real_sessions = Store.sessions

    def sessions(self, device_id=None, patient=None):
        rows = real_sessions(self, device_id)
        return rows if patient is None else [r for r in rows if r.device_id == PATIENTS.get(patient)]

    monkeypatch.setattr(Store, "patients", lambda self: sorted(PATIENTS), raising=False)
    monkeypatch.setattr(Store, "sessions", sessions)
