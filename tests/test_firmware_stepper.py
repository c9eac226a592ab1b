"""The stepper driver node: pulse timing rule, holds, protective stop, faults — against hand computation."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from firmware_sim.bus import CanBus
from firmware_sim.config import StepperNodeConfig
from firmware_sim.enable_line import EnableLine
from firmware_sim.frames import Frame, Node, ResetAction, StepDirection, StepperFault, StepperState, decode, encode
from firmware_sim.nodes.stepper import DriverFault, StepperNode
from firmware_sim.plant import EnvKind, Plant
from rtos import Kernel, VirtualClock


RIGS: list["Rig"] = []


@pytest.fixture(autouse=True)
def _close_rigs():
    yield
    while RIGS:
        RIGS.pop().bus.shutdown()


class Rig:
    """A kernel, a bus, the driver on a kinematic plant, and the controller's port to command it."""

    def __init__(self, cfg: StepperNodeConfig = StepperNodeConfig(), enable: EnableLine | None = None) -> None:
        self.kernel = Kernel(VirtualClock())
        self.bus = CanBus(self.kernel)
        self.plant = Plant(EnvKind.KINEMATIC)
        self.driver = StepperNode(self.kernel, self.bus, self.plant, cfg, enable=enable)
        self.arm = self.bus.attach(Node.ARM_CTRL, queue=False)
        self.operator = self.bus.attach(Node.OPERATOR, queue=False)
        self.frames: list[tuple[int, Frame, dict]] = []
        self.bus.add_listener(self._log)
        self.counter = 0
        self.intervals: list[int] = []
        orig = self.plant.on_pulse

        def spy(direction: int, t_us: int, interval_us: int) -> None:
            self.intervals.append(interval_us)
            orig(direction, t_us, interval_us)

        self.plant.on_pulse = spy  # type: ignore[method-assign]
        RIGS.append(self)

    def _log(self, msg: can.Message) -> None:
        frame, signals = decode(msg, check_range=False)
        self.frames.append((round(msg.timestamp * 1e6), frame, signals))

    def command(self, count: int, delay: int, direction: StepDirection = StepDirection.POSITIVE) -> None:
        self.counter += 1
        self.arm.send(Frame.STEPPER_COMMAND, {"StepDelay": delay, "StepCount": count, "StepDirection": int(direction),
                                              "CommandCounter": self.counter})

    def received(self, frame: Frame) -> list[int]:
        return [t for t, f, _ in self.frames if f is frame]

    def statuses(self) -> Iterator[tuple[int, dict]]:
        return ((t, s) for t, f, s in self.frames if f is Frame.STEPPER_STATUS)

    def run(self, until_us: int) -> None:
        self.kernel.run(until_us=until_us)


def test_first_pulse_from_standstill_comes_one_delay_after_the_command() -> None:
    rig = Rig()
    rig.command(1, 5000)
    rig.run(20_000)
    (t_rx,) = rig.received(Frame.STEPPER_COMMAND)
    assert rig.driver.pulse_times == [t_rx + 5000]
    assert rig.intervals == [5000]
    assert rig.plant.position == 1
    done = [s for _, s in rig.statuses() if s["CommandEcho"] == 1 and s["StepsRemaining"] == 0]
    assert done and done[0]["StepperState"] == StepperState.IDLE and done[0]["Position"] == 1


def test_a_command_in_time_keeps_the_rhythm_of_the_previous_pulse() -> None:
    rig = Rig()
    rig.command(1, 5000)
    rig.run(5_500)  # the first pulse has happened; the next command arrives well within its delay
    first = rig.driver.pulse_times[0]
    rig.command(1, 4000)
    rig.run(20_000)
    assert rig.driver.pulse_times == [first, first + 4000]
    assert rig.intervals == [5000, 4000]


def test_a_late_command_starts_again_from_standstill() -> None:
    rig = Rig()
    rig.command(1, 3000)
    rig.run(12_000)  # 9 ms after the pulse: later than the next delay of 2 ms
    rig.command(1, 2000)
    rig.run(30_000)
    t_rx = rig.received(Frame.STEPPER_COMMAND)[1]
    assert rig.driver.pulse_times[1] == t_rx + 2000


def test_multi_pulse_moves_hold_and_direction() -> None:
    rig = Rig()
    rig.command(3, 2500)
    rig.run(30_000)
    t0 = rig.received(Frame.STEPPER_COMMAND)[0]
    assert rig.driver.pulse_times == [t0 + 2500, t0 + 5000, t0 + 7500]
    rig.command(0, 10_000)  # hold: no pulse, HOLDING then IDLE
    rig.run(35_000)
    assert rig.driver.state is StepperState.HOLDING
    rig.run(60_000)
    assert rig.driver.state is StepperState.IDLE and len(rig.driver.pulse_times) == 3
    rig.command(2, 1000, StepDirection.NEGATIVE)
    rig.run(80_000)
    assert rig.plant.position == 1


def test_min_interval_is_enforced() -> None:
    rig = Rig(StepperNodeConfig(min_interval_us=800))
    rig.command(2, 100)
    rig.run(10_000)
    t0 = rig.received(Frame.STEPPER_COMMAND)[0]
    assert rig.driver.pulse_times == [t0 + 800, t0 + 1600]
    assert rig.driver.counters.clipped == 1


