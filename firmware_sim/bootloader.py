"""The bootloader: two actor slots (active, candidate), test-boot / confirm / revert, and a version counter.

Modelled on MCUboot's swap with revert. The slots and the boot state live in the emulated flash
(:mod:`firmware_sim.flash`), so they survive a restart when the wheelchair runs with ``--state-dir``:

* ``slot-active.img``, ``slot-candidate.img``: image bytes as received (verified before they are written);
* the boot record, kept twice (``boot.json`` and ``boot-b.json``, as MCUboot keeps its image trailer
  redundantly): ``{"format": 2, "gen": G, "pending": "none" | "test" | "testing", "version_counter":
  "M.m.r+b", "check": SHA-256 of the rest}``. A save writes both copies, one after the other, each with the
  next ``gen``; a load takes the valid copy with the highest ``gen``, so a power cut during either write
  leaves the other whole. A format-1 ``boot.json`` (no ``check``, written before this format) is read once
  and rewritten in format 2 at the next save.

Every image is verified with :func:`neuromorphic_coproc.load_image` against the wheelchair's trusted keys and
its chip profile (magic, format, sizes, SHA-256, trusted signer, Ed25519 signature, payload, fit) before it
is stored, and again when it is booted (a slot whose bytes no longer verify is not run).

Anti-rollback cannot fail open. The floor an image must reach is the highest of the stored version counter
(the highest version ever confirmed or provisioned) and the active image's own version, so a lost counter
still cannot let an image older than the one running in. Nothing from outside overrides it (there is no
"force": the dock link cannot ask for a downgrade). A boot record that exists but is damaged in both copies,
or that is missing while the active slot holds an image, fails closed: the verified active image still
boots, but every update is refused (:class:`BootStateDamaged`) with a message saying what to do.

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
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from firmware_sim.errors import FirmwareError
from firmware_sim.flash import Flash
from neuromorphic_coproc import ChipProfile, ImageError, ImageVersion, LoadedImage, load_image
from rehab_link.flash_layout import BOOT_RECORDS, SLOT_ACTIVE, SLOT_CANDIDATE

STATE_FORMAT = 2


class BootError(FirmwareError):
    """A bootloader command is not allowed now (confirm outside a test boot, test without a candidate)."""


class RollbackRefused(ImageError):
    """An image older than the anti-rollback floor (nothing overrides it)."""

    check = "version"


class BootStateDamaged(RollbackRefused):
    """The boot record (version counter, pending test) cannot be trusted: every update is refused."""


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
    def _load_state(self) -> dict[str, Any]:
        """The newest valid copy of the boot record; sets :attr:`damaged` when none can be trusted."""
        self.damaged = ""
        state: dict[str, Any] = {"gen": 0, "pending": Pending.NONE.value, "version_counter": str(ImageVersion())}
        copies = [(name, self.flash.read(name)) for name in BOOT_RECORDS]
        valid = [rec for rec in (_decode_record(raw) for _, raw in copies if raw is not None) if rec is not None]
        if valid:
            state.update(max(valid, key=lambda r: r["gen"]))
            return state
        legacy = _decode_legacy(copies[0][1])
        if legacy is not None:
            state.update(legacy)
            return state
        present = [name for name, raw in copies if raw is not None]
        if present:
            self.damaged = (f"the boot record ({', '.join(present)}) is damaged: no copy passes its checksum")
        elif self.flash.read(SLOT_ACTIVE) is not None:
            self.damaged = "the boot record (boot.json, boot-b.json) is missing although the active slot holds an image"
        return state

    def _save(self) -> None:
        if self.damaged:
            raise BootStateDamaged(self._damaged_message())
        self._state["gen"] = int(self._state.get("gen") or 0) + 1
        data = _encode_record({"format": STATE_FORMAT, "gen": self._state["gen"], "pending": self._state["pending"],
                               "version_counter": str(self._state["version_counter"])})
        for name in BOOT_RECORDS:  # one after the other: a cut during either leaves the other whole
            self.flash.write(name, data)

    def _damaged_message(self) -> str:
        return (f"anti-rollback cannot be checked: {self.damaged}; the wheelchair refuses every update and keeps "
                "running its verified active image. Restore the boot record from a backup of the state directory, "
                "or re-provision the wheelchair")

    @property
    def pending(self) -> Pending:
        try:
            return Pending(self._state.get("pending") or Pending.NONE.value)
        except ValueError:
            return Pending.NONE

    @property
    def version_counter(self) -> ImageVersion:
        """The stored counter (see :attr:`floor` for what an image must reach)."""
        try:
            return ImageVersion.parse(str(self._state.get("version_counter") or "0"))
        except ValueError:
            return ImageVersion()

    @property
    def floor(self) -> ImageVersion:
        """The lowest version an update may have: max(stored counter, the active image's version)."""
        floor = self.version_counter
        active = self.flash.read(SLOT_ACTIVE)
        if active is not None:
            try:
                floor = max(floor, self.verify(active).header.version)
            except ImageError:
                pass  # an active image that does not verify gives no floor (and does not boot)
        return floor

    def verify(self, data: bytes) -> LoadedImage:
        """Full verification of an image (raises the :class:`ImageError` that names the failed check)."""
        return load_image(data, self.trusted_keys, self.profile)

    def slot_image(self, slot: Slot) -> bytes | None:
        return self.flash.read(SLOT_ACTIVE if slot is Slot.ACTIVE else SLOT_CANDIDATE)

    # ------------------------------------------------------------------ commands
    def provision(self, data: bytes) -> LoadedImage:
        """Factory programming: verify ``data`` and write it to the active slot, which must be empty."""
        if self.flash.read(SLOT_ACTIVE) is not None:
            raise BootError("the active slot already holds an image; update through write_candidate")
        image = self.verify(data)
        # The record first: a cut before the slot is written leaves an empty slot, provisioned again next boot.
        self._state["version_counter"] = str(max(self.version_counter, image.header.version))
        self._save()
        self.flash.write(SLOT_ACTIVE, bytes(data))
        return image

    def write_candidate(self, data: bytes, *, force: bool = False) -> LoadedImage:
        """Verify ``data``, check it against the anti-rollback :attr:`floor`, store it in the candidate slot.

        ``force`` changes nothing (an older image is refused all the same): it is accepted so that a caller of
        the earlier API, which let a forced write through, gets the refusal rather than a TypeError."""
        del force  # deliberately ignored: nothing overrides the floor
        if self.damaged:
            raise BootStateDamaged(self._damaged_message())
        image = self.verify(data)
        version = image.header.version
        floor = self.floor
        if version < floor:
            raise RollbackRefused(
                f"image version {version} is older than the anti-rollback floor {floor} (the highest of the version "
                f"counter {self.version_counter} and the active image's version); export it with a higher --version"
            )
        if self.pending is Pending.TESTING:
            raise BootError("a test boot is in progress: confirm or revert it before writing another candidate")
        self.flash.write(SLOT_CANDIDATE, bytes(data))
        self._state["pending"] = Pending.NONE.value
        self._save()
        return image

    def request_test(self) -> None:
        """Run the candidate at the next boot, in test mode."""
        if self.damaged:
            raise BootStateDamaged(self._damaged_message())
        data = self.flash.read(SLOT_CANDIDATE)
        if data is None:
            raise BootError("no candidate image to test; write one first")
        self._state["pending"] = Pending.TEST.value
        self._save()

    def confirm(self) -> ImageVersion:
        """Make the test-booted candidate the active image (the old active one becomes the candidate)."""
        if self.pending is not Pending.TESTING:
            raise BootError("confirm is only allowed during a test boot")
        new = self.flash.read(SLOT_CANDIDATE)
        old = self.flash.read(SLOT_ACTIVE)
        assert new is not None
        image = self.verify(new)
        floor = self.floor  # once: it verifies the active image
        if image.header.version < floor:  # written before a higher image became active: never a rollback
            raise RollbackRefused(f"image version {image.header.version} is older than the anti-rollback floor "
                                  f"{floor}: not confirmed")
        self.flash.write(SLOT_ACTIVE, new)
        if old is not None:
            self.flash.write(SLOT_CANDIDATE, old)
        else:
            self.flash.delete(SLOT_CANDIDATE)
        self._state["pending"] = Pending.NONE.value
        self._state["version_counter"] = str(max(self.version_counter, image.header.version))
        self._save()
        return self.version_counter

    def revert(self) -> None:
        """Abandon a requested or running test: the active image runs at the next boot."""
        self._state["pending"] = Pending.NONE.value
        if not self.damaged:  # a damaged record is never rewritten (fail closed); its pending is ignored
            self._save()

    def boot(self) -> BootResult:
        """Choose, verify and return the image to run now (see the module docstring for the rules)."""
        pending = self.pending
        reverted = False
        if self.damaged:  # fail closed: no test boot from a record that cannot be trusted; the active image runs
            result = self._boot_active(reverted=False, why="")
            return BootResult(result.slot, result.data, result.image, False, False,
                              f"{result.reason}; {self._damaged_message()}")
        if pending is Pending.TESTING:  # the previous test boot never confirmed: MCUboot reverts
            self._state["pending"] = Pending.NONE.value
            self._save()
            reverted = True
            pending = Pending.NONE
        if pending is Pending.TEST:
            data = self.flash.read(SLOT_CANDIDATE)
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
        data = self.flash.read(SLOT_ACTIVE)
        if data is None:
            return BootResult(Slot.NONE, None, None, False, reverted, "no actor image in the active slot")
        try:
            image = self.verify(data)
        except ImageError as exc:
            return BootResult(Slot.NONE, None, None, False, reverted, f"active image refused at boot: {exc}")
        reason = "active image" + (f" ({why}; reverted)" if reverted and why else "")
        return BootResult(Slot.ACTIVE, data, image, False, reverted, reason)



def _record_check(body: dict[str, Any]) -> str:
    """The checksum a boot record copy carries: SHA-256 of its other fields as canonical JSON."""
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _fields_hold(obj: dict[str, Any]) -> bool:
    """Whether a record's ``pending`` is a :class:`Pending` value and its ``version_counter`` a version."""
    if obj["pending"] not in [p.value for p in Pending]:
        return False
    try:
        ImageVersion.parse(str(obj["version_counter"]))
    except ValueError:
        return False
    return True


def _encode_record(body: dict[str, Any]) -> bytes:
    return json.dumps({**body, "check": _record_check(body)}, sort_keys=True).encode()


def _decode_record(raw: bytes) -> dict[str, Any] | None:
    """A format-2 copy of the boot record whose checksum and fields hold, or None."""
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    if not isinstance(obj, dict) or set(obj) != {"format", "gen", "pending", "version_counter", "check"}:
        return None
    body = {k: v for k, v in obj.items() if k != "check"}
    if obj["check"] != _record_check(body) or obj["format"] != STATE_FORMAT:
        return None
    if type(obj["gen"]) is not int or not _fields_hold(obj):
        return None
    return body


def _decode_legacy(raw: bytes | None) -> dict[str, Any] | None:
    """A format-1 ``boot.json`` (``pending`` and ``version_counter`` only, no checksum) that reads whole."""
    try:
        obj = json.loads(raw.decode("utf-8")) if raw else None
    except (UnicodeDecodeError, ValueError, RecursionError):
        return None
    if not isinstance(obj, dict) or set(obj) != {"pending", "version_counter"} or not _fields_hold(obj):
        return None
    return {"gen": 0, "pending": obj["pending"], "version_counter": str(obj["version_counter"])}
