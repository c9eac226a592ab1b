"""How long a classic CAN frame occupies the bus: its bits, stuffing included, at a bit rate.

A classic data frame with a standard 11-bit identifier and ``n`` data bytes is, on the wire (ISO 11898-1):

====================================  =========  ==========
field                                  bits       stuffed?
====================================  =========  ==========
SOF                                    1          yes
identifier                             11         yes
RTR, IDE, r0                           3          yes
DLC                                    4          yes
data                                   8·n        yes
CRC sequence (CRC-15)                  15         yes
CRC delimiter, ACK slot, ACK delimiter 3          no
end of frame                           7          no
intermission (interframe space)        3          no
====================================  =========  ==========

So ``34 + 8n`` bits are subject to bit stuffing (after five equal bits the transmitter inserts one of the
opposite value, which itself counts towards the next run) and ``13`` are not: a frame takes
``47 + 8n + s`` bit times from its SOF until the bus may carry the next SOF, where ``s`` is the number of stuff
bits. Receivers have the frame at the end of its EOF, ``3`` bit times (the intermission) before that.

Two ways to count ``s`` (:class:`Stuffing`):

- ``EXACT`` builds the real unstuffed bit sequence of the frame — SOF, identifier, RTR, IDE, r0, DLC, the data
  bytes most significant bit first, and the CRC-15 (generator 0x4599, initial value 0) computed over those
  bits — and counts the stuff bits the transmitter would insert, up to and including one after the last CRC
  bit. This is the frame's true duration.
- ``WORST_CASE`` uses the bound ``s = ⌊(34 + 8n − 1) / 4⌋`` (Davis, Burns, Bril and Lukkien, "Controller Area
  Network (CAN) schedulability analysis: refuted, revisited and revised", Real-Time Systems 35, 2007), which
  gives the 135-bit 8-byte frame of response-time analysis.

A duration in microseconds is rounded up to the next whole microsecond (exact at 125, 250, 500 and 1000
kbit/s, where a bit is 8, 4, 2 or 1 µs).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum
from functools import cached_property

__all__ = [
    "Stuffing",
    "FrameBits",
    "CRC15_POLY",
    "STUFFED_OVERHEAD_BITS",
    "UNSTUFFED_TAIL_BITS",
    "INTERMISSION_BITS",
    "crc15",
    "unstuffed_bits",
    "count_stuff_bits",
    "worst_case_stuff_bits",
    "frame_bits",
    "bits_to_us",
]

#: CAN's CRC-15 generator x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1 (the x^15 term implicit).
CRC15_POLY = 0x4599
#: Stuffed bits of a standard data frame besides its data: SOF 1 + id 11 + RTR/IDE/r0 3 + DLC 4 + CRC 15.
STUFFED_OVERHEAD_BITS = 34
#: CRC delimiter 1 + ACK slot 1 + ACK delimiter 1 + EOF 7: never stuffed, part of the frame.
UNSTUFFED_TAIL_BITS = 10
#: Intermission between frames: the bus is busy for it, but the frame is already received.
INTERMISSION_BITS = 3


class Stuffing(Enum):
    """How :func:`frame_bits` counts stuff bits."""

    EXACT = "exact"
    WORST_CASE = "worst_case"


@dataclass(frozen=True)
class FrameBits:
    """A frame's length on the wire in bits: ``stuffable`` + ``stuff`` + ``tail`` + ``intermission``."""

    stuffable: int
    stuff: int
    tail: int = UNSTUFFED_TAIL_BITS
    intermission: int = INTERMISSION_BITS

    @cached_property  # FrameBits objects are shared (see _bits): computed once each
    def to_eof(self) -> int:
        """Bits from SOF to the end of EOF: when receivers have the frame."""
        return self.stuffable + self.stuff + self.tail

    @cached_property
    def total(self) -> int:
        """Bits from SOF until the next SOF may start (intermission included): the bus time it takes."""
        return self.to_eof + self.intermission


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte << 7  # the byte enters at the top of the 15-bit register
        for _ in range(8):
            c = ((c << 1) ^ CRC15_POLY) if c & 0x4000 else (c << 1)
            c &= 0x7FFF
        table.append(c)
    return tuple(table)


_TABLE = _crc_table()


