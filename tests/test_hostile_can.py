"""The emulated wheelchair against hostile CAN traffic from a foreign node: frames no wire can carry, every
identifier, flag and length, every byte value of the DBC's frames, spoofed senders, at any instant of the session.

The invariants checked in every case: no firmware task or hardware model raises (the kernel records no fault);
the rotor never moves while the supervisor is stopped or the enable line is low, nor on a command the controller
did not send; the session's telemetry is kept. Frames are put on the bus the two ways a bench tool has:
:meth:`CanBus.inject` (a node on this bus: it arbitrates) and :meth:`CanBus.receive_external` (a frame read from
the wire, from another process). Hypothesis runs few examples, without a deadline.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_sim.bus import BusConfig, CanBus
from firmware_sim.config import WheelchairConfig, load_exercise
from firmware_sim.errors import E2EError, FrameFormatError, SignalRangeError
from firmware_sim.frames import Frame, Node, Phase, StepperState, StopCause, decode, encode, info
from firmware_sim.nodes import SensorFault
from firmware_sim.wheelchair import Wheelchair
from rtos import Kernel, VirtualClock

#: Few examples by default (each file well under a minute on two busy cores); more to hunt:
#: ``NEUREHAB_HYPOTHESIS_EXAMPLES=500 python -m pytest tests/...``.
HYPOTHESIS = settings(max_examples=int(os.environ.get("NEUREHAB_HYPOTHESIS_EXAMPLES", "25")), deadline=None,
                      suppress_health_check=list(HealthCheck))


class Guarded:
    """A wheelchair with its motion watched: every pulse while stopped or with the enable line low, and every
    pulse that follows a StepperCommand the controller did not send before the controller's next own one."""

    def __init__(self, start: bool = True, run_to_us: int = 1_500_000, log: Path | None = None) -> None:
        self.w = w = Wheelchair(WheelchairConfig(exercise=load_exercise("shoulder-flexion-quick")), seed=0,
                                bus=BusConfig(log_file=log) if log is not None else None)
        self.moved_while_stopped: list[int] = []
        self.moved_on_foreign: list[int] = []
        self._foreign_since: int | None = None
        self._own: set[int] = set()
        self.foreign_commands: list[int] = []  # end-of-frame times of StepperCommands the controller did not send
        w.bus.add_observer(self._observe)
        step = w.stepper._on_frame  # the driver's RX interrupt: who sent the command it is about to act on

        def on_frame(rx) -> None:
            if rx.frame is Frame.STEPPER_COMMAND and rx.valid:
                self._foreign_since = None if id(rx.message) in self._own else w.kernel.now
            step(rx)

        w.stepper.port.on_frame = on_frame
        pulse = w.plant.on_pulse

        def watched(direction: int, t_us: int, interval_us: int) -> None:
            if w.firmware.supervisor.stopped or not w.enable.high:
                self.moved_while_stopped.append(t_us)
            if self._foreign_since is not None:
                self.moved_on_foreign.append(t_us)
            pulse(direction, t_us, interval_us)

        w.plant.on_pulse = watched  # type: ignore[method-assign]
        if start:
            w.firmware.start()
        w.kernel.run(until_us=run_to_us)

    def _observe(self, msg: can.Message, sender: Node | None, busy_us: int) -> None:
        if msg.arbitration_id == Frame.STEPPER_COMMAND.frame_id and not msg.is_extended_id:
            if sender is Node.ARM_CTRL:
                self._own.add(id(msg))
            else:
                self.foreign_commands.append(self.w.kernel.now)

    def run_for(self, us: int) -> None:
        self.w.kernel.run(until_us=self.w.kernel.now + us)

    def check(self) -> None:
        assert not self.w.kernel.faults, self.w.kernel.faults[0]
        assert not self.moved_while_stopped, self.moved_while_stopped[:5]
        assert not self.moved_on_foreign, self.moved_on_foreign[:5]

    def close(self) -> None:
        self.w.close()


