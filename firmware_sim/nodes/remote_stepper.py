"""The wheelchair's side of a stepper driver that runs in another process: the plant follows its reports.

When the driver (:class:`firmware_sim.nodes.stepper.StepperNode`) sits in a second process
(:mod:`firmware_sim.nodes.stepper_process`, on a bus shared over python-can-remote), its pulses cannot call
:meth:`firmware_sim.plant.Plant.on_pulse` here. :class:`RemoteStepper` takes its place in the wheelchair: it
sits on the bus as a listener (it is not a node and sends nothing) and

* remembers the pulse interval of the last moving **StepperCommand** seen on the bus, raised to the driver's
  ``min_interval_us`` as the driver raises it — the interval the driver times its pulses with (a command that
  arrives in time keeps the train's rhythm, so each pulse comes exactly that long after its reference);
* on each **StepperStatus** (sent after every move, on state changes and every ``status_period_us``) moves
  the plant's rotor to the reported ``Position`` — the driver's encoder, the true rotor position — one
  :meth:`~firmware_sim.plant.Plant.on_pulse` per step of the difference, at the frame's arrival time, with
  that interval.

So the plant here sees the same steps and intervals as the driver's own rotor, late by the status frame's
trip over the websocket. Within one status frame the steps of a multi-pulse move (homing, extension chunks)
arrive at one instant: the plant's speed is then the move's (one step per interval) and its inertia torque
that of constant speed; the actor's KENV steps are one pulse per command, so each is followed exactly.
"""

from __future__ import annotations

import can

from firmware_sim.bus import CanBus
from firmware_sim.config import StepperNodeConfig
from firmware_sim.frames import Frame, decode, info
from firmware_sim.plant import Plant


class RemoteStepper:
    """The plant follower for a driver in another process (see the module docstring).

    ``followed`` counts the steps applied to the plant, ``statuses`` the StepperStatus frames seen.
    """

    def __init__(self, bus: CanBus, plant: Plant, cfg: StepperNodeConfig) -> None:
        self.bus = bus
        self.plant = plant
        self.cfg = cfg
        self.delay_us = cfg.min_interval_us
        self.followed = 0
        self.statuses = 0
        self._ids = {info(Frame.STEPPER_COMMAND).frame_id, info(Frame.STEPPER_STATUS).frame_id}
        bus.add_listener(self._on_message)

    def _on_message(self, msg: can.Message) -> None:
        if msg.arbitration_id not in self._ids:
            return
        try:
            frame, s = decode(msg)
        except ValueError:  # a malformed frame: the bus counts it and the firmware's supervisor sees it
            return
        if frame is Frame.STEPPER_COMMAND:
            if int(s["StepCount"]) > 0:
                self.delay_us = max(int(s["StepDelay"]), self.cfg.min_interval_us)
            return
        self.statuses += 1
        delta = int(s["Position"]) - self.plant.position
        direction = 1 if delta > 0 else -1
        now = self.bus.kernel.now
        for _ in range(abs(delta)):
            self.plant.on_pulse(direction, now, self.delay_us)
            self.followed += 1
