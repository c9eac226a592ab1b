"""Messages: the payload of each :class:`~rehab_link.frame.MessageType`, its fields and their checks.

Payload layout::

    u32 J (big-endian) | J bytes of UTF-8 JSON (one object) | body

The JSON object has exactly the keys the type's schema declares (:data:`SCHEMAS`), each of the declared
kind; unknown or missing keys are refused. Only IMAGE_CHUNK carries a body (the image bytes, raw); every
other type's body must be empty. Sizes: hex digests are 64 lowercase hex digits (32 bytes), nonces too;
device ids are 1–64 characters of ``[A-Za-z0-9_.-]``; texts at most :data:`MAX_TEXT` characters, with neither
NUL nor an unpaired surrogate (:func:`is_text`: JSON can escape both, no store or log can hold them).

A telemetry record is a JSON object with ``seq`` (int in [1, INT_MAX], the wheelchair's lifetime counter)
and ``session`` (int in [0, INT_MAX], the random id of the boot that recorded it): the dock keys records by
(device, session, seq). These two are checked with the message: a batch with a record that has no usable key
is refused whole. Every other limit of a record is its own (:func:`record_problem`, the one statement of
them): at most :data:`MAX_RECORD_FIELDS` fields named ``[a-z][a-z0-9_]*``, whose values are null, booleans
excluded numbers (an integer within the signed 64-bit range [INT_MIN, INT_MAX], or a float, NaN and ±inf
allowed), strings of at most :data:`MAX_STRING` characters, or lists of at most :data:`MAX_LIST` such numbers.
A record that breaks one does not fail its batch: the dock keeps it aside with the reason and acknowledges
it as refused, so one bad value never blocks a wheelchair's uploads and nothing is lost.
"""

from __future__ import annotations

import enum
import json
import math
import re
import secrets
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from rehab_link.errors import MessageError
from rehab_link.frame import MAX_MESSAGE, Frame, MessageType

MAX_TEXT = 500
MAX_LIST = 256
MAX_RECORD_FIELDS = 64
#: Longest string value in a telemetry record.
MAX_STRING = 200
#: Integers anywhere in a telemetry record (signed 64-bit: what every store can hold).
INT_MIN, INT_MAX = -(2**63), 2**63 - 1
#: Records in one TELEMETRY_BATCH (the payload limit usually binds first).
MAX_BATCH_RECORDS = 4096
#: Bytes of image data in one IMAGE_CHUNK.
MAX_CHUNK = 128 * 1024
#: Largest image the link transfers (64 MiB).
MAX_IMAGE = 64 * 1024 * 1024
#: A session id is ``ordinal << SESSION_RANDOM_BITS | r``: the boot's number over the wheelchair's life above
#: random bits drawn at that boot, so a key (session, seq) does not repeat even if the wheelchair loses its counters.
SESSION_RANDOM_BITS = 32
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


def is_text(v: str) -> bool:
    """Whether ``v`` is text every store and log can hold: Unicode without unpaired surrogates (which a JSON
    ``\\ud800`` escape can name) and without NUL (which PostgreSQL's text refuses)."""
    if "\x00" in v:
        return False
    try:
        v.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def text(max_len: int = MAX_TEXT) -> Check:
    def check(where: str, v: Any) -> Any:
        if not isinstance(v, str) or len(v) > max_len:
            raise MessageError(f"{where} must be a string of at most {max_len} characters, got {_show(v)}")
        if not is_text(v):
            raise MessageError(f"{where} {_show(v)} holds a NUL or an unpaired surrogate: send UTF-8 text")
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
    """One telemetry record's key (see the module docstring); its other limits are :func:`record_problem`'s."""
    if not isinstance(v, dict):
        raise MessageError(f"{where} must be an object, got {_show(v)}")
    integer(1, INT_MAX)(f"{where}.seq", v.get("seq"))
    integer(0, INT_MAX)(f"{where}.session", v.get("session"))
    return v


def new_session_id(ordinal: int) -> int:
    """A fresh session id for boot number ``ordinal`` (≥ 1, < 2**31): never 0 in its random part."""
    if not 1 <= ordinal < 2**31:
        raise ValueError(f"boot number {ordinal} must be 1 to {2**31 - 1}")
    return (ordinal << SESSION_RANDOM_BITS) | (secrets.randbits(SESSION_RANDOM_BITS) or 1)


def session_ordinal(session: int) -> int:
    """The boot number inside a session id (0 for ids written before ids had a random part: 0 … 2**32 - 1)."""
    return session >> SESSION_RANDOM_BITS


def _value_problem(v: Any) -> str | None:
    if v is None:
        return None
    if _number(v):
        return None if not isinstance(v, int) or INT_MIN <= v <= INT_MAX else \
            f"integer {_show(v)} is outside the signed 64-bit range [{INT_MIN}, {INT_MAX}]"
    return "must be a number, null, a string or a list of numbers"


def record_problem(rec: Mapping[str, Any]) -> str | None:
    """Why a record (whose key :func:`record` accepted) breaks the protocol's limits, or None: one line."""
    if len(rec) > MAX_RECORD_FIELDS:
        return f"{len(rec)} fields, at most {MAX_RECORD_FIELDS} allowed"
    for key, value in rec.items():
        if not isinstance(key, str) or not _FIELD.match(key):
            return f"field name {_show(key)} is not [a-z][a-z0-9_]* (at most 64 characters)"
        if isinstance(value, str):
            if len(value) > MAX_STRING:
                return f"field {key}: a string of {len(value)} characters, at most {MAX_STRING} allowed"
            continue
        if isinstance(value, list):
            if len(value) > MAX_LIST:
                return f"field {key}: a list of {len(value)} values, at most {MAX_LIST} allowed"
            why = next((w for w in map(_value_problem, value) if w), None)
            if why or any(x is None for x in value):
                return f"field {key}: list item {why or 'null'}; a list holds numbers only"
            continue
        why = _value_problem(value)
        if why:
            return f"field {key}: {why}, got {_show(value)}"
    return None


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
    MessageType.TELEMETRY_ACK: {"batch": integer(0, 2**31 - 1), "up_to_seq": integer(0, INT_MAX),
                                "stored": integer(0, MAX_BATCH_RECORDS), "duplicates": integer(0, MAX_BATCH_RECORDS),
                                "refused": integer(0, MAX_BATCH_RECORDS)},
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


def _constant_refuser(t: MessageType) -> Callable[[str], Any]:
    def refuse(name: str) -> Any:
        raise MessageError(f"{t.name}: JSON constant {name} is not allowed outside telemetry values; send a finite "
                           "number")
    return refuse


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
        obj = json.loads(text_, parse_constant=None if telemetry else _constant_refuser(frame.type))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # ValueError: bad JSON, ints over 4300 digits
        raise MessageError(f"{frame.type.name}: payload is not UTF-8 JSON ({type(exc).__name__})") from None
    if not isinstance(obj, dict):
        raise MessageError(f"{frame.type.name} payload must be a JSON object")
    return Message(frame.type, obj, bytes(data[_LEN.size + n:]))


def finite_or_none(x: Any) -> Any:
    """NaN / ±inf (allowed in telemetry values) as None, for stores that have no NaN."""
    return None if isinstance(x, float) and not math.isfinite(x) else x
