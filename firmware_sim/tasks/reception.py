"""CAN reception: the task that empties the controller's RX FIFO into the firmware's view of the world.

**Task ``can_rx``** (event-driven, priority :data:`firmware_sim.tasks.PRIO_RX`): waits on the ARM_CTRL
port's RX queue (filled by the bus at each frame's end of EOF, like a CAN RX interrupt filling a FIFO),
charges ``rx_frame_us`` of CPU per frame, and stores what the frame says in :class:`Readings` with the
frame's reception time. It never raises on a frame: frames the DBC cannot decode were already counted and
dropped by the bus; a frame with a signal outside its DBC range or a failed end-to-end check (a ResetCommand
with a wrong CRC resets nothing) arrives with ``RxFrame.error`` set and is queued in :attr:`Readings.invalid`
for the safety supervisor (its values are not used). Frames the
controller does not expect (a frame the DBC routes to ARM_CTRL that this firmware ignores) are counted.

**Every force sample is kept for the supervisor**, not only the latest: :class:`ForceWindow` latches, per
sensor, the highest and lowest value and the first non-finite one received since the supervisor's last pass,
so a spike shorter than the supervisor's period (one 2 ms sample between two 1 ms passes, or three samples
injected back to back) is judged as surely as a steady force.

**Sequence counters** (``SampleCounter`` of the force frames, ``HeartbeatCounter`` of the watched heartbeats,
``ResetCounter``, the reset's E2E alive counter) are checked per frame: a value that repeats or goes back is a
second sender of that frame (a spoofing or babbling node; the genuine node only counts up) or a replay, and is
queued in :attr:`Readings.counter_faults` for the supervisor (a reset repeating the last one's counter is a
replay and is not applied; any other reset counter is accepted, so that a forged one cannot lock the genuine
operator out); a forward jump
of a sensor's counter is samples lost on the way, counted in :attr:`Readings.samples_lost`.

After storing a force sample or a stepper status it notifies the control task if that task is waiting for
one (``Readings.waiter``): the control loop waits for fresh readings, never polls.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from firmware_sim.bus import NodePort, RxFrame
from firmware_sim.errors import E2EError
from firmware_sim.frames import Frame, Node, NodeState, ResetAction, StepperFault, StepperState, StopCause, info
from rtos import Charge, Kernel, Task
from rtos.stats import Histogram

#: The nodes whose heartbeats the supervisor watches, and the heartbeat frame each sends.
WATCHED_HEARTBEATS: dict[Frame, Node] = {
    Frame.HEARTBEAT_STEPPER: Node.STEPPER,
    Frame.HEARTBEAT_FORCE_TOP: Node.FORCE_TOP,
    Frame.HEARTBEAT_FORCE_BOTTOM: Node.FORCE_BOTTOM,
    Frame.HEARTBEAT_COPROC: Node.COPROC,
}


@dataclass(frozen=True)
class InvalidFrame:
    """A received frame the supervisor must act on (a signal outside its DBC range, a failed end-to-end check,
    a sequence counter out of order), with the stop cause it calls for."""

    time_us: int
    frame: Frame
    sender: Node
    message: str
    cause: StopCause = StopCause.SIGNAL_INVALID


#: A counter that moved back by less than this (modulo its range) is a repeat, not a wrap-around.
_COUNTER_BACK = {Frame.FORCE_TOP: 1 << 15, Frame.FORCE_BOTTOM: 1 << 15}
_COUNTER_SIGNAL = {Frame.FORCE_TOP: ("SampleCounter", 1 << 16), Frame.FORCE_BOTTOM: ("SampleCounter", 1 << 16),
                   Frame.RESET_COMMAND: ("ResetCounter", 1 << 8),
                   **{f: ("HeartbeatCounter", 1 << 8) for f in WATCHED_HEARTBEATS}}


@dataclass(slots=True)
class ForceWindow:
    """Every sample of one cuff sensor received since the supervisor last took the window (:meth:`take`):
    how many, the highest and lowest value with their reception times, and the first non-finite value."""

    count: int = 0
    peak_n: float = -math.inf
    peak_us: int = -1
    low_n: float = math.inf
    low_us: int = -1
    non_finite: tuple[int, float] | None = None

    def add(self, value: float, time_us: int) -> None:
        self.count += 1
        if not math.isfinite(value):
            if self.non_finite is None:
                self.non_finite = (time_us, value)
            return
        if value > self.peak_n:
            self.peak_n, self.peak_us = value, time_us
        if value < self.low_n:
            self.low_n, self.low_us = value, time_us


@dataclass
class Readings:
    """The controller's latest knowledge, each value with the bus time it arrived (µs; −1: never)."""

    force_top_n: float = 0.0
    force_top_us: int = -1
    force_bottom_n: float = 0.0
    force_bottom_us: int = -1
    position: int = 0
    stepper_state: StepperState = StepperState.IDLE
    stepper_fault: StepperFault = StepperFault.NONE
    command_echo: int = -1
    steps_remaining: int = 0
    stepper_us: int = -1
    coproc_latency_us: int = 0
    coproc_spikes: int = 0
    heartbeat_us: dict[Node, int] = field(default_factory=dict)
    node_state: dict[Node, NodeState] = field(default_factory=dict)
    invalid: list[InvalidFrame] = field(default_factory=list)
    counter_faults: list[InvalidFrame] = field(default_factory=list)
    samples_lost: int = 0
    force_windows: dict[Node, ForceWindow] = field(
        default_factory=lambda: {Node.FORCE_TOP: ForceWindow(), Node.FORCE_BOTTOM: ForceWindow()})
    last_counter: dict[Frame, int] = field(default_factory=dict)
    resets: list[tuple[int, ResetAction]] = field(default_factory=list)
    frames: int = 0
    ignored: int = 0
    waiter: Task | None = None  # the control task while it waits for a reading

    def fresh_forces(self, since_us: int) -> bool:
        """Both cuff forces received at or after ``since_us``."""
        return self.force_top_us >= since_us and self.force_bottom_us >= since_us

    def take_window(self, node: Node) -> ForceWindow:
        """The samples of ``node``'s sensor since the last call, and a fresh window for the next ones."""
        window = self.force_windows[node]
        self.force_windows[node] = ForceWindow()
        return window


