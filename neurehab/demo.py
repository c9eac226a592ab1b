"""``neurehab demo [--out DIR]`` — the paper's closed loop on embedded defaults, in a few minutes on a laptop CPU.

Each stage is numbered once and is the command a user would type (printed before it runs); the first that
fails ends the demo with its exit code. Every file stays in ``--out`` (default ``./demo-out``):

1. both shoulder environments with their tracking controllers (the yardstick of every return);
2. a docking station: a fresh signing key, a fresh SQLite store, ``neurehab dock serve`` on loopback;
3. SPTTQ on the shipped HSAC KENV actor (a copy in ``--out/runs``): cut-offs, Leaky and SLeaky, τ chosen;
4. two signed int8 images — the 16-step Leaky baseline and the optimised one — each run closed-loop on the
   emulated coprocessor, so the optimised figures are set beside the baseline's;
5. a wheelchair is registered at the dock (its identity written into its emulated flash) and the optimised
   image is queued for it;
6. the wheelchair docks, receives the image into its candidate slot, test-boots it, self-checks and
   confirms it, runs an exercise with the simulated patient on the virtual CAN bus, and docks again to
   upload its telemetry;
7. the dock fine-tunes the device's actor for that patient from the uploaded telemetry, optimises and signs
   the result, and queues it only if it does at least as well as the current actor on the fitted patient
   (the dock's acceptance gate; ``benchmarks/RESULTS.md`` says how often it does);
8. the wheelchair docks — flashed with the fine-tuned image if the dock queued one — and runs a second session;
9. the report (Markdown, one self-contained HTML file, PNGs) of everything above;
10. the patient's progress over the two sessions (``neurehab report --db --patient``): the trends and the verdict
    (both sessions are filed under the pseudonymous patient id given at ``add-device --patient-id``).

At the end the demo prints where everything went, a short summary against the 16-step Leaky baseline, the
progress report's verdict, and the command that serves the dock's view in a browser with its URL.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from dock.train.layout import CHOICE_FILE, FINETUNE_FILE, spttq_dir

DEMO_DEVICE = "chair-1"
DEMO_PATIENT = "fatigue"  # not the training patient: what fine-tuning is for
DEMO_EXERCISE = "shoulder-flexion-quick"
#: the demo patient's pseudonymous id (what the clinic files the sessions under; never a name)
DEMO_PATIENT_ID = "demo-patient-01"
#: where the demo tells the user to serve the dock's view (``neurehab dock serve --http``)
DOCK_VIEW = "127.0.0.1:8420"
#: the shipped HSAC actor the demo starts from, per env (``--env``): the generic actors trained on the population
SHIPPED_RUNS = {"kenv": "kenv-hsac-clinic-s1", "denv": "denv-hsac-clinic-s1"}


class Stages:
    """Numbered stage headings, each number used once, with the elapsed time."""

    def __init__(self) -> None:
        self.n = 0
        self.t0 = time.perf_counter()

    def __call__(self, title: str) -> None:
        self.n += 1
        print(f"\n== {self.n}. {title}   [{time.perf_counter() - self.t0:.0f} s]", flush=True)

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0


class DemoFailed(Exception):
    """A stage's command failed: its exit code ends the demo."""

    def __init__(self, command: list[str], rc: int) -> None:
        super().__init__(f"'neurehab {' '.join(command)}' failed with exit code {rc}")
        self.rc = rc


def run(command: list[str], accept: tuple[int, ...] = (0,)) -> int:
    """Run ``neurehab COMMAND...`` in this process, printing the command first; raise on an exit code outside
    ``accept``; return the exit code."""
    from neurehab.cli import main

    print("$ neurehab " + " ".join(command), flush=True)
    rc = main(command)
    if rc not in accept:
        raise DemoFailed(command, rc)
    return rc


def _session(command: list[str]) -> int:
    """A wheelchair session: a protective stop or no repetition at the target is an outcome the demo reports
    (the summary says which), not a failure of the demo."""
    from firmware_sim.outcome import ExitCode

    return run(command, accept=(ExitCode.COMPLETED, ExitCode.PROTECTIVE_STOP, ExitCode.INCOMPLETE))


