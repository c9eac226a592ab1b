"""The dock's web view over HTTP (``dock.station.web``; the browser tests are in test_dock_view_browser.py):
every page, hostile ids shown as text, unknown ids as 404 pages, the token and host rules, nothing written
to the store, and ``neurehab dock serve --http`` from the command line — alone, and beside the link server in
one event loop while a wheelchair docks. Servers listen on 127.0.0.1 only; every request has a timeout."""

from __future__ import annotations

import re
import sqlite3
import subprocess
import sys
from pathlib import Path
from urllib.parse import quote

import pytest

pytest.importorskip("aiohttp", reason="the dock view needs aiohttp (pip install -e '.[test]')")

from dock.station.web.html import CSP, Links, with_nav  # noqa: E402
from dock.report.web_pages import session_report_html  # noqa: E402
from dock.station.store import Store  # noqa: E402
from neurehab.cli import main  # noqa: E402
from tests.dock_view_data import CHAIR, HOSTILE_ID, HOSTILE_LABEL, PATIENTS, ServedView, build, install_fake_progress  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "t0ken-for-the-tests-0123456789"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return build(tmp_path_factory.mktemp("view"))


@pytest.fixture(scope="module")
def served(data):
    with ServedView(data.db) as view:
        yield view


@pytest.fixture
def fake_progress(monkeypatch, tmp_path):
    install_fake_progress(monkeypatch, tmp_path)


def q(text: str) -> str:
    return quote(text, safe="")


def pages(data) -> list[str]:
    """Every route with an id the store holds."""
    hostile_patient = next(p for p in PATIENTS if p.startswith("<"))
    return ["/", "/sessions", "/patients", f"/devices/{CHAIR}", f"/devices/{q(HOSTILE_ID)}",
            f"/devices/{CHAIR}/progress", f"/devices/{q(HOSTILE_ID)}/progress", f"/sessions/{CHAIR}:{data.chair_session}",
            f"/sessions/{q(HOSTILE_ID)}:{data.hostile_session}", "/patients/P-001", f"/patients/{q(hostile_patient)}"]


def test_every_page_is_served_with_the_security_headers(served, data, fake_progress) -> None:
    for path in pages(data):
        status, headers, body = served.get(path)
        assert status == 200, (path, body[:300])
        assert headers["Content-Type"].startswith("text/html") and body.startswith("<!DOCTYPE html>"), path
        assert headers["Content-Security-Policy"] == CSP and headers["Cache-Control"] == "no-store", path
        assert headers["X-Frame-Options"] == "DENY" and headers["X-Content-Type-Options"] == "nosniff", path
        assert '<nav><a href="/">Fleet</a>' in body, path
        # nothing outside the page: no script, no external reference of any kind
        assert "<script" not in body.lower() and not re.search(r'(src|href)="(https?:)?//', body), path
        assert "Traceback" not in body, path


def test_the_fleet_page_shows_devices_images_dockings_and_jobs(served, data) -> None:
    status, _, body = served.get("/")
    assert status == 200
    assert f'<a href="/devices/{CHAIR}">{CHAIR}</a>' in body and "ward 3" in body
    assert f"({data.image_sha256[:12]}…)" in body  # the active image the chair reported
    assert "completed" in body and "queued" in body  # its last docking and its flash job
    assert '<meta http-equiv="refresh" content="10">' in body  # live without JavaScript
    assert "2 device(s), 2 session(s) uploaded, 1 flash job(s) waiting" in body


def test_a_session_page_is_the_report_of_that_session(served, data) -> None:
    status, _, body = served.get(f"/sessions/{CHAIR}:{data.chair_session}")
    assert status == 200
    with Store(data.db, create=False) as store:
        report = session_report_html(store, CHAIR, data.chair_session)
    assert with_nav(report, Links()) == body  # the report's own HTML, with the bar on top
    assert "<title>NeuRehab report</title>" in body and "Verdict:" in body
    assert body.count('src="data:image/') >= 1  # figures embedded
    assert served.get(f"/sessions/{CHAIR}:{data.chair_session}")[2] == body  # cached, the same


def test_hostile_ids_and_labels_are_text(served, data, fake_progress) -> None:
    bodies = [served.get(p)[2] for p in pages(data)]
    everything = "\n".join(bodies)
    for raw in (HOSTILE_ID, HOSTILE_LABEL, '<script>alert("patient")</script>', "<b>peer</b>", "<i>outcome</i>"):
        assert raw not in everything
    assert "&lt;script&gt;alert(&quot;id&quot;)&lt;/script&gt;" in served.get(f"/devices/{q(HOSTILE_ID)}")[2]
    assert "&lt;img src=x onerror=alert(1)&gt;&amp;amp;" in served.get("/")[2]
    assert "&lt;b&gt;peer&lt;/b&gt;" in served.get(f"/devices/{q(HOSTILE_ID)}")[2]
    assert "&lt;script&gt;alert(&quot;patient&quot;)&lt;/script&gt;" in served.get("/patients")[2]
    # links carry ids percent-encoded, never raw
    assert f'href="/devices/{q(HOSTILE_ID)}"' in served.get("/")[2]


