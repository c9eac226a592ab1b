"""The wheelchair's CAN frames: ``neurehab.dbc`` loaded once with cantools, and typed helpers around it.

Every frame is defined by the DBC and encoded by cantools wherever its bytes leave the process; frames that stay
in memory, and decoding, use bit layouts derived from cantools' database and checked against cantools when the
DBC loads (:mod:`firmware_sim.frame_layout`). This module names things (enums of frames,
nodes and value tables that are checked against the DBC when the module loads) and turns cantools' errors into
:mod:`firmware_sim.errors` exceptions with one clear line each.

Frames, in priority order (the lower the identifier, the earlier it wins arbitration); standard 11-bit
identifiers, classic CAN, Intel byte order, unused bits zero:

=====  ======================  =============  =====  =====  ==============================================
id     frame                   sender         bytes  cycle  signals (unit, range)
=====  ======================  =============  =====  =====  ==============================================
0x010  ProtectiveStop          ARM_CTRL       5      event  StopActive (0/1), StopCause (:class:`StopCause`),
                                                            StopSource (:class:`NodeNumber`), StopCounter, E2ECrc
0x020  ResetCommand            OPERATOR       3      event  ResetAction (:class:`ResetAction`), ResetCounter,
                                                            E2ECrc
0x100  StepperCommand          ARM_CTRL       8      event  StepDelay (µs, 0…16 777 215), StepCount (steps,
                                                            0…65 535), StepDirection (:class:`StepDirection`),
                                                            CommandCounter (0…255), E2ECrc
0x110  StepperStatus           STEPPER        8      10 ms  Position (steps, ±1 000 000), StepperState
                                                            (:class:`StepperState`), StepperFault
                                                            (:class:`StepperFault`), CommandEcho, StepsRemaining
0x120  ForceTop                FORCE_TOP      4      2 ms   Force (N, 0.01 N, −300…300), SampleCounter
0x121  ForceBottom             FORCE_BOTTOM   4      2 ms   Force (N, 0.01 N, −300…300), SampleCounter
0x200  CoprocStatus            COPROC         8      event  InferenceLatency (µs, 0…65 535), Spikes (0…2²⁴−1),
                                                            TimeSteps (0…255), CoprocState (:class:`CoprocState`),
                                                            InferenceCounter
0x300  ControllerState         ARM_CTRL       6      100 ms Phase (:class:`Phase`), Repetition,
                                                            RepetitionsTarget, Angle (deg, 0.01°, ±180),
                                                            StopCause (:class:`StopCause`)
0x701  HeartbeatArmCtrl        ARM_CTRL       2      100 ms HeartbeatCounter (0…255), NodeState (:class:`NodeState`)
0x702  HeartbeatStepper        STEPPER        2      100 ms (same)
0x703  HeartbeatForceTop       FORCE_TOP      2      100 ms (same)
0x704  HeartbeatForceBottom    FORCE_BOTTOM   2      100 ms (same)
0x705  HeartbeatCoproc         COPROC         2      100 ms (same)
=====  ======================  =============  =====  =====  ==============================================

"event" frames carry ``GenMsgSendType = Event`` and ``GenMsgCycleTime = 0``, which cantools reads as "no
cycle time", so :class:`cantools.tester.Tester` sends them only when asked. The DBC's ``Baudrate`` (500 kbit/s)
is the default bit rate of :class:`firmware_sim.bus.CanBus`; its ``DBName`` makes cantools name the bus
:data:`BUS_NAME`, which a ``Tester`` is given as ``bus_name``.

Signal values are numbers: scaled floats for scaled signals (Force, Angle), ints otherwise; value-table signals
take and return the ints of the enums below (an ``IntEnum`` member may be passed directly).

**End-to-end protection** (after AUTOSAR's E2E profiles) of the safety-relevant frames (:data:`E2E_FRAMES`:
the stop, the reset, the stepper command): their last byte ``E2ECrc`` is a CRC-8 (SAE J1850: polynomial 0x1D,
initial value and final XOR 0xFF) over the identifier (2 bytes, little-endian) and every other data byte
(:func:`e2e_crc`); the frame's own counter (``StopCounter``, ``ResetCounter``, ``CommandCounter``) is its alive
counter. :func:`encode` fills the CRC when the caller leaves ``E2ECrc`` out (a bench tool that encodes with
cantools itself adds it with :func:`with_e2e`); :func:`decode` checks it and raises :class:`E2EError` — delivered
by the bus as an invalid frame — when it does not match. The CRC protects against corruption and against
senders that do not implement the profile (fuzz, babbling nodes), not against an attacker who does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum, IntEnum
from functools import lru_cache
from pathlib import Path
from typing import Any, Union

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from firmware_sim.frame_layout import Layout, build_layouts
from firmware_sim.errors import (
    E2EError,
    FrameFormatError,
    FrameLengthError,
    SignalError,
    SignalRangeError,
    UnknownFrameError,
)

__all__ = [
    "DBC_PATH",
    "BUS_NAME",
    "Frame",
    "Node",
    "NodeNumber",
    "Phase",
    "StopCause",
    "ResetAction",
    "StepDirection",
    "StepperState",
    "StepperFault",
    "CoprocState",
    "NodeState",
    "FrameInfo",
    "SignalValue",
    "database",
    "info",
    "frames_by_priority",
    "frame_for_id",
    "heartbeat_frame",
    "default_bitrate",
    "encode",
    "decode",
    "E2E_FRAMES",
    "E2E_SIGNAL",
    "e2e_crc",
    "with_e2e",
]

#: The shipped DBC file.
DBC_PATH: Path = Path(__file__).with_name("neurehab.dbc")
#: The bus name cantools gives every message of the DBC (its ``DBName`` attribute).
BUS_NAME = "NeuRehab"

#: A signal value as encode takes it and decode returns it.
SignalValue = Union[int, float]


class Frame(str, Enum):
    """Every frame of the DBC; the value is the DBC message name."""

    PROTECTIVE_STOP = "ProtectiveStop"
    RESET_COMMAND = "ResetCommand"
    STEPPER_COMMAND = "StepperCommand"
    STEPPER_STATUS = "StepperStatus"
    FORCE_TOP = "ForceTop"
    FORCE_BOTTOM = "ForceBottom"
    COPROC_STATUS = "CoprocStatus"
    CONTROLLER_STATE = "ControllerState"
    HEARTBEAT_ARM_CTRL = "HeartbeatArmCtrl"
    HEARTBEAT_STEPPER = "HeartbeatStepper"
    HEARTBEAT_FORCE_TOP = "HeartbeatForceTop"
    HEARTBEAT_FORCE_BOTTOM = "HeartbeatForceBottom"
    HEARTBEAT_COPROC = "HeartbeatCoproc"

    @property
    def frame_id(self) -> int:
        """The frame's 11-bit identifier."""
        return info(self).frame_id


