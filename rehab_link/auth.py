"""Mutual authentication: HMAC-SHA256 challenge–response with fresh nonces both ways, and the identity file.

Every wheelchair has a device id and a 32-byte secret, generated at the dock (``neurehab dock add-device``)
and provisioned into the wheelchair's flash as :data:`IDENTITY_BLOB`. The handshake::

    W → D  HELLO      device_id, Nw (32 random bytes)
    D → W  CHALLENGE  Nd (32 random bytes)
    W → D  RESPONSE   HMAC(secret, transcript(WHEELCHAIR, device_id, Nw, Nd))
    D → W  WELCOME    HMAC(secret, transcript(DOCK, device_id, Nw, Nd)), docking id

    transcript(role, id, Nw, Nd) = DOMAIN ‖ role (1 byte) ‖ len(id) (1 byte) ‖ id ‖ Nw ‖ Nd

The role byte makes the two MACs differ, so neither side can reflect the other's proof. A recorded RESPONSE
is useless against a fresh Nd; the dock also remembers every Nw it accepted and refuses one seen before (a
replayed HELLO), and the wheelchair checks WELCOME against its own fresh Nw (a replayed dock). MACs are
compared in constant time (:func:`hmac.compare_digest`). After WELCOME both ends derive this connection's
session keys from the secret and the two nonces and seal every later frame (:mod:`rehab_link.secure`).
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import json
import secrets
from dataclasses import dataclass

from rehab_link.errors import IdentityError
from rehab_link.messages import DEVICE_ID

DOMAIN = b"neurehab-dock-link/2"
NONCE_BYTES = 32
SECRET_BYTES = 32
#: The identity's file name in the wheelchair's emulated flash (``--state-dir``).
IDENTITY_BLOB = "link-identity.json"
IDENTITY_FORMAT = 1


class Role(enum.IntEnum):
    """Who computes a MAC (the transcript's role byte)."""

    WHEELCHAIR = 0x57  # "W"
    DOCK = 0x44        # "D"


def new_nonce() -> bytes:
    return secrets.token_bytes(NONCE_BYTES)


def new_secret() -> bytes:
    return secrets.token_bytes(SECRET_BYTES)


def transcript(role: Role, device_id: str, client_nonce: bytes, server_nonce: bytes) -> bytes:
    ident = device_id.encode("ascii")
    if len(client_nonce) != NONCE_BYTES or len(server_nonce) != NONCE_BYTES:
        raise ValueError("nonces are 32 bytes")
    return DOMAIN + bytes([int(role), len(ident)]) + ident + client_nonce + server_nonce


def mac(secret: bytes, role: Role, device_id: str, client_nonce: bytes, server_nonce: bytes) -> str:
    """The hex HMAC-SHA256 a peer in ``role`` sends."""
    return hmac.new(secret, transcript(role, device_id, client_nonce, server_nonce), hashlib.sha256).hexdigest()


def check_mac(secret: bytes, role: Role, device_id: str, client_nonce: bytes, server_nonce: bytes, got: str) -> bool:
    return hmac.compare_digest(mac(secret, role, device_id, client_nonce, server_nonce), got)


@dataclass(frozen=True)
class Identity:
    """A wheelchair's link identity: its device id and secret (never logged; ``repr`` hides the secret)."""

    device_id: str
    secret: bytes

    def __post_init__(self) -> None:
        if not DEVICE_ID.match(self.device_id):
            raise IdentityError(f"device id {self.device_id!r} is not 1-64 of A-Z a-z 0-9 _ . -")
        if len(self.secret) != SECRET_BYTES:
            raise IdentityError(f"a device secret is {SECRET_BYTES} bytes, got {len(self.secret)}")

    def __repr__(self) -> str:
        return f"Identity(device_id={self.device_id!r}, secret=<hidden>)"

    def to_json(self) -> bytes:
        return (json.dumps({"format": IDENTITY_FORMAT, "device_id": self.device_id, "secret": self.secret.hex()},
                           sort_keys=True) + "\n").encode("utf-8")

    @classmethod
    def from_json(cls, data: bytes, where: str = IDENTITY_BLOB) -> Identity:
        try:
            obj = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            raise IdentityError(f"{where} is not JSON; provision it again with 'neurehab dock add-device'") from None
        if not isinstance(obj, dict) or obj.get("format") != IDENTITY_FORMAT or set(obj) != {"format", "device_id", "secret"}:
            raise IdentityError(f"{where} is not a format-{IDENTITY_FORMAT} identity (keys format, device_id, secret)")
        try:
            secret = bytes.fromhex(str(obj["secret"]))
        except ValueError:
            raise IdentityError(f"{where}: secret is not hex") from None
        return cls(str(obj["device_id"]), secret)
