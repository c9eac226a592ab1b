"""A clinic's week in emulation: ``--chairs`` wheelchairs, ``--patients`` patients (pseudonymous ids, each with
a named profile of ``envs/patients``), ``--sessions`` sessions per patient with a fine-tune of each chair
between its days, on embedded defaults — then every patient's progress report.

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
repetition against the prescribed pace, effort, peak strain and stops (from the progress report's JSON); per
chair the fine-tunes and how many the dock's gate queued. Checked: every session is at the dock with its
identity (patient, exercise, actor, start), every RL-step record stored exactly once, nothing left unsent.

Usage: ``python benchmarks/clinic_week.py [--chairs 3] [--patients 3] [--sessions 5] [--repetitions 2]
[--finetune-steps 1500] [--episodes 3] [--out DIR] [--results benchmarks/results/clinic_week.json]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import shutil
import statistics
import sys
import tempfile
import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import add_results_argument, write_result  # noqa: E402

#: the simulated patients' profiles, in turn (envs/patients)
PROFILES = ("fatigue", "resistance", "sinusoidal", "constant")
SHIPPED_RUN = "kenv-hsac-clinic-s1"
EXERCISE = "shoulder-flexion-quick"
FIRST_DAY = datetime(2026, 12, 21, 9, 0, tzinfo=timezone.utc)
#: wheelchair exit codes that are outcomes of a session, not failures of the benchmark (completed, stop, incomplete)
SESSION_OUTCOMES = (0, 3, 6)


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
    patients = [(f"P-{j + 1:02d}", PROFILES[j % len(PROFILES)], chairs[j % args.chairs]) for j in range(args.patients)]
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
            for slot, (pid, profile, chair) in enumerate(patients):
                t0 = time.perf_counter()
                summary = out / "sessions" / f"{pid}-day{day + 1}.json"
                summary.parent.mkdir(exist_ok=True)
                neurehab(["wheelchair", "--dock", address, "--state-dir", str(out / chair), "--trusted-key", f"{key}.pub",
                          "--trusted-key", str(SHIPPED_KEY), "--exercise", EXERCISE, "--patient", profile,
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
    for pid, profile, chair in patients:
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
    for pid, profile, chair in patients:
        ses = progress[pid]["sessions"]
        first, last = ses[0], ses[-1]
        per_patient[pid] = {
            "profile": profile, "chair": chair, "sessions": len(ses),
            **{f"{k}_first": first.get(k) for k in ("rom_deg", "repetitions", "rep_time_s", "effort_nm", "strain_peak_n")},
            **{f"{k}_last": last.get(k) for k in ("rom_deg", "repetitions", "rep_time_s", "effort_nm", "strain_peak_n")},
            "pace_s": last.get("pace_s"), "repetitions_asked": last.get("repetitions_asked"),
            "stops": sum(sum((s.get("stops") or {}).values()) for s in ses),
            "actors": sorted({s["actor"] for s in ses if s.get("actor")}), "verdict": progress[pid]["verdict"]}
    per_chair = {c: {"finetunes": sum(1 for f in finetunes if f.device_id == c),
                     "queued": sum(1 for f in finetunes if f.device_id == c and (f.summary.get("gate") or {}).get("accepted"))}
                 for c in chairs}
    return {
        "chairs": args.chairs, "patients": args.patients, "sessions_each": args.sessions,
        "repetitions_each": args.repetitions, "finetune_steps": args.finetune_steps, "episodes": args.episodes,
        "sessions_expected": args.patients * args.sessions, "sessions_stored": len(sessions),
        "sessions_with_identity": len(identified), "rl_steps_run": steps_run, "rows_stored": rows,
        "rows_left_unsent": unsent, "finetunes": len(finetunes),
        "wall_s": wall, **{k: {"mean": statistics.fmean(v) if v else None, "max": max(v, default=None), "n": len(v)}
                           for k, v in timings.items()},
        "per_patient": per_patient, "per_chair": per_chair,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chairs", type=int, default=3, help="wheelchairs (default 3)")
    ap.add_argument("--patients", type=int, default=3, help="patients, each at chair j mod chairs (default 3)")
    ap.add_argument("--sessions", type=int, default=5, help="sessions per patient, one a day (default 5)")
    ap.add_argument("--repetitions", type=int, default=2, help="repetitions per session (default 2)")
    ap.add_argument("--finetune-steps", type=int, default=1500,
                    help="HSAC steps of each fine-tune (default 1500, the demo's)")
    ap.add_argument("--episodes", type=int, default=3,
                    help="episodes per SPTTQ cut-off and per gate (default 3, the demo's)")
    ap.add_argument("--out", type=Path, default=None, help="keep every file here (default: a temporary folder)")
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
          and figures["rows_stored"] == figures["rl_steps_run"] and figures["rows_left_unsent"] == 0)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
