"""The clinic week's dock in a browser: ``neurehab dock serve --db DB --http 127.0.0.1:0`` (a child process, its
printed ``dock view: URL``), then Debian's chromium, headless, driven by Playwright with the system binary
(:mod:`benchmarks.browser`, as tests/test_dock_view_browser.py), visits the fleet page and one patient's progress page.

Checked per page: status 200, every image decoded (``naturalWidth`` > 0), no console error, page error or failed
request; the fleet page names every chair, the patient page names the patient and one table row per session of
theirs (their dates). Screenshots go to the folder given: ``fleet.png`` and ``patient.png`` (viewport 1200 × 800,
the top of the page), ``patient-torque.png`` (the patient page's figure of their own torque per session: effort
and resistance). :func:`view_checks` returns what it saw; :class:`ViewUnavailable` (one line) where chromium,
Playwright or aiohttp is missing, :class:`ViewFailed` where the dock's view did not start.

``python benchmarks/clinic_week_view.py DB PATIENT --chairs chair-1 chair-2 --dates 2026-12-21 … --out DIR``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run as a script: benchmarks.browser

from benchmarks import browser  # noqa: E402

SERVE_START_S = 60.0


class ViewUnavailable(Exception):
    """What the browser check needs is not installed (one line naming it)."""


class ViewFailed(Exception):
    """The dock's view did not start or a page was not right (one line)."""


def missing() -> str | None:
    """Why the check cannot run here (chromium or Playwright: :func:`benchmarks.browser.missing`; aiohttp), or None."""
    why = browser.missing()
    if why is None and importlib.util.find_spec("aiohttp") is None:
        why = "aiohttp is not installed (pip install -e '.[web]')"
    return why


class ServedDock:
    """``neurehab dock serve --db DB --http 127.0.0.1:0`` as a child process; ``url`` from its first line."""

    def __init__(self, db: Path, log: Path) -> None:
        self.db, self.log, self.url = db, log, ""
        self._proc: subprocess.Popen | None = None

    def __enter__(self) -> ServedDock:
        self._out = self.log.open("w")
        self._proc = subprocess.Popen([sys.executable, "-u", "-m", "neurehab.cli", "dock", "serve", "--db", str(self.db),
                                       "--http", "127.0.0.1:0"], cwd=ROOT, stdout=self._out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + SERVE_START_S
        while time.monotonic() < deadline and self._proc.poll() is None:
            found = re.search(r"dock view: (http://127\.0\.0\.1:\d+/)", self.log.read_text())
            if found:
                self.url = found.group(1)
                return self
            time.sleep(0.2)
        exited = self._proc.poll()
        self.__exit__()
        said = (self.log.read_text().strip().splitlines() or [""])[-1]
        if exited is not None:
            raise ViewFailed(f"'neurehab dock serve --http' exited {exited}: {said}")
        raise ViewFailed(f"'neurehab dock serve --http' did not print its URL within {SERVE_START_S:.0f} s; see {self.log}")

    def __exit__(self, *exc: object) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(30)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(30)
        self._out.close()


def _visit(b: browser.Browser, url: str) -> dict:
    resp = b.visit(url)
    images, broken = browser.images(b.page)
    return {"status": resp.status if resp is not None else None, "images": len(images), "images_broken": len(broken),
            "text": b.page.inner_text("body")}


def view_checks(db: Path, patient: str, chairs: list[str], dates: list[str], out: Path) -> dict:
    """Browse the fleet page and ``patient``'s progress page of the dock store ``db`` (module docstring); the
    screenshots into ``out``. ``dates``: the patient's session dates (YYYY-MM-DD), each should be a row."""
    why = missing()
    if why is not None:
        raise ViewUnavailable(why)
    if not Path(db).is_file():  # 'dock serve' would make a new, empty store there
        raise ViewFailed(f"no dock store at {db}: give the dock.db of a clinic week (benchmarks/clinic_week.py --out DIR)")
    out.mkdir(parents=True, exist_ok=True)
    pages: dict[str, dict] = {}
    with ServedDock(db, out / "serve.log") as dock, browser.Browser(out / "chromium-profile") as b:
        for name, path in (("fleet", ""), ("patient", f"patients/{patient}")):
            pages[name] = _visit(b, dock.url + path)
            b.page.screenshot(path=str(out / f"{name}.png"), full_page=False)
        torque = b.page.locator("img[alt*='torque']")  # the patient's own torque over the week: below the fold
        if torque.count():
            torque.first.screenshot(path=str(out / "patient-torque.png"))
    problems = b.problems
    shutil.rmtree(out / "chromium-profile", ignore_errors=True)
    fleet, prog = pages["fleet"].pop("text"), pages["patient"].pop("text")
    rows = [ln for ln in prog.splitlines() if patient in ln and re.search(r"\d{4}-\d\d-\d\d \d\d:\d\d", ln)]
    return {"pages": pages, "problems": problems, "chairs_named": sum(1 for c in chairs if c in fleet),
            "chairs": len(chairs), "patient_named": patient in prog,
            "session_rows": len(rows), "session_rows_dated": sum(1 for d in dates if any(d in r for r in rows)),
            "sessions": len(dates), "screenshots": sorted(p.name for p in out.glob("*.png"))}


def view_ok(v: dict) -> bool:
    """Whether every check of :func:`view_checks` passed."""
    return (not v["problems"] and all(p["status"] == 200 and p["images_broken"] == 0 for p in v["pages"].values())
            and v["pages"]["patient"]["images"] > 0 and v["chairs_named"] == v["chairs"] and v["patient_named"]
            and v["session_rows"] == v["sessions"] == v["session_rows_dated"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("db", type=Path)
    ap.add_argument("patient")
    ap.add_argument("--chairs", nargs="+", default=[])
    ap.add_argument("--dates", nargs="+", default=[])
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    try:
        v = view_checks(args.db, args.patient, args.chairs, args.dates, args.out)
    except (ViewUnavailable, ViewFailed) as exc:
        print(f"clinic_week_view.py: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"clinic_week_view.py: cannot write into --out {args.out}: {exc.strerror or exc}; give a folder that can "
              "be made", file=sys.stderr)
        return 2
    print(json.dumps(v, indent=2))
    return 0 if view_ok(v) else 1


if __name__ == "__main__":
    raise SystemExit(main())