def _check_counter(readings: Readings, rx: RxFrame) -> bool:
    """A repeated or backward sequence counter is a second sender (or a replay): recorded, returns False; a
    forward jump is frames lost (counted for the sensors; a reset's counter may skip, as resets are rare)."""
    name, modulo = _COUNTER_SIGNAL[rx.frame]
    value = int(rx.signals[name])
    last = readings.last_counter.get(rx.frame)
    if last is None:
        readings.last_counter[rx.frame] = value
        return True
    step = (value - last) % modulo
    if step == 1:
        readings.last_counter[rx.frame] = value
        return True
    # A reset that goes back is accepted (only an exact repeat is a replay): a forged reset with a far counter
    # must not lock the genuine operator out.
    back = step >= modulo - _COUNTER_BACK.get(rx.frame, modulo // 2) and rx.frame is not Frame.RESET_COMMAND
    if step == 0 or back:
        sender = info(rx.frame).sender
        what = ("a replayed reset, or a second sender's: not applied" if rx.frame is Frame.RESET_COMMAND else
                f"a second sender of this frame (the genuine {sender.value} only counts up)")
        readings.counter_faults.append(InvalidFrame(rx.time_us, rx.frame, sender,
                                                    f"{rx.frame.value} {name} {value} after {last}: {what}",
                                                    StopCause.SPOOFED_FRAME))
        if rx.frame is not Frame.RESET_COMMAND:
            readings.last_counter[rx.frame] = value  # follow the stream: one spoof is one fault, not many
        return False
    readings.last_counter[rx.frame] = value
    if rx.frame is not Frame.RESET_COMMAND:
        readings.samples_lost += step - 1
    return True


def store(readings: Readings, rx: RxFrame) -> bool:
    """Record ``rx`` in ``readings``; returns whether a waiting control task should be woken."""
    readings.frames += 1
    if rx.error is not None:
        cause = StopCause.E2E_ERROR if isinstance(rx.error, E2EError) else StopCause.SIGNAL_INVALID
        readings.invalid.append(InvalidFrame(rx.time_us, rx.frame, info(rx.frame).sender, str(rx.error), cause))
        return False
    s: dict[str, Any] = rx.signals
    frame = rx.frame
    t = rx.time_us
    if frame in _COUNTER_SIGNAL and not _check_counter(readings, rx) and frame is Frame.RESET_COMMAND:
        return False  # a replayed reset resets nothing
    if frame is Frame.FORCE_TOP:
        readings.force_top_n, readings.force_top_us = float(s["Force"]), t
        readings.force_windows[Node.FORCE_TOP].add(readings.force_top_n, t)
        return True
    if frame is Frame.FORCE_BOTTOM:
        readings.force_bottom_n, readings.force_bottom_us = float(s["Force"]), t
        readings.force_windows[Node.FORCE_BOTTOM].add(readings.force_bottom_n, t)
        return True
    if frame is Frame.STEPPER_STATUS:
        readings.position = int(s["Position"])
        readings.stepper_state = StepperState(int(s["StepperState"]))
        readings.stepper_fault = StepperFault(int(s["StepperFault"]))
        readings.command_echo = int(s["CommandEcho"])
        readings.steps_remaining = int(s["StepsRemaining"])
        readings.stepper_us = t
        return True
    node = WATCHED_HEARTBEATS.get(frame)
    if node is not None:
        readings.heartbeat_us[node] = t
        readings.node_state[node] = NodeState(int(s["NodeState"]))
        return False
    if frame is Frame.COPROC_STATUS:
        readings.coproc_latency_us, readings.coproc_spikes = int(s["InferenceLatency"]), int(s["Spikes"])
        return False
    if frame is Frame.RESET_COMMAND:
        readings.resets.append((t, ResetAction(int(s["ResetAction"]))))
        return False
    readings.ignored += 1
    return False


def reception_task(kernel: Kernel, port: NodePort, readings: Readings, cost_us: int, response: Histogram) -> Iterator[Any]:
    """The ``can_rx`` task body (see the module docstring); ``response`` gets each frame's end of EOF → stored, µs."""
    assert port.rx is not None
    get = port.rx.get()
    charge = Charge(cost_us)
    while True:
        rx = yield get
        yield charge
        if store(readings, rx) and readings.waiter is not None:
            kernel.notify(readings.waiter)
        response.add(kernel.now - rx.time_us)