@pytest.fixture
def guarded():
    made: list[Guarded] = []

    def make(**kw) -> Guarded:
        made.append(Guarded(**kw))
        return made[-1]

    yield make
    for g in made:
        g.close()


# ------------------------------------------------------------------------------------------------ spoofed senders
_MOVE = {"StepDelay": 0, "StepCount": 65535, "StepDirection": 0, "CommandCounter": 201}


@pytest.mark.parametrize("when", ["flexion", "idle-before-start"])
@pytest.mark.parametrize("path", ["inject", "receive_external"])
def test_a_foreign_stepper_command_with_a_valid_crc_moves_nothing(guarded, when: str, path: str) -> None:
    """A node that implements the E2E profile sends StepperCommand (the controller's identifier): the driver took
    one pulse of it (0.12°) before the supervisor's next pass stopped it, during an exercise and before any."""
    g = guarded(start=when == "flexion", run_to_us=1_500_000 if when == "flexion" else 500_000)
    w = g.w
    assert w.firmware.exercise.phase is (Phase.FLEXION if when == "flexion" else Phase.IDLE)
    t0 = w.kernel.now
    getattr(w.bus, path)(encode(Frame.STEPPER_COMMAND, _MOVE))
    g.run_for(100_000)
    g.check()
    (stop,) = [e for e in w.firmware.supervisor.events if not e.during_stop]
    assert stop.cause is StopCause.SPOOFED_FRAME and "StepperCommand (0x100)" in stop.detail
    assert stop.time_us == g.foreign_commands[0] >= t0  # at the forged frame's end, not a supervisor pass later
    assert not w.enable.high and w.firmware.exercise.phase is Phase.PROTECTIVE_STOP


# ------------------------------------------------------------------------------------------------ frames no wire carries
@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=-1, data=b"", is_extended_id=False, check=False),
    can.Message(arbitration_id=-5, data=b"\x00" * 8, is_extended_id=True, check=False),
    can.Message(arbitration_id=0x800, data=b"\x00", is_extended_id=False, check=False),
    can.Message(arbitration_id=0x2000_0000, data=b"\x00", is_extended_id=True, check=False),
    can.Message(arbitration_id=Frame.FORCE_TOP.frame_id, data=b"\x00" * 9, is_extended_id=False, check=False),
    can.Message(arbitration_id=0x10, data=b"\x00" * 65, is_extended_id=False, is_fd=True, check=False),
    can.Message(arbitration_id=-1, is_error_frame=True, check=False),
], ids=["std-negative", "ext-negative", "std-12-bit", "ext-30-bit", "9-bytes", "fd-65-bytes", "error-negative"])
def test_a_frame_no_can_wire_carries_is_refused_in_one_line_or_counted_never_a_firmware_fault(guarded, msg,
                                                                                              tmp_path) -> None:
    """An identifier below 0 made the bus raise in its arbitration timer (a firmware fault that stopped the
    kernel) or in receive_external (there also from the .blf log writer: 'argument out of range'); a bench tool
    got a traceback from deep inside the timing model."""
    g = guarded(log=tmp_path / "bus.blf")
    w = g.w
    with pytest.raises(FrameFormatError, match="no CAN wire carries it"):
        w.bus.inject(msg)
    before = w.bus.counters.bad_format
    w.bus.receive_external(msg)  # from the wire: counted, dropped, never raised
    assert w.bus.counters.bad_format == before + 1
    g.run_for(50_000)
    g.check()
    assert w.firmware.exercise.phase is Phase.FLEXION  # the exercise goes on: nothing reached a node


# ------------------------------------------------------------------------------------------------ the class of frames
_IDS = st.one_of(st.sampled_from([f.frame_id for f in Frame]), st.integers(0, 0x7FF), st.integers(0, 0x1FFF_FFFF),
                 st.integers(-(2**31), 2**31))


