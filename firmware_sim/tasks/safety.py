"""The safety supervisor: protective stops, independent of the learned policy.

**Task ``safety``** (periodic, ``safety_period_us``, the highest priority, ``safety_check_us`` of CPU a
pass). Each pass checks, in this order, on readings newer than the last reset:

1. a cuff force above ``force_limit_n`` → ``force_limit`` (source: that sensor);
2. the stepper driver reporting a stall / missed step / driver error → ``stepper_stall`` / ``missed_step`` /
   ``internal_fault`` (source STEPPER);
3. a received frame with a signal outside its DBC range (a NaN cannot travel in an integer signal; a
   sensor or node that sends garbage shows up here) → ``signal_invalid`` (source: the frame's sender);
4. a watched node (stepper, both sensors, coprocessor) whose last heartbeat is older than
   ``heartbeat_timeout_us`` (counted from boot for a node never heard) → ``heartbeat_lost``.

The control loop trips the supervisor directly (:meth:`Supervisor.trip`, same CPU, no wait) when a fresh
force sample is late (``sensor_deadline``), an inference is late (``coproc_deadline``), or the observation or
the action is NaN / out of range (``signal_invalid``, source COPROC for the action).

A **trip** (the first cause wins; later ones while stopped are not new stops): the supervisor sends
**ProtectiveStop** (``StopActive`` 1, cause, source, counter) — the highest-priority frame, so it waits at most
for the frame already on the wire — which makes the stepper driver cancel its pulse train and hold; the
control loop stops issuing commands at once; the exercise state machine enters ``protective_stop``; a
:class:`StopEvent` records the time, cause, source, detail, phase and position. Motion therefore ends within
one supervisor period plus two frame times of the condition arising, less than one control period (KENV
steps are ≥ 2 ms apart, DENV's 50 ms; the supervisor runs every 1 ms by default).

**Recovery only by an explicit reset**: a ResetCommand (``clear_stop``, ``clear_fault`` or ``reboot``) from
the operator clears the stop (ProtectiveStop with ``StopActive`` 0); readings older than the reset are then
ignored, so a condition that persists trips again as soon as it is reported anew.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from firmware_sim.bus import NodePort
from firmware_sim.config import FirmwareConfig, SafetyConfig
from firmware_sim.frames import Frame, Node, NodeNumber, Phase, ResetAction, StepperFault, StopCause
from firmware_sim.tasks.reception import WATCHED_HEARTBEATS, Readings
from rtos import Kernel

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

    def as_dict(self) -> dict[str, object]:
        return {"time_us": self.time_us, "cause": self.cause.name.lower(),
                "source": None if self.source is None else self.source.value, "detail": self.detail,
                "phase": self.phase.name.lower(), "position": self.position}


class Supervisor:
    """The supervisor's state and rules; :meth:`check` is the periodic task's body."""

    def __init__(self, kernel: Kernel, port: NodePort, readings: Readings, safety: SafetyConfig,
                 firmware: FirmwareConfig, phase: Callable[[], Phase]) -> None:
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
        self._invalid_seen = 0

    def trip(self, cause: StopCause, source: Node | None, detail: str) -> bool:
        """Start a protective stop now (returns False if one is already in force)."""
        if self.stopped:
            return False
        self.stopped = True
        self.cause = cause
        self.counter = (self.counter + 1) & 0xFF
        self.port.send(Frame.PROTECTIVE_STOP, {
            "StopActive": 1, "StopCause": int(cause),
            "StopSource": int(NodeNumber[source.name]) if source is not None else 0, "StopCounter": self.counter,
        })
        event = StopEvent(self.kernel.now, cause, source, detail, self.phase(), self.readings.position)
        self.events.append(event)
        for fn in self.on_trip:
            fn(event)
        return True

    def clear(self, action: ResetAction) -> None:
        """An explicit reset: end the stop in force (if any) and ignore readings older than now."""
        self.reset_at = self.kernel.now
        self._invalid_seen = len(self.readings.invalid)
        if not self.stopped:
            return
        self.stopped = False
        self.cause = StopCause.NONE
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
            return
        since = self.reset_at
        limit = self.cfg.force_limit_n
        if r.force_top_us >= since and not r.force_top_n <= limit:
            self.trip(StopCause.FORCE_LIMIT, Node.FORCE_TOP, f"top cuff force {r.force_top_n:.2f} N > limit {limit:g} N")
            return
        if r.force_bottom_us >= since and not r.force_bottom_n <= limit:
            self.trip(StopCause.FORCE_LIMIT, Node.FORCE_BOTTOM,
                      f"bottom cuff force {r.force_bottom_n:.2f} N > limit {limit:g} N")
            return
        if r.stepper_us >= since and r.stepper_fault is not StepperFault.NONE:
            self.trip(_DRIVER_FAULT_CAUSE[r.stepper_fault], Node.STEPPER,
                      f"stepper driver reports {r.stepper_fault.name.lower()} at position {r.position}")
            return
        if len(r.invalid) > self._invalid_seen:
            bad = r.invalid[self._invalid_seen]
            self._invalid_seen = len(r.invalid)
            if bad.time_us >= since:
                self.trip(StopCause.SIGNAL_INVALID, bad.sender, bad.message)
                return
        now = self.kernel.now
        timeout = self.fw.heartbeat_timeout_us
        for node in WATCHED_HEARTBEATS.values():
            last = max(r.heartbeat_us.get(node, self.boot_us), self.boot_us)
            if now - last > timeout:
                self.trip(StopCause.HEARTBEAT_LOST, node,
                          f"no heartbeat from {node.value} for {(now - last) / 1000:.1f} ms (timeout {timeout / 1000:g} ms)")
                return

    def check_value(self, name: str, value: float, low: float, high: float, source: Node) -> bool:
        """Trip ``signal_invalid`` unless ``low ≤ value ≤ high`` (NaN fails); returns whether it was valid."""
        if math.isfinite(value) and low <= value <= high:
            return True
        self.trip(StopCause.SIGNAL_INVALID, source, f"{name} = {value!r} is outside [{low:g}, {high:g}]")
        return False
