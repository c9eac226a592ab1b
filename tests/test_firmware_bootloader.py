"""The bootloader's slots, test boot / confirm / revert, version counter, and their survival in the flash."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from firmware_sim.bootloader import BootError, Bootloader, BootStateDamaged, Pending, RollbackRefused, Slot
from firmware_sim.flash import DirectoryFlash, FlashError, RamFlash
from neuromorphic_coproc import (
    HashMismatch,
    ImageVersion,
    NeuronKind,
    Quantisation,
    SigningKey,
    SpikingActorSpec,
    UntrustedKey,
    build_image,
    load_profile,
)

KEY = SigningKey.generate()
OTHER = SigningKey.generate()
LOIHI = load_profile("loihi")


def image(version: ImageVersion, key: SigningKey = KEY, seed: int = 0) -> bytes:
    spec = SpikingActorSpec.random(5, 1, (16, 16), seed=seed, neuron=NeuronKind.SLEAKY, T=8, tau=3)
    spec = spec.replace(metadata={"env": "NeuRehab/Kinematic-v0"})
    calibration = np.random.default_rng(seed).uniform(-1, 1, size=(64, 5)).astype(np.float32)
    return build_image(spec, Quantisation.INT8, key, version=version, calibration=calibration)


V1, V2, V3 = ImageVersion(1, 0, 0), ImageVersion(1, 1, 0), ImageVersion(2, 0, 0)
IMG1, IMG2, IMG3 = image(V1, seed=1), image(V2, seed=2), image(V3, seed=3)


def loader(flash=None) -> Bootloader:
    return Bootloader(flash if flash is not None else RamFlash(), [KEY.public_key], LOIHI)


def test_empty_flash_boots_nothing() -> None:
    result = loader().boot()
    assert result.slot is Slot.NONE and result.data is None and "no actor image" in result.reason


def test_update_test_boot_confirm() -> None:
    bl = loader()
    bl.provision(IMG1)
    assert bl.boot().data == IMG1 and bl.version_counter == V1
    bl.write_candidate(IMG2)
    assert bl.boot().data == IMG1  # written, not yet asked to test
    bl.request_test()
    result = bl.boot()
    assert result.slot is Slot.CANDIDATE and result.testing and result.data == IMG2
    assert bl.confirm() == V2
    assert bl.pending is Pending.NONE
    assert bl.boot().data == IMG2 and bl.slot_image(Slot.CANDIDATE) == IMG1  # the old image kept for a revert


def test_an_unconfirmed_test_boot_reverts_at_the_next_boot() -> None:
    bl = loader()
    bl.provision(IMG1)
    bl.write_candidate(IMG2)
    bl.request_test()
    assert bl.boot().data == IMG2
    result = bl.boot()  # restarted without confirming
    assert result.data == IMG1 and result.reverted and bl.version_counter == V1
    with pytest.raises(BootError):
        bl.confirm()


def test_explicit_revert_and_confirm_outside_a_test_boot() -> None:
    bl = loader()
    bl.provision(IMG1)
    bl.write_candidate(IMG2)
    bl.request_test()
    bl.revert()
    assert bl.boot().data == IMG1
    with pytest.raises(BootError):
        bl.confirm()
    with pytest.raises(BootError):
        loader().request_test()  # nothing to test


def test_version_counter_refuses_rollback_and_nothing_overrides_it() -> None:
    bl = loader()
    bl.provision(IMG3)
    with pytest.raises(RollbackRefused, match="older than the anti-rollback floor 2.0.0"):
        bl.write_candidate(IMG1)
    assert bl.slot_image(Slot.CANDIDATE) is None
    with pytest.raises(RollbackRefused):
        bl.write_candidate(IMG1, force=True)  # no override exists: "force" is refused all the same
    assert bl.slot_image(Slot.CANDIDATE) is None


def _confirmed_at_v3(tmp_path: Path) -> DirectoryFlash:
    flash = DirectoryFlash(tmp_path)
    bl = loader(flash)
    bl.provision(IMG2)
    bl.write_candidate(IMG3)
    bl.request_test()
    bl.boot()
    bl.confirm()
    return flash


@pytest.mark.parametrize("damage", ["empty-both", "empty-a-missing-b", "garbage-both", "missing-both",
                                    "counter-edited", "json-without-check"])
def test_a_damaged_boot_record_fails_closed(tmp_path: Path, damage: str) -> None:
    """Finding 2: emptying boot.json used to reset the counter to 0.0.0 and let v1.0.0 in over v2.0.0."""
    flash = _confirmed_at_v3(tmp_path)
    a, b = tmp_path / "boot.json", tmp_path / "boot-b.json"
    if damage == "empty-both":
        a.write_bytes(b""), b.write_bytes(b"")
    elif damage == "empty-a-missing-b":
        a.write_bytes(b""), b.unlink()
    elif damage == "garbage-both":
        a.write_bytes(b"\xff\x00{"), b.write_bytes(b"[1, 2")
    elif damage == "missing-both":
        a.unlink(), b.unlink()
    elif damage == "counter-edited":  # someone lowered the counter by hand: the checksum no longer holds
        for f in (a, b):
            f.write_text(f.read_text().replace('"2.0.0+0"', '"0.0.0+0"'))
    else:
        a.write_text('{"pending": "none", "version_counter": "0.0.0+0", "format": 2}'), b.unlink()
    bl = loader(flash)
    assert bl.damaged
    for update in (lambda: bl.write_candidate(IMG1), lambda: bl.write_candidate(image(ImageVersion(3, 0, 0), seed=9)),
                   bl.request_test):
        with pytest.raises(BootStateDamaged, match="refuses every update") as info:
            update()
        assert "\n" not in str(info.value) and "boot record" in str(info.value)
    result = bl.boot()  # the verified active image still runs, and the boot says why nothing else will
    assert result.slot is Slot.ACTIVE and result.data == IMG3 and "refuses every update" in result.reason
    assert bl.slot_image(Slot.CANDIDATE) == IMG2  # untouched


def test_one_damaged_copy_is_survived_and_repaired(tmp_path: Path) -> None:
    flash = _confirmed_at_v3(tmp_path)
    (tmp_path / "boot.json").write_bytes(b"")
    bl = loader(flash)
    assert not bl.damaged and bl.version_counter == V3
    with pytest.raises(RollbackRefused):
        bl.write_candidate(IMG1)
    bl.revert()  # any save rewrites both copies
    assert loader(DirectoryFlash(tmp_path)).version_counter == V3 and (tmp_path / "boot.json").read_bytes()


def test_the_active_image_is_a_floor_even_if_the_counter_is_lower(tmp_path: Path) -> None:
    """A format-1 record (no checksum) edited down to 0.0.0 still cannot let an image older than the active in."""
    flash = _confirmed_at_v3(tmp_path)
    (tmp_path / "boot-b.json").unlink()
    (tmp_path / "boot.json").write_text('{"pending": "none", "version_counter": "0.0.0+0"}')
    bl = loader(flash)
    assert not bl.damaged and bl.version_counter == ImageVersion() and bl.floor == V3
    with pytest.raises(RollbackRefused, match="floor 2.0.0"):
        bl.write_candidate(IMG1)


@pytest.mark.parametrize("make, error", [
    (lambda: image(V2, key=OTHER), UntrustedKey),
    (lambda: IMG2[:100] + bytes([IMG2[100] ^ 1]) + IMG2[101:], HashMismatch),
])
def test_a_refused_image_changes_no_slot(make, error) -> None:
    bl = loader()
    bl.provision(IMG1)
    bl.write_candidate(IMG2)
    with pytest.raises(error):
        bl.write_candidate(make())
    assert bl.slot_image(Slot.ACTIVE) == IMG1 and bl.slot_image(Slot.CANDIDATE) == IMG2


def test_slots_and_counter_survive_a_restart(tmp_path: Path) -> None:
    bl = loader(DirectoryFlash(tmp_path))
    bl.provision(IMG1)
    bl.write_candidate(IMG2)
    bl.request_test()
    assert bl.boot().testing
    bl.confirm()
    again = loader(DirectoryFlash(tmp_path))  # a new boot from the same flash
    assert again.boot().data == IMG2 and again.version_counter == V2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["boot-b.json", "boot.json", "slot-active.img", "slot-candidate.img"]


def test_a_corrupted_active_slot_is_not_run(tmp_path: Path) -> None:
    bl = loader(DirectoryFlash(tmp_path))
    bl.provision(IMG1)
    (tmp_path / "slot-active.img").write_bytes(IMG1[:-1] + bytes([IMG1[-1] ^ 0xFF]))
    result = loader(DirectoryFlash(tmp_path)).boot()
    assert result.slot is Slot.NONE and result.data is None and "refused at boot" in result.reason


def test_flash_refuses_bad_names_and_unusable_directories(tmp_path: Path) -> None:
    with pytest.raises(FlashError):
        RamFlash().write("../escape", b"x")
    file = tmp_path / "file"
    file.write_text("x")
    with pytest.raises(FlashError, match="not a directory|cannot be created"):
        DirectoryFlash(file)


def test_an_emptied_boot_record_does_not_let_a_run_install_an_older_image(tmp_path: Path) -> None:
    """Finding 2 end to end: emptying boot.json used to reset the counter to 0.0.0, so the next run installed
    and confirmed v1.0.0 over v2.0.0."""
    from firmware_sim.wheelchair import Wheelchair

    _confirmed_at_v3(tmp_path)
    (tmp_path / "boot.json").write_bytes(b"")
    (tmp_path / "boot-b.json").write_bytes(b"")
    with Wheelchair(image=IMG1, flash=DirectoryFlash(tmp_path), trusted_keys=[KEY.public_key]) as w:
        assert "refuses every update" in w.refused and w.boot.data is None
    bl = loader(DirectoryFlash(tmp_path))
    assert bl.slot_image(Slot.ACTIVE) == IMG3 and bl.boot().data == IMG3  # the newer actor still runs