def _crc_bits(crc: int, bits: str) -> int:
    for b in bits:
        if (b == "1") != bool(crc & 0x4000):
            crc = ((crc << 1) ^ CRC15_POLY) & 0x7FFF
        else:
            crc = (crc << 1) & 0x7FFF
    return crc


def _crc_bytes(crc: int, data: bytes) -> int:
    table = _TABLE
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
    return crc


def crc15(bits: str) -> int:
    """CAN CRC-15 of a string of ``'0'``/``'1'`` (the unstuffed bits from SOF to the end of the data field)."""
    return _crc_bits(0, bits)


# The 19 header bits (SOF, id, RTR, IDE, r0, DLC) as an integer, and the CRC register after them, depend only on
# (id, DLC): computed once per pair.
_HEADER: dict[tuple[int, int], tuple[int, int]] = {}


def _header(frame_id: int, dlc: int) -> tuple[int, int]:
    key = (frame_id, dlc)
    hit = _HEADER.get(key)
    if hit is None:
        if not 0 <= frame_id <= 0x7FF:
            raise ValueError(f"frame id 0x{frame_id:X} is not an 11-bit identifier")
        if not 0 <= dlc <= 8:
            raise ValueError(f"DLC {dlc} is not 0..8 (classic CAN)")
        bits = "0" + format(frame_id, "011b") + "000" + format(dlc, "04b")
        hit = (int(bits, 2), _crc_bits(0, bits))
        _HEADER[key] = hit
    return hit


def _stream(frame_id: int, data: bytes) -> tuple[int, int]:
    """The stuffable bits SOF … CRC sequence as (integer, most significant bit first; length 34 + 8n)."""
    header, crc = _header(frame_id, len(data))
    crc = _crc_bytes(crc, data)
    n = len(data)
    value = ((header << (8 * n)) | int.from_bytes(data, "big")) << 15 | crc
    return value, STUFFED_OVERHEAD_BITS + 8 * n


def unstuffed_bits(frame_id: int, data: bytes) -> str:
    """The stuffable part of a standard data frame as it is before stuffing: SOF … CRC sequence (34 + 8n bits)."""
    value, length = _stream(frame_id, data)
    return format(value, f"0{length}b")


_RUNS = re.compile(r"0+|1+")


def count_stuff_bits(bits: str) -> int:
    """Stuff bits a transmitter inserts into ``bits`` (after every five equal bits, stuff bits included).

    Works run by run: a run of ``L`` equal bits that starts right after a stuff bit of its own value (``c0 =
    1``; the stuff bit is the opposite of the previous run, so of this run's value) needs ``(c0 + L) // 5``
    stuff bits, and ends on one exactly when ``(c0 + L) % 5 == 0``. :func:`frame_bits` gets the same count from
    a table-driven state machine over 8-bit chunks (tested equal to this).
    """
    count = 0
    c0 = 0
    for m in _RUNS.finditer(bits):
        n = c0 + m.end() - m.start()
        s = n // 5
        count += s
        c0 = 1 if s and n % 5 == 0 else 0
    return count


# The same count as a state machine over 8-bit chunks, for speed: the state is 0 before the first bit, else
# 1 + 4·last_bit + (run − 1) with run = 1..4 equal bits (stuff bits included) ending the stream so far.
def _step_bit(state: int, bit: int) -> tuple[int, int]:
    if state == 0:
        return 1 + 4 * bit, 0
    last, run = divmod(state - 1, 4)
    run += 1
    if bit != last:
        return 1 + 4 * bit, 0
    if run + 1 == 5:  # five equal bits: insert the opposite bit, which starts a run of one
        return 1 + 4 * (1 - bit), 1
    return 1 + 4 * bit + run, 0


def _chunk_tables() -> tuple[tuple[tuple[int, ...], ...], ...]:
    tables = [()]
    for width in range(1, 9):
        per_state = []
        for state in range(9):
            row = []
            for value in range(1 << width):
                st, count = state, 0
                for i in range(width - 1, -1, -1):
                    st, c = _step_bit(st, (value >> i) & 1)
                    count += c
                row.append(st | (count << 4))
            per_state.append(tuple(row))
        tables.append(tuple(per_state))
    return tuple(tables)


_CHUNKS = _chunk_tables()


