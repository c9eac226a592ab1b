"""The wheelchair's trusted keys: the keys provisioned into its flash, plus the factory key, plus any given.

As MCUboot bakes the keys it accepts into the bootloader, ``neurehab dock add-device --trusted-key KEY.pub``
writes the public keys of the dock that will sign this wheelchair's images into its state directory
(:data:`rehab_link.provision.TRUSTED_KEYS_BLOB`, its format is :mod:`rehab_link.provision`'s). Every boot and every docking then
verifies images against :func:`chair_keys`: the shipped factory key (the factory image is signed with it),
the provisioned keys, and the ``--trusted-key`` files of this run — each source *adds* keys, none replaces
another, so a run that forgets ``--trusted-key`` still trusts its own dock and still runs its own active
image. A provisioned blob that is damaged is refused (:class:`TrustError`), never taken for "no keys".
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from firmware_sim.errors import FirmwareError
from firmware_sim.flash import Flash
from rehab_link.errors import IdentityError
from rehab_link.provision import TRUSTED_KEYS_BLOB, decode_trusted_keys, merge_trusted_keys

#: The factory key (the shipped image's signer), always trusted.
SHIPPED_KEY = Path(__file__).with_name("images") / "shipped.pub"


class TrustError(FirmwareError):
    """The provisioned trusted keys cannot be read: one line saying how to provision them again."""


def provisioned_keys(flash: Flash) -> list[bytes]:
    """The keys provisioned into ``flash`` ([] when none were)."""
    raw = flash.read(TRUSTED_KEYS_BLOB)
    try:
        return decode_trusted_keys(raw, f"{TRUSTED_KEYS_BLOB} in the wheelchair's flash") if raw is not None else []
    except IdentityError as exc:
        raise TrustError(str(exc)) from None


def provision_keys(flash: Flash, keys: Iterable[bytes]) -> list[bytes]:
    """Add ``keys`` to the provisioned ones (never removes one); returns them all."""
    try:
        flash.write(TRUSTED_KEYS_BLOB, merge_trusted_keys(flash.read(TRUSTED_KEYS_BLOB), keys))
    except IdentityError as exc:
        raise TrustError(str(exc)) from None
    return provisioned_keys(flash)


def chair_keys(flash: Flash, extra: Iterable[bytes] = ()) -> list[bytes]:
    """Every key this wheelchair trusts now: the factory key, the provisioned ones, then ``extra``."""
    from neuromorphic_coproc import load_public_key

    out: list[bytes] = []
    for key in (load_public_key(SHIPPED_KEY), *provisioned_keys(flash), *extra):
        if key not in out:
            out.append(key)
    return out
