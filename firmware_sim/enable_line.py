"""The drive's hard-wired enable line (safe torque off): the stop that no CAN frame can undo.

A real stepper or servo drive has, beside its bus interface, a dedicated input wired straight to the safety
controller (IEC 61800-5-2's *safe torque off*): while it is low the power stage cannot energise the motor,
whatever the drive's firmware or the bus says. The wheelchair models one such line from the ARM controller to
the stepper driver:

* the safety supervisor **drops** it on every trip, at the trip instant, before the ProtectiveStop frame is
  even queued — so a flooded, blocked or babbling bus cannot delay the stop (on a real CAN bus a flood at a
  lower identifier than 0x010 wins every arbitration, so a stop sent only as a frame would wait for the end of
  the flood; the line is the answer, the frame is the report);
* only the supervisor's reset path **raises** it (an operator's ResetCommand, checked by the supervisor);
* the driver issues no pulse while it is low (its pulse generator is gated by the line) and cancels a pulse
  train in progress the moment it drops.

The line is hardware, not software: it has no bus identity and cannot be spoofed by a frame. A driver that sits
in another process (``--remote-stepper``, a python-can-remote bus) has no such wire in this emulation: it is
stopped by the frame only, and the supervisor's motion watch (``motion_while_stopped``) is what catches a
driver that moves anyway.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class EnableLine:
    """The enable (safe torque off) line: ``high`` lets the driver run; ``drops`` / ``raises`` count changes.

    ``on_drop`` callbacks run at the instant the line falls (the driver's gate reacts in hardware).
    """

    high: bool = True
    drops: int = 0
    raises: int = 0
    dropped_at_us: int | None = None
    on_drop: list[Callable[[], None]] = field(default_factory=list)

    @property
    def wired(self) -> bool:
        """Whether a driver is wired to the line (listens to its drop): such a driver cannot move once it is low."""
        return bool(self.on_drop)

    def drop(self, now_us: int) -> None:
        """Remove the drive's enable (idempotent: a line already low stays low)."""
        if not self.high:
            return
        self.high = False
        self.drops += 1
        self.dropped_at_us = now_us
        for fn in self.on_drop:
            fn()

    def raise_(self) -> None:
        """Give the drive its enable back (the supervisor calls this only on an explicit reset)."""
        if self.high:
            return
        self.high = True
        self.raises += 1
