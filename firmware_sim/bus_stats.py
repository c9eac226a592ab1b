"""The bus's records: per-node and bus-wide counters, and the bus load per identifier (:mod:`firmware_sim.bus`)."""

from __future__ import annotations

from dataclasses import dataclass

from firmware_sim.frames import Frame


@dataclass
class PortCounters:
    """One node's traffic: frames it queued, sent, had refused (TX backlog full), received, received with
    out-of-range signals, and lost to a full RX queue."""

    tx_queued: int = 0
    tx: int = 0
    tx_dropped: int = 0
    rx: int = 0
    rx_invalid: int = 0
    rx_dropped: int = 0


@dataclass
class BusCounters:
    """Bus-wide counts. ``frames`` completed on the timing model, ``external`` read from the wire; the rest are
    frames counted and dropped on reception, by reason, frames delivered marked invalid (a signal out of range, a
    failed end-to-end check), error frames (transmissions destroyed, :mod:`firmware_sim.bus_errors`), and wire
    send/receive errors."""

    frames: int = 0
    external: int = 0
    unknown_id: int = 0
    bad_length: int = 0
    bad_format: int = 0
    out_of_range: int = 0
    e2e_errors: int = 0
    error_frames: int = 0
    wire_errors: int = 0
    last_wire_error: str = ""

    @property
    def malformed(self) -> int:
        """Frames dropped because the DBC cannot decode them (unknown id, wrong length, wrong format)."""
        return self.unknown_id + self.bad_length + self.bad_format


@dataclass(frozen=True)
class FrameLoad:
    """One identifier's share of the bus: frames, bits (stuffing and intermission included), busy time, and
    ``load`` = busy time / elapsed time. ``frame`` is ``None`` for an identifier the DBC does not define."""

    frame_id: int
    frame: Frame | None
    count: int
    bits: int
    busy_us: int
    load: float


@dataclass(frozen=True)
class BusLoad:
    """Bus load over ``elapsed_us``: the total and per identifier (lowest identifier first)."""

    elapsed_us: int
    busy_us: int
    load: float
    bitrate: int
    by_frame: tuple[FrameLoad, ...]

    def table(self) -> str:
        """A plain-text table, one line per identifier and a total."""
        lines = [f"{'id':>5}  {'frame':<22} {'frames':>8} {'bits/frame':>10} {'load':>7}"]
        for f in self.by_frame:
            name = f.frame.value if f.frame is not None else "(unknown)"
            per = f.bits / f.count if f.count else 0.0
            lines.append(f"0x{f.frame_id:03X}  {name:<22} {f.count:>8} {per:>10.1f} {100 * f.load:>6.2f}%")
        lines.append(f"{'':>5}  {'total':<22} {sum(f.count for f in self.by_frame):>8} {'':>10} {100 * self.load:>6.2f}%"
                     f"  ({self.bitrate // 1000} kbit/s, {self.elapsed_us / 1e6:.3f} s)")
        return "\n".join(lines)
