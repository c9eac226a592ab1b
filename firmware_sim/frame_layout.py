"""Precomputed bit layouts of the DBC's frames, for frames that never leave the process.

cantools packs and unpacks a frame through bitstruct format strings, multiplexer look-ups and per-signal
dispatch: about 20 µs a frame in CPython, paid by every frame of the emulated bus (≈ 1 300 a second of virtual
time). The DBC's frames are plain: Intel byte order, integer raw values, no multiplexing. A :class:`Layout`
holds, per signal, its shift, mask, sign and cantools' own conversion object, so that

* :meth:`Layout.pack` turns physical values into the data bytes with the conversion's
  ``numeric_scaled_to_raw`` (cantools' arithmetic, the same rounding) and shifts and masks, and
* :meth:`Layout.unpack` turns data bytes into physical values with the conversion's ``raw_to_scaled``
  arithmetic (``raw * scale + offset``; identity conversions return the raw int, as cantools does).

A layout is built only for a message it can represent exactly, and is then **validated against cantools** when
the DBC loads (:func:`build_layouts`): every signal's edges and a fixed-seed batch of random values must pack
to cantools' bytes, and random payloads must unpack to cantools' values (same values, same types). A message
that fails, or one with big-endian, float or multiplexed signals, gets no layout and keeps going through
cantools. Where bytes leave the process (a log writer, a ``socketcan`` or ``remote`` wire) the bus encodes with
cantools all the same (:mod:`firmware_sim.bus`): the layouts only replace work whose result stays in memory.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Mapping
from typing import Any

from cantools.database.can import Message as DbcMessage
from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion

__all__ = ["Layout", "build_layouts"]

#: Random values per signal and random payloads per message checked against cantools at load.
_CHECKS = 64


def _base(conversion: Any) -> Any:
    """A value-table conversion's numeric conversion (``decode_choices=False`` uses only that)."""
    return getattr(conversion, "_conversion", conversion)


class Layout:
    """One message's signals as (name, shift, mask, sign bit, conversion); see the module docstring."""

    __slots__ = ("name", "length", "_decoders", "_packers")

    def __init__(self, message: DbcMessage) -> None:
        self.name = message.name
        self.length = message.length
        decoders = []
        # What pack runs per signal, in one tuple: (name, shift, mask, to_raw, lo, hi). ``to_raw`` is the
        # conversion's own bound ``numeric_scaled_to_raw`` (cantools' arithmetic), except an integer identity
        # conversion, whose method is ``round(value)``: the builtin itself then, one Python call less a signal.
        packers = []
        for s in message.signals:
            conv = s.conversion
            base = _base(conv)
            mask = (1 << s.length) - 1
            sign = 1 << (s.length - 1) if s.is_signed else 0
            if isinstance(base, IdentityConversion):
                decoders.append((s.name, s.start, mask, sign, None, None))
            else:
                decoders.append((s.name, s.start, mask, sign, base.scale, base.offset))
            lo, hi = (-sign, mask - sign) if sign else (0, mask)
            to_raw = (round if conv is base and isinstance(base, IdentityConversion) and not base.is_float
                      else conv.numeric_scaled_to_raw)
            packers.append((s.name, s.start, mask, to_raw, lo, hi))
        self._decoders = tuple(decoders)
        self._packers = tuple(packers)

    @staticmethod
    def representable(message: DbcMessage) -> bool:
        """Whether this class can lay ``message`` out exactly (else cantools keeps it)."""
        if message.is_multiplexed() or message.is_container or not message.signals:
            return False
        for s in message.signals:
            base = _base(s.conversion)
            if s.byte_order != "little_endian" or s.conversion.is_float or s.multiplexer_ids:
                return False
            if not isinstance(base, (IdentityConversion, LinearConversion, LinearIntegerConversion)):
                return False
            if s.start + s.length > 8 * message.length:
                return False
        return True

    def pack(self, signals: Mapping[str, Any]) -> bytes | None:
        """The data bytes of ``signals`` (every signal, range-checked by the caller); ``None`` when a raw
        value does not fit its bits (the caller then lets cantools encode, and raise)."""
        packed = 0
        for name, shift, mask, to_raw, lo, hi in self._packers:
            raw = to_raw(signals[name])
            if raw < lo or raw > hi:
                return None
            packed |= (raw & mask) << shift
        return packed.to_bytes(self.length, "little")

    def unpack(self, data: bytes) -> dict[str, int | float]:
        """Physical values of ``data`` (exactly ``length`` bytes), in the DBC's signal order."""
        v = int.from_bytes(data, "little")
        out: dict[str, int | float] = {}
        for name, shift, mask, sign, scale, offset in self._decoders:
            raw = (v >> shift) & mask
            if sign and raw & sign:
                raw -= sign << 1
            out[name] = raw if scale is None else raw * scale + offset
        return out


def _edge_values(message: DbcMessage, rng: random.Random) -> Iterable[dict[str, Any]]:
    """Signal dicts within the DBC ranges: every signal at its minimum, its maximum, zero, then random values."""
    sigs = message.signals

    def clamp(s: Any, x: float) -> float:
        return min(max(x, s.minimum), s.maximum)

    def typed(s: Any, x: float) -> int | float:
        base = _base(s.conversion)
        if isinstance(base, IdentityConversion) or (isinstance(base, LinearIntegerConversion)):
            return int(round(x))
        return x

    yield {s.name: typed(s, s.minimum) for s in sigs}
    yield {s.name: typed(s, s.maximum) for s in sigs}
    yield {s.name: typed(s, clamp(s, 0)) for s in sigs}
    for _ in range(_CHECKS):
        row = {}
        for s in sigs:
            x = rng.uniform(s.minimum, s.maximum)
            base = _base(s.conversion)
            if not isinstance(base, IdentityConversion):
                x = round(x, rng.choice((0, 1, 2, 3, 6)))  # on and between the scale's steps
            row[s.name] = typed(s, clamp(s, x))
        yield row


def _agrees(layout: Layout, message: DbcMessage, rng: random.Random) -> bool:
    for values in _edge_values(message, rng):
        want = message.encode(values, scaling=True, padding=False, strict=False)
        if layout.pack(values) != want:
            return False
    for _ in range(_CHECKS):
        data = bytes(rng.getrandbits(8) for _ in range(message.length))
        want = message.decode_simple(data, decode_choices=False, scaling=True)
        got = layout.unpack(data)
        if list(got) != list(want) or any(type(got[k]) is not type(want[k]) or got[k] != want[k] for k in want):
            return False
    return True


def build_layouts(messages: Iterable[DbcMessage], seed: int = 0) -> dict[str, Layout]:
    """Layouts by message name, for the messages a :class:`Layout` represents and that agree with cantools."""
    rng = random.Random(seed)
    out = {}
    for m in messages:
        if Layout.representable(m):
            layout = Layout(m)
            if _agrees(layout, m, rng):
                out[m.name] = layout
    return out