@dataclass
class DockServer:
    """``neurehab dock serve`` as a child process on a free loopback port; ``stop()`` is safe twice."""

    db: Path
    log: Path
    proc: subprocess.Popen | None = None
    address: str = ""

    def start(self, timeout_s: float = 60.0) -> str:
        cmd = [sys.executable, "-m", "neurehab", "dock", "serve", "--db", str(self.db), "--listen", "127.0.0.1:0"]
        print("$ neurehab " + " ".join(cmd[3:]) + f"   (in the background; log {self.log})", flush=True)
        self._log = self.log.open("w")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._log, text=True)
        deadline = time.monotonic() + timeout_s
        assert self.proc.stdout is not None
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            self._log.write(line)
            self._log.flush()
            if "listening on " in line:
                self.address = line.split("listening on ", 1)[1].split()[0]
                return self.address
        self.stop()
        raise DemoFailed(["dock", "serve"], 1)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                out, _ = self.proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, _ = self.proc.communicate()
            self._log.write(out or "")
        if self.proc is not None:
            self._log.close()
        self.proc = None


@dataclass
class Outcome:
    """What the demo produced, for the closing summary."""

    baseline: dict | None = None
    optimised: dict | None = None
    choice: dict | None = None
    sessions: list[dict] = field(default_factory=list)
    finetune: dict | None = None
    report: Path | None = None
    rows_stored: int = 0
    progress: Path | None = None
    progress_verdict: str = ""


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("demo-out"), help="folder for every file the demo writes (default ./demo-out)")
    ap.add_argument("--episodes", type=int, default=3, help="episodes per SPTTQ cut-off and per image run (default 3)")
    ap.add_argument("--finetune-steps", type=int, default=1500, help="HSAC steps of the per-patient fine-tune (default 1500)")
    ap.add_argument("--env", choices=sorted(SHIPPED_RUNS), default="kenv",
                    help="the shoulder environment whose shipped actor the wheelchair runs (default kenv)")
    ap.add_argument("--patient", default=DEMO_PATIENT,
                    help=f"the wheelchair's simulated patient: a shipped profile or a YAML path (default {DEMO_PATIENT})")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.finetune_steps < 1:
        ap.error(f"--finetune-steps must be at least 1, got {args.finetune_steps}")
    out: Path = args.out
    if out.exists() and not out.is_dir():
        ap.error(f"--out {out} exists and is not a folder; choose another")
    shutil.rmtree(out, ignore_errors=True)  # a fresh run: no file from an earlier demo is mistaken for this one's
    out.mkdir(parents=True)
    stage = Stages()
    server = DockServer(db=out / "dock.db", log=out / "dock-serve.log")
    result = Outcome()
    try:
        _stages(args, out, stage, server, result)
    except DemoFailed as exc:
        print(f"neurehab demo: {exc}; files so far are in {out}/", file=sys.stderr)
        return exc.rc
    finally:
        server.stop()
    _final(out, result, stage.elapsed_s)
    return 0


