"""The session after the handshake: per-direction keys from HKDF (RFC 5869) and an AEAD on every frame.

Standard library only. The handshake (:mod:`rehab_link.auth`) proves that both ends hold the device secret
and gives both the same fresh nonces Nw and Nd. From them each end derives two 32-byte keys, one per
direction::

    PRK      = HMAC-SHA256(salt = Nw ‖ Nd, IKM = secret)                       (HKDF-Extract)
    key(dir) = HKDF-Expand(PRK, info = KEY_INFO ‖ dir (1 byte, Role) ‖ len(id) ‖ id, 32)

and seals every later frame with ChaCha20-Poly1305 (RFC 8439) under the sender's key::

    nonce      = 0x00000000 ‖ seq (u64, big-endian)     the frame's own sequence number
    aad        = the frame's first 16 header bytes      magic, version, type, flags (FLAG_SEALED), seq, length
    payload    = ChaCha20-Poly1305(key(sender), nonce, plaintext, aad)       ciphertext ‖ 16-byte tag

So a frame is accepted only if it was sealed by the peer that holds the secret, in this direction, on this
connection (the keys are new for every handshake: Nw and Nd are fresh), at this sequence number and with
this type: a relay that passed the handshake through cannot forge, reorder, replay, reflect or retype a
frame, and cannot read one. The receiver still insists on the next sequence number (``Connection.recv``).

The AEAD itself is not standard-library Python. The package stays standard-library only by taking the
cipher as an argument (:data:`AeadFactory`): any class with the ``cryptography`` package's AEAD interface
(``Cls(key).encrypt(nonce, data, aad)`` / ``.decrypt(…)``, raising on a bad tag). Both ends of the link
already depend on ``cryptography`` (Ed25519 image signatures) and pass its ``ChaCha20Poly1305``; there is
no unsealed mode and nothing to negotiate, so there is nothing to downgrade to.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from collections.abc import Callable
from typing import Any, Protocol

from rehab_link.errors import IntegrityError
from rehab_link.frame import MAX_SEQ, SEAL_OVERHEAD

#: HKDF's ``info`` prefix: binds the keys to this protocol version and purpose.
KEY_INFO = b"neurehab-dock-link/2 session key"
KEY_BYTES = 32
#: Bytes the AEAD adds to each sealed payload (the Poly1305 tag).
TAG_BYTES = SEAL_OVERHEAD
_HASH_LEN = hashlib.sha256().digest_size


class Aead(Protocol):
    """The AEAD interface (``cryptography.hazmat.primitives.ciphers.aead``)."""

    def encrypt(self, nonce: bytes, data: bytes, associated_data: bytes | None) -> bytes: ...

    def decrypt(self, nonce: bytes, data: bytes, associated_data: bytes | None) -> bytes: ...


#: Makes an :class:`Aead` from a 32-byte key (e.g. ``cryptography``'s ``ChaCha20Poly1305``).
AeadFactory = Callable[[bytes], Aead]


def hkdf_extract(salt: bytes, ikm: bytes) -> bytes:
    """RFC 5869 §2.2 with SHA-256."""
    return hmac.new(salt or bytes(_HASH_LEN), ikm, hashlib.sha256).digest()


def hkdf_expand(prk: bytes, info: bytes, length: int) -> bytes:
    """RFC 5869 §2.3 with SHA-256."""
    if not 0 < length <= 255 * _HASH_LEN:
        raise ValueError(f"HKDF-SHA256 output length {length} must be 1 to {255 * _HASH_LEN}")
    out, block = b"", b""
    for i in range(1, -(-length // _HASH_LEN) + 1):
        block = hmac.new(prk, block + info + bytes([i]), hashlib.sha256).digest()
        out += block
    return out[:length]


def session_key(secret: bytes, device_id: str, client_nonce: bytes, server_nonce: bytes, sender: int) -> bytes:
    """The key that ``sender`` (a :class:`~rehab_link.auth.Role` value) seals its frames with on this connection."""
    ident = device_id.encode("ascii")
    prk = hkdf_extract(client_nonce + server_nonce, secret)
    return hkdf_expand(prk, KEY_INFO + bytes([sender, len(ident)]) + ident, KEY_BYTES)


def _nonce(seq: int) -> bytes:
    if not 0 <= seq <= MAX_SEQ:
        raise IntegrityError(f"sequence number {seq} is outside [0, {MAX_SEQ}]")
    return struct.pack(">IQ", 0, seq)


class Sealer:
    """Seals (or opens) the frames of one direction of one connection with ``key``."""

    def __init__(self, key: bytes, aead: AeadFactory) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"a session key is {KEY_BYTES} bytes, got {len(key)}")
        self._aead: Any = aead(key)

    def seal(self, seq: int, aad: bytes, plaintext: bytes) -> bytes:
        return self._aead.encrypt(_nonce(seq), plaintext, aad)

    def open(self, seq: int, aad: bytes, sealed: bytes, what: str) -> bytes:
        """The plaintext, or :class:`IntegrityError` naming ``what`` (a forged, altered or misplaced frame)."""
        if len(sealed) < TAG_BYTES:
            raise IntegrityError(f"{what}: a sealed payload is at least {TAG_BYTES} bytes, got {len(sealed)}")
        try:
            return self._aead.decrypt(_nonce(seq), sealed, aad)
        except Exception:  # noqa: BLE001 - the AEAD's InvalidTag (its own exception type, not ours to import)
            raise IntegrityError(f"{what}: authentication tag does not verify (forged, altered or replayed "
                                 "frame, or a peer without this session's key)") from None


def session_sealers(secret: bytes, device_id: str, client_nonce: bytes, server_nonce: bytes, me: int,
                    aead: AeadFactory) -> tuple[Sealer, Sealer]:
    """(what ``me`` seals with, what it opens the peer's frames with) for this connection's handshake."""
    from rehab_link.auth import Role  # auth imports nothing of this module; the import is here to keep it so

    peer = Role.DOCK if me == Role.WHEELCHAIR else Role.WHEELCHAIR
    return (Sealer(session_key(secret, device_id, client_nonce, server_nonce, int(me)), aead),
            Sealer(session_key(secret, device_id, client_nonce, server_nonce, int(peer)), aead))
