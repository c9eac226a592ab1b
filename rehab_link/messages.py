"""Messages: the payload of each :class:`~rehab_link.frame.MessageType`, its fields and their checks.

Payload layout::

    u32 J (big-endian) | J bytes of UTF-8 JSON (one object) | body

The JSON object has exactly the keys the type's schema declares (:data:`SCHEMAS`), each of the declared
kind; unknown or missing keys are refused. Only IMAGE_CHUNK carries a body (the image bytes, raw); every
other type's body must be empty. Sizes: hex digests are 64 lowercase hex digits (32 bytes), nonces too;
device ids are 1–64 characters of ``[A-Za-z0-9_.-]``; texts at most :data:`MAX_TEXT` characters.

A telemetry record is a JSON object with ``seq`` (int ≥ 1, the wheelchair's lifetime counter), ``session``
(int ≥ 0) and other fields named ``[a-z][a-z0-9_]*`` whose values are numbers, null, short strings, or lists
of numbers (at most :data:`MAX_LIST`). The dock keys records by (device, session, seq).
"""

from __future__ import annotations

import enum
import json
import math
import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from rehab_link.errors import MessageError
from rehab_link.frame import MAX_MESSAGE, Frame, MessageType

MAX_TEXT = 500
MAX_LIST = 256
MAX_RECORD_FIELDS = 64
#: Records in one TELEMETRY_BATCH (the payload limit usually binds first).
MAX_BATCH_RECORDS = 4096
#: Bytes of image data in one IMAGE_CHUNK.
MAX_CHUNK = 128 * 1024
#: Largest image the link transfers (64 MiB).
MAX_IMAGE = 64 * 1024 * 1024
DEVICE_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
_FIELD = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
_LEN = struct.Struct(">I")


class ErrorCode(enum.Enum):
    """The ``code`` of an ERROR message (the matching :class:`~rehab_link.errors.LinkError` has the same ``code``)."""

    PROTOCOL = "protocol"
    BAD_FRAME = "bad-frame"
    TOO_LARGE = "too-large"
    BAD_MESSAGE = "bad-message"
    BAD_SEQUENCE = "bad-sequence"
    UNEXPECTED = "unexpected"
    AUTH_FAILED = "auth-failed"
    TIMEOUT = "timeout"
    BUSY = "busy"
    INTERNAL = "internal"
    CLOSED = "closed"
    IDENTITY = "identity"
    INTEGRITY = "integrity"


class ImageOutcome(enum.Enum):
    """What the wheelchair did with an offered image (IMAGE_RESULT ``outcome``)."""

    INSTALLED = "installed"  # verified, written to the candidate slot, test boot requested
    ALREADY = "already"      # the image is already active or the pending candidate: nothing sent
    REFUSED = "refused"      # the bootloader refused it (signature, trusted key, version, fit, a test in progress)
    CORRUPT = "corrupt"      # the received bytes do not hash to the offered SHA-256: partial upload discarded
    BUSY = "busy"            # a test boot is still undecided: the wheelchair takes no image now (offer it again later)


# --------------------------------------------------------------------------- field kinds
Check = Callable[[str, Any], Any]


def _where(t: MessageType, key: str) -> str:
    return f"{t.name}.{key}"


def text(max_len: int = MAX_TEXT) -> Check:
    def check(where: str, v: Any) -> Any:
        if not isinstance(v, str) or len(v) > max_len:
            raise MessageError(f"{where} must be a string of at most {max_len} characters, got {_show(v)}")
        return v
    return check


def device_id(where: str, v: Any) -> Any:
    if not isinstance(v, str) or not DEVICE_ID.match(v):
        raise MessageError(f"{where} {_show(v)} is not a device id (1-64 of A-Z a-z 0-9 _ . -)")
    return v


def hex32(where: str, v: Any) -> Any:
    if not isinstance(v, str) or not _HEX64.match(v):
        raise MessageError(f"{where} {_show(v)} is not 64 lowercase hex digits")
    return v


