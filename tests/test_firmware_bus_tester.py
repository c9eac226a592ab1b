"""cantools' own ``Tester`` drives one node of the bus as the device under test, as on a bench over vcan0.

The tester simulates every other node of the DBC (it sends their cyclic frames at the DBC's cycle times) over a
second python-can handle on the same channel; the device under test is a stepper-like node on
:class:`firmware_sim.bus.CanBus`, its kernel on a wall clock because the tester works in real time.
"""

from __future__ import annotations

import itertools

import can
import cantools
import pytest

from firmware_sim.bus import BusConfig, CanBus, RxFrame, socketcan_unavailable
from firmware_sim.frames import (
    BUS_NAME,
    Frame,
    Node,
    ResetAction,
    StepDirection,
    StepperFault,
    StepperState,
    database,
    with_e2e,
)
from rtos import Kernel, WallClock

_channels = itertools.count()


class BenchStepper:
    """A minimal stepper driver node: counts commanded steps, stops on a protective stop, resumes on reset."""

    def __init__(self, bus: CanBus) -> None:
        self.position = 0
        self.echo = 0
        self.state = StepperState.IDLE
        self.port = bus.attach(Node.STEPPER, queue=False, on_frame=self.on_frame)
        bus.kernel.call_every(10_000, self.status)  # the DBC's 10 ms cycle

    def on_frame(self, rx: RxFrame) -> None:
        if not rx.valid:
            return
        s = rx.signals
        if rx.frame is Frame.STEPPER_COMMAND and self.state is not StepperState.STOPPED:
            sign = -1 if s["StepDirection"] == StepDirection.NEGATIVE else 1
            self.position += sign * int(s["StepCount"])
            self.echo = int(s["CommandCounter"])
            self.state = StepperState.HOLDING
            self.status()
        elif rx.frame is Frame.PROTECTIVE_STOP and s["StopActive"] == 1:
            self.state = StepperState.STOPPED
            self.status()
        elif rx.frame is Frame.RESET_COMMAND and s["ResetAction"] == ResetAction.CLEAR_STOP:
            self.state = StepperState.HOLDING
            self.status()

    def status(self) -> None:
        self.port.send(Frame.STEPPER_STATUS, {"Position": self.position, "StepperState": self.state,
                                              "StepperFault": StepperFault.NONE, "CommandEcho": self.echo,
                                              "StepsRemaining": 0})


@pytest.fixture(params=["virtual", "socketcan"])
def channel(request) -> tuple[str, str]:
    if request.param == "socketcan":
        reason = socketcan_unavailable("vcan0")
        if reason:
            pytest.skip(reason)
        return "socketcan", "vcan0"
    return "virtual", f"test-tester-{next(_channels)}"


def test_cantools_tester_drives_the_stepper_node(channel):
    interface, name = channel
    kernel = Kernel(WallClock())
    tester_bus = can.Bus(interface=interface, channel=name)
    bus = CanBus(kernel, BusConfig(interface=interface, channel=name, poll_us=500))
    tester = None
    try:
        dut = BenchStepper(bus)
        tester = cantools.tester.Tester("STEPPER", database(), tester_bus, BUS_NAME, decode_choices=False)
        tester.start()  # the tester now plays ARM_CTRL, the force sensors, the coprocessor, the operator

        def step(signals_sent, expect):
            """Send, let the device under test run 30 ms of its time, then expect its answer (bounded wait)."""
            name_sent, values = signals_sent
            tester.send(name_sent, with_e2e(Frame(name_sent), values))  # a bench tool adds the E2E CRC
            for _ in range(20):  # at most 20 x 30 ms of device time
                kernel.run(for_us=30_000)
                got = tester.expect("StepperStatus", expect, timeout=0.05)
                if got is not None:
                    return got
            return None

        got = step(("StepperCommand", {"StepDelay": 2_000, "StepCount": 5, "StepDirection": 0, "CommandCounter": 1}),
                   {"CommandEcho": 1})
        assert got is not None and got["Position"] == 5 and got["StepperState"] == StepperState.HOLDING
        got = step(("StepperCommand", {"StepDelay": 2_000, "StepCount": 2, "StepDirection": 1, "CommandCounter": 2}),
                   {"CommandEcho": 2})
        assert got is not None and got["Position"] == 3
        got = step(("ProtectiveStop", {"StopActive": 1, "StopCause": 1, "StopSource": 3, "StopCounter": 1}),
                   {"StepperState": int(StepperState.STOPPED)})
        assert got is not None and got["Position"] == 3
        # Stopped: a command is ignored until the explicit reset.
        tester.send("StepperCommand", with_e2e(Frame.STEPPER_COMMAND, {"StepDelay": 2_000, "StepCount": 9,
                                                                       "StepDirection": 0, "CommandCounter": 3}))
        got = step(("ResetCommand", {"ResetAction": 1, "ResetCounter": 1}), {"StepperState": int(StepperState.HOLDING)})
        assert got is not None and got["Position"] == 3 and got["CommandEcho"] == 2
        # The tester's simulated nodes reached the bus too (their cyclic frames, read from the wire).
        assert bus.counters.external > 0 and bus.counters.malformed == 0 and bus.counters.e2e_errors == 0
        assert dut.port.counters.tx > 0
    finally:
        if tester is not None:
            tester.stop()
            tester._notifier.stop()  # cantools' Tester has no shutdown of its own; stop its reader thread
        bus.shutdown()
        tester_bus.shutdown()
