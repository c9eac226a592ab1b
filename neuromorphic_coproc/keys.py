"""Ed25519 keys of a docking station, in the one on-disk format the dock and the firmware share.

On disk, a key pair named ``KEY`` is two files:

* ``KEY``      the private key, PKCS#8 PEM, unencrypted, created with mode 0600;
* ``KEY.pub``  the public key, SubjectPublicKeyInfo PEM (``openssl pkey -pubin -in KEY.pub`` reads it).

In memory a public key is its 32 raw bytes (RFC 8032). :func:`load_public_key` also accepts a file holding
the 32 raw bytes or their 64 hex digits. A key's id is the SHA-256 of its raw bytes; ``key_id_hex`` shows
the first 8 bytes of it.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from neuromorphic_coproc.errors import KeyFormatError
from neuromorphic_coproc.files import MAX_SMALL_BYTES, UserFileError, read_regular_file

PUBLIC_KEY_SIZE: int = 32
#: environment variable listing trusted public-key files when no ``--trusted-key`` is given
TRUSTED_KEYS_ENV: str = "NEUREHAB_TRUSTED_KEYS"
SIGNATURE_SIZE: int = 64


def generate_keypair() -> tuple[bytes, bytes]:
    """A fresh Ed25519 key pair: (private key as PKCS#8 PEM, public key as 32 raw bytes)."""
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    return pem, raw_public_key(key.public_key())


def raw_public_key(key: Ed25519PublicKey) -> bytes:
    """The 32 raw bytes of a public key."""
    return key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def private_key_from_pem(pem: bytes) -> Ed25519PrivateKey:
    """Parse a PKCS#8 PEM private key; refuse anything but unencrypted Ed25519."""
    try:
        key = serialization.load_pem_private_key(pem, password=None)
    except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
        first = str(exc).split(". See ")[0].splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise KeyFormatError(f"not an unencrypted PEM private key: {first}") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFormatError(f"private key is {type(key).__name__}, not Ed25519")
    return key


def public_key_from_private_pem(pem: bytes) -> bytes:
    """The raw public key belonging to a PEM private key."""
    return raw_public_key(private_key_from_pem(pem).public_key())


def public_key_pem(public_key: bytes) -> bytes:
    """SubjectPublicKeyInfo PEM of a raw public key."""
    key = Ed25519PublicKey.from_public_bytes(_check_raw(public_key))
    return key.public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)


def _check_raw(public_key: bytes) -> bytes:
    if not isinstance(public_key, (bytes, bytearray)) or len(public_key) != PUBLIC_KEY_SIZE:
        raise KeyFormatError(f"an Ed25519 public key is {PUBLIC_KEY_SIZE} raw bytes")
    return bytes(public_key)


def key_id(public_key: bytes) -> bytes:
    """SHA-256 of the raw public key."""
    return hashlib.sha256(_check_raw(public_key)).digest()


def key_id_hex(public_key: bytes) -> str:
    """First 8 bytes of :func:`key_id`, as 16 hex digits (for messages and reports)."""
    return key_id(public_key)[:8].hex()


def parse_public_key(data: bytes, what: str = "public key file") -> bytes:
    """Raw public key from PEM, 32 raw bytes, or 64 hex digits (with optional whitespace); ``what`` names the
    source in the :class:`KeyFormatError` (e.g. ``--trusted-key 'k.pub'``)."""
    if len(data) == PUBLIC_KEY_SIZE and not data.strip().startswith(b"-----"):
        return bytes(data)
    text = data.strip()
    if text.startswith(b"-----BEGIN"):
        try:
            key = serialization.load_pem_public_key(text)
        except (ValueError, UnsupportedAlgorithm) as exc:
            raise KeyFormatError(f"{what} is not a PEM public key: {str(exc).splitlines()[0] if str(exc) else exc!r}") from None
        if not isinstance(key, Ed25519PublicKey):
            raise KeyFormatError(f"{what} holds a {type(key).__name__}, not an Ed25519 public key")
        return raw_public_key(key)
    try:
        raw = bytes.fromhex(text.decode("ascii"))
        return _check_raw(raw)
    except (UnicodeDecodeError, ValueError, KeyFormatError):
        raise KeyFormatError(f"{what} is neither PEM, 32 raw bytes, nor 64 hex digits (the KEY.pub of "
                             "'neurehab keygen')") from None