def integer(lo: int, hi: int) -> Check:
    def check(where: str, v: Any) -> Any:
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise MessageError(f"{where} must be an integer in [{lo}, {hi}], got {_show(v)}")
        return v
    return check


def boolean(where: str, v: Any) -> Any:
    if not isinstance(v, bool):
        raise MessageError(f"{where} must be true or false, got {_show(v)}")
    return v


def nullable(inner: Check) -> Check:
    def check(where: str, v: Any) -> Any:
        return None if v is None else inner(where, v)
    return check


def one_of(kind: type[enum.Enum]) -> Check:
    values = [m.value for m in kind]

    def check(where: str, v: Any) -> Any:
        if v not in values or not isinstance(v, str):
            raise MessageError(f"{where} {_show(v)} is not one of {', '.join(values)}")
        return v
    return check


def _number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float))


def record(where: str, v: Any) -> dict[str, Any]:
    """One telemetry record (see the module docstring)."""
    if not isinstance(v, dict):
        raise MessageError(f"{where} must be an object, got {_show(v)}")
    if len(v) > MAX_RECORD_FIELDS:
        raise MessageError(f"{where} has {len(v)} fields, at most {MAX_RECORD_FIELDS} allowed")
    integer(1, 2**63 - 1)(f"{where}.seq", v.get("seq"))
    integer(0, 2**31 - 1)(f"{where}.session", v.get("session"))
    for key, value in v.items():
        if not isinstance(key, str) or not _FIELD.match(key):
            raise MessageError(f"{where}: field name {_show(key)} is not [a-z][a-z0-9_]*")
        if value is None or _number(value):
            continue
        if isinstance(value, str) and len(value) <= 200:
            continue
        if isinstance(value, list) and len(value) <= MAX_LIST and all(_number(x) for x in value):
            continue
        raise MessageError(f"{where}.{key} must be a number, null, a short string or a list of numbers, got {_show(value)}")
    return v


def records(where: str, v: Any) -> Any:
    if not isinstance(v, list) or not 1 <= len(v) <= MAX_BATCH_RECORDS:
        raise MessageError(f"{where} must be a list of 1 to {MAX_BATCH_RECORDS} records")
    seqs = [record(f"{where}[{i}]", r)["seq"] for i, r in enumerate(v)]
    if any(b <= a for a, b in zip(seqs, seqs[1:])):
        raise MessageError(f"{where}: sequence numbers must increase strictly within a batch")
    return v


