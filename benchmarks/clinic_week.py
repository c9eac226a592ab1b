"""A clinic's week in emulation: ``--chairs`` wheelchairs, ``--patients`` patients (pseudonymous ids), ``--sessions``
sessions per patient with a fine-tune of each chair between its days, on embedded defaults — then every patient's
progress report, and whether it follows what the emulated patients did.

**The patients change over the week.** Each follows a declared :class:`Course` (:data:`COURSES`, patient ``j``
the ``j mod 3``-th): a shipped profile of ``envs/patients`` with one parameter set day by day — P-01 recovering
(a fatigue profile whose effort E rises 2 → 6 N·m), P-02 resisting less over the painful arc (R 8 → 4 N·m), P-03
tiring sooner with a worse fourth day (fatigue time constant τ_f 90, 30, 15, 5, 10 s). Each session's profile is a
patient YAML (``OUT/patients/P-0j-dayN.yaml``) given to ``neurehab wheelchair --patient``, as a clinic's emulator
would; the day's value is the course's, linearly interpolated where the week has another number of sessions. The
shipped profiles' per-repetition jitter of the effort (±25 %) stays: the truth is the declared parameter, and the
report sees it through a patient whose effort also varies from repetition to repetition.

**Agreement** (``agreement`` per patient): the declared parameter per session against the progress report's figure
that should follow it (``progress.json``: ``effort_nm`` for E and τ_f — a patient who tires sooner gives less
effort over a session — and ``resistance_nm`` for R), as the sign of the first-to-last change of each (agree:
equal signs) and Spearman's rank correlation over the sessions (1: the report orders the days as the truth does).

Everything goes through the commands' own library entries (``neurehab.cli.main``), as a clinic would type
them: ``neurehab keygen``, ``neurehab export`` of the shipped KENV population actor, ``neurehab dock add-device``
and ``dock flash --actor`` per chair, ``neurehab wheelchair --dock --patient-id --started`` per session
(docking before and after it), ``neurehab dock finetune --device`` per chair between days, and ``neurehab report
--db --patient`` per patient at the end. The dock is one :class:`dock.station.server.DockServer` in this process (its
own thread and event loop, its own store connection) on a loopback port. Patient ``j`` sits at chair
``j mod chairs``; day ``d``'s sessions start at 09:00 UTC on 2026-12-21 + d, 40 minutes apart (``--started``:
the chair's clock, so the progress reports have a week of dates).

Measured: wall time of each kind of step (session incl. its two dockings, fine-tune, progress report) and the
whole run; per patient the first and the last session's range of motion, repetitions completed, time per
repetition against the prescribed pace, effort, resistance, peak strain and stops (from the progress report's
JSON), the course's truth and the report's figure per session and their agreement; per chair the fine-tunes, how
many the dock's gate queued, and each gate's compared mean returns (fine-tuned vs current on the fitted patient).
Checked: every session is at the dock with its identity (patient, exercise, actor, start), every RL-step record
stored exactly once, nothing left unsent; with ``--view DIR``, the week's dock in the web view (``neurehab dock
serve --http``) in headless chromium: the fleet page names every chair, the first patient's progress page has a row
per session, every image loads, nothing errors (:mod:`benchmarks.clinic_week_view`; screenshots in DIR).

Usage: ``python benchmarks/clinic_week.py [--chairs 3] [--patients 3] [--sessions 5] [--repetitions 2]
[--finetune-steps N] [--episodes 3] [--out DIR] [--view DIR] [--results benchmarks/results/clinic_week.json]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import math
import shutil
import statistics
import sys
import tempfile
import threading
import time
from datetime import datetime, timedelta, timezone
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import add_results_argument, write_result  # noqa: E402
from benchmarks.clinic_week_view import ViewFailed, ViewUnavailable, view_checks, view_ok  # noqa: E402
from envs.patients import PATIENT_DIR  # noqa: E402
from firmware_sim.outcome import ExitCode  # noqa: E402



@dataclass(frozen=True)
class Course:
    """A patient's declared week: ``profile`` (a shipped one) with ``parameter`` set to ``values`` day by day, and
    the progress report's session figure (``progress.json``) that should follow it, in the same direction."""

    name: str
    profile: str
    parameter: str
    values: tuple[float, ...]
    figure: str

    def value(self, day: int, days: int) -> float:
        """The parameter on ``day`` (0-based) of a ``days``-session week: the values stretched over the week."""
        if days < 2 or len(self.values) < 2:
            return float(self.values[0])
        x = day * (len(self.values) - 1) / (days - 1)
        return float(np.interp(x, range(len(self.values)), self.values))

    def patient_yaml(self, day: int, days: int) -> str:
        """The session's patient YAML: the shipped profile with the day's value."""
        prof = yaml.safe_load((PATIENT_DIR / f"{self.profile}.yaml").read_text())
        prof[self.parameter] = self.value(day, days)
        return f"# {self.name}: day {day + 1} of {days}\n" + yaml.safe_dump(prof, sort_keys=False)


