"""The wheelchair's side of a stepper driver that runs in another process: the plant follows its reports.

When the driver (:class:`firmware_sim.nodes.stepper.StepperNode`) sits in a second process
(:mod:`firmware_sim.nodes.stepper_process`, on a bus shared over python-can-remote), its pulses cannot call
:meth:`firmware_sim.plant.Plant.on_pulse` here. :class:`RemoteStepper` takes its place in the wheelchair: it
sits on the bus as a listener (it is not a node and sends nothing) and

* reconstructs the driver's pulse times from the **StepperCommand** frames seen on the bus, with the driver's
  own rule (:mod:`firmware_sim.nodes.stepper`): a moving command of delay d (raised to ``min_interval_us`` as
  the driver raises it) seen at t_rx puts its k-th pulse at ref + k·d, ref = the previous pulse if that was
  at most d before t_rx (the train keeps its rhythm), else t_rx (a start from standstill, also after a hold);
* on each **StepperStatus** (sent after every move, on state changes and every ``status_period_us``) moves
  the plant's rotor to the reported ``Position`` — the driver's encoder, the true rotor position — with one
  :meth:`~firmware_sim.plant.Plant.on_pulse` per step of the difference, at its reconstructed time (never
  later than the status frame's arrival, never before the previous step) and with interval d.

So the plant here sees the steps and intervals the driver made, in this process's time base; the steps of a
move come in batches (at each status frame) but keep their spacing, so the arm's speed and inertia torque are
those of the pulse train, not of the batches. The times are those of the commands as sent here: the driver
receives each one a websocket trip later, so its pulses may be later than reconstructed (a train the driver
restarted from standstill because the command reached it late looks continuous here).
"""

from __future__ import annotations

import can

from firmware_sim.bus import CanBus
from firmware_sim.config import StepperNodeConfig
from firmware_sim.frames import Frame, decode, info
from firmware_sim.plant import Plant


class RemoteStepper:
    """The plant follower for a driver in another process (see the module docstring).

    ``followed`` counts the steps applied to the plant, ``statuses`` the StepperStatus frames seen, ``restarts``
    the moving commands reconstructed as starts from standstill after a move (a command seen more than one
    pulse interval after the previous pulse: the bus round trip was longer than the interval).
    """

    def __init__(self, bus: CanBus, plant: Plant, cfg: StepperNodeConfig) -> None:
        self.bus = bus
        self.plant = plant
        self.cfg = cfg
        self.delay_us = cfg.min_interval_us
        self.followed = 0
        self.statuses = 0
        self.restarts = 0
        self._ref_us = bus.kernel.now
        self._k = 0  # pulses of the current move applied so far
        self._last_us: int | None = None  # reconstructed time of the last applied pulse (None: from standstill)
        self._ids = {info(Frame.STEPPER_COMMAND).frame_id, info(Frame.STEPPER_STATUS).frame_id}
        bus.add_listener(self._on_message)

    def _on_message(self, msg: can.Message) -> None:
        if msg.arbitration_id not in self._ids:
            return
        try:
            frame, s = decode(msg)
        except ValueError:  # a malformed frame: the bus counts it and the firmware's supervisor sees it
            return
        now = self.bus.kernel.now
        if frame is Frame.STEPPER_COMMAND:
            if int(s["StepCount"]) == 0:
                self._last_us = None  # after a hold the driver starts the next move from standstill
                return
            d = self.delay_us = max(int(s["StepDelay"]), self.cfg.min_interval_us)
            last = self._last_us
            if last is not None and now - last <= d:
                self._ref_us = last
            else:
                self._ref_us = now
                if last is not None:
                    self.restarts += 1
            self._k = 0
            return
        self.statuses += 1
        delta = int(s["Position"]) - self.plant.position
        direction = 1 if delta > 0 else -1
        for _ in range(abs(delta)):
            self._k += 1
            t = min(now, self._ref_us + self._k * self.delay_us)
            if self._last_us is not None:
                t = max(t, self._last_us)
            self.plant.on_pulse(direction, t, self.delay_us)
            self._last_us = t
            self.followed += 1
