"""report.html in a real browser: Debian's chromium, headless, driven by Playwright for Python (no browser
download: the system binary; benchmarks/browser.py). Every image must decode (naturalWidth > 0), nothing may
log an error or fail a request (the file must need no network), and the screenshot is kept in the test's
tmp dir. Skipped, with the reason, where chromium or Playwright is not installed (``.ci/run`` installs
chromium with apt-get; Playwright is in the ``test`` extra)."""

from __future__ import annotations

import pytest

from benchmarks import browser
from dock.report import write_report
from neurehab.cli import main


def test_report_html_opens_in_headless_chromium(tmp_path):
    pytest.importorskip("matplotlib")
    why = browser.missing()
    if why is not None:
        pytest.skip(why)
    state, summary = tmp_path / "state", tmp_path / "summary.json"
    assert main(["wheelchair", "--seconds", "2", "--quiet", "--state-dir", str(state), "--summary", str(summary)]) == 0
    result = write_report([summary, state], tmp_path / "report", None)
    assert any(p.suffix == ".gif" for p in result.figures)  # the animation is among what the browser must load

    shot = tmp_path / "report_screenshot.png"
    with browser.Browser(tmp_path / "user-data", viewport=(1200, 900)) as b:
        b.visit(result.html.resolve().as_uri())
        images, broken = browser.images(b.page)
        b.page.screenshot(path=str(shot), full_page=False)
    assert len(images) == len(result.figures)
    assert [i.alt for i in broken] == [], f"images that did not load: {broken}"
    assert b.problems == []
    assert shot.is_file() and shot.stat().st_size > 0