#: the emulated patients' weeks, patient j the (j mod 3)-th
COURSES = (
    Course("recovering: effort rising day by day", "fatigue", "effort_nm", (2.0, 3.0, 4.0, 5.0, 6.0), "effort_nm"),
    Course("resisting less over the painful arc", "resistance", "resistance_nm", (8.0, 7.0, 6.0, 5.0, 4.0),
           "resistance_nm"),
    Course("tiring sooner, with a worse fourth day", "fatigue", "fatigue_time_s", (90.0, 30.0, 15.0, 5.0, 10.0),
           "effort_nm"),
)
SHIPPED_RUN = "kenv-hsac-clinic-s1"
EXERCISE = "shoulder-flexion-quick"
FIRST_DAY = datetime(2026, 12, 21, 9, 0, tzinfo=timezone.utc)
#: wheelchair exit codes that are outcomes of a session, not failures of the benchmark (as ``neurehab demo``'s)
SESSION_OUTCOMES = (ExitCode.COMPLETED, ExitCode.PROTECTIVE_STOP, ExitCode.INCOMPLETE)


#: the progress report's session figures kept for the first and the last session
SESSION_FIGURES = ("rom_deg", "repetitions", "rep_time_s", "effort_nm", "resistance_nm", "strain_peak_n")


class BenchFailed(Exception):
    """A command of the week failed."""


def neurehab(args: list[str], log: Path, accept: tuple[int, ...] = (0,)) -> int:
    """``neurehab ARGS`` in this process, its output into ``log``; raise unless its exit code is in ``accept``."""
    from neurehab.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(args)
    log.write_text(f"$ neurehab {' '.join(args)}\n{out.getvalue()}{err.getvalue()}exit {rc}\n")
    if rc not in accept:
        raise BenchFailed(f"'neurehab {' '.join(args[:3])} …' exited {rc}; see {log}")
    return rc


class InProcessDock:
    """``neurehab dock serve``'s server in a thread of this process, on a free loopback port."""

    def __init__(self, db: Path) -> None:
        self.db, self.port = db, 0
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)
        self.error: BaseException | None = None

    async def _main(self) -> None:
        from dock.station.server import DockServer, ServerConfig
        from dock.station.store import Store

        try:
            store = Store(self.db)  # this thread's own connection (SQLite connections stay in their thread)
            server = DockServer(store, ServerConfig(port=0))
            _, self.port = await server.start()
            self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        except BaseException as exc:  # noqa: BLE001 - reported by start()
            self.error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            await server.close()
            store.close()

    def start(self, timeout_s: float = 30.0) -> str:
        self._thread.start()
        if not self._ready.wait(timeout_s) or self.error is not None or not self.port:
            raise BenchFailed(f"the in-process dock did not start: {self.error!r}")
        return f"127.0.0.1:{self.port}"

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(30.0)


def _sign(x: float, tol: float = 1e-9) -> int:
    return 0 if abs(x) <= tol else (1 if x > 0 else -1)


def agreement(course: Course, truth: list[float], figure: list[float | None]) -> dict:
    """Does the report's ``figure`` per session follow the declared ``truth``? Both first-to-last changes, whether
    their signs agree, and Spearman's ρ over the sessions (None where either is constant or a figure is missing)."""
    n = min(len(truth), len(figure))
    truth, figure = truth[:n], figure[:n]
    known = n >= 1 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in figure)
    out = {"parameter": course.parameter, "figure": course.figure, "truth": truth, "reported": figure,
           "truth_change": truth[-1] - truth[0] if n else None,
           "reported_change": figure[-1] - figure[0] if known else None, "sign_agrees": None, "spearman": None}
    if known:
        out["sign_agrees"] = _sign(out["truth_change"]) == _sign(out["reported_change"])
        if n >= 3 and len(set(truth)) > 1 and len(set(figure)) > 1:
            out["spearman"] = float(spearmanr(truth, figure).statistic)
    return out


def gate_figures(record: Any) -> dict:
    """A fine-tune's gate as its record (:class:`dock.station.store.FinetuneRecord`) holds it: the compared mean
    returns (fine-tuned vs current actor on the fitted patient), their difference in per cent of the current one,
    the verdict, the fitted shape and profile (what the fine-tune trained and gated on) and the telemetry rows used."""
    summary = record.summary
    g = summary.get("gate") or {}
    cand, cur = g.get("candidate_return"), g.get("current_return")
    rel = 100.0 * (cand - cur) / abs(cur) if isinstance(cand, float) and isinstance(cur, float) and cur else None
    pairs = list(zip(g.get("candidate_returns") or [], g.get("current_returns") or []))  # the same seed each
    return {"candidate_return": cand, "current_return": cur, "difference_pct": rel, "accepted": g.get("accepted"),
            "episodes": len(pairs), "episodes_candidate_better": sum(1 for c, k in pairs if c > k),
            "fitted": ((summary.get("fit") or {}).get("profile") or {}).get("kind"),
            "fitted_profile": (summary.get("fit") or {}).get("profile"),
            "rows_used": record.rows_used, "steps": record.steps}


