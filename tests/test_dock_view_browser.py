"""The dock's web view in a real browser, as the report is (tests/test_report_browser.py): Debian's chromium,
headless, driven by Playwright for Python with the system binary. Every page of the view loads (status 200),
every image decodes (naturalWidth > 0), nothing logs an error (a Content-Security-Policy violation would),
no request fails (the pages need nothing outside themselves), with JavaScript on and off; screenshots are kept
in the test's tmp dir. The patient pages use the real progress report where it is installed, else the
stand-in of tests/dock_view_data.py. ``NEUREHAB_DOCS_SCREENSHOTS=1`` also writes them to ``docs/images/dock-view-*.png``
(the README's and the tutorial's pictures). Skipped, with the reason, where chromium or Playwright is not
installed (``.ci/run`` installs chromium with apt-get; Playwright and aiohttp are in the ``test`` extra)."""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

import pytest

from tests.dock_view_data import ServedView, build, install_fake_progress
from tests.test_report_browser import CHROMIUM_FLAGS, _chromium

ROOT = Path(__file__).resolve().parents[1]
#: the pages whose screenshots the docs keep (taken of a store without the hostile device)
DOCS_SHOTS = ("fleet", "sessions", "session-report", "device", "patient")


def _real_progress() -> bool:
    """Whether the real progress report (dock.report.patients, merged from issue 26's other half) is here."""
    return importlib.util.find_spec("dock.report.patients") is not None


def _pages(data, real: bool) -> list[tuple[str, str]]:
    """Every page, named; with the real progress report, the patient pages are those of the chair's patient
    (a chair cannot send a hostile patient id: the stand-in's hostile patient is for the stand-in only)."""
    from tests.test_dock_view import pages

    names = ["fleet", "sessions", "patients", "device", "device-hostile", "device-progress", "device-hostile-progress",
             "session-report", "session-hostile", "patient", "patient-hostile"]
    named = list(zip(names, pages(data)))
    return [(n, p) for n, p in named if not (real and n == "patient-hostile")]


def _browse(pw, exe: str, tmp: Path, url: str, named: list[tuple[str, str]], js: bool, problems: list[str],
            shots: Path) -> dict[str, int]:
    """Visit every page in a fresh headless chromium (JavaScript ``js``): status 200, every image decoded, the
    bar rendered, a screenshot each into ``shots``; console errors, page errors and failed requests go to
    ``problems``. Returns the number of images per page."""
    seen = {}
    ctx = pw.chromium.launch_persistent_context(str(tmp / f"user-data-{js}-{shots.name}"), executable_path=exe,
                                                headless=True, args=CHROMIUM_FLAGS, java_script_enabled=js,
                                                viewport={"width": 1200, "height": 800})
    try:
        page = ctx.new_page()
        page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url[:80]}"))
        for name, path in named:
            resp = page.goto(url.rstrip("/") + path, wait_until="load", timeout=120_000)
            assert resp is not None and resp.status == 200, (name, js)
            images = page.evaluate("Array.from(document.images).map(i => ({alt: i.alt, complete: i.complete, "
                                   "width: i.naturalWidth}))")
            broken = [i["alt"] for i in images if not i["complete"] or i["width"] <= 0]
            assert broken == [], f"{name} (JavaScript {'on' if js else 'off'}): images that did not load: {broken}"
            seen[name] = len(images)
            assert page.locator("nav a").count() == 3, name  # the bar, rendered
            shot = shots / f"dock-view-{name}{'' if js else '-nojs'}.png"
            page.screenshot(path=str(shot), full_page=False)
            assert shot.is_file() and shot.stat().st_size > 0
    finally:
        ctx.close()
    return seen


def test_every_page_of_the_dock_view_in_headless_chromium(tmp_path, monkeypatch) -> None:
    pytest.importorskip("aiohttp", reason="the dock view needs aiohttp (pip install -e '.[test]')")
    pytest.importorskip("matplotlib")
    exe = _chromium()
    if exe is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install -y --no-install-recommends chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed "
                                   "(pip install -e '.[test]')")
    real = _real_progress()
    data = build(tmp_path, patient="P-001" if real else None)
    if not real:
        install_fake_progress(monkeypatch, tmp_path)
    named = _pages(data, real)
    problems: list[str] = []
    with ServedView(data.db) as view, sync_api.sync_playwright() as pw:
        with_js = _browse(pw, exe, tmp_path, view.url, named, True, problems, tmp_path)
        without = _browse(pw, exe, tmp_path, view.url, named, False, problems, tmp_path)
        if os.environ.get("NEUREHAB_DOCS_SCREENSHOTS") == "1":
            _docs_screenshots(pw, exe, tmp_path, real)
    assert problems == []
    assert with_js["session-report"] >= 1 and with_js["patient"] >= 1  # pages with figures were checked
    assert with_js == without  # the same pages without JavaScript


def _docs_screenshots(pw, exe: str, tmp: Path, real: bool) -> None:
    """docs/images/dock-view-NAME.png of :data:`DOCS_SHOTS`, from a store without the hostile device."""
    clean = build(tmp / "docs", hostile=False, patient="P-001" if real else None)
    paths = {"fleet": "/", "sessions": "/sessions", "session-report": f"/sessions/chair-01:{clean.chair_session}",
             "device": "/devices/chair-01", "patient": "/patients/P-001"}
    shots = tmp / "docs-shots"
    shots.mkdir()
    with ServedView(clean.db) as view:
        _browse(pw, exe, tmp, view.url, [(n, paths[n]) for n in DOCS_SHOTS], True, [], shots)
    for name in DOCS_SHOTS:
        shutil.copyfile(shots / f"dock-view-{name}.png", ROOT / "docs" / "images" / f"dock-view-{name}.png")