class Node(str, Enum):
    """The DBC's nodes (``BU_``); the value is the DBC node name."""

    ARM_CTRL = "ARM_CTRL"
    STEPPER = "STEPPER"
    FORCE_TOP = "FORCE_TOP"
    FORCE_BOTTOM = "FORCE_BOTTOM"
    COPROC = "COPROC"
    OPERATOR = "OPERATOR"

    @property
    def number(self) -> NodeNumber:
        """The node's number (DBC attribute ``NodeNumber``; heartbeat identifier 0x700 + number)."""
        return NodeNumber[self.name]


class NodeNumber(IntEnum):
    """Node numbers, as carried by ``ProtectiveStop.StopSource`` (0: no node)."""

    NONE = 0
    ARM_CTRL = 1
    STEPPER = 2
    FORCE_TOP = 3
    FORCE_BOTTOM = 4
    COPROC = 5
    OPERATOR = 6


class Phase(IntEnum):
    """Exercise phase (``ControllerState.Phase``)."""

    IDLE = 0
    HOMING = 1
    FLEXION = 2
    EXTENSION = 3
    REST = 4
    PROTECTIVE_STOP = 5
    FAULT = 6


class StopCause(IntEnum):
    """Why a protective stop started (``ProtectiveStop.StopCause``, ``ControllerState.StopCause``)."""

    NONE = 0
    FORCE_LIMIT = 1
    STEPPER_STALL = 2
    MISSED_STEP = 3
    SENSOR_DEADLINE = 4
    COPROC_DEADLINE = 5
    CONTROL_DEADLINE = 6
    SIGNAL_INVALID = 7
    HEARTBEAT_LOST = 8
    OPERATOR = 9
    WATCHDOG = 10
    INTERNAL_FAULT = 11
    MOTION_WHILE_STOPPED = 12
    BUS_FLOOD = 13
    SPOOFED_FRAME = 14
    STOP_NOT_SENT = 15
    E2E_ERROR = 16
    BUS_ERROR = 17