def _stages(args: argparse.Namespace, out: Path, stage: Stages, server: DockServer, result: Outcome) -> None:
    from dock.shipped import shipped_run, summary_line

    episodes = str(args.episodes)
    stage("the shoulder environments with their tracking controllers (the yardstick of every return)")
    for env_name in ("kenv", "denv"):
        run(["env", "--env", env_name, "--controller", "tracking", "--episodes", "1"])

    stage("a docking station: signing key, fresh SQLite store, link server on loopback")
    key = out / "dock.key"
    run(["keygen", "--out", str(key)])
    address = server.start()
    print(f"  the dock listens on {address}")

    env, patient, shipped = args.env, args.patient, SHIPPED_RUNS[args.env]
    stage(f"SPTTQ on the shipped HSAC {env.upper()} actor ({shipped}): every cut-off, Leaky and SLeaky, {episodes} episode(s) each")
    run_dir = out / "runs" / shipped
    shutil.copytree(shipped_run(shipped), run_dir)
    run(["optimize", str(run_dir), "--episodes", episodes])
    result.choice = json.loads((spttq_dir(run_dir) / CHOICE_FILE).read_text())

    stage("signed int8 images on the emulated coprocessor: the 16-step Leaky baseline and the optimised actor")
    images = {"baseline": out / f"{env}-leaky-T16.img", "optimised": out / f"{env}-optimised.img"}
    run(["export", str(run_dir), "--out", str(images["baseline"]), "--key", str(key), "--neuron", "leaky", "--tau", "16", "--no-early-exit"])
    run(["export", str(run_dir), "--out", str(images["optimised"]), "--key", str(key)])
    for name, image in images.items():
        doc = _coproc_run(image, key, episodes, out / f"coproc-{name}.json", env)
        setattr(result, name, doc)
        print(f"  {name}: {summary_line(doc)}")

    stage(f"register wheelchair {DEMO_DEVICE} at the dock and queue the optimised image for its next docking")
    flash_dir = out / "wheelchair-flash"
    db = str(server.db)
    run(["dock", "add-device", "--db", db, "--id", DEMO_DEVICE, "--state-dir", str(flash_dir), "--label", f"demo, patient {patient}",
         "--patient-id", DEMO_PATIENT_ID])
    run(["dock", "flash", str(images["optimised"]), "--device", DEMO_DEVICE, "--db", db, "--trusted-key", f"{key}.pub",
         "--actor", str(run_dir)])

    wheelchair = ["wheelchair", "--dock", address, "--state-dir", str(flash_dir), "--trusted-key", f"{key}.pub",
                  "--trusted-key", str(_shipped_key()), "--exercise", DEMO_EXERCISE, "--patient", patient, "--quiet"]
    stage(f"the wheelchair docks (flash, test boot, self-check, confirm), runs {DEMO_EXERCISE} with patient "
          f"{patient!r}, docks again and uploads its telemetry")
    _session([*wheelchair, "--summary", str(out / "session-1.json"), "--can-log", str(out / "session-1-can.log"), "--seed", "1"])
    result.sessions.append(json.loads((out / "session-1.json").read_text()))

    stage(f"the dock fine-tunes {DEMO_DEVICE}'s actor for its patient ({args.finetune_steps} HSAC steps), optimises, signs, "
          "and queues it if it passes the acceptance gate")
    finetune_out = out / "finetune"
    run(["dock", "finetune", "--db", db, "--device", DEMO_DEVICE, "--steps", str(args.finetune_steps), "--key", str(key),
         "--out", str(finetune_out), "--episodes", episodes])
    result.finetune = _read_json(finetune_out / FINETUNE_FILE)

    queued = bool(result.finetune and result.finetune.get("gate", {}).get("accepted"))
    stage("the wheelchair docks, " + ("is flashed with the fine-tuned image" if queued else
                                      "keeps its confirmed image (the gate refused the fine-tuned one)") + ", runs a second session")
    _session([*wheelchair, "--summary", str(out / "session-2.json"), "--can-log", str(out / "session-2-can.log"), "--seed", "2"])
    result.sessions.append(json.loads((out / "session-2.json").read_text()))
    server.stop()  # the store is complete: the report reads it

    stage("the report: timing, spike budget, behaviour (Markdown, self-contained HTML, PNGs)")
    report_dir = out / "report"
    run(["report", "--from", str(out / "session-1.json"), str(out / "session-2.json"), str(flash_dir), str(run_dir),
         str(server.db), "--out", str(report_dir)])
    result.report = report_dir / "report.html"
    result.rows_stored = _rows_stored(server.db)

    stage(f"the patient's progress over the two sessions ({DEMO_PATIENT_ID}): trends and the verdict")
    progress_dir = out / "progress"
    run(["report", "--db", db, "--patient", DEMO_PATIENT_ID, "--out", str(progress_dir)])
    result.progress = progress_dir / "progress.html"
    result.progress_verdict = (_read_json(progress_dir / "progress.json") or {}).get("verdict", "")


