"""The bootloader: two actor slots (active, candidate), test-boot / confirm / revert, and a version counter.

Modelled on MCUboot's swap with revert. The slots and the boot state live in the emulated flash
(:mod:`firmware_sim.flash`), so they survive a restart when the wheelchair runs with ``--state-dir``:

* ``slot-active.img``, ``slot-candidate.img``: image bytes as received (verified before they are written);
* ``boot.json``: ``{"pending": "none" | "test" | "testing", "version_counter": "M.m.r+b"}``.

Every image is verified with :func:`neuromorphic_coproc.load_image` against the wheelchair's trusted keys and
its chip profile (magic, format, sizes, SHA-256, trusted signer, Ed25519 signature, payload, fit) before it
is stored, and again when it is booted (a slot whose bytes no longer verify is not run). The version counter
is the highest version ever confirmed; an image older than it is refused (anti-rollback) unless the write is
forced (the dock may force a downgrade).

Life of an update (the link flashes through this API)::

    write_candidate(data)   verify, check the version, store in the candidate slot
    request_test()          run the candidate at the next boot, in test mode
    boot()                  pending "test" → run the candidate, now "testing";
                            pending "testing" (the test boot ended without confirm) → revert, run active
    confirm()               (during a test boot) the candidate becomes active; the old active image becomes
                            the candidate (kept for a later revert); the version counter moves up
    revert()                drop the test: the active image stays, the next boot runs it

``provision(data)`` writes the factory image straight into an empty active slot (first power-up).
A refused image never changes a slot: the previous actor stays as it was.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Sequence
from dataclasses import dataclass

from firmware_sim.errors import FirmwareError
from firmware_sim.flash import Flash
from neuromorphic_coproc import ChipProfile, ImageError, ImageVersion, LoadedImage, load_image

ACTIVE = "slot-active.img"
CANDIDATE = "slot-candidate.img"
STATE = "boot.json"


class BootError(FirmwareError):
    """A bootloader command is not allowed now (confirm outside a test boot, test without a candidate)."""


class RollbackRefused(ImageError):
    """An image older than the version counter (anti-rollback); the dock may force it."""

    check = "version"


class Slot(enum.Enum):
    """Which slot a boot ran."""

    ACTIVE = "active"
    CANDIDATE = "candidate"
    NONE = "none"


class Pending(enum.Enum):
    """Pending bootloader action (MCUboot's swap type)."""

    NONE = "none"
    TEST = "test"
    TESTING = "testing"


@dataclass(frozen=True)
class BootResult:
    """What :meth:`Bootloader.boot` chose: the verified image (``None``: nothing runnable) and why."""

    slot: Slot
    data: bytes | None
    image: LoadedImage | None
    testing: bool
    reverted: bool
    reason: str


class Bootloader:
    """Slots, boot state and version counter in ``flash``; images verified with ``trusted_keys`` / ``profile``."""

    def __init__(self, flash: Flash, trusted_keys: Sequence[bytes], profile: ChipProfile | None) -> None:
        self.flash = flash
        self.trusted_keys = tuple(trusted_keys)
        self.profile = profile
        self._state = self._load_state()

    # ------------------------------------------------------------------ state
    def _load_state(self) -> dict[str, str | None]:
        raw = self.flash.read(STATE)
        state: dict[str, str | None] = {"pending": Pending.NONE.value, "version_counter": str(ImageVersion())}
        if raw:
            try:
                loaded = json.loads(raw.decode("utf-8"))
                if isinstance(loaded, dict):
                    state.update({k: loaded.get(k) for k in ("pending", "version_counter") if k in loaded})
            except (UnicodeDecodeError, json.JSONDecodeError):
                pass  # unreadable (flash writes are atomic, so only by outside damage): boot the active slot
        return state

    def _save(self) -> None:
        self.flash.write(STATE, json.dumps(self._state, sort_keys=True).encode("utf-8"))

    @property
    def pending(self) -> Pending:
        try:
            return Pending(self._state.get("pending") or Pending.NONE.value)
        except ValueError:
            return Pending.NONE

    @property
    def version_counter(self) -> ImageVersion:
        try:
            return ImageVersion.parse(str(self._state.get("version_counter") or "0"))
        except ValueError:
            return ImageVersion()

    def verify(self, data: bytes) -> LoadedImage:
        """Full verification of an image (raises the :class:`ImageError` that names the failed check)."""
        return load_image(data, self.trusted_keys, self.profile)

    def slot_image(self, slot: Slot) -> bytes | None:
        return self.flash.read(ACTIVE if slot is Slot.ACTIVE else CANDIDATE)

    # ------------------------------------------------------------------ commands
    def provision(self, data: bytes) -> LoadedImage:
        """Factory programming: verify ``data`` and write it to the active slot, which must be empty."""
        if self.flash.read(ACTIVE) is not None:
            raise BootError("the active slot already holds an image; update through write_candidate")
        image = self.verify(data)
        self.flash.write(ACTIVE, bytes(data))
        self._state["version_counter"] = str(max(self.version_counter, image.header.version))
        self._save()
        return image

    def write_candidate(self, data: bytes, *, force: bool = False) -> LoadedImage:
        """Verify ``data``, check it against the version counter, store it in the candidate slot."""
        image = self.verify(data)
        version = image.header.version
        if version < self.version_counter and not force:
            raise RollbackRefused(
                f"image version {version} is older than the version counter {self.version_counter} (anti-rollback); "
                "the dock may force it"
            )
        if self.pending is Pending.TESTING:
            raise BootError("a test boot is in progress: confirm or revert it before writing another candidate")
        self.flash.write(CANDIDATE, bytes(data))
        self._state["pending"] = Pending.NONE.value
        self._save()
        return image

    def request_test(self) -> None:
        """Run the candidate at the next boot, in test mode."""
        data = self.flash.read(CANDIDATE)
        if data is None:
            raise BootError("no candidate image to test; write one first")
        self._state["pending"] = Pending.TEST.value
        self._save()

    def confirm(self) -> ImageVersion:
        """Make the test-booted candidate the active image (the old active one becomes the candidate)."""
        if self.pending is not Pending.TESTING:
            raise BootError("confirm is only allowed during a test boot")
        new = self.flash.read(CANDIDATE)
        old = self.flash.read(ACTIVE)
        assert new is not None
        image = self.verify(new)
        self.flash.write(ACTIVE, new)
        if old is not None:
            self.flash.write(CANDIDATE, old)
        else:
            self.flash.delete(CANDIDATE)
        self._state["pending"] = Pending.NONE.value
        self._state["version_counter"] = str(max(self.version_counter, image.header.version))
        self._save()
        return self.version_counter

    def revert(self) -> None:
        """Abandon a requested or running test: the active image runs at the next boot."""
        self._state["pending"] = Pending.NONE.value
        self._save()

    def boot(self) -> BootResult:
        """Choose, verify and return the image to run now (see the module docstring for the rules)."""
        pending = self.pending
        reverted = False
        if pending is Pending.TESTING:  # the previous test boot never confirmed: MCUboot reverts
            self._state["pending"] = Pending.NONE.value
            self._save()
            reverted = True
            pending = Pending.NONE
        if pending is Pending.TEST:
            data = self.flash.read(CANDIDATE)
            if data is not None:
                try:
                    image = self.verify(data)
                except ImageError as exc:
                    self.revert()
                    return self._boot_active(reverted=True, why=f"candidate refused at boot: {exc}")
                self._state["pending"] = Pending.TESTING.value
                self._save()
                return BootResult(Slot.CANDIDATE, data, image, True, False, "test boot of the candidate image")
            self.revert()
            reverted = True
        return self._boot_active(reverted=reverted, why="previous test boot was not confirmed" if reverted else "")

    def _boot_active(self, *, reverted: bool, why: str) -> BootResult:
        data = self.flash.read(ACTIVE)
        if data is None:
            return BootResult(Slot.NONE, None, None, False, reverted, "no actor image in the active slot")
        try:
            image = self.verify(data)
        except ImageError as exc:
            return BootResult(Slot.NONE, None, None, False, reverted, f"active image refused at boot: {exc}")
        reason = "active image" + (f" ({why}; reverted)" if reverted and why else "")
        return BootResult(Slot.ACTIVE, data, image, False, reverted, reason)