class ResetAction(IntEnum):
    """What an explicit reset clears (``ResetCommand.ResetAction``)."""

    NONE = 0
    CLEAR_STOP = 1
    CLEAR_FAULT = 2
    REBOOT = 3


class StepDirection(IntEnum):
    """``StepperCommand.StepDirection``: positive raises the arm (the shoulder angle increases)."""

    POSITIVE = 0
    NEGATIVE = 1


class StepperState(IntEnum):
    """``StepperStatus.StepperState``."""

    IDLE = 0
    MOVING = 1
    HOLDING = 2
    STOPPED = 3
    FAULT = 4


class StepperFault(IntEnum):
    """``StepperStatus.StepperFault``."""

    NONE = 0
    STALL = 1
    MISSED_STEP = 2
    DRIVER_ERROR = 3


class CoprocState(IntEnum):
    """``CoprocStatus.CoprocState``."""

    IDLE = 0
    READY = 1
    BUSY = 2
    NO_IMAGE = 3
    FAULT = 4


class NodeState(IntEnum):
    """``Heartbeat*.NodeState``."""

    BOOT = 0
    OPERATIONAL = 1
    SAFE_STOP = 2
    FAULT = 3


@dataclass(frozen=True)
class FrameInfo:
    """What the DBC says about one frame.

    ``priority`` is the frame's rank in arbitration, 0 for the highest (the lowest identifier);
    ``cycle_time_ms`` is ``None`` for event frames; ``signals`` are the signal names in start-bit order;
    ``ranges`` maps each signal to its DBC (minimum, maximum) in physical units.
    """

    frame: Frame
    frame_id: int
    length: int
    sender: Node
    receivers: tuple[Node, ...]
    cycle_time_ms: int | None
    priority: int
    signals: tuple[str, ...]
    ranges: Mapping[str, tuple[float, float]]
    units: Mapping[str, str]


# Value-table enums and the signals that carry them: checked against the DBC's VAL_ entries at load time, so an
# edit of the DBC cannot leave the Python names silently out of step.
_CHOICE_ENUMS: tuple[tuple[Frame, str, type[IntEnum]], ...] = (
    (Frame.PROTECTIVE_STOP, "StopCause", StopCause),
    (Frame.PROTECTIVE_STOP, "StopSource", NodeNumber),
    (Frame.RESET_COMMAND, "ResetAction", ResetAction),
    (Frame.STEPPER_COMMAND, "StepDirection", StepDirection),
    (Frame.STEPPER_STATUS, "StepperState", StepperState),
    (Frame.STEPPER_STATUS, "StepperFault", StepperFault),
    (Frame.COPROC_STATUS, "CoprocState", CoprocState),
    (Frame.CONTROLLER_STATE, "Phase", Phase),
    (Frame.CONTROLLER_STATE, "StopCause", StopCause),
    (Frame.HEARTBEAT_ARM_CTRL, "NodeState", NodeState),
    (Frame.HEARTBEAT_STEPPER, "NodeState", NodeState),
    (Frame.HEARTBEAT_FORCE_TOP, "NodeState", NodeState),
    (Frame.HEARTBEAT_FORCE_BOTTOM, "NodeState", NodeState),
    (Frame.HEARTBEAT_COPROC, "NodeState", NodeState),
)


