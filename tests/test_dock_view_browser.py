"""The dock's web view in a real browser, as the report is (tests/test_report_browser.py): Debian's chromium,
headless, driven by Playwright for Python with the system binary. Every page of the view loads (status 200),
every image decodes (naturalWidth > 0), nothing logs an error (a Content-Security-Policy violation would),
no request fails (the pages need nothing outside themselves), with JavaScript on and off; screenshots are kept
in the test's tmp dir. ``NEUREHAB_DOCS_SCREENSHOTS=1`` also writes them to ``docs/images/dock-view-*.png``
(the README's and the tutorial's pictures). Skipped, with the reason, where chromium or Playwright is not
installed (``.ci/run`` installs chromium with apt-get; Playwright and aiohttp are in the ``test`` extra)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.dock_view_data import ServedView, build, install_fake_progress
from tests.test_report_browser import CHROMIUM_FLAGS, _chromium

ROOT = Path(__file__).resolve().parents[1]
#: the pages whose screenshots the docs keep (taken of a store without the hostile device)
DOCS_SHOTS = ("fleet", "sessions", "session-report", "device", "patient")


def _pages(data) -> list[tuple[str, str]]:
    from tests.test_dock_view import pages

    names = ["fleet", "sessions", "patients", "device", "device-hostile", "device-progress", "device-hostile-progress",
             "session-report", "session-hostile", "patient", "patient-hostile"]
    return list(zip(names, pages(data)))


def test_every_page_of_the_dock_view_in_headless_chromium(tmp_path, monkeypatch) -> None:
    pytest.importorskip("aiohttp", reason="the dock view needs aiohttp (pip install -e '.[test]')")
    pytest.importorskip("matplotlib")
    exe = _chromium()
    if exe is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install -y --no-install-recommends chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed "
                                   "(pip install -e '.[test]')")
    data = build(tmp_path)
    install_fake_progress(monkeypatch, tmp_path)
    docs = os.environ.get("NEUREHAB_DOCS_SCREENSHOTS") == "1"
    problems: list[str] = []
    seen: dict[tuple[str, bool], int] = {}
    with ServedView(data.db) as view, sync_api.sync_playwright() as pw:
        for js in (True, False):
            ctx = pw.chromium.launch_persistent_context(str(tmp_path / f"user-data-{js}"), executable_path=exe,
                                                        headless=True, args=CHROMIUM_FLAGS, java_script_enabled=js,
                                                        viewport={"width": 1200, "height": 800})
            try:
                page = ctx.new_page()
                page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
                page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
                page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url[:80]}"))
                for name, path in _pages(data):
                    resp = page.goto(view.url.rstrip("/") + path, wait_until="load", timeout=120_000)
                    assert resp is not None and resp.status == 200, (name, js)
                    images = page.evaluate("Array.from(document.images).map(i => ({alt: i.alt, complete: i.complete, "
                                           "width: i.naturalWidth}))")
                    broken = [i["alt"] for i in images if not i["complete"] or i["width"] <= 0]
                    assert broken == [], f"{name} (JavaScript {'on' if js else 'off'}): images that did not load: {broken}"
                    seen[(name, js)] = len(images)
                    assert page.locator("nav a").count() == 3, name  # the bar, rendered
                    shot = tmp_path / f"dock-view-{name}{'' if js else '-nojs'}.png"
                    page.screenshot(path=str(shot), full_page=False)
                    assert shot.is_file() and shot.stat().st_size > 0
            finally:
                ctx.close()
        if docs:
            _docs_screenshots(pw, exe, tmp_path)
    assert problems == []
    assert seen[("session-report", True)] >= 1 and seen[("patient", True)] >= 1  # pages with figures were checked
    assert all(seen[(n, True)] == seen[(n, False)] for n, _ in _pages(data))  # the same without JavaScript


def _docs_screenshots(pw, exe: str, tmp: Path) -> None:
    """docs/images/dock-view-NAME.png of :data:`DOCS_SHOTS`, from a store without the hostile device."""
    clean = build(tmp / "docs", hostile=False)
    paths = {"fleet": "/", "sessions": "/sessions", "session-report": f"/sessions/chair-01:{clean.chair_session}",
             "device": "/devices/chair-01", "patient": "/patients/P-001"}
    with ServedView(clean.db) as view:
        ctx = pw.chromium.launch_persistent_context(str(tmp / "user-data-docs"), executable_path=exe, headless=True,
                                                    args=CHROMIUM_FLAGS, viewport={"width": 1200, "height": 800})
        try:
            page = ctx.new_page()
            for name in DOCS_SHOTS:
                assert page.goto(view.url.rstrip("/") + paths[name], wait_until="load", timeout=120_000).status == 200
                page.screenshot(path=str(ROOT / "docs" / "images" / f"dock-view-{name}.png"), full_page=False)
        finally:
            ctx.close()
