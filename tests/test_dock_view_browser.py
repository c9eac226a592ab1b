"""The dock's web view in a real browser, as the report is (tests/test_report_browser.py, benchmarks/browser.py):
Debian's chromium, headless, driven by Playwright for Python with the system binary. Every page of the view
loads (status 200), every image decodes (naturalWidth > 0), nothing logs an error (a Content-Security-Policy
violation would), no request fails (the pages need nothing outside themselves), with JavaScript on and off;
screenshots are kept in the test's tmp dir. The patient pages are the real progress report's, of the chair's
patient. ``NEUREHAB_DOCS_SCREENSHOTS=1`` also writes them to ``docs/images/dock-view-*.png`` (the README's and
the tutorial's pictures). Skipped, with the reason, where chromium or Playwright is not installed (``.ci/run``
installs chromium with apt-get; Playwright and aiohttp are in the ``test`` extra)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from benchmarks import browser
from tests.dock_view_data import ServedView, build

ROOT = Path(__file__).resolve().parents[1]
#: the pages whose screenshots the docs keep (taken of a store without the hostile device)
DOCS_SHOTS = ("fleet", "sessions", "session-report", "device", "patient")


def _pages(data) -> list[tuple[str, str]]:
    """Every page, named; the patient pages are those of the chair's patient (a chair cannot send a hostile
    patient id: the hostile patient of tests/dock_view_data.py is the stand-in's, for tests/test_dock_view.py)."""
    from tests.test_dock_view import pages

    names = ["fleet", "sessions", "patients", "device", "device-hostile", "device-progress", "device-hostile-progress",
             "session-report", "session-hostile", "patient", "patient-hostile"]
    return [(n, p) for n, p in zip(names, pages(data)) if n != "patient-hostile"]


def _browse(tmp: Path, url: str, named: list[tuple[str, str]], js: bool, problems: list[str],
            shots: Path) -> dict[str, int]:
    """Visit every page in a fresh headless chromium (JavaScript ``js``): status 200, every image decoded, the
    bar rendered, a screenshot each into ``shots``; console errors, page errors and failed requests go to
    ``problems``. Returns the number of images per page."""
    seen = {}
    with browser.Browser(tmp / f"user-data-{js}-{shots.name}", javascript=js, viewport=(1200, 800)) as b:
        for name, path in named:
            resp = b.visit(url.rstrip("/") + path)
            assert resp is not None and resp.status == 200, (name, js)
            images, broken = browser.images(b.page)
            lost = [i.alt for i in broken]
            assert lost == [], f"{name} (JavaScript {'on' if js else 'off'}): images that did not load: {lost}"
            seen[name] = len(images)
            assert b.page.locator("nav a").count() == 3, name  # the bar, rendered
            shot = shots / f"dock-view-{name}{'' if js else '-nojs'}.png"
            b.page.screenshot(path=str(shot), full_page=False)
            assert shot.is_file() and shot.stat().st_size > 0
    problems += b.problems
    return seen


def test_every_page_of_the_dock_view_in_headless_chromium(tmp_path) -> None:
    pytest.importorskip("aiohttp", reason="the dock view needs aiohttp (pip install -e '.[test]')")
    pytest.importorskip("matplotlib")
    why = browser.missing()
    if why is not None:
        pytest.skip(why)
    data = build(tmp_path, patient="P-001")
    named = _pages(data)
    problems: list[str] = []
    with ServedView(data.db) as view:
        with_js = _browse(tmp_path, view.url, named, True, problems, tmp_path)
        without = _browse(tmp_path, view.url, named, False, problems, tmp_path)
    if os.environ.get("NEUREHAB_DOCS_SCREENSHOTS") == "1":
        _docs_screenshots(tmp_path)
    assert problems == []
    assert with_js["session-report"] >= 1 and with_js["patient"] >= 1  # pages with figures were checked
    assert with_js == without  # the same pages without JavaScript


def _docs_screenshots(tmp: Path) -> None:
    """docs/images/dock-view-NAME.png of :data:`DOCS_SHOTS`, from a store without the hostile device."""
    clean = build(tmp / "docs", hostile=False, patient="P-001")
    paths = {"fleet": "/", "sessions": "/sessions", "session-report": f"/sessions/chair-01:{clean.chair_session}",
             "device": "/devices/chair-01", "patient": "/patients/P-001"}
    shots = tmp / "docs-shots"
    shots.mkdir()
    with ServedView(clean.db) as view:
        _browse(tmp, view.url, [(n, paths[n]) for n in DOCS_SHOTS], True, [], shots)
    for name in DOCS_SHOTS:
        shutil.copyfile(shots / f"dock-view-{name}.png", ROOT / "docs" / "images" / f"dock-view-{name}.png")
