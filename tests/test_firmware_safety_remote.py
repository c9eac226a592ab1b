"""The hostile-bus hazards on a ``remote`` bus: a bench tool in the wire's other end, a wheelchair on a wall clock.

The same attacks as ``tests/test_firmware_safety_hostile.py`` (virtual bus), sent by a python-can-remote client
as a bench tool or an attacker on the rig would: a 250 N ForceTop spike, then a ProtectiveStop{StopActive 0}
and a StepperCommand{50 steps}, then the operator's ResetCommand; a flood of 0x001 frames; and, with
``neurehab wheelchair`` on a terminal (a pty), the operator's ``r`` key after a stop. What is judged holds under host lateness
(it does not depend on when the frames arrive): the cause of the stop, the spoofs recorded, no rotor step
after the trip, and the reset path working. Every wait is bounded.
"""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can

from firmware_sim.bus import BusConfig
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.frames import Frame, Phase, StopCause, encode
from firmware_sim.wheelchair import OnStop, Wheelchair
from rtos import WallClock
from tests.test_firmware_remote import server  # noqa: F401  (fixture)


def test_hazard_spoofed_release_over_a_remote_bus_spike_release_and_command(server) -> None:  # noqa: F811
    cfg = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
    cfg = replace(cfg, firmware=replace(cfg.firmware, wall_clock_allowance_us=200_000, heartbeat_timeout_us=2_000_000,
                                        watchdog_periods=200))
    bench = can.Bus(interface="remote", channel=server)
    steps: list[str] = []

    def tool(w: Wheelchair) -> None:
        sup = w.firmware.supervisor
        if not steps and w.firmware.exercise.phase is Phase.FLEXION and w.kernel.now > 1_500_000:
            bench.send(encode(Frame.FORCE_TOP, {"Force": 250.0, "SampleCounter": 0}))
            steps.append("spike")
        elif steps == ["spike"] and sup.stopped:
            bench.send(encode(Frame.PROTECTIVE_STOP, {"StopActive": 0, "StopCause": 0, "StopSource": 0,
                                                      "StopCounter": 0}))
            bench.send(encode(Frame.STEPPER_COMMAND, {"StepDelay": 2000, "StepCount": 50, "StepDirection": 0,
                                                      "CommandCounter": 99}))
            steps.append("spoof")
            steps.append(str(w.kernel.now))
        elif len(steps) == 3 and w.kernel.now > int(steps[2]) + 500_000:
            bench.send(encode(Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 1}))
            steps.append("reset")

    try:
        bus = BusConfig(interface="remote", channel=server, poll_us=500)
        with Wheelchair(cfg, clock=WallClock(), bus=bus) as w:
            w.run_session(seconds=5.0, on_tick=tool, on_stop=OnStop.WAIT)
            events = w.firmware.supervisor.events
            pulses = list(w.stepper.pulse_times)
            stops = [e for e in events if e.cause is not StopCause.NONE and not e.during_stop]
            during = {e.cause for e in events if e.during_stop}
            resets = [e for e in events if e.cause is StopCause.NONE]
            restarts = w.restarts
    finally:
        bench.shutdown()
    assert steps[:2] == ["spike", "spoof"] and steps[-1] == "reset", steps
    stop = stops[0]
    assert stop.cause is StopCause.FORCE_LIMIT and "250.00 N" in stop.detail
    assert StopCause.SPOOFED_FRAME in during  # the release and the command came from a second sender
    assert resets, "the bench tool's ResetCommand did not clear the stop"
    assert not [t for t in pulses if stop.time_us < t < resets[0].time_us], "the rotor moved during the stop"
    assert restarts == 1


def test_hazard_bus_flood_from_a_bench_tool_over_a_remote_bus(server) -> None:  # noqa: F811
    cfg = WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick"))
    # the allowance for host lateness the spoof test has too: a busy machine must not stop the chair before the flood
    cfg = replace(cfg, firmware=replace(cfg.firmware, wall_clock_allowance_us=200_000, heartbeat_timeout_us=2_000_000,
                                        watchdog_periods=200))
    bench = can.Bus(interface="remote", channel=server)
    sent: list[int] = []

    def tool(w: Wheelchair) -> None:
        if not sent and w.firmware.exercise.phase is Phase.FLEXION:
            for _ in range(500):
                bench.send(can.Message(arbitration_id=0x001, data=b"\x00" * 8, is_extended_id=False))
            sent.append(w.kernel.now)

    try:
        bus = BusConfig(interface="remote", channel=server, poll_us=500)
        with Wheelchair(cfg, clock=WallClock(), bus=bus) as w:
            w.run_session(seconds=6.0, on_tick=tool)
            stops = [e for e in w.firmware.supervisor.events if e.cause is not StopCause.NONE and not e.during_stop]
            pulses = list(w.stepper.pulse_times)
            enable_high = w.enable.high
    finally:
        bench.shutdown()
    assert sent
    stop = stops[0]
    assert stop.cause is StopCause.BUS_FLOOD and "identifiers the DBC does not define" in stop.detail
    assert not enable_high and not [t for t in pulses if t > stop.time_us]


def test_wait_on_stop_the_operators_r_key_resets_and_the_session_goes_on(server, tmp_path) -> None:  # noqa: F811
    """``neurehab wheelchair --clock wall`` (``--on-stop wait`` by default) on a terminal: a spike from a bench tool
    stops it, ``r`` + Enter on its terminal resets it, and it starts again; exit 3 names the stop."""
    root = Path(__file__).resolve().parents[1]
    summary = tmp_path / "s.json"
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", "--exercise", "shoulder-flexion-quick",
                             "--can-interface", "remote", "--can-channel", server, "--clock", "wall", "--seconds", "8",
                             "--wall-allowance", "0.2",  # a busy host's lateness must not stop the chair first
                             "--quiet", "--summary", str(summary)],
                            stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=root,
                            env={**os.environ, "PYTHONPATH": str(root)})
    os.close(slave)
    bench = can.Bus(interface="remote", channel=server)
    out = ""
    try:
        time.sleep(3.0)  # into the first flexion (a wall-clock run: 1.5 s of homing and the start)
        bench.send(encode(Frame.FORCE_TOP, {"Force": 250.0, "SampleCounter": 0}))
        end = time.monotonic() + 20
        assert proc.stdout is not None
        fd = proc.stdout.fileno()  # read the pipe itself: a buffered readline would hide a line select cannot see
        while "waiting for the reset" not in out and time.monotonic() < end:
            if select.select([fd], [], [], 0.2)[0]:
                chunk = os.read(fd, 65536).decode(errors="replace")
                if not chunk:
                    break
                out += chunk
        assert "waiting for the reset" in out, out
        os.write(master, b"r\n")
        rest, _ = proc.communicate(timeout=60)
        out += rest
    finally:
        bench.shutdown()
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    s = json.loads(summary.read_text())
    assert proc.returncode == 3, out
    assert s["restarts_after_reset"] == 1 and [e["cause"] for e in s["protective_stops"]] == ["force_limit"]
    assert "started again 1 time(s) after a reset" in out
