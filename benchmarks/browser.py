"""Pages in a real browser: Debian's chromium, headless, driven by Playwright for Python with the system binary
(``executable_path``: no browser download), collecting what went wrong. The one place the report, progress,
dock-view tests and :mod:`benchmarks.clinic_week_view` open a browser.

- :data:`CHROMIUM_FLAGS`: chromium in a container: no sandbox, no GPU, nothing fetched of its own.
- :func:`chromium`: the system chromium (``chromium`` or ``chromium-browser`` on PATH), or None.
- :func:`missing`: why a browser cannot be opened here (no chromium on PATH, or Playwright not importable), one
  line saying how to install it; None where both are here. Tests skip with it; scripts print it.
- :class:`Browser`: a context manager: Playwright started, a persistent context launched in ``profile`` with
  JavaScript on or off and the viewport given, one page opened. Every console message of type error, every page
  error (an uncaught exception) and every failed request (what a file or page that needs nothing outside itself
  never makes) is appended to ``problems`` as one line. Leaving it closes the context and stops Playwright.
- :func:`images`: the page's images (alt, complete, naturalWidth) and those of them that did not decode.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Debian's chromium in a container: no sandbox, no GPU, nothing fetched of its own
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                  "--no-first-run"]
#: the viewport unless told: the top of a page as a clinician's screen shows it
VIEWPORT = (1200, 800)
NO_CHROMIUM = "no chromium on PATH (Debian: apt-get install -y --no-install-recommends chromium)"
NO_PLAYWRIGHT = "Playwright for Python is not installed (pip install -e '.[test]')"
#: how long a page may take to load (a report page renders its figures on request)
LOAD_TIMEOUT_S = 120.0


def chromium() -> str | None:
    """The system chromium, if any."""
    return next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser")) if p), None)


def missing() -> str | None:
    """Why :class:`Browser` cannot run here (:data:`NO_CHROMIUM`, :data:`NO_PLAYWRIGHT`), or None."""
    if chromium() is None:
        return NO_CHROMIUM
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return NO_PLAYWRIGHT
    return None


class BrowserUnavailable(Exception):
    """What :class:`Browser` needs is not installed (the line of :func:`missing`)."""


@dataclass(frozen=True)
class PageImage:
    alt: str
    complete: bool
    natural_width: int

    @property
    def broken(self) -> bool:
        """Not decoded: still loading, or loaded as nothing (``naturalWidth`` 0)."""
        return not self.complete or self.natural_width <= 0


class Browser:
    """Headless chromium with one page (module docstring): ``with Browser(profile) as b: b.visit(url)``;
    ``b.page`` is the Playwright page, ``b.problems`` what went wrong so far."""

    def __init__(self, profile: Path, *, javascript: bool = True, viewport: tuple[int, int] = VIEWPORT) -> None:
        self.profile, self.javascript, self.viewport = Path(profile), javascript, viewport
        self.problems: list[str] = []
        self.page: Any = None
        self._pw: Any = None
        self._ctx: Any = None

    def __enter__(self) -> Browser:
        why = missing()
        if why is not None:
            raise BrowserUnavailable(why)
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        try:
            width, height = self.viewport
            self._ctx = self._pw.chromium.launch_persistent_context(
                str(self.profile), executable_path=chromium(), headless=True, args=CHROMIUM_FLAGS,
                java_script_enabled=self.javascript, viewport={"width": width, "height": height})
            self.page = self._ctx.new_page()
        except BaseException:
            self.__exit__()
            raise
        self.page.on("console", lambda m: self.problems.append(f"console {m.type}: {m.text}")
                     if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.problems.append(f"page error: {e}"))
        self.page.on("requestfailed", lambda r: self.problems.append(f"request failed: {r.url[:80]}"))
        return self

    def visit(self, url: str, timeout_s: float = LOAD_TIMEOUT_S) -> Any:
        """Go to ``url`` and wait for its load event; the response (None for some ``file:`` URLs)."""
        return self.page.goto(url, wait_until="load", timeout=timeout_s * 1000)

    def __exit__(self, *exc: object) -> None:
        try:
            if self._ctx is not None:
                self._ctx.close()
        finally:
            self._ctx = None
            if self._pw is not None:
                self._pw.stop()
                self._pw = None


def images(page: Any) -> tuple[list[PageImage], list[PageImage]]:
    """``page``'s images in document order, and those of them that are :attr:`PageImage.broken`."""
    seen = [PageImage(i["alt"], bool(i["complete"]), int(i["width"])) for i in page.evaluate(
        "Array.from(document.images).map(i => ({alt: i.alt, complete: i.complete, width: i.naturalWidth}))")]
    return seen, [i for i in seen if i.broken]
