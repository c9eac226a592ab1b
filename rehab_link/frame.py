"""The frame: what every message of the dock link travels in. Standard library only.

Layout (all integers big-endian, network order)::

    offset size  field
    0      4     magic     b"NRDL"
    4      1     version   PROTOCOL_VERSION (2); a frame of another version is refused
    5      1     type      MessageType (u8)
    6      2     flags     FLAG_SEALED (bit 0) on every frame after the handshake, 0 before it; other bits
                           are reserved and refused
    8      4     seq       sender's sequence number: 0 for the first frame a peer sends on a connection,
                           +1 for each later one (the receiver refuses any other value)
    12     4     length    L, payload bytes, 0 ≤ L ≤ MAX_PAYLOAD
    16     4     crc32     CRC-32 (zlib / IEEE 802.3) of bytes 0..15 followed by the payload
    20     L     payload   the message (see rehab_link.messages)

A frame is at most :data:`MAX_FRAME` bytes. The header is checked before any payload byte is read (magic,
version, type, flags, length), so an oversized or garbage header costs the receiver 20 bytes, never an
allocation of the announced size. The CRC guards the framing itself (a desynchronised stream, a bug, a
truncated write) and is no defence against anyone; authenticity and privacy come from the HMAC handshake
(:mod:`rehab_link.auth`) and the AEAD that seals every later frame (:mod:`rehab_link.secure`: a sealed
payload is ciphertext and a 16-byte tag over the first 16 header bytes, so type, flags and seq are
authenticated too). Which frames must be sealed is the connection's state, not the sender's choice
(:class:`~rehab_link.stream.Connection`): a frame with the wrong flag for that state is refused.
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass

from rehab_link.errors import ChecksumError, FrameError, FrameTooLarge

MAGIC = b"NRDL"
PROTOCOL_VERSION = 2
HEADER = struct.Struct(">4sBBHIII")
HEADER_SIZE = HEADER.size  # 20
#: Largest payload a frame may carry (256 KiB): bounds every buffer on both sides.
MAX_PAYLOAD = 256 * 1024
MAX_FRAME = HEADER_SIZE + MAX_PAYLOAD
MAX_SEQ = 0xFFFF_FFFF
#: The payload of this frame is sealed (AEAD ciphertext ‖ tag), as every frame after the handshake must be.
FLAG_SEALED = 0x0001
#: Bytes the seal adds to a payload (the AEAD tag): a message is at most MAX_PAYLOAD - SEAL_OVERHEAD bytes.
SEAL_OVERHEAD = 16
MAX_MESSAGE = MAX_PAYLOAD - SEAL_OVERHEAD


class MessageType(enum.IntEnum):
    """The type byte of a frame. Direction: W wheelchair → dock, D dock → wheelchair, B both."""

    HELLO = 1            # W  device id and the wheelchair's nonce
    CHALLENGE = 2        # D  the dock's nonce
    RESPONSE = 3         # W  HMAC proving the wheelchair holds the device secret
    WELCOME = 4          # D  HMAC proving the dock holds it too; the docking id
    ERROR = 5            # B  why the sender is closing (code + text)
    PING = 6             # B  keep-alive; answered by PONG
    PONG = 7             # B  answer to PING (echoes its token)
    STATUS = 8           # W  slots, pending test, partial upload, unsent telemetry
    TELEMETRY_BATCH = 9  # W  RL-step records with sequence numbers
    TELEMETRY_ACK = 10   # D  highest sequence number stored (durably) from that batch
    TELEMETRY_DONE = 11  # W  no more records this docking
    IMAGE_OFFER = 12     # D  an image queued for this wheelchair: SHA-256, size, version
    IMAGE_ACK = 13       # W  the offset of the next byte wanted (resume point)
    IMAGE_CHUNK = 14     # D  bytes of the image at an offset
    IMAGE_RESULT = 15    # W  installed as candidate / already there / refused / corrupt
    BYE = 16             # B  normal end of the docking


@dataclass(frozen=True)
class Frame:
    """One decoded frame: its type, the sender's sequence number, the raw payload (sealed or not: ``flags``) and
    ``head``, the first 16 header bytes (the AEAD's associated data)."""

    type: MessageType
    seq: int
    payload: bytes
    flags: int = 0
    head: bytes = b""

    @property
    def sealed(self) -> bool:
        return bool(self.flags & FLAG_SEALED)


def _crc(head: bytes, payload: bytes) -> int:
    return zlib.crc32(payload, zlib.crc32(head)) & 0xFFFF_FFFF


def frame_head(type_: MessageType, seq: int, length: int, flags: int = 0) -> bytes:
    """The first 16 header bytes (everything but the CRC): what a seal authenticates."""
    if length > MAX_PAYLOAD:
        raise FrameTooLarge(f"payload of {length} bytes exceeds the maximum of {MAX_PAYLOAD}")
    if not 0 <= seq <= MAX_SEQ:
        raise FrameError(f"sequence number {seq} is outside [0, {MAX_SEQ}]")
    if flags & ~FLAG_SEALED:
        raise FrameError(f"flags 0x{flags:04x} set reserved bits")
    return HEADER.pack(MAGIC, PROTOCOL_VERSION, int(MessageType(type_)), flags, seq, length, 0)[:16]


def encode_frame(type_: MessageType, seq: int, payload: bytes, flags: int = 0) -> bytes:
    """The bytes of one frame (raises :class:`FrameTooLarge` / :class:`FrameError` for a bad argument)."""
    return frame_bytes(frame_head(type_, seq, len(payload), flags), payload)


def frame_bytes(head: bytes, payload: bytes) -> bytes:
    """The bytes of one frame from its first 16 header bytes (:func:`frame_head`, for ``len(payload)``) and its
    payload: for a sender that needed the head already (a seal authenticates it)."""
    return head + struct.pack(">I", _crc(head, payload)) + payload


@dataclass(frozen=True)
class Header:
    """A checked header: the payload's length is known to be ≤ ``MAX_PAYLOAD`` before it is read."""

    type: MessageType
    seq: int
    length: int
    crc: int
    raw: bytes
    flags: int = 0


def decode_header(data: bytes) -> Header:
    """Check the 20 header bytes; raise the :class:`FrameError` naming the first bad field."""
    if len(data) != HEADER_SIZE:
        raise FrameError(f"a frame header is {HEADER_SIZE} bytes, got {len(data)}")
    magic, version, type_, flags, seq, length, crc = HEADER.unpack(data)
    if magic != MAGIC:
        raise FrameError(f"bad magic {magic!r} (expected {MAGIC!r}): not a dock-link frame")
    if version != PROTOCOL_VERSION:
        raise FrameError(f"protocol version {version} is not supported (this side speaks {PROTOCOL_VERSION})")
    try:
        kind = MessageType(type_)
    except ValueError:
        raise FrameError(f"unknown message type {type_}") from None
    if flags & ~FLAG_SEALED:
        raise FrameError(f"reserved flags 0x{flags:04x} must be 0 (only bit 0, sealed, is defined)")
    if length > MAX_PAYLOAD:
        raise FrameTooLarge(f"announced payload of {length} bytes exceeds the maximum of {MAX_PAYLOAD}")
    return Header(kind, seq, length, crc, bytes(data[:16]), flags)


def check_payload(header: Header, payload: bytes) -> Frame:
    """Check the CRC of ``header`` + ``payload`` and return the frame."""
    if len(payload) != header.length:
        raise FrameError(f"payload is {len(payload)} bytes, the header announced {header.length}")
    if _crc(header.raw, payload) != header.crc:
        raise ChecksumError(f"CRC-32 mismatch in a {header.type.name} frame (seq {header.seq}): corrupted or desynchronised stream")
    return Frame(header.type, header.seq, bytes(payload), header.flags, header.raw)


class FrameDecoder:
    """Incremental parser: :meth:`feed` bytes in any pieces, get whole frames back.

    It buffers at most one frame (``MAX_FRAME`` bytes). After an error it stays failed: a stream that lost
    framing cannot be trusted to find it again, so the connection is closed.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._header: Header | None = None
        self._failed: FrameError | None = None

    @property
    def buffered(self) -> int:
        """Bytes held that are not yet a whole frame (a half frame at the end of a stream)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Frame]:
        if self._failed is not None:
            raise self._failed
        self._buf += data
        frames: list[Frame] = []
        try:
            while True:
                if self._header is None:
                    if len(self._buf) < HEADER_SIZE:
                        break
                    self._header = decode_header(bytes(self._buf[:HEADER_SIZE]))
                    del self._buf[:HEADER_SIZE]
                if len(self._buf) < self._header.length:
                    break
                n = self._header.length
                frames.append(check_payload(self._header, bytes(self._buf[:n])))
                del self._buf[:n]
                self._header = None
        except FrameError as exc:
            self._failed = exc
            self._buf.clear()
            raise
        return frames
