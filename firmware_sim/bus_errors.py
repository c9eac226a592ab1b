"""CAN fault confinement (ISO 11898-1) for the timing model: error counters, error-passive, bus-off, recovery.

Every CAN controller keeps a transmit error counter (TEC) and a receive error counter (REC):

* a transmission destroyed by an error (an error frame on the wire): the transmitter's TEC += 8, and every
  other controller that was receiving gets REC += 1; the frame is retransmitted automatically;
* a successful transmission: TEC −= 1 (not below 0); a successful reception: REC −= 1 (not below 0);
* TEC or REC ≥ 128: **error-passive** (the controller still works, but signals errors passively and waits an
  extra 8-bit *suspend transmission* before each retransmission);
* TEC > 255: **bus-off** — the controller takes no part in the bus: it sends nothing (its queued frames are
  dropped, new ones refused) and receives nothing, until it has seen 128 occurrences of 11 recessive bits
  (:data:`BUS_OFF_RECOVERY_BITS` bit times of an idle bus), after which it rejoins error-active with both
  counters 0 (automatic recovery, as most controllers can be set to do).

What the timing model takes from this: an error frame (a bench tool's ``can.Message(is_error_frame=True)``
put on the bus with :meth:`firmware_sim.bus.CanBus.inject`, or a node's transceiver fault,
:meth:`firmware_sim.bus.NodePort.inject_tx_errors`) destroys the next frame to complete on the wire; the wire
time it cost is the frame up to its end plus the error frame (:data:`ERROR_FRAME_BITS`). Error frames are
counted, logged as python-can error frames and seen by bus monitors.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

#: TEC or REC at or above this: error-passive.
ERROR_PASSIVE_LIMIT = 128
#: TEC above this: bus-off.
BUS_OFF_LIMIT = 255
#: Bus-off recovery: 128 occurrences of 11 consecutive recessive bits.
BUS_OFF_RECOVERY_BITS = 128 * 11
#: An error frame: 6 flag bits (superposed up to 12), 8 delimiter bits, then the 3-bit intermission.
ERROR_FRAME_BITS = 12 + 8 + 3
#: An error-passive transmitter waits this many more bits before it transmits again.
SUSPEND_TRANSMISSION_BITS = 8


class ErrorState(enum.Enum):
    """A controller's fault-confinement state."""

    ERROR_ACTIVE = "error_active"
    ERROR_PASSIVE = "error_passive"
    BUS_OFF = "bus_off"


@dataclass
class ErrorCounters:
    """One controller's TEC and REC and the state they give; ``bus_offs`` counts entries into bus-off."""

    tec: int = 0
    rec: int = 0
    bus_offs: int = 0
    tx_errors: int = 0
    rx_errors: int = 0
    bus_off_state: bool = False

    @property
    def state(self) -> ErrorState:
        if self.bus_off_state:
            return ErrorState.BUS_OFF
        if self.tec >= ERROR_PASSIVE_LIMIT or self.rec >= ERROR_PASSIVE_LIMIT:
            return ErrorState.ERROR_PASSIVE
        return ErrorState.ERROR_ACTIVE

    def transmit_error(self) -> bool:
        """A transmission of ours was destroyed; returns whether this made the controller bus-off."""
        self.tx_errors += 1
        self.tec += 8
        if self.tec > BUS_OFF_LIMIT and not self.bus_off_state:
            self.bus_off_state = True
            self.bus_offs += 1
            return True
        return False

    def receive_error(self) -> None:
        self.rx_errors += 1
        if self.rec < ERROR_PASSIVE_LIMIT + 127:  # REC saturates: it only needs to tell passive from active
            self.rec += 1

    def transmit_ok(self) -> None:
        if self.tec:
            self.tec -= 1

    def receive_ok(self) -> None:
        if self.rec:
            self.rec -= 1

    def recover(self) -> None:
        """Bus-off recovery done: error-active with both counters 0."""
        self.bus_off_state = False
        self.tec = self.rec = 0

    def describe(self) -> str:
        return f"{self.state.value} (TEC {self.tec}, REC {self.rec})"
