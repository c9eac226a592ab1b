"""The controller's bus monitor: floods, babbling nodes and spoofed frames, seen from the ARM's CAN controller.

A CAN controller sees every frame on the bus, whatever its acceptance filter keeps. The ARM firmware counts
them (:meth:`firmware_sim.bus.CanBus.add_observer`) in fixed windows of ``window_us`` and raises an
:class:`BusAlarm` — which the safety supervisor turns into a stop at its next pass (at once, through
:attr:`BusMonitor.on_alarm`, for a forged command that moves the motor) — when:

* one identifier the DBC defines sends more than its budget in a window (``per_id_limit``, or the budget the
  firmware sets for a faster cyclic frame): a **babbling node** (cause ``bus_flood``);
* frames with identifiers the DBC does not define exceed ``unknown_limit`` in a window (one stray frame is
  counted, not a flood);
* the bus is busier than ``load_limit`` over a window (a flood spread over many identifiers);
* more than ``error_limit`` error frames in a window (a disturbed bus: a bad transceiver, a stub, EMI;
  cause ``bus_error``; :mod:`firmware_sim.bus_errors`);
* a frame the DBC says only this controller sends (the ProtectiveStop 0x010, StepperCommand, …) arrives and
  this controller did not send it: a **second sender of our own identifier** (cause ``spoofed_frame``) — the
  receiver-side check CAN itself cannot make, since a frame carries no sender (a remote frame carries no data,
  so it impersonates nothing: it is counted as malformed).

What a real CAN bus can and cannot do here: arbitration is by identifier, the lowest wins, so a node flooding
at 0x001 beats the ProtectiveStop (0x010) on every arbitration on real CAN too, and no queueing discipline in
the stop's sender can change that. The answer is therefore (1) to stop the motor locally, not via the bus —
the drive's hard-wired enable line (:mod:`firmware_sim.enable_line`) — and (2) to detect the flood and say
so. Equal-identifier frames from two senders would collide on a real bus (a bit error in the data field, error
frames, retransmission); the timing model does not model error frames or fault confinement, it lets the frame
queued first win.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import can

from firmware_sim.bus import CanBus
from firmware_sim.errors import UnknownFrameError
from firmware_sim.frames import Frame, Node, StopCause, frame_for_id, info


class BusAlarm(NamedTuple):
    """One thing the monitor saw: when, which stop cause, the node it points at (None: unknown), why, and the
    frame it is about (None: a window's total, an unknown identifier, error frames)."""

    time_us: int
    cause: StopCause
    source: Node | None
    detail: str
    frame: Frame | None = None


@dataclass(frozen=True)
class MonitorLimits:
    """Budgets per window of ``window_us`` (see the module docstring)."""

    window_us: int = 10_000
    per_id_limit: int = 20
    unknown_limit: int = 4
    load_limit: float = 0.9
    error_limit: int = 8
    per_id: dict[int, int] = field(default_factory=dict)  # identifier → its own budget (fast cyclic frames)
    #: On a wall clock, frames delayed by the host's lateness complete in bursts: every budget is scaled by
    #: (window + slack) / window, as the deadlines get ``wall_clock_allowance_us``.
    slack_us: int = 0

    @property
    def scale(self) -> float:
        return (self.window_us + self.slack_us) / self.window_us


class BusMonitor:
    """Counts every frame on ``bus`` for the controller ``own`` and keeps :attr:`alarms` (first per kind)."""

    def __init__(self, bus: CanBus, own: Node, limits: MonitorLimits | None = None) -> None:
        self.own = own
        self.limits = limits if limits is not None else MonitorLimits()
        self._own_ids = frozenset(f.frame_id for f in Frame if info(f).sender is own)
        self._known: dict[int, Frame | None] = {}
        self.alarms: list[BusAlarm] = []
        #: Called with each alarm the instant it is raised, in the CAN controller's interrupt (the supervisor
        #: stops at once on a forged motion command there, rather than at its next pass).
        self.on_alarm: list[Callable[[BusAlarm], None]] = []
        self.frames = 0
        self.unknown = 0
        self.spoofed = 0
        self.own_stop_frames: list[int] = []  # completion times of this controller's ProtectiveStop frames
        self._window_start = -1
        self._counts: dict[int, int] = {}
        self._unknown_in_window = 0
        self._busy_in_window = 0
        self._errors_in_window = 0
        self.error_frames = 0
        self._raised: set[tuple[StopCause, int, int]] = set()
        self._kernel = bus.kernel
        self._budgets_for: MonitorLimits | None = None  # the limits the cached budgets below were derived from
        self._budget: dict[int, int] = {}
        self._budget_default = 0
        self._load_budget = 0.0
        self._error_budget = 0.0
        self._unknown_budget = 0.0
        bus.add_observer(self._on_frame)

    def _derive_budgets(self, lim: MonitorLimits) -> None:
        """Each window's budgets, scaled by ``lim.scale``: derived once per limits object, not per frame."""
        scale = lim.scale
        self._budget = {fid: round(n * scale) for fid, n in lim.per_id.items()}
        self._budget_default = round(lim.per_id_limit * scale)
        self._load_budget = lim.load_limit * lim.window_us * scale
        self._error_budget = lim.error_limit * scale
        self._unknown_budget = lim.unknown_limit * scale
        self._budgets_for = lim

    def _frame(self, frame_id: int) -> Frame | None:
        if frame_id not in self._known:
            try:
                self._known[frame_id] = frame_for_id(frame_id)
            except UnknownFrameError:
                self._known[frame_id] = None
        return self._known[frame_id]

    def _alarm(self, key: tuple[StopCause, int], cause: StopCause, source: Node | None, detail: str,
               frame: Frame | None = None) -> None:
        seen = (*key, self._window_start)  # once per kind and window: a flood that goes on is seen again after a reset
        if seen in self._raised:
            return
        self._raised.add(seen)
        alarm = BusAlarm(self._kernel.now, cause, source, detail, frame)
        self.alarms.append(alarm)
        for fn in self.on_alarm:
            fn(alarm)

    def _on_frame(self, msg: can.Message, sender: Node | None, busy_us: int) -> None:
        now = self._kernel.now
        lim = self.limits
        if lim is not self._budgets_for:
            self._derive_budgets(lim)
        start = now - now % lim.window_us
        if start != self._window_start:
            self._window_start = start
            self._counts.clear()
            self._unknown_in_window = 0
            self._busy_in_window = 0
            self._errors_in_window = 0
        if msg.is_error_frame:
            self.error_frames += 1
            self._errors_in_window += 1
            if self._errors_in_window > self._error_budget:
                self._alarm((StopCause.BUS_ERROR, -3), StopCause.BUS_ERROR, None,
                            f"{self._errors_in_window} error frames in {lim.window_us / 1000:g} ms (limit "
                            f"{lim.error_limit}): transmissions are being destroyed on the bus")
            return
        self.frames += 1
        fid = msg.arbitration_id
        std = not msg.is_extended_id
        frame = self._frame(fid) if std else None
        self._busy_in_window += busy_us
        window_ms = lim.window_us / 1000
        # A remote frame carries no data, so it cannot impersonate a command (it is counted as malformed).
        if std and fid in self._own_ids and sender is not self.own and not msg.is_remote_frame:
            self.spoofed += 1
            name = frame.value if frame is not None else hex(fid)
            self._alarm((StopCause.SPOOFED_FRAME, fid), StopCause.SPOOFED_FRAME, None,
                        f"{name} (0x{fid:03X}) on the bus that {self.own.value} did not send: a second sender of its "
                        "identifier (spoofed or babbling node)", frame)
        elif std and sender is self.own and frame is Frame.PROTECTIVE_STOP and msg.data and msg.data[0] & 1:
            self.own_stop_frames.append(now)
        if frame is None:
            self.unknown += 1
            self._unknown_in_window += 1
            if self._unknown_in_window > self._unknown_budget:
                self._alarm((StopCause.BUS_FLOOD, -1), StopCause.BUS_FLOOD, None,
                            f"{self._unknown_in_window} frames with identifiers the DBC does not define in "
                            f"{window_ms:g} ms (limit {lim.unknown_limit}; the latest 0x{fid:X}): a babbling node")
        else:
            n = self._counts[fid] = self._counts.get(fid, 0) + 1
            budget = self._budget.get(fid, self._budget_default)
            if n > budget:
                self._alarm((StopCause.BUS_FLOOD, fid), StopCause.BUS_FLOOD, info(frame).sender,
                            f"{frame.value} (0x{fid:03X}) sent {n} times in {window_ms:g} ms (budget {budget}): "
                            "a babbling node")
        if self._busy_in_window > self._load_budget:
            self._alarm((StopCause.BUS_FLOOD, -2), StopCause.BUS_FLOOD, None,
                        f"bus load above {100 * lim.load_limit:.0f} % within {window_ms:g} ms: a flood")