def _stop(rig: Rig, active: int) -> None:
    port = rig.bus.port(Node.ARM_CTRL)
    port.send(Frame.PROTECTIVE_STOP, {"StopActive": active, "StopCause": 1 if active else 0, "StopSource": 0,
                                      "StopCounter": 1})


def test_protective_stop_cancels_the_pulse_train_and_refuses_commands_until_cleared() -> None:
    rig = Rig()
    rig.command(100, 2000)
    rig.run(11_000)
    moved = rig.plant.position
    _stop(rig, 1)
    rig.run(12_000)
    t_stop = rig.received(Frame.PROTECTIVE_STOP)[0]
    assert all(t <= t_stop for t in rig.driver.pulse_times)
    assert rig.driver.state is StepperState.STOPPED
    rig.command(5, 2000)
    rig.run(100_000)
    assert rig.plant.position == moved and rig.driver.counters.refused == 1
    _reset(rig, ResetAction.CLEAR_STOP)
    rig.run(101_000)
    assert rig.driver.state is StepperState.IDLE
    rig.command(1, 2000)
    rig.run(110_000)
    assert rig.plant.position == moved + 1


def _reset(rig: Rig, action: ResetAction) -> None:
    rig.operator.send(Frame.RESET_COMMAND, {"ResetAction": int(action), "ResetCounter": 1})


def test_hazard_spoofed_release_a_stop_active_0_frame_never_releases_the_latch() -> None:
    """Hazard "spoofed release": only the ResetCommand ends the driver's stop, not any StopActive 0 frame."""
    rig = Rig()
    _stop(rig, 1)
    rig.run(5_000)
    assert rig.driver.state is StepperState.STOPPED
    _stop(rig, 0)  # from the controller's own port: it is a report, not a release
    forged = can.Message(arbitration_id=Frame.PROTECTIVE_STOP.frame_id, data=b"\x00\x00\x00\x07\x00",
                         is_extended_id=False)
    rig.bus.inject(forged)  # from a bench tool / attacker without the E2E profile (its CRC fails)
    rig.bus.inject(encode(Frame.PROTECTIVE_STOP, {"StopActive": 0, "StopCause": 0, "StopSource": 0,
                                                  "StopCounter": 7}))  # and one with it
    rig.run(10_000)
    rig.command(50, 1000)
    rig.run(200_000)
    assert rig.driver.state is StepperState.STOPPED and rig.plant.position == 0 and not rig.driver.pulse_times
    assert rig.driver.counters.refused == 1 and rig.driver.counters.invalid == 1 and rig.bus.counters.e2e_errors == 1


def test_hazard_runaway_motion_the_enable_line_gates_every_pulse_whatever_the_bus_says() -> None:
    """Hazard "runaway motion": with the enable line low the driver issues no pulse; its drop cancels a train."""
    line = EnableLine()
    rig = Rig(enable=line)
    rig.command(100, 1000)
    rig.run(10_500)
    moved = rig.plant.position
    assert moved == 10
    line.drop(rig.kernel.now)  # no frame: the wire alone
    t_drop = rig.kernel.now
    rig.run(20_000)
    assert rig.driver.state is StepperState.STOPPED and all(t <= t_drop for t in rig.driver.pulse_times)
    _reset(rig, ResetAction.CLEAR_STOP)  # a reset on the bus while the line is still low moves nothing either
    rig.run(30_000)
    rig.command(5, 1000)
    rig.run(60_000)
    assert rig.plant.position == moved and rig.driver.counters.refused == 1
    line.raise_()
    rig.command(5, 1000)
    rig.run(100_000)
    assert rig.plant.position == moved + 5


@pytest.mark.parametrize("fault, expected", [(DriverFault.STALL, StepperFault.STALL),
                                             (DriverFault.MISSED_STEPS, StepperFault.MISSED_STEP)])
def test_faults_are_reported_and_the_rotor_does_not_move(fault: DriverFault, expected: StepperFault) -> None:
    rig = Rig()
    rig.command(1, 2000)
    rig.run(5_000)
    rig.driver.inject(fault)
    rig.command(3, 2000)
    rig.run(30_000)
    faults = [s["StepperFault"] for _, s in rig.statuses()]
    assert int(expected) in faults
    if fault is DriverFault.STALL:
        assert rig.plant.position == 1 and rig.driver.state is StepperState.FAULT
        assert rig.driver.counters.pulses == 2  # the train stops at the stall
    else:
        assert rig.plant.position == 3  # one of three pulses lost
        assert rig.driver.counters.lost == 1


def test_heartbeat_and_periodic_status_stop_when_silent() -> None:
    rig = Rig()
    rig.run(500_000)
    beats = len(rig.received(Frame.HEARTBEAT_STEPPER))
    assert beats == 5  # every 100 ms from 50 ms
    rig.driver.inject(DriverFault.SILENT)
    rig.run(1_000_000)
    assert len(rig.received(Frame.HEARTBEAT_STEPPER)) == beats


def test_a_command_repeating_the_last_accepted_counter_is_a_replay_and_is_not_executed() -> None:
    rig = Rig()
    rig.command(2, 1000)
    rig.run(10_000)
    again = encode(Frame.STEPPER_COMMAND, {"StepDelay": 1000, "StepCount": 2, "StepDirection": 0,
                                           "CommandCounter": rig.counter})
    rig.bus.inject(again)
    rig.run(20_000)
    assert rig.plant.position == 2 and rig.driver.counters.replayed == 1
    rig.command(3, 1000)  # the next counter moves it
    rig.run(40_000)
    assert rig.plant.position == 5
