"""The bootloader's slots, test boot / confirm / revert, version counter, and their survival in the flash."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from firmware_sim.bootloader import BootError, Bootloader, Pending, RollbackRefused, Slot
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


def test_version_counter_refuses_rollback_unless_forced() -> None:
    bl = loader()
    bl.provision(IMG3)
    with pytest.raises(RollbackRefused, match="older than the version counter 2.0.0"):
        bl.write_candidate(IMG1)
    assert bl.slot_image(Slot.CANDIDATE) is None
    bl.write_candidate(IMG1, force=True)
    assert bl.slot_image(Slot.CANDIDATE) == IMG1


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
    assert sorted(p.name for p in tmp_path.iterdir()) == ["boot.json", "slot-active.img", "slot-candidate.img"]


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