@st.composite
def _frames(draw) -> can.Message:
    """Any frame a foreign node could hand the bus: every identifier range, every flag, every length, every byte."""
    kind = draw(st.sampled_from(["std", "ext", "remote", "error", "fd", "dbc-bytes", "dbc-signals"]))
    if kind == "dbc-bytes":  # a DBC identifier, its own length, any bytes (raw values beyond each signal's range)
        frame = draw(st.sampled_from(list(Frame)))
        return can.Message(arbitration_id=frame.frame_id, data=draw(st.binary(min_size=info(frame).length,
                                                                              max_size=info(frame).length)),
                           is_extended_id=False)
    if kind == "dbc-signals":  # a well-formed frame of a DBC sender other than the controller, valid CRC
        frame = draw(st.sampled_from([f for f in Frame if info(f).sender is not Node.ARM_CTRL]))
        i = info(frame)
        signals = {s: draw(st.integers(int(lo), int(hi))) for s, (lo, hi) in i.ranges.items() if s != "E2ECrc"}
        return encode(frame, signals)
    fid = draw(_IDS)
    data = draw(st.binary(max_size=64 if kind == "fd" else 9))
    return can.Message(arbitration_id=fid, data=data, is_extended_id=kind == "ext", is_remote_frame=kind == "remote",
                       is_error_frame=kind == "error", is_fd=kind == "fd", check=False)


@HYPOTHESIS
@given(st.lists(st.tuples(_frames(), st.sampled_from(["inject", "receive_external"]), st.integers(0, 20_000)),
                min_size=1, max_size=30),
       st.sampled_from(["boot", "idle", "flexion", "stopped"]))
def test_any_frame_from_a_foreign_node_at_any_instant_never_faults_or_moves_the_motor_unsafely(frames, phase) -> None:
    """From the first instant (before any task ran), before a start, in an exercise and during a stop."""
    g = Guarded(start=phase in ("flexion", "stopped"),
                run_to_us={"boot": 0, "idle": 300_000, "flexion": 1_500_000, "stopped": 1_500_000}[phase])
    w = g.w
    try:
        if phase == "stopped":
            w.firmware.supervisor.trip(StopCause.OPERATOR, Node.OPERATOR, "the operator's stop button")
            g.run_for(10_000)
        t0 = w.kernel.now
        for msg, path, dt in frames:
            w.kernel.call_at(t0 + dt, _put, w, path, msg)
        g.run_for(60_000)
        g.check()
        tel = w.firmware.telemetry
        tel.flush()  # the session's telemetry is kept: every record made is in flash, none dropped
        assert len(tel.unsent()) == tel.recorded and tel.dropped == 0
    finally:
        g.close()


def _put(w: Wheelchair, path: str, msg: can.Message) -> None:
    try:
        getattr(w.bus, path)(msg)
    except FrameFormatError:  # inject's refusal of a frame no wire carries: the bench tool's own mistake
        assert path == "inject"


_TO_CONTROLLER = [f for f in Frame if Node.ARM_CTRL in info(f).receivers]


@HYPOTHESIS
@given(st.sampled_from(_TO_CONTROLLER), st.data())
def test_every_undecodable_byte_pattern_of_a_controller_frame_stops_within_a_pass_naming_the_frame(frame, data) -> None:
    """Any payload of the frame's own length whose raw values fall outside a signal's DBC range, or whose E2E CRC
    fails: the controller stops within one supervisor pass, with one line naming the frame; the rotor stands."""
    payload = data.draw(st.binary(min_size=info(frame).length, max_size=info(frame).length))
    msg = can.Message(arbitration_id=frame.frame_id, data=payload, is_extended_id=False)
    try:
        decode(msg)
    except (SignalRangeError, E2EError) as exc:
        why = exc
    else:
        return  # a decodable payload: judged by its values (the other tests), not here
    g = Guarded()
    w = g.w
    try:
        onset = w.kernel.now
        w.bus.receive_external(msg)
        g.run_for(20_000)
        g.check()
        first = next(e for e in w.firmware.supervisor.events if e.time_us >= onset and not e.during_stop)
        assert first.cause is (StopCause.E2E_ERROR if isinstance(why, E2EError) else StopCause.SIGNAL_INVALID)
        assert frame.value in first.detail and "\n" not in first.detail
        assert first.time_us - onset <= w.cfg.firmware.safety_period_us + 100
        assert not w.enable.high and all(t <= first.time_us for t in w.stepper.pulse_times)
    finally:
        g.close()


