"""The stepper driver node: step pulses in virtual time, position hold, status and faults.

Hardware beside the CPU: everything here runs in the kernel's timer callbacks (the driver's own logic and
its pulse generator), never on the ARM core.

**StepperCommand** (``StepDelay`` d µs, ``StepCount`` n, ``StepDirection``, ``CommandCounter``), received at
t_rx, replaces whatever move was in progress:

* n > 0: n pulses, d apart. The first pulse comes d after the *reference*: the previous pulse if that was at
  most d before t_rx (the motion continues: a command that arrives in time keeps the pulse train's rhythm
  exactly), else t_rx (the motion starts from standstill). So a KENV step "one pulse after d" gives the arm
  exactly the interval d the actor chose whenever the controller answered within d. A delay shorter than the
  driver's ``min_interval_us`` is raised to it (counted in ``clipped``).
* n = 0: hold for d (state ``HOLDING``, then ``IDLE``); the next move starts from standstill.

Each pulse moves the rotor one step (``Plant.on_pulse``, with the interval since the reference), unless a
fault is injected. The rotor holds its position without power between pulses and after a move (a stepper's
detent torque through a 1:15 gearbox): no motion without pulses, whatever the load.

**StepperStatus** (``Position`` from the driver's encoder — the true rotor position, ``StepperState``,
``StepperFault``, ``CommandEcho`` of the last accepted command, ``StepsRemaining``) is sent after the last
pulse of a move (the controller waits for it), when a hold starts or ends, when a fault or a stop changes the
state, and every ``status_period_us``. **HeartbeatStepper** every ``heartbeat_period_us``.

Frames that fail their end-to-end check (:data:`firmware_sim.frames.E2E_FRAMES`) or carry an out-of-range
signal are not acted on (counted in ``invalid``), except a stop request (``StopActive`` 1), which fails safe.
A command whose ``CommandCounter`` (its E2E alive counter) repeats the last accepted one is a replay: not
executed (counted in ``replayed``); so is a ResetCommand whose ``ResetCounter`` repeats the last one taken (the
supervisor refuses the same replay: the latch and the stop are released together or not at all).

**ProtectiveStop** with ``StopActive`` 1: the pulse train is cancelled at once (at the end of the stop frame),
the rotor holds, state ``STOPPED``; commands are refused (counted) until a ``ResetCommand`` — the one
documented way out. A ProtectiveStop with ``StopActive`` 0 (the controller's report that it cleared its stop,
or a frame from anyone else) changes nothing: no frame but the reset releases the latch. A driver fault
(``FAULT``) refuses commands until ``ResetCommand`` ``clear_fault``/``reboot``.

**Enable line** (safe torque off, :mod:`firmware_sim.enable_line`, when the wheelchair wires one): while it is
low the pulse generator is gated — no pulse is issued (counted in ``inhibited``) whatever command arrives —
and the moment it drops a pulse train in progress is cancelled and the state becomes ``STOPPED`` (reported),
without waiting for any frame.

Faults (injected by tests and benches, :meth:`StepperNode.inject`):

* ``STALL``: the rotor is blocked; the next pulse does not move it, the driver detects it (a stall detector
  sees the current signature at once), stops the train, reports ``StepperFault = stall``, state ``FAULT``.
* ``MISSED_STEPS``: the next ``count`` pulses are lost without the driver noticing at the pulse; its encoder
  check after each pulse sees the position lag and reports ``StepperFault = missed_step`` (state unchanged).
* ``SILENT``: the node stops sending heartbeats (a dead node).
* ``RUNAWAY``: a broken driver with a welded power stage: it ignores ProtectiveStop frames and the enable
  line and goes on executing commands (what the supervisor's motion watch exists for).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from firmware_sim.bus import CanBus, RxFrame
from firmware_sim.config import StepperNodeConfig
from firmware_sim.enable_line import EnableLine
from firmware_sim.frames import Frame, Node, NodeState, ResetAction, StepDirection, StepperFault, StepperState
from firmware_sim.plant import Plant
from rtos import Kernel, Timer


class DriverFault(enum.Enum):
    """Faults a test can inject into the driver (see the module docstring)."""

    STALL = "stall"
    MISSED_STEPS = "missed_steps"
    SILENT = "silent"
    RUNAWAY = "runaway"


@dataclass
class StepperCounters:
    """What the driver did: commands accepted / refused (stopped or faulted) / delays raised, pulses issued,
    pulses that moved the rotor, pulses lost to faults, pulses the enable line withheld, frames not acted on
    (out of range or failing their end-to-end check), and commands or resets repeating the last accepted counter."""

    commands: int = 0
    refused: int = 0
    clipped: int = 0
    pulses: int = 0
    moved: int = 0
    lost: int = 0
    inhibited: int = 0
    invalid: int = 0
    replayed: int = 0


class StepperNode:
    """The driver on the bus as node ``STEPPER``, moving ``plant``'s rotor."""

    def __init__(self, kernel: Kernel, bus: CanBus, plant: Plant, cfg: StepperNodeConfig, *,
                 enable: EnableLine | None = None) -> None:
        self.kernel = kernel
        self.plant = plant
        self.cfg = cfg
        self.port = bus.attach(Node.STEPPER, queue=False, on_frame=self._on_frame)
        self.state = StepperState.IDLE
        self.fault = StepperFault.NONE
        self.counters = StepperCounters()
        self.echo = 0
        self.remaining = 0
        self.direction = 1
        self.delay_us = 0
        self.pulse_times: list[int] = []  # every pulse that moved the rotor (tests measure stop latency with it)
        self._last_pulse_us: int | None = None
        self._ref_us = 0
        self._pulse_timer: Timer | None = None
        self._hold_timer: Timer | None = None
        self._missed_pending = 0
        self._stalled = False
        self._silent = False
        self._runaway = False
        self.enable = enable
        if enable is not None:
            enable.on_drop.append(self._hold)
        self._hb = 0
        self._last_reset: int | None = None  # the ResetCounter of the last reset taken (a repeat is a replay)
        self._expected = plant.position
        kernel.call_every(cfg.heartbeat_period_us, self._heartbeat, start_us=kernel.now + cfg.heartbeat_period_us // 2,
                          name="stepper-heartbeat")
        kernel.call_every(cfg.status_period_us, self._periodic_status, start_us=kernel.now + cfg.status_period_us,
                          name="stepper-status")

    # ------------------------------------------------------------------ faults
    def inject(self, fault: DriverFault, count: int = 1) -> None:
        """Inject ``fault`` from now on (``count``: missed pulses for ``MISSED_STEPS``)."""
        if fault is DriverFault.STALL:
            self._stalled = True
        elif fault is DriverFault.MISSED_STEPS:
            self._missed_pending += count
        elif fault is DriverFault.RUNAWAY:
            self._runaway = True
        else:
            self._silent = True

    def _enabled(self) -> bool:
        return self.enable is None or self.enable.high or self._runaway

    # ------------------------------------------------------------------ frames in
    def _on_frame(self, rx: RxFrame) -> None:
        s = rx.signals
        if not rx.valid:
            # A frame with an out-of-range signal or a failed end-to-end check is not acted on (the controller's
            # supervisor sees it) — except a stop request, which fails safe: it stops the motion whatever its CRC.
            self.counters.invalid += 1
            if rx.frame is Frame.PROTECTIVE_STOP and s.get("StopActive") == 1:
                self._hold()
            return
        if rx.frame is Frame.STEPPER_COMMAND:
            self._command(int(s["StepDelay"]), int(s["StepCount"]), int(s["StepDirection"]), int(s["CommandCounter"]))
        elif rx.frame is Frame.PROTECTIVE_STOP:
            # StopActive 0 releases nothing: only a ResetCommand does (a spoofed "clear" must not move the arm).
            if int(s["StopActive"]):
                self._hold()
        elif rx.frame is Frame.RESET_COMMAND:
            counter = int(s["ResetCounter"])
            if counter == self._last_reset:  # its E2E alive counter repeats: a recorded and replayed reset
                self.counters.replayed += 1
                return
            self._last_reset = counter
            action = int(s["ResetAction"])
            if action in (ResetAction.CLEAR_FAULT, ResetAction.REBOOT) or (
                action == ResetAction.CLEAR_STOP and self.state is StepperState.STOPPED
            ):
                self._cancel()
                self.state = StepperState.IDLE
                if action != ResetAction.CLEAR_STOP:
                    self.fault = StepperFault.NONE
                    self._stalled = False
                self._status()

    def _hold(self) -> None:
        """A ProtectiveStop with StopActive 1, or the enable line dropped: cancel the pulse train and hold (a
        runaway driver ignores both)."""
        if self._runaway:
            return
        self._cancel()
        if self.state is not StepperState.FAULT:
            self.state = StepperState.STOPPED
        self._status()

    def _command(self, delay: int, count: int, direction: int, counter: int) -> None:
        now = self.kernel.now
        if self.state in (StepperState.STOPPED, StepperState.FAULT) or not self._enabled():
            self.counters.refused += 1
            return
        if self.counters.commands and counter == self.echo:  # the E2E alive counter: a replay is not executed
            self.counters.replayed += 1
            return
        self.counters.commands += 1
        self._cancel()
        self.echo = counter
        self.direction = -1 if direction == StepDirection.NEGATIVE else 1
        if count == 0:
            self.state = StepperState.HOLDING
            self.remaining = 0
            self._last_pulse_us = None  # after a hold the next move starts from standstill
            self._hold_timer = self.kernel.call_at(now + delay, self._hold_done, name="stepper-hold")
            self._status()
            return
        if delay < self.cfg.min_interval_us:
            delay = self.cfg.min_interval_us
            self.counters.clipped += 1
        self.delay_us = delay
        last = self._last_pulse_us
        self._ref_us = last if last is not None and now - last <= delay else now
        self.remaining = count
        self.state = StepperState.MOVING
        self._pulse_timer = self.kernel.call_at(max(now, self._ref_us + delay), self._pulse, name="stepper-pulse")

    def _cancel(self) -> None:
        for t in (self._pulse_timer, self._hold_timer):
            if t is not None:
                t.cancel()
        self._pulse_timer = self._hold_timer = None
        self.remaining = 0

    def _hold_done(self) -> None:
        self._hold_timer = None
        if self.state is StepperState.HOLDING:
            self.state = StepperState.IDLE
            self._status()

    # ------------------------------------------------------------------ the pulse generator
    def _pulse(self) -> None:
        timer, self._pulse_timer = self._pulse_timer, None
        # The pulse generator is hardware with its own timer: the rotor steps when each pulse is due. On a wall
        # clock the kernel may fire it late (the host's lateness, reported): the pulses due meanwhile are made now,
        # each at its due time, so the host's stall is not felt by the arm as a jerk (a 1 ms stall gave a 221 N
        # inertia spike, a 15 ms one the full scale, both false force_limit stops). A virtual clock is never late.
        t = timer.when_us if timer is not None else self.kernel.now
        now = self.kernel.now
        while self._step_at(t):
            t += self.delay_us
            if t > now:
                self._pulse_timer = self.kernel.call_at(t, self._pulse, name="stepper-pulse")
                return

    def _step_at(self, t: int) -> bool:
        """One pulse due at ``t``; returns whether more pulses of the move follow."""
        if not self._enabled():  # the gate: the power stage cannot energise the motor
            self.counters.inhibited += 1
            self.remaining = 0
            return False
        interval = t - self._ref_us
        self.counters.pulses += 1
        self.remaining -= 1
        if self._stalled:
            self.counters.lost += 1
            self.fault = StepperFault.STALL
            self.state = StepperState.FAULT
            self.remaining = 0
            self._status()
            return False
        self._expected += self.direction
        if self._missed_pending > 0:
            self._missed_pending -= 1
            self.counters.lost += 1
        else:
            self.plant.on_pulse(self.direction, t, interval)
            self.counters.moved += 1
            self.pulse_times.append(t)
        if self.plant.position != self._expected and self.fault is StepperFault.NONE:
            self.fault = StepperFault.MISSED_STEP  # the encoder check after the pulse
            self._status()
        self._last_pulse_us = t
        self._ref_us = t
        if self.remaining > 0:
            return True
        self.state = StepperState.IDLE
        self._status()
        return False

    # ------------------------------------------------------------------ frames out
    def _status(self) -> None:
        self.port.send(Frame.STEPPER_STATUS, {
            "Position": self.plant.position, "StepperState": int(self.state), "StepperFault": int(self.fault),
            "CommandEcho": self.echo, "StepsRemaining": max(0, self.remaining),
        })

    def _periodic_status(self) -> None:
        if not self._silent:
            self._status()

    def _heartbeat(self) -> None:
        if self._silent:
            return
        state = {StepperState.STOPPED: NodeState.SAFE_STOP, StepperState.FAULT: NodeState.FAULT}.get(
            self.state, NodeState.OPERATIONAL)
        self.port.send(Frame.HEARTBEAT_STEPPER, {"HeartbeatCounter": self._hb, "NodeState": int(state)})
        self._hb = (self._hb + 1) & 0xFF