def started_at(day: int, slot: int) -> str:
    return (FIRST_DAY + timedelta(days=day, minutes=40 * slot)).strftime("%Y-%m-%dT%H:%M:%SZ")


def run_week(args: argparse.Namespace, out: Path) -> dict:
    from dock.shipped import shipped_run
    from dock.station.store import Store
    from firmware_sim.flash import DirectoryFlash
    from firmware_sim.tasks.telemetry import Telemetry
    from firmware_sim.wheelchair import SHIPPED_KEY

    logs = out / "logs"
    logs.mkdir(parents=True)
    db, key = out / "dock.db", out / "dock.key"
    timings: dict[str, list[float]] = {"session_s": [], "finetune_s": [], "report_s": []}
    t_all = time.perf_counter()
    neurehab(["keygen", "--out", str(key)], logs / "keygen.log")
    run_dir = out / "runs" / SHIPPED_RUN
    shutil.copytree(shipped_run(SHIPPED_RUN), run_dir)
    image = out / "kenv-clinic.img"
    neurehab(["export", str(run_dir), "--out", str(image), "--key", str(key)], logs / "export.log")
    chairs = [f"chair-{c + 1}" for c in range(args.chairs)]
    patients = [(f"P-{j + 1:02d}", COURSES[j % len(COURSES)], chairs[j % args.chairs]) for j in range(args.patients)]
    (out / "patients").mkdir()
    for chair in chairs:
        neurehab(["dock", "add-device", "--db", str(db), "--id", chair, "--state-dir", str(out / chair),
                  "--trusted-key", f"{key}.pub"], logs / f"add-{chair}.log")
        neurehab(["dock", "flash", str(image), "--device", chair, "--db", str(db), "--trusted-key", f"{key}.pub",
                  "--actor", str(run_dir)], logs / f"flash-{chair}.log")
    dock = InProcessDock(db)
    address = dock.start()
    steps_run = 0
    try:
        for day in range(args.sessions):
            for slot, (pid, course, chair) in enumerate(patients):
                t0 = time.perf_counter()
                profile = out / "patients" / f"{pid}-day{day + 1}.yaml"
                profile.write_text(course.patient_yaml(day, args.sessions))
                summary = out / "sessions" / f"{pid}-day{day + 1}.json"
                summary.parent.mkdir(exist_ok=True)
                neurehab(["wheelchair", "--dock", address, "--state-dir", str(out / chair), "--trusted-key", f"{key}.pub",
                          "--trusted-key", str(SHIPPED_KEY), "--exercise", EXERCISE, "--patient", str(profile),
                          "--patient-id", pid, "--repetitions", str(args.repetitions), "--started", started_at(day, slot),
                          "--seed", str(100 * day + slot), "--quiet", "--summary", str(summary)],
                         logs / f"session-{pid}-day{day + 1}.log", accept=SESSION_OUTCOMES)
                steps_run += json.loads(summary.read_text())["coprocessor"]["inferences"]
                timings["session_s"].append(time.perf_counter() - t0)
            if day == args.sessions - 1:
                break
            for chair in chairs:  # between the days: each chair's actor tuned to what it saw
                t0 = time.perf_counter()
                neurehab(["dock", "finetune", "--db", str(db), "--device", chair, "--steps", str(args.finetune_steps),
                          "--key", str(key), "--out", str(out / "finetune" / f"day{day + 1}"), "--episodes",
                          str(args.episodes), "--gate-episodes", str(args.episodes), "--seed", str(day + 1)],
                         logs / f"finetune-{chair}-day{day + 1}.log")
                timings["finetune_s"].append(time.perf_counter() - t0)
    finally:
        dock.stop()
    progress = {}
    for pid, _, chair in patients:
        t0 = time.perf_counter()
        neurehab(["report", "--db", str(db), "--patient", pid, "--out", str(out / "progress" / pid)], logs / f"report-{pid}.log")
        timings["report_s"].append(time.perf_counter() - t0)
        progress[pid] = json.loads((out / "progress" / pid / "progress.json").read_text())
    wall = time.perf_counter() - t_all
    with Store(db, create=False) as store:
        sessions = store.sessions()
        rows = store._one("SELECT count(*) FROM telemetry")[0]
        finetunes = store.finetunes()
    unsent = sum(len(Telemetry(DirectoryFlash(out / c), 16).unsent()) for c in chairs)
    identified = [s for s in sessions if s.patient and s.exercise and s.actor and s.started]
    per_patient = {}
    for pid, course, chair in patients:
        ses = progress[pid]["sessions"]
        first, last = ses[0], ses[-1]
        per_patient[pid] = {
            "course": course.name, "profile": course.profile, "chair": chair, "sessions": len(ses),
            **{f"{k}_{end}": s.get(k) for end, s in (("first", first), ("last", last)) for k in SESSION_FIGURES},
            "pace_s": last.get("pace_s"), "repetitions_asked": last.get("repetitions_asked"),
            "stops": sum(sum((s.get("stops") or {}).values()) for s in ses),
            "actors": sorted({s["actor"] for s in ses if s.get("actor")}), "verdict": progress[pid]["verdict"],
            "agreement": agreement(course, [course.value(d, args.sessions) for d in range(args.sessions)],
                                   [s.get(course.figure) for s in ses])}
    per_chair = {}
    for c in chairs:
        mine = [f for f in finetunes if f.device_id == c]
        per_chair[c] = {"finetunes": len(mine), "queued": sum(1 for f in mine if (f.summary.get("gate") or {}).get("accepted")),
                        "gates": [gate_figures(f) for f in mine]}
    view = None
    if args.view is not None:  # the dock's web view of the week, in chromium (benchmarks/clinic_week_view.py)
        pid = patients[0][0]
        try:
            view = view_checks(db, pid, chairs, [s["date"][:10] for s in progress[pid]["sessions"]], args.view)
        except (ViewUnavailable, ViewFailed, OSError) as exc:
            raise BenchFailed(f"--view {args.view}: {getattr(exc, 'strerror', None) or exc}") from None
        view["patient"], view["ok"] = pid, view_ok(view)
    return {
        "chairs": args.chairs, "patients": args.patients, "sessions_each": args.sessions,
        "repetitions_each": args.repetitions, "finetune_steps": args.finetune_steps, "episodes": args.episodes,
        "sessions_expected": args.patients * args.sessions, "sessions_stored": len(sessions),
        "sessions_with_identity": len(identified), "rl_steps_run": steps_run, "rows_stored": rows,
        "rows_left_unsent": unsent, "finetunes": len(finetunes),
        "wall_s": wall, **{k: {"mean": statistics.fmean(v) if v else None, "max": max(v, default=None), "n": len(v)}
                           for k, v in timings.items()},
        "per_patient": per_patient, "per_chair": per_chair, **({"view": view} if view is not None else {}),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chairs", type=int, default=3, help="wheelchairs (default 3)")
    ap.add_argument("--patients", type=int, default=3, help="patients, each at chair j mod chairs (default 3)")
    ap.add_argument("--sessions", type=int, default=5, help="sessions per patient, one a day (default 5)")
    ap.add_argument("--repetitions", type=int, default=2, help="repetitions per session (default 2)")
    ap.add_argument("--finetune-steps", type=int, default=1500,
                    help="HSAC steps of each fine-tune (default 1500, the demo's; at 3000 and 6000 the gate "
                         "queued none either: benchmarks/RESULTS.md, 'A clinic's week')")
    ap.add_argument("--episodes", type=int, default=3,
                    help="episodes per SPTTQ cut-off and per gate (default 3, the demo's)")
    ap.add_argument("--out", type=Path, default=None, help="keep every file here (default: a temporary folder)")
    ap.add_argument("--view", type=Path, default=None, metavar="DIR",
                    help="also serve the week's dock.db with 'neurehab dock serve --http', browse the fleet page and "
                         "the first patient's progress page in headless chromium (Playwright) and keep the screenshots "
                         "in DIR")
    add_results_argument(ap, "clinic_week.json")
    args = ap.parse_args(argv)
    for name in ("chairs", "patients", "sessions", "repetitions", "finetune_steps", "episodes"):
        if getattr(args, name) < 1:
            print(f"clinic_week.py: error: --{name.replace('_', '-')} must be at least 1", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory(prefix="neurehab-clinic-") as tmp:
        out = args.out if args.out is not None else Path(tmp) / "week"
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        try:
            figures = run_week(args, out)
        except BenchFailed as exc:
            print(f"clinic_week.py: {exc}", file=sys.stderr)
            return 1
    print(json.dumps(figures, indent=2))
    write_result(args.results, "benchmarks/clinic_week.py", figures, argv)
    ok = (figures["sessions_stored"] == figures["sessions_with_identity"] == figures["sessions_expected"]
          and figures["rows_stored"] == figures["rl_steps_run"] and figures["rows_left_unsent"] == 0
          and (figures.get("view") or {"ok": True})["ok"])
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