@pytest.mark.parametrize("path, words", [
    ("/devices/nope", "no device &#x27;nope&#x27;"),
    ("/devices/nope/progress", "no device &#x27;nope&#x27;"),
    (f"/sessions/{CHAIR}:999", "no session"),
    ("/sessions/nope", "is not a session id"),
    ("/sessions/:5", "is not a session id"),
    (f"/sessions/{CHAIR}:-1", "is not a session id"),
    (f"/sessions/{CHAIR}:{'9' * 400}", "is not a session id"),
    (f"/sessions/{CHAIR}:{q('²')}", "is not a session id"),
    (f"/sessions/{CHAIR}:{q('٣')}", "is not a session id"),
    ("/patients/nobody", "no patient &#x27;nobody&#x27;"),
    (f"/devices/{q('<script>x</script>')}", "&lt;script&gt;x&lt;/script&gt;"),
    ("/nothing/here", "Not Found"),
    ("/devices/a%2Fb", "no device &#x27;a/b&#x27;"),
])
def test_unknown_ids_are_404_pages(served, fake_progress, path: str, words: str) -> None:
    status, headers, body = served.get(path)
    assert status == 404 and headers["Content-Type"].startswith("text/html")
    assert words in body and "Traceback" not in body and "<script>" not in body


def test_only_reads_are_allowed(served) -> None:
    for method in ("POST", "PUT", "DELETE"):
        status, _, body = served.get("/", method=method)
        assert status == 405 and "read-only" in body
    assert served.get("/", method="HEAD")[0] == 200


def test_nothing_is_written_to_the_store(data, fake_progress) -> None:
    def dump() -> list[str]:
        con = sqlite3.connect(f"file:{data.db}?mode=ro", uri=True)
        try:
            return list(con.iterdump())
        finally:
            con.close()

    before = dump()
    with ServedView(data.db) as view:
        for path in pages(data):
            assert view.get(path)[0] == 200, path
    assert dump() == before


def test_a_token_is_required_of_every_request(data) -> None:
    with ServedView(data.db, token=TOKEN) as view:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
            status, h, body = view.get("/", headers=headers)
            assert status == 401 and h["WWW-Authenticate"].startswith("Bearer") and TOKEN not in body
        assert view.get("/sessions?token=wrong")[0] == 401
        assert view.get("/nothing")[0] == 401  # unauthorised first: no probing which paths exist
        status, _, body = view.get("/", headers={"Authorization": f"Bearer {TOKEN}"})
        assert status == 200 and TOKEN not in body  # a header token never goes into a page
        status, _, body = view.get(f"/?token={TOKEN}")
        assert status == 200 and f'href="/devices/{CHAIR}?token={TOKEN}"' in body  # carried on links
        # with a token the view may be reached under any host name (it may listen beyond loopback)
        assert view.get("/", headers={"Authorization": f"Bearer {TOKEN}", "Host": "dock.clinic.example"})[0] == 200


def test_without_a_token_only_loopback_host_names_are_answered(served) -> None:
    assert served.get("/", headers={"Host": "evil.example"})[0] == 403  # a DNS name rebound to 127.0.0.1
    for host in ("localhost", "127.0.0.1", "127.0.0.2:80", "[::1]:80"):
        assert served.get("/", headers={"Host": host})[0] == 200, host