def _count_stuff_stream(value: int, length: int) -> int:
    table8 = _CHUNKS[8]
    state = 0
    total = 0
    shift = length - 8
    while shift >= 0:
        e = table8[state][(value >> shift) & 0xFF]
        state = e & 15
        total += e >> 4
        shift -= 8
    rest = shift + 8
    if rest:
        total += _CHUNKS[rest][state][value & ((1 << rest) - 1)] >> 4
    return total


def worst_case_stuff_bits(n_bytes: int) -> int:
    """The largest number of stuff bits a standard data frame of ``n_bytes`` can need: ⌊(34 + 8n − 1)/4⌋."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"{n_bytes} data bytes is not 0..8 (classic CAN)")
    return (STUFFED_OVERHEAD_BITS + 8 * n_bytes - 1) // 4


# FrameBits are immutable and take few distinct values: one object per (stuffable, stuff) is shared.
_FRAME_BITS: dict[tuple[int, int], FrameBits] = {}
# The same objects for standard data frames, keyed by one int ``n_bytes << 5 | stuff`` (stuff ≤ 24 < 32):
# an int key costs no tuple per frame.
_DATA_BITS: dict[int, FrameBits] = {}


def _bits(stuffable: int, stuff: int) -> FrameBits:
    key = (stuffable, stuff)
    hit = _FRAME_BITS.get(key)
    if hit is None:
        hit = _FRAME_BITS[key] = FrameBits(stuffable=stuffable, stuff=stuff)
    return hit


# The stuffing state machine and the CRC register after the 19 header bits, per (id, DLC): the header is the
# same for every frame of an identifier, so only the data bytes and the CRC are run through per frame.
_HEADER_STUFF: dict[tuple[int, int], tuple[int, int, int]] = {}


def _header_stuff(frame_id: int, dlc: int) -> tuple[int, int, int]:
    key = (frame_id, dlc)
    hit = _HEADER_STUFF.get(key)
    if hit is None:
        header, crc = _header(frame_id, dlc)
        state = count = 0
        for shift, width in ((11, 8), (3, 8), (0, 3)):  # 19 bits, most significant first
            e = _CHUNKS[width][state][(header >> shift) & ((1 << width) - 1)]
            state, count = e & 15, count + (e >> 4)
        hit = _HEADER_STUFF[key] = (state, count, crc)
    return hit


def _count_exact(frame_id: int, data: bytes) -> int:
    """Stuff bits of the frame: the same count as ``_count_stuff_stream(*_stream(frame_id, data))``, byte by
    byte from the header's cached state (tested equal)."""
    state, total, crc = _HEADER_STUFF.get((frame_id, len(data))) or _header_stuff(frame_id, len(data))
    t8, table = _CHUNKS[8], _TABLE
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
        e = t8[state][byte]
        state = e & 15
        total += e >> 4
    e = t8[state][crc >> 7]  # the CRC sequence: its top 8 bits, then the low 7
    return total + (e >> 4) + (_CHUNKS[7][e & 15][crc & 0x7F] >> 4)


def frame_bits(frame_id: int, data: bytes, stuffing: Stuffing = Stuffing.EXACT) -> FrameBits:
    """Length on the wire of the standard data frame ``frame_id`` carrying ``data`` (0..8 bytes).

    The exact count is not cached by payload: the sensors' sample counters make nearly every payload new (181
    repeats in a 15 879-frame session), so such a cache cost its hashing and eviction on every frame and saved
    almost none. The FrameBits objects themselves are shared, one per (length, stuff bits).
    """
    if stuffing is Stuffing.EXACT:
        if data.__class__ is not bytearray and data.__class__ is not bytes:  # python-can's data is a bytearray
            data = bytes(data)  # refuses values outside 0..255, as before
        stuff = _count_exact(frame_id, data)  # validates id and length
        key = len(data) << 5 | stuff
        hit = _DATA_BITS.get(key)
        if hit is None:
            hit = _DATA_BITS[key] = _bits(STUFFED_OVERHEAD_BITS + 8 * len(data), stuff)
        return hit
    _header(frame_id, len(data))  # validates id and length
    return _bits(STUFFED_OVERHEAD_BITS + 8 * len(data), worst_case_stuff_bits(len(data)))


def bits_to_us(bits: int, bitrate: int) -> int:
    """Time of ``bits`` bit times at ``bitrate`` bit/s, in whole microseconds, rounded up."""
    return -(-bits * 1_000_000 // bitrate)
