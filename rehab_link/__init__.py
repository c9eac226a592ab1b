"""``rehab_link`` — the link between the docking station and a wheelchair. Standard library only.

Both sides import this package and nothing of each other (``dock`` never imports ``firmware_sim`` and vice
versa). The wire format is written down in ``docs/link-protocol.md``; the modules:

* :mod:`rehab_link.frame`: the frame (magic, version, type, sequence number, length, CRC-32), incremental parser;
* :mod:`rehab_link.messages`: each message type's fields and checks, :class:`ErrorCode`, :class:`ImageOutcome`;
* :mod:`rehab_link.auth`: HMAC-SHA256 challenge–response with fresh nonces both ways, the device identity file;
* :mod:`rehab_link.secure`: per-direction session keys (HKDF-SHA256) and the AEAD seal on every later frame;
* :mod:`rehab_link.stream`: asyncio frame I/O with timeouts, :class:`Connection` with keep-alives;
* :mod:`rehab_link.errors`: the exceptions.
"""

from rehab_link.auth import IDENTITY_BLOB, Identity, Role, check_mac, mac, new_nonce, new_secret
from rehab_link.errors import (
    AuthError,
    ChecksumError,
    FrameError,
    FrameTooLarge,
    IdentityError,
    IntegrityError,
    LinkClosed,
    LinkError,
    LinkTimeout,
    MessageError,
    RemoteError,
    SequenceError,
    UnexpectedMessage,
)
from rehab_link.frame import (
    FLAG_SEALED,
    HEADER_SIZE,
    MAX_FRAME,
    MAX_MESSAGE,
    MAX_PAYLOAD,
    PROTOCOL_VERSION,
    Frame,
    FrameDecoder,
    MessageType,
    decode_header,
    encode_frame,
)
from rehab_link.messages import MAX_CHUNK, MAX_IMAGE, ErrorCode, ImageOutcome, Message, decode_payload, encode_payload, make
from rehab_link.secure import AeadFactory, Sealer, session_key, session_sealers
from rehab_link.stream import Connection, Timeouts, connect, deadline, parse_hostport, read_frame

__all__ = [
    "AeadFactory", "AuthError", "ChecksumError", "FLAG_SEALED", "IntegrityError", "MAX_MESSAGE", "Sealer",
    "session_key", "session_sealers", "Connection", "ErrorCode", "Frame", "FrameDecoder", "FrameError", "FrameTooLarge",
    "HEADER_SIZE", "IDENTITY_BLOB", "Identity", "IdentityError", "ImageOutcome", "LinkClosed", "LinkError",
    "LinkTimeout", "MAX_CHUNK", "MAX_FRAME", "MAX_IMAGE", "MAX_PAYLOAD", "Message", "MessageError", "MessageType",
    "PROTOCOL_VERSION", "RemoteError", "Role", "SequenceError", "Timeouts", "UnexpectedMessage", "check_mac",
    "connect", "deadline", "decode_header", "decode_payload", "encode_frame", "encode_payload", "mac", "make",
    "new_nonce", "new_secret", "parse_hostport", "read_frame",
]
