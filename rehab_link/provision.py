"""What the dock provisions into a wheelchair besides its identity: the public keys its images must be signed by.

Written by ``neurehab dock add-device --trusted-key KEY.pub`` into the wheelchair's state directory, read by
its bootloader (``firmware_sim.trust``); the two sides share only this file, so its format lives here, beside
the identity file's (:mod:`rehab_link.auth`)::

    trusted-keys.json   {"format": 1, "keys": ["<64 hex digits: a raw Ed25519 public key>", …]}

Keys are only ever added (:func:`merge_trusted_keys`): a later provisioning never silently drops a key.
"""

from __future__ import annotations

import json
from collections.abc import Iterable

from rehab_link.errors import IdentityError
from rehab_link.messages import _HEX64

TRUSTED_KEYS_BLOB = "trusted-keys.json"
TRUSTED_KEYS_FORMAT = 1
PUBLIC_KEY_BYTES = 32


def encode_trusted_keys(keys: Iterable[bytes]) -> bytes:
    """The file for ``keys`` (raw 32-byte public keys), without repeats, in order."""
    out: list[str] = []
    for key in keys:
        if len(key) != PUBLIC_KEY_BYTES:
            raise IdentityError(f"a trusted public key is {PUBLIC_KEY_BYTES} bytes, got {len(key)}")
        if key.hex() not in out:
            out.append(key.hex())
    return (json.dumps({"format": TRUSTED_KEYS_FORMAT, "keys": out}, sort_keys=True) + "\n").encode("utf-8")


def decode_trusted_keys(raw: bytes, where: str = TRUSTED_KEYS_BLOB) -> list[bytes]:
    """The keys in a trusted-keys file; a damaged one is :class:`IdentityError` (never "no keys")."""
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        obj = None
    keys = obj.get("keys") if isinstance(obj, dict) and obj.get("format") == TRUSTED_KEYS_FORMAT else None
    if not isinstance(keys, list) or not all(isinstance(k, str) and _HEX64.match(k) for k in keys):
        raise IdentityError(f"{where} is damaged; provision it again with 'neurehab dock add-device --trusted-key KEY.pub'")
    return [bytes.fromhex(k) for k in keys]


def merge_trusted_keys(raw: bytes | None, keys: Iterable[bytes], where: str = TRUSTED_KEYS_BLOB) -> bytes:
    """The file ``raw`` (None: none yet) with ``keys`` added."""
    return encode_trusted_keys([*(decode_trusted_keys(raw, where) if raw is not None else []), *keys])