class _Db:
    """The loaded database and the look-up tables built from it once."""

    def __init__(self, path: Path) -> None:
        self.db: Database = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        names = {m.name for m in self.db.messages}
        missing = [f.value for f in Frame if f.value not in names]
        extra = sorted(names - {f.value for f in Frame})
        if missing or extra:
            raise RuntimeError(f"{path}: Frame enum and DBC disagree (missing {missing}, not in enum {extra})")
        node_names = {n.name for n in self.db.nodes}
        if node_names != {n.value for n in Node}:
            raise RuntimeError(f"{path}: Node enum {sorted(n.value for n in Node)} != BU_ {sorted(node_names)}")
        for n in self.db.nodes:
            number = n.dbc.attributes["NodeNumber"].value if n.dbc is not None else None
            if number != Node(n.name).number:
                raise RuntimeError(f"{path}: node {n.name} has NodeNumber {number}, enum says {int(Node(n.name).number)}")
        self.by_frame: dict[Frame, DbcMessage] = {Frame(m.name): m for m in self.db.messages}
        self.by_id: dict[int, Frame] = {}
        for m in self.db.messages:
            if m.is_extended_frame or m.is_fd or m.frame_id > 0x7FF:
                raise RuntimeError(f"{path}: {m.name} is not a classic CAN frame with an 11-bit identifier")
            self.by_id[m.frame_id] = Frame(m.name)
        ordered = sorted(self.db.messages, key=lambda m: m.frame_id)
        self.info: dict[Frame, FrameInfo] = {}
        for rank, m in enumerate(ordered):
            if len(m.senders) != 1:
                raise RuntimeError(f"{path}: {m.name} must have exactly one sender, has {m.senders}")
            receivers = sorted({r for s in m.signals for r in s.receivers}, key=lambda r: Node(r).number)
            self.info[Frame(m.name)] = FrameInfo(
                frame=Frame(m.name),
                frame_id=m.frame_id,
                length=m.length,
                sender=Node(m.senders[0]),
                receivers=tuple(Node(r) for r in receivers),
                cycle_time_ms=m.cycle_time,
                priority=rank,
                signals=tuple(s.name for s in m.signals),
                ranges={s.name: (float(s.minimum), float(s.maximum)) for s in m.signals},
                units={s.name: s.unit or "" for s in m.signals},
            )
        for frame, signal, enum in _CHOICE_ENUMS:
            choices = self.by_frame[frame].get_signal_by_name(signal).choices or {}
            dbc = {int(k): str(v) for k, v in choices.items()}
            ours = {int(e): e.name.lower() if enum is not NodeNumber else e.name for e in enum}
            if enum is NodeNumber:
                ours[0] = "none"
            if dbc != ours:
                raise RuntimeError(f"{path}: {frame.value}.{signal} value table {dbc} != {enum.__name__} {ours}")
        # Bit layouts validated against cantools now, for the frames that stay in this process (frame_layout).
        layouts = build_layouts(self.db.messages)
        self.layouts: dict[Frame, Layout] = {f: layouts[f.value] for f in Frame if f.value in layouts}
        # Per-frame codec tables for encode/decode (one dict look-up a frame instead of several).
        # encode's whole table per frame: (DBC message, ranges, layout or None, E2E?, identifier, length)
        self.senders: dict[Frame, tuple[DbcMessage, Mapping[str, tuple[float, float]], Layout | None, bool, int,
                                        int]] = {
            f: (m, self.info[f].ranges, self.layouts.get(f), f in E2E_FRAMES, m.frame_id, m.length)
            for f, m in ((f, self.by_frame[f]) for f in Frame)}
        # decode's whole table per identifier: (frame, DBC message, length, range limits, layout or None, E2E?)
        self.receivers: dict[int, tuple[Frame, DbcMessage, int, tuple[tuple[str, float, float], ...], Layout | None,
                                        bool]] = {
            fid: (f, self.by_frame[f], self.by_frame[f].length,
                  tuple((k, lo, hi) for k, (lo, hi) in self.info[f].ranges.items()), self.layouts.get(f),
                  f in E2E_FRAMES)
            for fid, f in self.by_id.items()}
        self.heartbeats: dict[Node, Frame] = {}
        for frame in Frame:
            if frame.value.startswith("Heartbeat"):
                self.heartbeats[self.info[frame].sender] = frame
        bus = self.db.buses[0] if self.db.buses else None
        self.bitrate = int(bus.baudrate) if bus is not None and bus.baudrate else 500_000
        self.bus_name = bus.name if bus is not None else None


@lru_cache(maxsize=1)
def _load() -> _Db:
    return _Db(DBC_PATH)