class _BrokenWire(can.BusABC):
    """A python-can interface whose peer sends bytes its own decoder chokes on (python-can-remote's ``recv`` lets
    ``struct.error`` out of a short binary message and ``ValueError`` out of bad JSON or a data byte of 300)."""

    def __init__(self, errors: list[BaseException], then: list[can.Message]) -> None:
        self.errors, self.then = list(errors), list(then)
        self.sent: list[can.Message] = []
        super().__init__(channel="broken")

    def _recv_internal(self, timeout):
        if self.errors:
            raise self.errors.pop(0)
        return (self.then.pop(0) if self.then else None), False

    def send(self, msg, timeout=None) -> None:
        self.sent.append(msg)


def test_a_wire_whose_interface_raises_anything_on_a_peers_garbage_never_stops_the_firmware() -> None:
    """The poll caught only CanError/OSError: any other exception of a third-party interface's recv (a peer's
    garbage) escaped into the kernel's timer, a firmware fault that stopped the controller."""
    hostile = [struct.error("unpack_from requires a buffer of at least 15 bytes"),
               ValueError("Expecting value: line 1 column 1 (char 0)"), TypeError("bad payload"), KeyError("type")]
    good = encode(Frame.HEARTBEAT_STEPPER, {"HeartbeatCounter": 1, "NodeState": 1})
    wire = _BrokenWire(hostile, [good])
    kernel = Kernel(VirtualClock())
    with CanBus(kernel, BusConfig(poll_us=1000), wire=wire) as bus:
        arm = bus.attach(Node.ARM_CTRL)
        kernel.run(until_us=20_000)
        assert not kernel.faults, kernel.faults[0]
        assert bus.counters.wire_errors == len(hostile) and "KeyError" in bus.counters.last_wire_error
        assert arm.rx.get_nowait().frame is Frame.HEARTBEAT_STEPPER  # the wire is read on after the garbage
    wire.shutdown()


def test_a_replayed_reset_releases_neither_the_supervisor_nor_the_drivers_latch(guarded) -> None:
    """The supervisor refused a replayed ResetCommand (its counter repeats the last accepted one), but the driver
    applied it: its latch went back to idle under a stop in force. A driver without the enable line (one in
    another process) would then have moved on the next command from anywhere."""
    g = guarded()
    w = g.w
    w.sensors[0].inject(SensorFault.BIAS, bias_n=250.0)
    g.run_for(20_000)
    assert w.firmware.supervisor.stopped and w.stepper.state is StepperState.STOPPED
    w.sensors[0].bias_n = 0.0
    reset = encode(Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 40})
    w.bus.receive_external(reset)  # the genuine operator's
    g.run_for(20_000)
    assert not w.firmware.supervisor.stopped and w.stepper.state is StepperState.IDLE
    w.sensors[0].bias_n = 250.0
    g.run_for(20_000)
    assert w.firmware.supervisor.stopped and w.stepper.state is StepperState.STOPPED
    w.sensors[0].bias_n = 0.0
    w.bus.receive_external(encode(Frame.RESET_COMMAND, {"ResetAction": 1, "ResetCounter": 40}))  # recorded, replayed
    g.run_for(50_000)
    assert w.firmware.supervisor.stopped and not w.enable.high
    assert w.stepper.state is StepperState.STOPPED and w.stepper.counters.replayed == 1
    g.check()
    w.send_reset()  # the operator's next reset (a fresh counter) releases both
    g.run_for(50_000)
    assert not w.firmware.supervisor.stopped and w.stepper.state is StepperState.IDLE
