"""The dock's web view: a read-only aiohttp application over the dock's store, and the rules for exposing it.

Routes (GET and HEAD only; anything else is 405)::

    /                          the fleet: devices, active and pending images, last docking, flash jobs
    /devices/<id>              one device: images, keys, dockings, jobs, sessions, fine-tunes
    /devices/<id>/progress     the progress report across the device's sessions
    /sessions                  every uploaded session
    /sessions/<DEVICE:SESSION> that session's report (the same code as ``neurehab report``)
    /patients                  every pseudonymous patient id the sessions carry
    /patients/<id>             that patient's progress report

The report pages are built by the :class:`~dock.station.web.reports.Reports` the caller hands over (the
station imports no report). Every page is built in a worker thread on its own :class:`dock.station.store.Store`
connection (opened with ``create=False``; only read methods are called — a database of an older schema is
migrated on opening, as by every dock command), so a page never blocks the event loop it shares with the
link server (``neurehab dock serve --listen … --http …``), and a report that takes seconds holds one thread:
reports and progress pages are built one at a time (:data:`HEAVY_AT_ONCE`), at most :data:`HEAVY_WAITING`
more wait for their turn, and the next is a 503 "busy" page. An unknown id is a 404 page, a database that
cannot be read a 503, anything unexpected a 500 page with one line — never a traceback; the log has the rest.

Exposure (:func:`dock.station.web.exposure.check_exposure`): the view holds patients' sessions, so it listens
on loopback unless given a token (:data:`~dock.station.web.exposure.MIN_TOKEN` characters at least). With a
token every request must carry it, as ``Authorization: Bearer TOKEN`` or ``?token=TOKEN`` (compared as bytes
with :func:`hmac.compare_digest`; a query token is carried on the page's links, a header token never written
into a page). Without one, requests must name a loopback host (``Host: 127.0.0.1``, ``localhost``,
``[::1]``), so that a web page elsewhere cannot reach the view through a DNS name rebound to 127.0.0.1.
Responses say ``Cache-Control: no-store``, forbid framing, sniffing and referrers, and carry
:data:`dock.station.web.html.CSP`. The access log names method, path and status, never the query (where a
token may be); a request aiohttp cannot parse is answered 400 and logged as one line.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import re
import time
from collections.abc import Awaitable, Callable
from typing import Any

from aiohttp import web
from aiohttp.abc import AbstractAccessLogger
from aiohttp.http_exceptions import HttpProcessingError

from dock.station.web.exposure import host_name, is_loopback
from dock.station.web.html import CSP, Links, page, para
from dock.station.web.pages import (
    NotFound,
    device_page,
    fleet_page,
    patients_page,
    progress_page,
    session_report_page,
    sessions_page,
)
from dock.station.web.reports import ReportCache, Reports
from dock.station.store import Store, StoreError

LOG = logging.getLogger("neurehab.dock.web")
#: reports and progress pages built at once (each replays records / draws figures for seconds)
HEAVY_AT_ONCE = 1
#: requests for such pages that may wait for their turn; one more is a 503 "busy" page
HEAVY_WAITING = 8
HEADERS = {"Content-Security-Policy": CSP, "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
           "X-Frame-Options": "DENY", "Referrer-Policy": "no-referrer"}
_STATE_KEY = web.AppKey("state", object)
#: the request's links (carrying the token where one was given), set by the access check for the handlers
_LINKS_KEY: web.RequestKey["Links"] = web.RequestKey("links", "Links")


class _State:
    def __init__(self, db: str, token: str | None, now: Callable[[], float], reports: Reports | None) -> None:
        self.db, self.token, self.now, self.reports = db, token, now, reports
        self.heavy = asyncio.Semaphore(HEAVY_AT_ONCE)
        self.waiting = 0  # requests for heavy pages queued or being built
        self.cache = None if reports is None else ReportCache(reports.session)


def _html(status: int, body: str) -> web.Response:
    return web.Response(status=status, text=body, content_type="text/html", charset="utf-8")


def _message(status: int, title: str, text: str, links: Links) -> web.Response:
    return _html(status, page(title, [para(text)], links))


def _authorised(request: web.Request, token: str) -> tuple[bool, str | None]:
    """(allowed, the query token to carry on links)."""
    want = _bytes(token)
    auth = request.headers.get("Authorization", "")
    if auth[:7].lower() == "bearer " and hmac.compare_digest(_bytes(auth[7:].strip()), want):
        return True, None
    given = request.query.get("token")
    if given is not None and hmac.compare_digest(_bytes(given), want):
        return True, given
    return False, None


def _bytes(text: str) -> bytes:
    # a header's or query's undecodable bytes arrive as surrogates: compared as the bytes they were
    return text.encode("utf-8", "surrogateescape")


@web.middleware
async def _guard(request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
                 ) -> web.StreamResponse:
    state: _State = request.app[_STATE_KEY]
    links = Links()
    if state.token is not None:
        ok, carried = _authorised(request, state.token)
        if not ok:
            resp = _message(401, "Not authorised", "This dock view needs its token: send 'Authorization: Bearer "
                            "TOKEN' or add ?token=TOKEN to the address.", links)
            resp.headers["WWW-Authenticate"] = 'Bearer realm="neurehab dock"'
            return _headers(resp)
        links = Links(carried)
    elif not is_loopback(host_name(request.headers.get("Host", request.host)) or ""):  # the Host sent, as a browser
        # names it (not an absolute-form target's); one aiohttp's URL cannot hold is no loopback name either
        return _headers(_message(403, "Wrong host", f"This dock view answers only to a loopback name (127.0.0.1, "
                                 f"localhost), not Host {request.host!r}.", links))
    request[_LINKS_KEY] = links
    try:
        resp = await handler(request)
    except web.HTTPException as exc:
        if exc.status < 400:
            raise
        resp = _message(exc.status, exc.reason, f"{request.method} {request.path}: {exc.reason}. The view is "
                        "read-only: GET / (the fleet), /sessions, /patients, and the pages they link.", links)
        if "Allow" in exc.headers:
            resp.headers["Allow"] = exc.headers["Allow"]
    return _headers(resp)


def _headers(resp: web.StreamResponse) -> web.StreamResponse:
    resp.headers.update(HEADERS)
    return resp


async def _page(request: web.Request, build: Callable[..., str], *args: Any, heavy: bool = False,
                **kwargs: Any) -> web.Response:
    """Build a page in a worker thread on its own store connection; map what it raises to an error page."""
    state: _State = request.app[_STATE_KEY]
    links: Links = request[_LINKS_KEY]

    def run() -> str:
        with Store(state.db, create=False) as store:
            return build(store, links, *args, **kwargs)

    if heavy and state.waiting >= HEAVY_AT_ONCE + HEAVY_WAITING:
        resp = _message(503, "Busy", f"{state.waiting} reports are being built or waiting; try again in a "
                        "minute.", links)
        resp.headers["Retry-After"] = "30"
        return resp
    try:
        if heavy:
            state.waiting += 1
            try:
                async with state.heavy:
                    text = await asyncio.to_thread(run)
            finally:
                state.waiting -= 1
        else:
            text = await asyncio.to_thread(run)
    except NotFound as exc:
        return _message(404, "Not found", f"{exc}. The fleet page lists what this dock holds.", links)
    except StoreError as exc:
        return _message(503, "Database unavailable", f"The dock's database cannot be read: {exc}", links)
    except ImportError as exc:  # a part of the dock this build lacks (e.g. the progress report's module)
        LOG.warning("dock view: %s %s needs %s", request.method, loggable_path(request), exc)
        return _message(501, "Not available", f"This page needs a part of the dock that is not installed: {exc}",
                        links)
    except Exception as exc:  # noqa: BLE001 - the browser gets one line, the log the traceback
        LOG.exception("dock view: %s %s failed", request.method, loggable_path(request))
        return _message(500, "Internal error", f"This page could not be built ({type(exc).__name__}: "
                        f"{str(exc)[:300]}); the dock's log has the details.", links)
    return _html(200, text)


async def _fleet(request: web.Request) -> web.Response:
    return await _page(request, fleet_page, now=request.app[_STATE_KEY].now)


async def _device(request: web.Request) -> web.Response:
    return await _page(request, device_page, request.match_info["device"])


def _no_reports(request: web.Request) -> web.Response:
    return _message(501, "Not available", "This view was started without the report code (the reports are "
                    "handed to it by 'neurehab dock serve --http').", request[_LINKS_KEY])


async def _progress(request: web.Request, **who: str) -> web.Response:
    """A progress page (``patient=`` or ``device=``), built by the report code handed over."""
    state: _State = request.app[_STATE_KEY]
    if state.reports is None:
        return _no_reports(request)
    return await _page(request, progress_page, state.reports.progress, **who, heavy=True)


async def _device_progress(request: web.Request) -> web.Response:
    return await _progress(request, device=request.match_info["device"])


async def _sessions(request: web.Request) -> web.Response:
    return await _page(request, sessions_page)


async def _session(request: web.Request) -> web.Response:
    state: _State = request.app[_STATE_KEY]
    if state.cache is None:
        return _no_reports(request)
    return await _page(request, session_report_page, request.match_info["key"], state.cache.render, heavy=True)


async def _patients(request: web.Request) -> web.Response:
    return await _page(request, patients_page)


async def _patient(request: web.Request) -> web.Response:
    return await _progress(request, patient=request.match_info["patient"])


def make_app(db: str, *, reports: Reports | None = None, token: str | None = None,
             now: Callable[[], float] = time.time) -> web.Application:
    """The view of the dock database ``db`` (a path or a ``postgresql://`` URL). ``reports``: how it builds its
    report pages (:mod:`dock.station.web.reports`; None: those pages say they are not available). ``token``:
    required of every request when given (module docstring); the caller checks the address with
    :func:`dock.station.web.exposure.check_exposure`."""
    app = web.Application(middlewares=[_guard])
    app[_STATE_KEY] = _State(db, token, now, reports)
    app.router.add_get("/", _fleet)
    app.router.add_get("/devices/{device}", _device)
    app.router.add_get("/devices/{device}/progress", _device_progress)
    app.router.add_get("/sessions", _sessions)
    app.router.add_get("/sessions/{key}", _session)
    app.router.add_get("/patients", _patients)
    app.router.add_get("/patients/{patient}", _patient)
    return app


_UNPRINTABLE = re.compile(r"[^\x21-\x7e]")


def loggable_path(request: web.BaseRequest) -> str:
    """The request's path as the log shows it: as sent (percent-encoded, no query: a token may be there), and any
    byte outside printable ASCII as ``\\xNN``, so a path cannot forge a log line (``/a%0AFAKE`` stays one line)."""
    return _UNPRINTABLE.sub(lambda m: "".join(f"\\x{b:02x}" for b in m.group().encode("utf-8")),
                            request.rel_url.raw_path)


class _OneLine(logging.Filter):
    """aiohttp's own log of a request it could not parse (a bad request line, no Host, …: answered 400 before
    the view sees it) as one line naming the problem, not a traceback of aiohttp's parser."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, HttpProcessingError):
            record.msg, record.args = "dock view: refused a malformed HTTP request (%s %s)", (exc.code, exc.message)
            record.exc_info, record.exc_text, record.levelno, record.levelname = None, None, logging.WARNING, "WARNING"
        return True