def _coproc_run(image: Path, key: Path, episodes: str, report: Path, env: str = "kenv") -> dict:
    """``neurehab coproc run IMAGE --json`` with its JSON kept in ``report``."""
    import contextlib
    import io

    from neurehab.cli import main

    command = ["coproc", "run", str(image), "--env", env, "--episodes", episodes, "--trusted-key", f"{key}.pub", "--json"]
    print("$ neurehab " + " ".join(command) + f" > {report}", flush=True)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(command)
    report.write_text(buf.getvalue())
    if rc != 0:
        raise DemoFailed(command, rc)
    return json.loads(buf.getvalue())


def _shipped_key() -> Path:
    from firmware_sim.wheelchair import SHIPPED_KEY

    return Path(SHIPPED_KEY)


def _read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _rows_stored(db: Path) -> int:
    from dock.station.store import Store

    with Store(db, create=False) as store:
        return sum(1 for _ in store.telemetry(DEMO_DEVICE))


def _final(out: Path, r: Outcome, elapsed_s: float) -> None:
    print(f"\n== done in {elapsed_s:.0f} s: every file is in {out}/")
    print(f"  report: {r.report} (and report.md, PNGs beside it); dock store {out / 'dock.db'}; wheelchair flash {out / 'wheelchair-flash'}")
    if r.choice is not None:
        print(f"  SPTTQ chose {r.choice.get('neuron')} τ = {r.choice.get('tau')} (rule {r.choice.get('rule')}, δ {r.choice.get('delta')})")
    if r.baseline and r.optimised:
        b, f = r.baseline["per_rl_step"], r.optimised["per_rl_step"]

        def vs(key: str, unit: str = "", digits: int = 0) -> str:
            return (f"{f[key]['mean']:.{digits}f}{unit} vs {b[key]['mean']:.{digits}f}{unit} "
                    f"({100 * (f[key]['mean'] / b[key]['mean'] - 1):+.1f} %)")

        print("  optimised image against the 16-step Leaky baseline, on the emulated coprocessor:")
        print(f"    return {r.optimised['return']['mean']:.1f} vs {r.baseline['return']['mean']:.1f}; per RL step: "
              f"spikes {vs('spikes')}, time steps {vs('time_steps', digits=2)}")
        print(f"    per inference: latency {vs('latency_us', ' µs', 1)}, energy {vs('energy_uj', ' µJ', 3)}")
    for i, s in enumerate(r.sessions, 1):
        session = s.get("session", {})
        returns = ", ".join(f"{x:.1f}" for x in session.get("returns", []))
        scores = session.get("scores") or []
        if scores:
            returns += "; score " + ", ".join(f"{x:.2f}" for x in scores)
        print(f"  wheelchair session {i}: {session.get('repetitions_done', 0)} of {session.get('repetitions_target', 0)} "
              f"repetition(s) (return {returns or '—'}), {len(s.get('protective_stops', []))} protective stop(s)")
    if r.finetune is not None:
        print(f"  fine-tune: {r.finetune.get('summary', '')}".rstrip())
        gate = r.finetune.get("gate") or {}
        if gate:
            print(f"  acceptance gate: {'queued' if gate['accepted'] else 'refused'} — fine-tuned return "
                  f"{gate['candidate_return']:.1f} against the current actor's {gate['current_return']:.1f} on the fitted "
                  f"patient ({gate['episodes']} episodes)")
    print(f"  telemetry rows stored at the dock: {r.rows_stored}")
    if r.progress is not None:
        print(f"  patient progress: {r.progress} (and progress.md, progress.json beside it)")
        print(f"  {r.progress_verdict}")
    print("  to browse the dock (fleet, sessions, patients, reports) in a browser:")
    print(f"    neurehab dock serve --db {out / 'dock.db'} --http {DOCK_VIEW}")
    print(f"  dock view: http://{DOCK_VIEW}/")