def database() -> Database:
    """The cantools database of ``neurehab.dbc`` (loaded once per process; do not modify it)."""
    return _load().db


def info(frame: Frame) -> FrameInfo:
    """Metadata of ``frame``: identifier, length, sender, receivers, cycle time, priority rank, signals."""
    return _load().info[Frame(frame)]


def frames_by_priority() -> tuple[FrameInfo, ...]:
    """Every frame's metadata, highest priority (lowest identifier) first."""
    return tuple(sorted(_load().info.values(), key=lambda i: i.frame_id))


def frame_for_id(frame_id: int) -> Frame:
    """The frame with this 11-bit identifier; :class:`UnknownFrameError` if the DBC defines none."""
    try:
        return _load().by_id[frame_id]
    except KeyError:
        raise UnknownFrameError(f"CAN id 0x{frame_id:03X} is not defined in {DBC_PATH.name}") from None


def heartbeat_frame(node: Node) -> Frame:
    """The heartbeat frame ``node`` sends; :class:`UnknownFrameError` for a node without one (OPERATOR)."""
    try:
        return _load().heartbeats[Node(node)]
    except KeyError:
        raise UnknownFrameError(f"node {Node(node).value} sends no heartbeat in {DBC_PATH.name}") from None


def default_bitrate() -> int:
    """The bit rate the DBC declares (attribute ``Baudrate``), in bit/s."""
    return _load().bitrate


#: The frames with end-to-end protection, and the name of their CRC signal (the frame's last byte).
E2E_FRAMES: frozenset[Frame] = frozenset({Frame.PROTECTIVE_STOP, Frame.RESET_COMMAND, Frame.STEPPER_COMMAND})
E2E_SIGNAL = "E2ECrc"


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def e2e_crc(frame_id: int, data: bytes) -> int:
    """CRC-8 SAE J1850 over ``frame_id`` (2 bytes, little-endian) and ``data`` without its last byte (the CRC)."""
    crc = 0xFF
    for b in (frame_id & 0xFF, (frame_id >> 8) & 0xFF, *data[:-1]):
        crc = _CRC8[crc ^ b]
    return crc ^ 0xFF


def with_e2e(frame: Frame, signals: Mapping[str, SignalValue]) -> dict[str, SignalValue]:
    """``signals`` with the ``E2ECrc`` they need (for a bench tool that encodes with cantools itself)."""
    frame = Frame(frame)
    out = {k: v for k, v in signals.items() if k != E2E_SIGNAL}
    if frame not in E2E_FRAMES:
        return out
    msg = encode(frame, out)
    out[E2E_SIGNAL] = msg.data[-1]
    return out


def _check_values(frame: Frame, signals: Mapping[str, Any], ranges: Mapping[str, tuple[float, float]]) -> None:
    if signals.keys() != ranges.keys():  # the same set of names (one C-level comparison)
        unknown = [k for k in signals if k not in ranges]
        if unknown:
            raise SignalError(f"{frame.value} has no signal {unknown[0]!r}; its signals are {sorted(ranges)}")
        missing = [k for k in ranges if k not in signals]
        raise SignalError(f"{frame.value} needs signal {missing[0]!r}; give all of {sorted(ranges)}")
    for name, value in signals.items():
        lo, hi = ranges[name]
        if value.__class__ is not int and value.__class__ is not float:  # fast path for the common types
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise SignalError(f"{frame.value}.{name} = {value!r} is not a number")
        if not lo <= value <= hi:
            if not math.isfinite(value):
                raise SignalRangeError(f"{frame.value}.{name} = {value!r} is not finite; send a number in "
                                       f"{lo:g}..{hi:g}", frame=frame, signals=(name,))
            raise SignalRangeError(f"{frame.value}.{name} = {value!r} is outside its DBC range {lo:g}..{hi:g}",
                                   frame=frame, signals=(name,))


