"""``neurehab wheelchair``: run a shoulder exercise on the emulated wheelchair.

Usage::

    neurehab wheelchair [--image FILE --trusted-key KEY.pub] [--exercise NAME] [--patient PROFILE]
                        [--repetitions N] [--clock virtual|wall] [--seconds S] [--can-interface NAME]
                        [--can-channel NAME] [--can-log FILE] [--state-dir DIR] [--summary FILE.json]
                        [--seed N] [--sensor-noise N] [--quiet] [--dock HOST:PORT] [--on-stop wait|exit]
                        [--patient-id ID] [--started ISO-8601]

Without ``--image`` the wheelchair boots its active slot, provisioned on first start with the shipped KENV
actor (``firmware_sim/images``). ``--image`` writes an image to the candidate slot and test-boots it; it
must be signed by a ``--trusted-key`` (repeatable; default: the shipped key). A refused image leaves the
wheelchair idle: the reason is printed and the exit code is 1. ``--state-dir`` is the emulated flash (slots,
version counter, unsent telemetry survive a restart); without it everything lives in RAM.

When the session ends the wheelchair writes its session record into the telemetry (uploaded at the next
docking, :mod:`rehab_link.records`): ``--patient-id`` (a pseudonym; without it the dock files the session under
the device's default patient from ``neurehab dock add-device --patient-id``), the exercise, the image and its
actor, ``--started`` (the chair's clock at start; default now) and the outcome.

While running it prints a status line per second of kernel time (phase, repetition, angle, forces, inference
latency, spikes per RL step), then the session summary; ``--summary`` writes the same as JSON.

``--on-stop`` (default ``wait`` on a wall clock, ``exit`` on a virtual one): with ``exit`` a protective stop
ends the session; with ``wait`` the chair stays stopped (motor off) until the documented reset — type ``r``
and Enter on the terminal, or send a ResetCommand (0x020, ``ResetAction`` clear_stop) from a bench tool on the
bus — then starts again from homing; the wait ends with ``--seconds`` or the session's time limit. Ctrl-C
stops the motion, writes the summary and exits 130.

Exit codes (:mod:`firmware_sim.outcome`, one table): 0 completed, 1 image refused (or an actor for another
env), 2 usage error, 3 protective stop, 4 start refused, 5 fault (a firmware task raised, the watchdog fired, or
a fault during a stop), 6 incomplete (0 of N repetitions reached the target), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import sys
import time
from dataclasses import replace
from pathlib import Path

from envs.config import MAX_BLOB_BYTES, ConfigError, read_user_file, seed_arg, validate
from envs.patients import load_patient
from firmware_sim.bus import BusConfig
from firmware_sim.config import WheelchairConfig, load_exercise, shipped_exercises
from firmware_sim.errors import FirmwareError
from firmware_sim.flash import DirectoryFlash, Flash, RamFlash
from firmware_sim.frames import Phase
from firmware_sim.outcome import ExitCode
from firmware_sim.session_record import close_session
from firmware_sim.summary import summarise, text
from firmware_sim.wheelchair import DEFAULT_PROFILE, OnStop, Wheelchair
from neuromorphic_coproc import CoprocError
from neuromorphic_coproc.keys import parse_public_key
from rehab_link.records import RecordError, check_patient_id, check_started, format_started
from rtos import VirtualClock, WallClock


def _positive_int(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


def _seconds(value: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number of seconds") from None
    if not math.isfinite(x) or x <= 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be a finite number of seconds > 0")
    return x


def _noise(value: str) -> float:
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number of newtons") from None
    if not math.isfinite(x) or not 0 <= x <= 50:
        raise argparse.ArgumentTypeError(f"{value!r} must be between 0 (noise off) and 50 N")
    return x


def _patient_id(value: str) -> str:
    try:
        return check_patient_id(value, "--patient-id")
    except RecordError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _started(value: str) -> str:
    try:
        return check_started(value, "--started")
    except RecordError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="neurehab wheelchair", description="Run a shoulder exercise on the emulated wheelchair.")
    p.add_argument("--image", type=Path, default=None, help="actor image to test-boot (default: the active slot, "
                   "provisioned with the shipped KENV actor)")
    p.add_argument("--trusted-key", type=Path, action="append", default=[], metavar="KEY.pub",
                   help="a public key images may be signed by, added to the shipped key and those provisioned by "
                   "'neurehab dock add-device --trusted-key' (repeatable)")
    p.add_argument("--exercise", default=None, help=f"exercise name ({', '.join(shipped_exercises())}) or YAML path "
                   "(default shoulder-flexion)")
    p.add_argument("--patient", default="constant", help="patient profile: a shipped name or a YAML path (default constant)")
    p.add_argument("--repetitions", type=_positive_int, default=None, help="repetitions (default: the exercise's)")
    p.add_argument("--clock", choices=["virtual", "wall"], default="virtual", help="virtual (default) or wall-clock time")
    p.add_argument("--seconds", type=_seconds, default=None, help="stop after this much kernel time (default: end of session)")
    p.add_argument("--wall-allowance", type=_seconds, default=None, metavar="S",
                   help="--clock wall: seconds added to the sensor, coprocessor and stepper deadlines for the host's "
                   "own lateness (default 0.02; raise it on a busy host, whose lateness the summary reports)")
    p.add_argument("--can-interface", default="virtual", help="python-can interface (default virtual)")
    p.add_argument("--can-channel", default=None, help="python-can channel (virtual: neurehab; socketcan: vcan0; remote: ws://HOST:PORT/)")
    p.add_argument("--can-log", type=Path, default=None, help="record the traffic (.asc, .blf, .log, .db)")
    p.add_argument("--state-dir", type=Path, default=None, help="emulated flash directory (slots, version counter, telemetry)")
    p.add_argument("--summary", type=Path, default=None, help="write the session summary as JSON")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the patient and the sensor noise (default 0)")
    p.add_argument("--sensor-noise", type=_noise, default=None, metavar="N", help="force sensor noise std in N (0: off)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--on-stop", choices=[o.value for o in OnStop], default=None,
                   help="after a protective stop: wait for the reset (r + Enter, or a ResetCommand on the bus) and "
                   "start again, or exit (default: wait on a wall clock, exit on a virtual one)")
    p.add_argument("--dock", default=None, metavar="HOST:PORT", help="dock before and after the session (needs "
                   "--state-dir with an identity from 'neurehab dock add-device'): receive a queued image, upload telemetry")
    p.add_argument("--patient-id", type=_patient_id, default=None, metavar="ID",
                   help="the patient's pseudonymous id (1-64 of A-Z a-z 0-9 _ . -; never a name), stored with the session "
                   "at the dock (default: the device's patient from 'neurehab dock add-device --patient-id')")
    p.add_argument("--started", type=_started, default=None, metavar="ISO-8601",
                   help="the session's start time as the chair's clock reads it, e.g. 2026-12-24T09:30:00Z (default: now)")
    return p


def _status(w: Wheelchair) -> str:
    fw = w.firmware
    r = fw.readings
    steps = fw.telemetry.steps
    last = steps[-1] if steps else None
    angle = math.degrees(r.position * fw.env_cfg.stepper.step_rad)
    lat = f"{last.latency_us:6.1f} µs" if last else "     - µs"
    spikes = f"{last.spikes:5d}" if last else "    -"
    return (f"t {w.kernel.now / 1e6:7.2f} s  {fw.exercise.phase.name.lower():<15} rep {fw.exercise.s.repetition}/"
            f"{w.cfg.exercise.repetitions}  angle {angle:6.2f}°  F_top {r.force_top_n:6.2f} N  F_bottom "
            f"{r.force_bottom_n:6.2f} N  latency {lat}  spikes/step {spikes}")


def main(argv: list[str]) -> int:
    """Entry point of ``neurehab wheelchair``."""
    parser = _parser()
    ns = parser.parse_args(argv)
    prog = "neurehab wheelchair"
    try:
        exercise = load_exercise(ns.exercise)
        if ns.repetitions is not None:
            exercise = replace(exercise, repetitions=ns.repetitions)
            validate(exercise)  # the exercise's documented range holds for the override too
        load_patient(ns.patient)  # a bad profile is a usage error before anything starts
        cfg = WheelchairConfig(exercise=exercise, patient=ns.patient)
        if ns.sensor_noise is not None:
            cfg = replace(cfg, sensors=replace(cfg.sensors, noise_std_n=ns.sensor_noise))
        if ns.wall_allowance is not None:
            cfg = replace(cfg, firmware=replace(cfg.firmware, wall_clock_allowance_us=round(ns.wall_allowance * 1e6)))
        # added to the factory key and the keys provisioned into the state directory (firmware_sim.trust)
        keys = [parse_public_key(read_user_file(k, "--trusted-key", 1 << 16), f"--trusted-key {str(k)!r}") for k in ns.trusted_key]
        image = read_user_file(ns.image, "--image", MAX_BLOB_BYTES) if ns.image is not None else None
        flash: Flash = DirectoryFlash(ns.state_dir) if ns.state_dir is not None else RamFlash()
        bus = BusConfig(interface=ns.can_interface, channel=ns.can_channel,
                        log_file=str(ns.can_log) if ns.can_log is not None else None)
        clock = WallClock() if ns.clock == "wall" else VirtualClock()
        if ns.dock is not None:  # between sessions: a queued image becomes the candidate the boot below tests
            from firmware_sim.link import dock_between_sessions
            dock_between_sessions(prog, ns.dock, flash, keys, DEFAULT_PROFILE)
        wheelchair = Wheelchair(cfg, image=image, trusted_keys=keys, clock=clock, bus=bus, flash=flash, seed=ns.seed)
    except (ConfigError, FirmwareError, CoprocError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return int(ExitCode.USAGE)
    on_stop = OnStop(ns.on_stop) if ns.on_stop is not None else OnStop.WAIT if ns.clock == "wall" else OnStop.EXIT
    started = ns.started or format_started(time.time())
    with wheelchair as w:
        if w.refused:
            print(f"{prog}: {w.refused}; the wheelchair stays idle and safe (phase {Phase.IDLE.name.lower()})", file=sys.stderr)
        tty = sys.stdout.isatty()
        keys_in = on_stop is OnStop.WAIT and sys.stdin.isatty()
        shown = [-1]
        told = [False]

        def tick(wc: Wheelchair) -> None:
            if on_stop is OnStop.WAIT and wc.firmware.supervisor.stopped:
                if not told[0]:
                    told[0] = True
                    print(f"\n{prog}: protective stop ({wc.firmware.supervisor.cause.name.lower()}): waiting for the "
                          "reset (r + Enter, or a ResetCommand on the bus)", flush=True)
                if keys_in and select.select([sys.stdin], [], [], 0)[0] and sys.stdin.readline().strip().lower() == "r":
                    wc.send_reset()
            elif told[0]:
                told[0] = False
            second = wc.kernel.now // 1_000_000
            if ns.quiet or (not tty and second == shown[0]):
                return
            shown[0] = second
            print(("\r" if tty else "") + _status(wc), end="" if tty else "\n", flush=True)

        try:
            w.run_session(ns.seconds, on_tick=tick, on_stop=on_stop)
        except KeyboardInterrupt:
            w.interrupt()  # motion off now; the summary below says the session was interrupted
        if tty and not ns.quiet:
            print()
        summary = summarise(w)
        try:
            close_session(w, summary, patient=ns.patient_id, started=started)  # uploaded with the session's steps
        except FirmwareError as exc:  # a flash that cannot be written (the summary says what else it broke)
            print(f"{prog}: the session record was not written: {exc}", file=sys.stderr)
    print(text(summary))
    if ns.dock is not None:
        dock_between_sessions(prog, ns.dock, flash, keys, DEFAULT_PROFILE, w.firmware.telemetry)
    if ns.summary is not None:
        try:
            ns.summary.parent.mkdir(parents=True, exist_ok=True)
            ns.summary.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        except OSError as exc:
            print(f"{prog}: error: cannot write --summary {str(ns.summary)!r}: {exc.strerror or exc}", file=sys.stderr)
            return int(ExitCode.USAGE)
    return int(summary["outcome"]["exit_code"])


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