def load_public_key(path: str | Path) -> bytes:
    """Read a public-key file (``KEY.pub``) into its 32 raw bytes."""
    return parse_public_key(read_regular_file(path, "public key", MAX_SMALL_BYTES), f"public key {str(path)!r}")


def trusted_keys(paths: Sequence[str | Path], environ: Mapping[str, str] = os.environ) -> list[bytes]:
    """The raw trusted public keys from ``paths`` (``KEY.pub`` files), or — when ``paths`` is empty — from the
    files listed in ``environ[TRUSTED_KEYS_ENV]`` (separated by ``os.pathsep``). Empty when neither names one."""
    if not paths and environ.get(TRUSTED_KEYS_ENV):
        paths = [p for p in environ[TRUSTED_KEYS_ENV].split(os.pathsep) if p]
    return [load_public_key(p) for p in paths]


def save_keypair(path: str | Path, private_pem: bytes, *, overwrite: bool = False) -> tuple[Path, Path]:
    """Write ``path`` (private PEM, mode 0600) and ``path.pub`` (public PEM). Refuses to overwrite
    existing files unless ``overwrite``. Returns both paths."""
    priv = Path(path)
    pub = priv.with_name(priv.name + ".pub")
    public_raw = public_key_from_private_pem(private_pem)
    if not overwrite:
        for p in (priv, pub):
            if p.exists():
                raise FileExistsError(f"{p} exists; refusing to overwrite a key")
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(priv, flags, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(private_pem)
    os.chmod(priv, 0o600)
    pub.write_bytes(public_key_pem(public_raw))
    return priv, pub


@dataclass(frozen=True)
class SigningKey:
    """What :func:`~neuromorphic_coproc.image.build_image` signs with: a raw public key and a function
    that returns the 64-byte Ed25519 signature of a message. The function may live in an HSM; the image
    builder verifies every signature it gets against ``public_key``."""

    public_key: bytes
    sign: Callable[[bytes], bytes]

    @classmethod
    def from_private_key(cls, key: Ed25519PrivateKey) -> SigningKey:
        return cls(public_key=raw_public_key(key.public_key()), sign=key.sign)

    @classmethod
    def from_pem(cls, pem: bytes) -> SigningKey:
        return cls.from_private_key(private_key_from_pem(pem))

    @classmethod
    def from_file(cls, path: str | Path) -> SigningKey:
        """Load ``KEY`` (the private PEM written by :func:`save_keypair`). Where ``KEY.pub`` lies beside it, the
        two must be one pair: any 32 bytes are an Ed25519 key, so a damaged private key would otherwise sign,
        silently, with a key no wheelchair trusts. :class:`KeyFormatError` (one line) when they differ."""
        try:
            key = cls.from_pem(read_regular_file(path, "private key", MAX_SMALL_BYTES))
        except KeyFormatError as exc:
            raise KeyFormatError(f"private key {str(path)!r}: {exc}; make one with 'neurehab keygen'") from None
        pub = Path(path).with_name(Path(path).name + ".pub")
        if pub.is_file():
            try:
                public = load_public_key(pub)
            except (KeyFormatError, UserFileError) as exc:
                raise KeyFormatError(f"public key {str(pub)!r} beside the private key cannot be read ({exc}); restore "
                                     "the pair or make a new one with 'neurehab keygen'") from None
            if public != key.public_key:
                raise KeyFormatError(f"private key {str(path)!r} (key id {key_id_hex(key.public_key)}) does not match "
                                     f"{str(pub)!r} (key id {key_id_hex(public)}): one of them is damaged or replaced; "
                                     "restore the pair or make a new one with 'neurehab keygen'")
        return key

    @classmethod
    def generate(cls) -> SigningKey:
        return cls.from_private_key(Ed25519PrivateKey.generate())
