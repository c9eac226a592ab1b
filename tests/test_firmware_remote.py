"""A bench rig over python-can-remote: the bus served on loopback, a stepper-like node in a second process.

The test serves a virtual bus with ``can_remote.RemoteServer`` on 127.0.0.1 (a free port), starts the node
(this module run with ``-m``) and ``python -m can.logger -i remote -c ws://127.0.0.1:PORT/`` in their own
processes, then runs an ARM-controller-like task on :class:`firmware_sim.bus.CanBus` (remote interface, wall
clock) that sends stepper commands and waits for the status frames that answer them. Every wait is bounded.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from firmware_sim.bus import BusConfig, CanBus, remote_unavailable
from firmware_sim.canlog import cantools_decode_log
from firmware_sim.frames import Frame, Node, StepDirection, StepperFault, StepperState, decode, encode
from rtos import Delay, Kernel, Timeout, WallClock

REPO = Path(__file__).resolve().parents[1]
COMMANDS = 12


def serve_stepper(url: str, commands: int, deadline_s: float) -> int:
    """The second process: answer each StepperCommand with a StepperStatus until ``commands`` were served."""
    bus = can.Bus(interface="remote", channel=url)
    print("ready", flush=True)
    position, served, end = 0, 0, time.monotonic() + deadline_s
    try:
        while served < commands and time.monotonic() < end:
            msg = bus.recv(0.1)
            if msg is None:
                continue
            try:
                frame, s = decode(msg)
            except ValueError:
                continue
            if frame is not Frame.STEPPER_COMMAND:
                continue
            position += (-1 if s["StepDirection"] == StepDirection.NEGATIVE else 1) * int(s["StepCount"])
            served += 1
            bus.send(encode(Frame.STEPPER_STATUS, {
                "Position": position, "StepperState": StepperState.HOLDING, "StepperFault": StepperFault.NONE,
                "CommandEcho": int(s["CommandCounter"]), "StepsRemaining": 0}, timestamp_s=time.time()))
    finally:
        bus.shutdown()
    print(f"served {served}", flush=True)
    return 0 if served == commands else 1


def _wait_line(proc: subprocess.Popen, needle: str, timeout_s: float) -> str:
    """Read ``proc``'s stdout until a line containing ``needle`` (bounded); '' if it never comes."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready:
            line = proc.stdout.readline()
            if not line:
                return ""
            if needle in line:
                return line
    return ""


@pytest.fixture
def server():
    reason = remote_unavailable()
    if reason:
        pytest.skip(reason)
    from can_remote import RemoteServer

    srv = RemoteServer("127.0.0.1", 0, interface="virtual", channel="bench", preserve_timestamps=True)
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"ws://127.0.0.1:{srv.server_port}/"
    finally:
        srv.shutdown()
        srv.server_close()
        thread.join(5)


def _spawn(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-u", *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _end(proc: subprocess.Popen, sig: int | None = None) -> tuple[str, str]:
    if sig is not None and proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return out, err


def test_remote_bench_session_with_the_stepper_in_a_second_process(server, tmp_path):
    log = tmp_path / "bench.log"
    logger = _spawn(["-m", "can.logger", "-i", "remote", "-c", server, "-f", str(log)])
    node = _spawn(["-m", "tests.test_firmware_remote", "--serve", server, "--commands", str(COMMANDS)])
    try:
        assert _wait_line(logger, "Connected to", 30), "can.logger did not connect to the server"
        assert _wait_line(node, "ready", 30), "the stepper node did not connect to the server"

        kernel = Kernel(WallClock())
        answers: list[tuple[int, int]] = []
        with CanBus(kernel, BusConfig(interface="remote", channel=server, poll_us=500)) as bus:
            arm = bus.attach(Node.ARM_CTRL)

            def controller():
                for i in range(1, COMMANDS + 1):
                    arm.send(Frame.STEPPER_COMMAND, {"StepDelay": 2_000, "StepCount": i % 3,
                                                     "StepDirection": 0, "CommandCounter": i})
                    while True:
                        try:
                            rx = yield arm.rx.get(timeout_us=5_000_000)
                        except Timeout:
                            kernel.stop(f"no status for command {i}")
                            return
                        if rx.frame is Frame.STEPPER_STATUS and rx.signals["CommandEcho"] == i:
                            answers.append((i, int(rx.signals["Position"])))
                            break
                    yield Delay(2_000)
                kernel.stop("session complete")

            kernel.spawn("controller", 2, controller)
            report = kernel.run(for_us=60_000_000)
            assert report.message == "session complete", report.message
            assert bus.counters.malformed == 0 and bus.counters.wire_errors == 0
        expected, pos = [], 0
        for i in range(1, COMMANDS + 1):
            pos += i % 3
            expected.append((i, pos))
        assert answers == expected
        out, err = _end(node)
        assert node.returncode == 0 and f"served {COMMANDS}" in out, err
    finally:
        _end(node, signal.SIGTERM)
        _end(logger, signal.SIGINT)
    # The live session as can.logger recorded it decodes with the DBC through cantools alone.
    names = [name for _, name, _ in cantools_decode_log(log)]
    assert names.count("StepperCommand") == COMMANDS and names.count("StepperStatus") == COMMANDS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="stepper-like bench node on a python-can-remote bus")
    parser.add_argument("--serve", required=True, help="ws://HOST:PORT/ of the python-can-remote server")
    parser.add_argument("--commands", type=int, default=COMMANDS)
    parser.add_argument("--deadline", type=float, default=60.0, help="give up after this many seconds")
    args = parser.parse_args(argv)
    return serve_stepper(args.serve, args.commands, args.deadline)


if __name__ == "__main__":
    sys.exit(main())