@pytest.mark.parametrize("args, words", [
    (["--http", "0.0.0.0:0"], "not a loopback address"),
    (["--http", "192.0.2.7:8080"], "not a loopback address"),
    (["--http", "dock.example:8080"], "not a loopback address"),
    (["--http", "127.0.0.1:0", "--http-token", "short"], "at least 16"),
    # a token an 'Authorization: Bearer' header cannot carry (blanks are stripped there, RFC 6750's b64token)
    (["--http", "127.0.0.1:0", "--http-token", " " * 20], "A-Z a-z 0-9"),
    (["--http", "127.0.0.1:0", "--http-token", "abcdefgh ijklmnop"], "A-Z a-z 0-9"),
    (["--http", "127.0.0.1:0", "--http-token", "ééééééééééééééééé"], "A-Z a-z 0-9"),
    (["--http", "127.0.0.1:99999"], "outside 0-65535"),
    (["--http", "127.0.0.1:http"], "not an integer"),
    (["--http", "nowhere"], "HOST:PORT"),
    (["--http-token", TOKEN], "give --http"),
    (["--http", "127.0.0.1:0", "--exit-after", "1"], "--exit-after counts dockings"),
])
def test_serve_refuses_a_bad_view_address_in_one_line(tmp_path: Path, capsys, args, words) -> None:
    code = main(["dock", "serve", "--db", str(tmp_path / "dock.db"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and words in err[0], err


def _serve(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "neurehab", "dock", "serve", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _line(proc: subprocess.Popen[str], prefix: str) -> str:
    for _ in range(10):  # bounded: the lines come first
        line = proc.stdout.readline()
        if line.startswith(prefix) or not line:
            return line
    return ""


def _stop(proc: subprocess.Popen[str]) -> tuple[str, str]:
    proc.terminate()
    try:
        return proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate(timeout=30)


def test_a_taken_port_is_one_line(tmp_path: Path, capsys) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code = main(["dock", "serve", "--db", str(tmp_path / "dock.db"), "--http", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"cannot serve the dock view on 127.0.0.1:{port}" in err[0], err
    assert "choose another --http" in err[0]


def test_the_view_alone_from_the_command_line(data) -> None:
    proc = _serve("--db", data.db, "--http", "127.0.0.1:0", "--quiet")
    try:
        line = _line(proc, "dock view: ")
        m = re.fullmatch(r"dock view: (http://127\.0\.0\.1:(\d+)/)\n", line)
        assert m, line
        import urllib.request

        with urllib.request.urlopen(m.group(1) + "sessions", timeout=60) as resp:
            assert resp.status == 200 and f"/sessions/{CHAIR}:{data.chair_session}" in resp.read().decode()
    finally:
        out, err = _stop(proc)
    assert proc.returncode == 0, err
    assert "listening on" not in out  # no link server was asked for


def test_the_view_beside_the_link_server_while_a_wheelchair_docks(tmp_path: Path) -> None:
    """One process, one event loop: the link server stores a wheelchair's session while the view serves, and
    the view then shows the docking and the session."""
    import urllib.request

    db, chair = str(tmp_path / "dock.db"), tmp_path / "chair"
    assert main(["dock", "add-device", "--db", db, "--id", CHAIR, "--state-dir", str(chair)]) == 0
    proc = _serve("--db", db, "--listen", "127.0.0.1:0", "--http", "127.0.0.1:0")
    try:
        link = re.search(r"listening on 127\.0\.0\.1:(\d+)", _line(proc, "neurehab dock serve: listening"))
        view = re.search(r"dock view: (http://\S+)", _line(proc, "dock view: "))
        assert link and view
        with urllib.request.urlopen(view.group(1), timeout=60) as resp:
            assert resp.status == 200 and "0 session(s) uploaded" in resp.read().decode()
        done = subprocess.run([sys.executable, "-m", "neurehab", "wheelchair", "--state-dir", str(chair), "--seconds", "1",
                               "--quiet", "--dock", f"127.0.0.1:{link.group(1)}"], cwd=ROOT, capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        with urllib.request.urlopen(view.group(1), timeout=60) as resp:
            page = resp.read().decode()
        assert "1 session(s) uploaded" in page and ": complete" in page  # its last docking
    finally:
        out, err = _stop(proc)
    assert proc.returncode == 0, err
    assert "completed dockings" in out


def test_a_page_that_fails_is_a_500_page_and_the_log_has_the_rest(served, data, monkeypatch, caplog) -> None:
    from dock.station.web.reports import ReportCache

    def broken(self, store, device_id, session):
        raise RuntimeError("records <b>unreadable</b>")

    monkeypatch.setattr(ReportCache, "render", broken)  # past the cache, which may hold this session's report
    with caplog.at_level("ERROR", logger="neurehab.dock.web"):
        status, _, body = served.get(f"/sessions/{q(HOSTILE_ID)}:{data.hostile_session}")
    assert status == 500 and "RuntimeError: records &lt;b&gt;unreadable&lt;/b&gt;" in body and "Traceback" not in body
    assert "Traceback" in caplog.text  # the dock's log keeps the details
    assert served.get("/")[0] == 200  # the view goes on


def test_a_database_that_cannot_be_read_is_a_503_page(tmp_path: Path) -> None:
    with ServedView(str(tmp_path / "gone.db")) as view:
        status, _, body = view.get("/")
    assert status == 503 and "no dock database" in body and "Traceback" not in body


def test_the_access_log_never_holds_the_token(data, caplog) -> None:
    with caplog.at_level("INFO", logger="neurehab.dock.web"), ServedView(data.db, token=TOKEN) as view:
        assert view.get(f"/sessions?token={TOKEN}")[0] == 200
        assert view.get("/?token=nope")[0] == 401
    assert "GET /sessions 200" in caplog.text and "GET / 401" in caplog.text
    assert TOKEN not in caplog.text and "nope" not in caplog.text


def test_a_path_cannot_forge_a_line_of_the_access_log(data, caplog) -> None:
    # a percent-encoded newline (or any control or non-ASCII byte) in the path is logged as sent, on one line
    with caplog.at_level("INFO", logger="neurehab.dock.web"), ServedView(data.db) as view:
        assert view.get("/patients/a%0A2026-12-24%20INFO%20FORGED")[0] == 404
        assert view.get("/patients/%C3%A9%1B[31m")[0] == 404
    lines = [r.getMessage() for r in caplog.records if "/patients/" in r.getMessage()]
    assert len(lines) == 2 and all("\n" not in ln and "\x1b" not in ln for ln in lines)
    assert "GET /patients/a%0A2026-12-24%20INFO%20FORGED 404" in lines[0]
    assert not any(r.getMessage().startswith("2026-12-24") for r in caplog.records)


def test_the_view_of_a_postgresql_store(pg_url: str) -> None:
    from rehab_link import new_secret

    with Store(pg_url) as store:
        store.add_device(HOSTILE_ID, new_secret(), HOSTILE_LABEL)
        docking = store.begin_docking(HOSTILE_ID, "127.0.0.1:1")
        store.store_telemetry(HOSTILE_ID, docking, [{"seq": 1, "session": 3, "t_us": 10, "spikes": 1}])
        store.end_docking(docking, "complete")
    with ServedView(pg_url) as view:
        status, _, body = view.get("/")
        assert status == 200 and "1 device(s), 1 session(s) uploaded" in body and HOSTILE_LABEL not in body
        assert view.get(f"/devices/{q(HOSTILE_ID)}")[0] == 200
        assert view.get("/devices/nope")[0] == 404


def test_the_progress_pages_with_the_real_progress_report(tmp_path: Path) -> None:
    """The patient pages against the real ``dock.report.patients`` and the store's patient ids (the tests that
    need a hostile patient id, which a chair cannot send, use the stand-in of tests/dock_view_data.py)."""
    data = build(tmp_path, patient="P-001")
    with ServedView(data.db) as view:
        status, _, body = view.get("/patients")
        assert status == 200 and '<a href="/patients/P-001">P-001</a>' in body
        for path, who in (("/patients/P-001", "P-001"), (f"/devices/{CHAIR}/progress", CHAIR)):
            status, _, body = view.get(path)
            assert status == 200 and who in body and 'src="data:image/png;base64,' in body, path
            assert "<script" not in body.lower(), path
        assert view.get("/patients/P-404")[0] == 404
        assert view.get(f"/devices/{q(HOSTILE_ID)}/progress")[0] == 200  # no patient's sessions: a page saying so
        status, _, body = view.get("/sessions")
        assert status == 200 and '<a href="/patients/P-001">P-001</a>' in body  # the session row's identity


def test_too_many_reports_at_once_is_a_busy_page(data, monkeypatch) -> None:
    import threading
    import time

    from dock.station.web.app import _STATE_KEY, HEAVY_AT_ONCE, HEAVY_WAITING
    from dock.station.web.reports import ReportCache

    release = threading.Event()

    def slow(self, store, device_id, session):
        release.wait(60)
        return "<html><head></head><body>a report</body></html>"

    monkeypatch.setattr(ReportCache, "render", slow)
    path = f"/sessions/{CHAIR}:{data.chair_session}"
    with ServedView(data.db) as view:
        state = view._view.app[_STATE_KEY]
        results: list[int] = []
        threads = [threading.Thread(target=lambda: results.append(view.get(path)[0]))
                   for _ in range(HEAVY_AT_ONCE + HEAVY_WAITING)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 30
        while state.waiting < len(threads) and time.monotonic() < deadline:
            time.sleep(0.05)
        try:
            assert state.waiting == len(threads)
            status, headers, body = view.get(path)
            assert status == 503 and headers["Retry-After"] == "30" and "try again" in body
            assert view.get("/")[0] == 200  # the light pages are not held up
        finally:
            release.set()
            for t in threads:
                t.join(60)
    assert results == [200] * len(threads)


def _raw(view: ServedView, request: bytes) -> bytes:
    """One request as raw bytes (what urllib would refuse to send), the whole answer back (bounded)."""
    import socket

    host, port = view.url.split("//")[1].rstrip("/").split(":")
    with socket.create_connection((host, int(port)), timeout=30) as s:
        s.sendall(request)
        data = b""
        while len(data) < 1 << 20:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    return data


@pytest.mark.parametrize("token", [None, TOKEN])
def test_malformed_requests_are_refused_without_a_traceback(data, caplog, token) -> None:
    close = b"Connection: close\r\n\r\n"
    with caplog.at_level("INFO"), ServedView(data.db, token=token) as view:
        answers = {name: _raw(view, req).split(b"\r\n", 1)[0] for name, req in {
            "no host": b"GET / HTTP/1.1\r\n" + close,
            "bad bearer": b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer \xff\xfe\r\n" + close,
            "bad query": b"GET /?token=%ff%ed%b3%bf HTTP/1.1\r\nHost: 127.0.0.1\r\n" + close,
            "bad path": b"GET /devices/%ff HTTP/1.1\r\nHost: 127.0.0.1\r\n" + close,
            "nul": b"GET /sessions/%00:1 HTTP/1.1\r\nHost: 127.0.0.1\r\n" + close,
            "garbage": b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03" + b"\x00" * 40,  # a TLS hello
            # a Host yarl cannot build a URL of: was a 500 with a traceback in the log
            "host port": b"GET / HTTP/1.1\r\nHost: 127.0.0.1:99999\r\n" + close,
            "host bracket": b"GET / HTTP/1.1\r\nHost: [::1\r\n" + close,
            "host user": b"GET / HTTP/1.1\r\nHost: evil.example@127.0.0.1\r\n" + close,
            # a loopback name in an absolute-form target does not stand for the Host a browser sent
            "absolute": b"GET http://127.0.0.1/ HTTP/1.1\r\nHost: evil.example\r\n" + close,
        }.items()}
    assert answers["no host"].endswith(b"400 Bad Request")
    assert not any(a.endswith(b"500 Internal Server Error") for a in answers.values()), answers
    if token is None:
        for name in ("host port", "host bracket", "host user", "absolute"):
            assert answers[name].endswith(b"403 Forbidden"), (name, answers[name])
    authorised = b"404 Not Found" if token is None else b"401 Unauthorized"
    assert answers["bad path"].endswith(authorised) and answers["nul"].endswith(authorised)
    if token is not None:
        assert answers["bad bearer"].endswith(b"401 Unauthorized") and answers["bad query"].endswith(b"401 Unauthorized")
    assert "Traceback" not in caplog.text and "refused a malformed HTTP request" in caplog.text


def test_the_view_runs_without_the_training_stack_until_a_report_is_asked_for(data) -> None:
    """The station is torch-free (the dock's wings): importing every module of dock.station and building the
    fleet, device and sessions pages loads neither torch nor gymnasium nor the reports."""
    probe = f"""
import importlib, json, pkgutil, sys
import dock.station
for mod in pkgutil.walk_packages(dock.station.__path__, prefix="dock.station."):
    if not mod.name.endswith("__main__"):
        importlib.import_module(mod.name)
from dock.station.web.html import Links
from dock.station.web.pages import device_page, fleet_page, sessions_page
from dock.station.store import Store
with Store({data.db!r}, create=False) as store:
    assert "chair-01" in fleet_page(store, Links()) + device_page(store, Links(), "chair-01") + sessions_page(store, Links())
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "gymnasium") or m.startswith("dock.report"))))
"""
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_a_view_without_the_report_code_says_so_on_its_report_pages(data, tmp_path: Path) -> None:
    import asyncio
    import urllib.error
    import urllib.request

    from dock.station.web.app import WebView, make_app

    async def run() -> dict[str, int]:
        view = WebView(make_app(data.db))  # no Reports handed over
        host, port = await view.start("127.0.0.1", 0)
        try:
            def get(path: str) -> int:
                try:
                    with urllib.request.urlopen(f"http://{host}:{port}{path}", timeout=60) as resp:
                        return resp.status
                except urllib.error.HTTPError as err:
                    return err.code

            return {p: await asyncio.to_thread(get, p) for p in
                    ("/", f"/sessions/{CHAIR}:{data.chair_session}", "/patients/P-001", f"/devices/{CHAIR}/progress")}
        finally:
            await view.close()

    assert asyncio.run(run()) == {"/": 200, f"/sessions/{CHAIR}:{data.chair_session}": 501, "/patients/P-001": 501,
                                  f"/devices/{CHAIR}/progress": 501}