def _show(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


# --------------------------------------------------------------------------- schemas
_SHA_OR_NULL = nullable(hex32)
SCHEMAS: dict[MessageType, dict[str, Check]] = {
    MessageType.HELLO: {"device_id": device_id, "client_nonce": hex32},
    MessageType.CHALLENGE: {"server_nonce": hex32},
    MessageType.RESPONSE: {"mac": hex32},
    MessageType.WELCOME: {"mac": hex32, "docking_id": integer(0, 2**63 - 1)},
    MessageType.ERROR: {"code": one_of(ErrorCode), "message": text()},
    MessageType.PING: {"token": integer(0, 2**32 - 1)},
    MessageType.PONG: {"token": integer(0, 2**32 - 1)},
    MessageType.STATUS: {
        "active_sha256": _SHA_OR_NULL, "active_version": nullable(text(32)),
        "candidate_sha256": _SHA_OR_NULL, "pending": text(16),
        "partial_sha256": _SHA_OR_NULL, "partial_offset": integer(0, MAX_IMAGE), "unsent": integer(0, 2**31 - 1),
    },
    MessageType.TELEMETRY_BATCH: {"batch": integer(0, 2**31 - 1), "records": records},
    MessageType.TELEMETRY_ACK: {"batch": integer(0, 2**31 - 1), "up_to_seq": integer(0, 2**63 - 1),
                                "stored": integer(0, MAX_BATCH_RECORDS), "duplicates": integer(0, MAX_BATCH_RECORDS)},
    MessageType.TELEMETRY_DONE: {},
    MessageType.IMAGE_OFFER: {"sha256": hex32, "size": integer(1, MAX_IMAGE), "version": text(32),
                              "chunk_size": integer(1, MAX_CHUNK)},
    MessageType.IMAGE_ACK: {"sha256": hex32, "offset": integer(0, MAX_IMAGE)},
    MessageType.IMAGE_CHUNK: {"sha256": hex32, "offset": integer(0, MAX_IMAGE)},
    MessageType.IMAGE_RESULT: {"sha256": hex32, "outcome": one_of(ImageOutcome), "reason": text(),
                               "version": nullable(text(32))},
    MessageType.BYE: {"reason": text()},
}
_WITH_BODY = {MessageType.IMAGE_CHUNK}


@dataclass(frozen=True)
class Message:
    """A checked message: ``fields`` match the type's schema, ``body`` is empty except for IMAGE_CHUNK."""

    type: MessageType
    fields: Mapping[str, Any] = field(default_factory=dict)
    body: bytes = b""

    def __post_init__(self) -> None:
        validate(self.type, self.fields, self.body)

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


def make(type_: MessageType, body: bytes = b"", **fields: Any) -> Message:
    """Build and check a message (a bad field is the caller's bug: :class:`MessageError`)."""
    return Message(type_, fields, bytes(body))


def validate(type_: MessageType, fields: Mapping[str, Any], body: bytes) -> None:
    schema = SCHEMAS[type_]
    if not isinstance(fields, Mapping):
        raise MessageError(f"{type_.name} payload must be a JSON object")
    missing = sorted(set(schema) - set(fields))
    unknown = sorted(set(fields) - set(schema))
    if missing or unknown:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + ([f"unknown {', '.join(map(str, unknown))}"] if unknown else [])
        raise MessageError(f"{type_.name}: {'; '.join(parts)}")
    for key, check in schema.items():
        check(_where(type_, key), fields[key])
    if body and type_ not in _WITH_BODY:
        raise MessageError(f"{type_.name} carries no body, got {len(body)} bytes")
    if type_ is MessageType.IMAGE_CHUNK and not 1 <= len(body) <= MAX_CHUNK:
        raise MessageError(f"IMAGE_CHUNK body must be 1 to {MAX_CHUNK} bytes, got {len(body)}")


def _reject_constant(name: str) -> Any:
    raise MessageError(f"JSON constant {name} is not allowed outside telemetry values")


def encode_payload(msg: Message) -> bytes:
    """``u32 J | JSON | body``; raises :class:`MessageError` if it would exceed the frame's payload limit."""
    blob = json.dumps(dict(msg.fields), separators=(",", ":"), sort_keys=True, allow_nan=True).encode("utf-8")
    out = _LEN.pack(len(blob)) + blob + msg.body
    if len(out) > MAX_MESSAGE:
        raise MessageError(f"{msg.type.name} message of {len(out)} bytes exceeds the message limit {MAX_MESSAGE}")
    return out


def decode_payload(frame: Frame) -> Message:
    """Parse and check a frame's payload (raises :class:`MessageError`, never anything else)."""
    data = frame.payload
    if len(data) < _LEN.size:
        raise MessageError(f"{frame.type.name} payload of {len(data)} bytes is shorter than its length prefix")
    (n,) = _LEN.unpack_from(data)
    if n > len(data) - _LEN.size:
        raise MessageError(f"{frame.type.name}: JSON length {n} exceeds the payload")
    try:
        text_ = data[_LEN.size:_LEN.size + n].decode("utf-8")
        telemetry = frame.type is MessageType.TELEMETRY_BATCH
        obj = json.loads(text_, parse_constant=None if telemetry else _reject_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # ValueError: bad JSON, ints over 4300 digits
        raise MessageError(f"{frame.type.name}: payload is not UTF-8 JSON ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise MessageError(f"{frame.type.name} payload must be a JSON object")
    return Message(frame.type, obj, bytes(data[_LEN.size + n:]))


def finite_or_none(x: Any) -> Any:
    """NaN / ±inf (allowed in telemetry values) as None, for stores that have no NaN."""
    return None if isinstance(x, float) and not math.isfinite(x) else x
