"""Exceptions of the coprocessor package.

Every refusal names the check that failed and why. The hierarchy is small on purpose::

    CoprocError
    ├── SpecError (also ValueError)        a network description that is inconsistent in memory
    ├── QuantisationError (also ValueError) a network that cannot be represented in the int8 formats
    ├── ImageError                          an actor image was refused; ``check`` names the failed check
    │   ├── SizeMismatch                    truncated, oversized, or sizes that disagree with the header
    │   ├── BadMagic                        not an actor image at all
    │   ├── UnsupportedVersion              a format version this device does not read
    │   ├── BadHeader                       header fields out of range (header size, flags, reserved bytes)
    │   ├── BadTrailer                      TLV trailer malformed, missing or duplicated entries
    │   ├── HashMismatch                    SHA-256 over header + payload differs from the trailer's
    │   ├── UntrustedKey                    signed by a key that is not in the trusted set
    │   ├── BadSignature                    Ed25519 signature does not verify
    │   ├── MalformedPayload                network description or array table cannot be parsed
    │   ├── ShapeMismatch                   arrays inconsistent with the described network
    │   └── ProfileLimitExceeded            the network does not fit the chip profile
    ├── ProfileError (also ValueError)      a chip profile YAML that is malformed
    ├── ObservationError (also ValueError)  an observation with the wrong shape or non-finite values
    ├── KeyFormatError (also ValueError)    a key file that is not an Ed25519 key in the documented formats
    ├── NirError (also ValueError)          a NIR graph the chip cannot run (the node named, and why)
    └── CommandError                        a command-interface call made in the wrong device state

Authenticated-before-parsed: :func:`neuromorphic_coproc.image.load_image` runs the checks in the order
listed (structure, hash, key, signature) and parses the payload only after the signature verified.
"""

from __future__ import annotations


class CoprocError(Exception):
    """Base class of every error raised by :mod:`neuromorphic_coproc`."""


class SpecError(CoprocError, ValueError):
    """A :class:`~neuromorphic_coproc.network.SpikingActorSpec` whose fields disagree (shapes, ranges)."""


class QuantisationError(CoprocError, ValueError):
    """A network that cannot be represented in the documented int8 / 24-bit formats."""


class ImageError(CoprocError):
    """An actor image was refused. ``check`` names the failed check; the message says why."""

    check: str = "image"

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"image refused: {self.check} check failed: {reason}")


class SizeMismatch(ImageError):
    """The image is truncated, oversized, or its parts' sizes disagree with the header."""

    check = "size"


class BadMagic(ImageError):
    """The first four bytes are not the actor-image magic."""

    check = "magic"


class UnsupportedVersion(ImageError):
    """The header's format version is not one this device reads."""

    check = "format version"


class BadHeader(ImageError):
    """A header field is out of range (header size, unknown flags, non-zero reserved bytes)."""

    check = "header"


class BadTrailer(ImageError):
    """The TLV trailer is malformed or lacks / duplicates a required entry."""

    check = "trailer"


class HashMismatch(ImageError):
    """The SHA-256 over header and payload differs from the one in the trailer."""

    check = "hash"


class UntrustedKey(ImageError):
    """The image was signed by a key that is not in the device's trusted set."""

    check = "trusted key"


class BadSignature(ImageError):
    """The Ed25519 signature over the image hash does not verify with the image's key."""

    check = "signature"


class MalformedPayload(ImageError):
    """The (authenticated) payload cannot be parsed: description JSON, array table or layout."""

    check = "payload"


class ShapeMismatch(ImageError):
    """An array's shape or a described size is inconsistent with the network it belongs to."""

    check = "shape"


class ProfileLimitExceeded(ImageError):
    """The network does not fit the chip profile (neurons per layer, fan-in, weight bits, cores, ...)."""

    check = "chip profile"


class ProfileError(CoprocError, ValueError):
    """A chip-profile YAML file is malformed: unknown or missing keys, wrong types, negative costs."""


class ObservationError(CoprocError, ValueError):
    """An observation with the wrong shape or dtype, or with NaN / infinite entries. State is untouched."""


class KeyFormatError(CoprocError, ValueError):
    """A key file or key bytes that cannot be read as an Ed25519 key in the documented formats."""


class NirError(CoprocError, ValueError):
    """A NIR graph (:mod:`neuromorphic_coproc.nir_graph`) that the chip cannot run, or a NIR file that cannot
    be read: the message names the node or metadata key and why."""


class CommandError(CoprocError):
    """A command-interface call that the device's current state does not allow (e.g. read before done)."""