_SERVER_LOG = logging.getLogger("aiohttp.server")
if not any(isinstance(f, _OneLine) for f in _SERVER_LOG.filters):
    _SERVER_LOG.addFilter(_OneLine())


class _AccessLog(AbstractAccessLogger):
    """Method, path (no query: a token may be there) and status, at INFO."""

    def log(self, request: web.BaseRequest, response: web.StreamResponse, time: float) -> None:
        self.logger.info("dock view: %s %s %s %d (%.0f ms)", request.remote, request.method, loggable_path(request),
                         response.status, time * 1000)


class WebView:
    """The view listening on ``host:port`` in the running event loop (beside the link server, or alone)."""

    def __init__(self, app: web.Application) -> None:
        self.app = app
        self._runner: web.AppRunner | None = None

    async def start(self, host: str, port: int) -> tuple[str, int]:
        """Listen; returns the bound (host, port) (port 0 picks a free one). ``OSError`` if it cannot."""
        runner = web.AppRunner(self.app, handle_signals=False, access_log_class=_AccessLog, access_log=LOG,
                               shutdown_timeout=2.0)
        await runner.setup()
        try:
            await web.TCPSite(runner, host, port).start()
        except BaseException:
            await runner.cleanup()
            raise
        self._runner = runner
        bound = runner.addresses[0]
        return str(bound[0]), int(bound[1])

    async def close(self) -> None:
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
