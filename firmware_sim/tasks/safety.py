"""The safety supervisor: protective stops, independent of the learned policy.

**Task ``safety``** (periodic, ``safety_period_us``, the highest priority, ``safety_check_us`` of CPU a
pass). Each pass checks, in this order, on readings newer than the last reset:

1. **every** cuff force sample received since the last pass (:class:`~firmware_sim.tasks.reception.ForceWindow`:
   its extremes, so a spike between two passes is not missed): a value that no cuff sensor can report — not
   finite, below ``force_min_n`` (the load cells measure compression only: the ADC clips at 0 N) or above the
   sensor's full scale — → ``signal_invalid`` naming the value; the highest above ``force_limit_n`` →
   ``force_limit`` (source: that sensor);
2. the stepper driver reporting a stall / missed step / driver error → ``stepper_stall`` / ``missed_step`` /
   ``internal_fault`` (source STEPPER);
3. a received frame with a signal outside its DBC range (a NaN cannot travel in an integer signal; a
   sensor or node that sends garbage shows up here) → ``signal_invalid``, or one that fails its end-to-end
   check (:data:`firmware_sim.frames.E2E_FRAMES`: a corrupted or forged stop, reset or command) →
   ``e2e_error`` (source: the frame's DBC sender);
4. a sequence counter that repeats or goes back (a second sender of a sensor's or node's frame) →
   ``spoofed_frame`` (source: the node whose frame was copied);
5. the bus monitor's alarms (:mod:`firmware_sim.bus_monitor`): a flood or babbling identifier → ``bus_flood``,
   a frame with one of this controller's own identifiers that it did not send → ``spoofed_frame`` (a
   StepperCommand, :data:`MOTION_FRAMES`, trips at once, at that frame's end in the CAN interrupt: the driver
   received it at the same instant and must not take a pulse of it), error
   frames above their budget → ``bus_error``; and this controller's own CAN interface error-passive or
   bus-off (its TEC / REC, :mod:`firmware_sim.bus_errors`) → ``bus_error``;
6. a cuff sensor whose newest sample is older than ``sensor_deadline_us`` (counted from the last reset or boot)
   → ``sensor_deadline``, in every phase (a hung ADC whose heartbeat goes on; the control loop also waits for
   fresh samples during flexion);
7. a watched node (stepper, both sensors, coprocessor) whose last heartbeat is older than
   ``heartbeat_timeout_us`` (counted from boot for a node never heard) → ``heartbeat_lost``.

The control loop trips the supervisor directly (:meth:`Supervisor.trip`, same CPU, no wait) when a fresh
force sample is late (``sensor_deadline``), an inference is late (``coproc_deadline``), or the observation or
the action is NaN / out of range (``signal_invalid``, source COPROC for the action).

A **trip** (the first cause wins): the supervisor drops the drive's hard-wired **enable line** at once
(:mod:`firmware_sim.enable_line`: the driver cannot pulse while it is low, whatever the bus carries), then
sends **ProtectiveStop** (``StopActive`` 1, cause, source, counter) — the highest-priority DBC frame, which makes
a driver without the line cancel its pulse train too and tells every node; the control loop stops issuing
commands at once; the exercise state machine enters ``protective_stop``; a :class:`StopEvent` records the
time, cause, source, detail, phase and position. Motion therefore ends at the trip instant with the line, and
within one supervisor period plus two frame times of the condition arising by the frame alone.

**While stopped** the supervisor goes on watching, and records each new kind of fault once per stop
(:attr:`StopEvent.during_stop`): the bus monitor's alarms, invalid frames (a forged reset among them) and
counter faults; the ProtectiveStop frame not on the bus
``stop_frame_deadline_us`` after the trip (a blocked bus: ``stop_not_sent`` — the line has stopped the motor
anyway); and **motion while stopped** (``motion_while_stopped``, which also puts the exercise in ``fault``):
once the driver has reported a standstill (a StepperStatus in state ``stopped`` / ``fault``), any later status
with another position or the state ``moving``; if it never reports one — a driver that obeys the line or the
frame reports ``stopped`` at once —, for a driver wired to the enable line (:attr:`EnableLine.wired`: it cannot
move at all once the line is low) a status received more than ``stop_frame_deadline_us`` after the trip in the
state ``moving`` or at another position than the one known at the trip (a welded power stage finishing the move
in progress: 17 steps of the extension, or the KENV step in flight, went unrecorded before), and for any driver a
position that changes between two statuses received more than ``motion_settle_us`` after the trip (unless a bus
flood has been seen since the trip: a flooded bus delivers old statuses late).

**Recovery only by an explicit reset**: a ResetCommand (``clear_stop``, ``clear_fault`` or ``reboot``) from
the operator clears the stop: the enable line is raised again and ProtectiveStop with ``StopActive`` 0 is sent
(for the record: no driver leaves its stop on that frame, only on the ResetCommand itself); readings older
than the reset are then ignored, so a condition that persists trips again as soon as it is reported anew.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from firmware_sim.bus import NodePort
from firmware_sim.bus_errors import ErrorState
from firmware_sim.bus_monitor import BusAlarm, BusMonitor
from firmware_sim.config import FirmwareConfig, SafetyConfig
from firmware_sim.enable_line import EnableLine
from firmware_sim.frames import Frame, Node, NodeNumber, Phase, ResetAction, StepperFault, StepperState, StopCause
from firmware_sim.tasks.reception import WATCHED_HEARTBEATS, ForceWindow, Readings
from rtos import Kernel

_TOP, _BOTTOM = Node.FORCE_TOP, Node.FORCE_BOTTOM  # an enum member read goes through its metaclass: ~6× a global's
_CUFF_SENSORS = ((_TOP, "top"), (_BOTTOM, "bottom"))
_WATCHED_NODES = tuple(WATCHED_HEARTBEATS.values())

#: Frames that move the motor: one on the bus that the controller did not send stops the motion at its frame end.
MOTION_FRAMES = frozenset({Frame.STEPPER_COMMAND})

_DRIVER_FAULT_CAUSE = {
    StepperFault.STALL: StopCause.STEPPER_STALL,
    StepperFault.MISSED_STEP: StopCause.MISSED_STEP,
    StepperFault.DRIVER_ERROR: StopCause.INTERNAL_FAULT,
}


@dataclass(frozen=True)
class StopEvent:
    """One protective stop (or its clearing, ``cause`` NONE and ``detail`` saying which reset)."""

    time_us: int
    cause: StopCause
    source: Node | None
    detail: str
    phase: Phase
    position: int
    during_stop: bool = False  # a fault seen while a stop was already in force (recorded, not a new stop)

    def as_dict(self) -> dict[str, object]:
        return {"time_us": self.time_us, "cause": self.cause.name.lower(),
                "source": None if self.source is None else self.source.value, "detail": self.detail,
                "phase": self.phase.name.lower(), "position": self.position, "during_stop": self.during_stop}


class Supervisor:
    """The supervisor's state and rules; :meth:`check` is the periodic task's body."""

    def __init__(self, kernel: Kernel, port: NodePort, readings: Readings, safety: SafetyConfig,
                 firmware: FirmwareConfig, phase: Callable[[], Phase], *, force_full_scale_n: float = math.inf,
                 enable: EnableLine | None = None, monitor: BusMonitor | None = None) -> None:
        self.kernel = kernel
        self.port = port
        self.readings = readings
        self.cfg = safety
        self.fw = firmware
        self.phase = phase
        self.stopped = False
        self.cause = StopCause.NONE
        self.events: list[StopEvent] = []
        self.counter = 0
        self.reset_at = kernel.now  # readings before this are ignored (boot, then each reset)
        self.boot_us = kernel.now
        self.on_trip: list[Callable[[StopEvent], None]] = []
        self.on_clear: list[Callable[[], None]] = []
        self.on_motion: list[Callable[[StopEvent], None]] = []
        self.force_full_scale_n = force_full_scale_n
        self.enable = enable if enable is not None else EnableLine()
        self.monitor = monitor
        self._invalid_seen = 0
        self._counter_seen = 0
        self._alarms_seen = 0
        self._trip_us = 0
        self._recorded: set[StopCause] = set()  # faults recorded during the stop in force
        self._stop_frame_ok = True
        self._standstill: int | None = None  # the position the driver reported standing still at
        self._settled_status: tuple[int, int] | None = None  # (time, position) of the last late status
        self._status_seen_us = -1
        self._trip_position = 0
        self._alarms_at_trip = 0
        self._bus_off_seen = False
        if monitor is not None:
            monitor.on_alarm.append(self._alarm_now)

    def trip(self, cause: StopCause, source: Node | None, detail: str) -> bool:
        """Start a protective stop now (returns False if one is already in force)."""
        if self.stopped:
            return False
        now = self.kernel.now
        self.enable.drop(now)  # the hard-wired line first: no frame can delay or undo it
        self.stopped = True
        self.cause = cause
        self._trip_us = now
        self._recorded = {cause}
        self._standstill = None
        self._settled_status = None
        self._status_seen_us = self.readings.stepper_us
        self._trip_position = self.readings.position  # the last position the driver reported before the stop
        self._alarms_at_trip = len(self.monitor.alarms) if self.monitor is not None else 0
        self.counter = (self.counter + 1) & 0xFF
        self._stop_frame_ok = self.port.send(Frame.PROTECTIVE_STOP, {
            "StopActive": 1, "StopCause": int(cause),
            "StopSource": int(NodeNumber[source.name]) if source is not None else 0, "StopCounter": self.counter,
        })
        event = StopEvent(now, cause, source, detail, self.phase(), self.readings.position)
        self.events.append(event)
        for fn in self.on_trip:
            fn(event)
        if not self._stop_frame_ok:
            self._record(StopCause.STOP_NOT_SENT, Node.ARM_CTRL, "the ProtectiveStop frame could not be queued (the "
                         "controller's transmit mailboxes are full); the enable line has stopped the motor")
        return True

    def _record(self, cause: StopCause, source: Node | None, detail: str) -> StopEvent | None:
        """A fault seen during the stop in force: recorded once per cause (returns None when already recorded)."""
        if cause in self._recorded:
            return None
        self._recorded.add(cause)
        event = StopEvent(self.kernel.now, cause, source, detail, self.phase(), self.readings.position, during_stop=True)
        self.events.append(event)
        return event

    def clear(self, action: ResetAction) -> None:
        """An explicit reset: end the stop in force (if any) and ignore readings older than now."""
        self.reset_at = self.kernel.now
        self._invalid_seen = len(self.readings.invalid)
        self._counter_seen = len(self.readings.counter_faults)
        if self.monitor is not None:
            self._alarms_seen = len(self.monitor.alarms)
        for node in (Node.FORCE_TOP, Node.FORCE_BOTTOM):
            self.readings.take_window(node)  # samples from before the reset are not judged after it
        if not self.stopped:
            return
        self.stopped = False
        self.cause = StopCause.NONE
        self.enable.raise_()
        self.port.send(Frame.PROTECTIVE_STOP, {"StopActive": 0, "StopCause": 0, "StopSource": 0,
                                               "StopCounter": self.counter})
        self.events.append(StopEvent(self.kernel.now, StopCause.NONE, Node.OPERATOR, f"reset: {action.name.lower()}",
                                     self.phase(), self.readings.position))
        for fn in self.on_clear:
            fn()

    def check(self) -> None:
        """One pass over the rules (the periodic task's body)."""
        r = self.readings
        if r.resets:
            resets, r.resets = r.resets, []
            for _, action in resets:
                if action is not ResetAction.NONE:
                    self.clear(action)
        if self.stopped:
            self._watch_while_stopped(r)
            return
        since = self.reset_at
        for node, name in _CUFF_SENSORS:
            if self._judge_forces(node, name, r.take_window(node), since):
                return
        if r.stepper_us >= since and r.stepper_fault is not StepperFault.NONE:
            self.trip(_DRIVER_FAULT_CAUSE[r.stepper_fault], Node.STEPPER,
                      f"stepper driver reports {r.stepper_fault.name.lower()} at position {r.position}")
            return
        if len(r.invalid) > self._invalid_seen:
            bad = r.invalid[self._invalid_seen]
            self._invalid_seen = len(r.invalid)
            if bad.time_us >= since:
                self.trip(bad.cause, bad.sender, bad.message)
                return
        if len(r.counter_faults) > self._counter_seen:
            bad = r.counter_faults[self._counter_seen]
            self._counter_seen = len(r.counter_faults)
            if bad.time_us >= since:
                self.trip(bad.cause, bad.sender, bad.message)
                return
        mon = self.monitor  # the two checks below without their calls in the common case (no alarm, error-active)
        if mon is not None and len(mon.alarms) > self._alarms_seen and self._bus_alarms(since):
            return
        if self.port.errors.state is not ErrorState.ERROR_ACTIVE and self._own_controller():
            return
        now = self.kernel.now
        deadline = self.fw.sensor_deadline_us
        for node, last in ((_TOP, r.force_top_us), (_BOTTOM, r.force_bottom_us)):
            last = max(last, self.reset_at)
            if now - last > deadline:  # a hung ADC whose heartbeat goes on, in every phase (not only flexion's)
                self.trip(StopCause.SENSOR_DEADLINE, node, f"no force sample from {node.value} for "
                          f"{(now - last) / 1000:.1f} ms (deadline {deadline / 1000:g} ms)")
                return
        timeout = self.fw.heartbeat_timeout_us
        for node in _WATCHED_NODES:
            last = max(r.heartbeat_us.get(node, self.boot_us), self.boot_us)
            if now - last > timeout:
                self.trip(StopCause.HEARTBEAT_LOST, node,
                          f"no heartbeat from {node.value} for {(now - last) / 1000:.1f} ms (timeout {timeout / 1000:g} ms)")
                return

    def _judge_forces(self, node: Node, name: str, w: ForceWindow, since: int) -> bool:
        """Trip on the window's worst sample; returns whether it tripped."""
        if w.count == 0:
            return False
        low, high = self.cfg.force_min_n, self.force_full_scale_n
        limit = self.cfg.force_limit_n
        if w.non_finite is None and (w.low_n >= low or w.low_us < since) and (
                w.peak_us < since or (w.peak_n <= high and w.peak_n <= limit)):
            return False  # the common pass, decided before any message is formatted (the rules below in one test)
        plausible = f"a cuff force lies in [{low:g}, {high:g}] N"
        if w.non_finite is not None and w.non_finite[0] >= since:
            return self.trip(StopCause.SIGNAL_INVALID, node, f"{name} cuff force {w.non_finite[1]!r} is not a number "
                             f"({plausible}): check the {node.value} sensor")
        if w.low_us >= since and w.low_n < low:
            return self.trip(StopCause.SIGNAL_INVALID, node, f"{name} cuff force {w.low_n:.2f} N is physically "
                             f"impossible ({plausible}): check the {node.value} sensor")
        if w.peak_us >= since and w.peak_n > high:
            return self.trip(StopCause.SIGNAL_INVALID, node, f"{name} cuff force {w.peak_n:.2f} N is above the "
                             f"sensor's full scale ({plausible}): check the {node.value} sensor")
        if w.peak_us >= since and w.peak_n > limit:
            extra = f" (one of {w.count} samples since the last pass)" if w.count > 1 else ""
            return self.trip(StopCause.FORCE_LIMIT, node, f"{name} cuff force {w.peak_n:.2f} N > limit {limit:g} N{extra}")
        return False

    def _alarm_now(self, alarm: BusAlarm) -> None:
        """The bus monitor's alarm, the instant it is raised (the controller's CAN interrupt): a StepperCommand the
        controller did not send reaches the driver at this same frame end, so the enable line must drop now, before
        the driver's first pulse (at least its minimum interval away), not at the next pass. Other alarms wait for
        the pass (:meth:`_bus_alarms`), which finds this one already recorded."""
        if alarm.cause is StopCause.SPOOFED_FRAME and alarm.frame in MOTION_FRAMES and alarm.time_us >= self.reset_at:
            self.trip(alarm.cause, alarm.source, alarm.detail)

    def _bus_alarms(self, since: int) -> bool:
        """Act on the bus monitor's new alarms (a stop, or records while stopped); returns whether it tripped."""
        mon = self.monitor
        if mon is None or len(mon.alarms) <= self._alarms_seen:
            return False
        tripped = False
        for alarm in mon.alarms[self._alarms_seen:]:
            if alarm.time_us < since:
                continue
            if self.stopped:
                self._record(alarm.cause, alarm.source, alarm.detail)
            else:
                tripped = self.trip(alarm.cause, alarm.source, alarm.detail) or tripped
        self._alarms_seen = len(mon.alarms)
        return tripped

    def _own_controller(self) -> bool:
        """Trip (or record, during a stop) when this controller's CAN interface is error-passive or bus-off."""
        errors = self.port.errors
        state = errors.state
        if state is ErrorState.ERROR_ACTIVE:
            return False
        detail = (f"{self.port.node.value}'s CAN controller is {errors.describe()}: "
                  + ("it cannot send (the stop frame included); the enable line stops the motor" if state is
                     ErrorState.BUS_OFF else "the bus is destroying its frames"))
        if self.stopped:
            if state is ErrorState.BUS_OFF and StopCause.BUS_ERROR in self._recorded and not self._bus_off_seen:
                self._recorded.discard(StopCause.BUS_ERROR)  # bus-off after error-passive: record it too
            self._bus_off_seen = self._bus_off_seen or state is ErrorState.BUS_OFF
            self._record(StopCause.BUS_ERROR, self.port.node, detail)
            return False
        self._bus_off_seen = state is ErrorState.BUS_OFF
        return self.trip(StopCause.BUS_ERROR, self.port.node, detail)

    def _flooded_since_trip(self) -> bool:
        mon = self.monitor
        return mon is not None and any(a.cause is StopCause.BUS_FLOOD and a.time_us >= self._trip_us
                                       for a in mon.alarms[self._alarms_at_trip:])

    def _watch_while_stopped(self, r: Readings) -> None:
        """The checks that go on during a stop (see the module docstring)."""
        now = self.kernel.now
        self._bus_alarms(self._trip_us)
        self._own_controller()
        for bad in (*r.invalid[self._invalid_seen:], *r.counter_faults[self._counter_seen:]):
            if bad.time_us >= self._trip_us:
                self._record(bad.cause, bad.sender, bad.message)
        self._invalid_seen, self._counter_seen = len(r.invalid), len(r.counter_faults)
        mon = self.monitor
        if mon is not None and StopCause.STOP_NOT_SENT not in self._recorded and self._stop_frame_ok:
            sent = bool(mon.own_stop_frames) and mon.own_stop_frames[-1] >= self._trip_us
            if not sent and now - self._trip_us > self.cfg.stop_frame_deadline_us:
                self._record(StopCause.STOP_NOT_SENT, Node.ARM_CTRL,
                             f"the ProtectiveStop frame is not on the bus {(now - self._trip_us) / 1000:.1f} ms after the "
                             f"trip (deadline {self.cfg.stop_frame_deadline_us / 1000:g} ms): the bus is blocked; the "
                             "enable line has stopped the motor")
        if r.stepper_us == self._status_seen_us:
            return
        self._status_seen_us = r.stepper_us
        moved = ""
        if self._standstill is None:
            since_trip = r.stepper_us - self._trip_us
            if r.stepper_state in (StepperState.STOPPED, StepperState.FAULT):
                self._standstill = r.position
            elif (self.enable.wired and since_trip > self.cfg.stop_frame_deadline_us
                  and (r.stepper_state is StepperState.MOVING or r.position != self._trip_position)
                  and not self._flooded_since_trip()):
                moved = (f"the stepper reports position {r.position} ({r.stepper_state.name.lower()}) {since_trip / 1000:.1f} "
                         f"ms after the stop, {r.position - self._trip_position:+d} steps from the {self._trip_position} "
                         "it reported before it, without ever reporting a standstill: it ignores the stop")
            elif since_trip > self.cfg.motion_settle_us and not self._flooded_since_trip():
                last = self._settled_status
                if last is not None and last[1] != r.position:
                    moved = (f"the stepper went from {last[1]} to {r.position} steps {(r.stepper_us - self._trip_us) / 1000:.1f} "
                             "ms after the stop without ever reporting a standstill")
                self._settled_status = (r.stepper_us, r.position)
        elif r.position != self._standstill or r.stepper_state is StepperState.MOVING:
            moved = (f"the stepper reports position {r.position} ({r.stepper_state.name.lower()}) after standing still at "
                     f"{self._standstill} during the stop")
        if moved:
            event = self._record(StopCause.MOTION_WHILE_STOPPED, Node.STEPPER, moved)
            if event is not None:
                self.enable.drop(now)
                self.counter = (self.counter + 1) & 0xFF
                self.port.send(Frame.PROTECTIVE_STOP, {
                    "StopActive": 1, "StopCause": int(StopCause.MOTION_WHILE_STOPPED),
                    "StopSource": int(NodeNumber.STEPPER), "StopCounter": self.counter})
                for fn in self.on_motion:
                    fn(event)

    def check_value(self, name: str, value: float, low: float, high: float, source: Node) -> bool:
        """Trip ``signal_invalid`` unless ``low ≤ value ≤ high`` (NaN fails); returns whether it was valid."""
        if math.isfinite(value) and low <= value <= high:
            return True
        self.trip(StopCause.SIGNAL_INVALID, source, f"{name} = {value!r} is outside [{low:g}, {high:g}]")
        return False