def encode(frame: Frame, signals: Mapping[str, SignalValue], *, timestamp_s: float = 0.0,
           local: bool = False) -> can.Message:
    """Encode ``signals`` (every signal of ``frame``, physical units) into a python-can message.

    The message has the frame's standard 11-bit identifier, its DBC length, and ``timestamp_s`` (seconds).
    Raises :class:`SignalError` for a missing, unknown or non-numeric signal and :class:`SignalRangeError` for
    a NaN, infinite or out-of-range one (a value that needs more resolution than the signal's scale is rounded
    by cantools to the nearest step).

    ``local``: the bytes stay in this process (the emulated bus with no log writer and an in-process wire), so
    the frame's precomputed layout (:mod:`firmware_sim.frame_layout`, checked against cantools when the DBC
    loaded) packs them; the bytes are the same. Otherwise cantools encodes.
    """
    if frame.__class__ is not Frame:
        frame = Frame(frame)
    message, ranges, layout, e2e, frame_id, length = _load().senders[frame]
    fill_crc = e2e and E2E_SIGNAL not in signals
    if fill_crc:
        signals = {**signals, E2E_SIGNAL: 0}
    _check_values(frame, signals, ranges)
    data = layout.pack(signals) if local and layout is not None else None
    if data is None:
        try:
            # strict=False: _check_values has done cantools' range check already (and the DBC ranges fit the bits).
            data = message.encode(signals if isinstance(signals, dict) else dict(signals), scaling=True,
                                  padding=False, strict=False)
        except Exception as exc:  # cantools' EncodeError et al.: name the frame, keep one line
            raise SignalRangeError(f"{frame.value}: {exc}", frame=frame) from None
    if fill_crc:
        data = bytearray(data)
        data[-1] = e2e_crc(frame_id, data)
    return can.Message(timestamp=timestamp_s, arbitration_id=frame_id, is_extended_id=False, data=data, dlc=length)


def decode(msg: can.Message, *, check_range: bool = True) -> tuple[Frame, dict[str, SignalValue]]:
    """Decode a received python-can message into (frame, signals in physical units).

    Raises :class:`FrameFormatError` for an extended-id, remote, error or CAN FD frame,
    :class:`UnknownFrameError` for an identifier the DBC does not define, :class:`FrameLengthError` when the
    data length is not the DBC's, and (with ``check_range``) :class:`E2EError` when a protected frame's CRC does
    not match and :class:`SignalRangeError` when a decoded value lies outside its DBC range — the error's
    ``decoded`` holds all decoded signals.
    """
    if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
        kind = ("error" if msg.is_error_frame else "remote" if msg.is_remote_frame
                else "extended-id" if msg.is_extended_id else "CAN FD")
        raise FrameFormatError(f"{kind} frame 0x{msg.arbitration_id:X} is not a frame of {DBC_PATH.name}")
    entry = _load().receivers.get(msg.arbitration_id)
    if entry is None:
        frame_for_id(msg.arbitration_id)  # raises UnknownFrameError
    frame, message, length, limits, layout, e2e = entry  # type: ignore[misc]
    data = bytes(msg.data)
    if len(data) != length:
        raise FrameLengthError(f"{frame.value} (0x{message.frame_id:03X}) has {len(data)} data bytes, "
                               f"the DBC says {message.length}")
    # the layout cantools' decode was checked against at load (frame_layout); cantools for any other frame
    values = (layout.unpack(data) if layout is not None
              else message.decode_simple(data, decode_choices=False, scaling=True))
    if check_range:
        if e2e:
            want = e2e_crc(message.frame_id, data)
            if data[-1] != want:
                raise E2EError(f"{frame.value} (0x{message.frame_id:03X}) fails its end-to-end check: E2ECrc "
                               f"0x{data[-1]:02X}, its identifier and data give 0x{want:02X} (a corrupted frame, or a "
                               "sender without the E2E profile)", frame=frame, signals=(E2E_SIGNAL,),
                               decoded=dict(values))
        for k, lo, hi in limits:
            if not lo <= values[k] <= hi:
                ranges = _load().info[frame].ranges
                bad = tuple(k for k, v in values.items() if not ranges[k][0] <= v <= ranges[k][1])
                k = bad[0]
                raise SignalRangeError(f"{frame.value}.{k} = {values[k]!r} is outside its DBC range "
                                       f"{ranges[k][0]:g}..{ranges[k][1]:g}", frame=frame, signals=bad,
                                       decoded=dict(values))
    return frame, values  # type: ignore[return-value]
