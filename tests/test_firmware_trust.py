"""The wheelchair's trusted keys (finding 7 of issue 25): provisioned into its state at add-device, added to by
``--trusted-key`` and never replaced by it, a damaged key file refused; ``dock flash`` needs a trust decision;
``export --version`` sets what anti-rollback compares.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.bootloader import Slot
from firmware_sim.cli import main as wheelchair
from firmware_sim.flash import DirectoryFlash
from firmware_sim.trust import TrustError, chair_keys, provision_keys, provisioned_keys
from firmware_sim.wheelchair import Wheelchair
from neurehab.cli import main as neurehab
from neuromorphic_coproc import ImageVersion, NeuronKind, Quantisation, SigningKey, SpikingActorSpec, build_image
from neuromorphic_coproc import load_image, load_public_key
from neuromorphic_coproc.keys import public_key_pem
from rehab_link.provision import TRUSTED_KEYS_BLOB

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_PUB = ROOT / "firmware_sim" / "images" / "shipped.pub"
QUICK = ["--exercise", "shoulder-flexion-quick", "--quiet"]


def _image(key: SigningKey, version: ImageVersion = ImageVersion(0, 1, 0), seed: int = 0) -> bytes:
    spec = SpikingActorSpec.random(5, 1, (16, 16), seed=seed, neuron=NeuronKind.SLEAKY, T=8, tau=3,
                                   action_scale=24.0, action_bias=26.0).replace(metadata={"env": "NeuRehab/Kinematic-v0"})
    return build_image(spec, Quantisation.INT8, key, version=version, calibration=np.zeros((4, 5), np.float32))


def test_keys_are_added_never_replaced(tmp_path: Path) -> None:
    flash = DirectoryFlash(tmp_path)
    a, b = SigningKey.generate(), SigningKey.generate()
    assert provisioned_keys(flash) == []
    provision_keys(flash, [a.public_key])
    provision_keys(flash, [b.public_key, a.public_key])
    assert provisioned_keys(flash) == [a.public_key, b.public_key]
    shipped = load_public_key(SHIPPED_PUB)
    c = SigningKey.generate().public_key
    assert chair_keys(flash, [c]) == [shipped, a.public_key, b.public_key, c]  # factory + provisioned + given


@pytest.mark.parametrize("content", [b"", b"{", b'{"format": 1, "keys": ["zz"]}', b'{"format": 9, "keys": []}', b"\xff"])
def test_a_damaged_key_file_is_refused_not_taken_for_no_keys(tmp_path: Path, content: bytes, capsys) -> None:
    (tmp_path / TRUSTED_KEYS_BLOB).write_bytes(content)
    with pytest.raises(TrustError, match="provision it again"):
        provisioned_keys(DirectoryFlash(tmp_path))
    assert wheelchair([*QUICK, "--state-dir", str(tmp_path), "--seconds", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "damaged" in err and "Traceback" not in err


def test_a_run_that_forgets_trusted_key_still_runs_its_own_dock_signed_actor(tmp_path: Path) -> None:
    """Before: the chair's keys lived only on the command line, so a run without --trusted-key refused the active
    image its dock had flashed (and exited 0). Now the dock's key is in the chair's state."""
    dock = SigningKey.generate()
    state = tmp_path / "chair"
    flash = DirectoryFlash(state)
    provision_keys(flash, [dock.public_key])
    new = _image(dock)
    with Wheelchair(image=new, flash=DirectoryFlash(state)) as w:  # test boot: trusted through the provisioned key
        assert not w.refused and w.boot.slot is Slot.CANDIDATE
        w.bootloader.confirm()
    with Wheelchair(flash=DirectoryFlash(state)) as w:  # the next boot, no keys given
        assert w.boot.slot is Slot.ACTIVE and w.boot.data == new and not w.actor_reason
    other = SigningKey.generate()
    with Wheelchair(image=_image(other, ImageVersion(0, 2, 0), seed=1), flash=DirectoryFlash(state)) as w:
        assert "trusted key" in w.refused  # a key nobody provisioned or gave is still refused
    with Wheelchair(image=_image(other, ImageVersion(0, 2, 0), seed=1), flash=DirectoryFlash(state),
                    trusted_keys=[other.public_key]) as w:
        assert not w.refused  # --trusted-key adds...
    assert load_public_key(SHIPPED_PUB) in chair_keys(DirectoryFlash(state), [other.public_key])  # ...never replaces


def test_add_device_provisions_and_flash_checks_by_the_devices_keys(tmp_path: Path, capsys) -> None:
    db, chair = str(tmp_path / "dock.db"), tmp_path / "chair"
    assert neurehab(["keygen", "--out", str(tmp_path / "dock.key")]) == 0
    assert neurehab(["keygen", "--out", str(tmp_path / "rogue.key")]) == 0
    assert neurehab(["dock", "add-device", "--db", db, "--id", "chair-01", "--state-dir", str(chair),
                     "--trusted-key", str(tmp_path / "dock.key.pub")]) == 0
    dock_key = SigningKey.from_file(tmp_path / "dock.key")
    assert provisioned_keys(DirectoryFlash(chair)) == [dock_key.public_key]
    good, rogue = tmp_path / "good.img", tmp_path / "rogue.img"
    good.write_bytes(_image(dock_key))
    rogue.write_bytes(_image(SigningKey.from_file(tmp_path / "rogue.key")))
    capsys.readouterr()
    assert neurehab(["dock", "flash", str(rogue), "--device", "chair-01", "--db", db]) == 1  # any signer: no longer
    assert "trusted key" in capsys.readouterr().err
    assert neurehab(["dock", "flash", str(good), "--device", "chair-01", "--db", db]) == 0
    queued = json.loads(capsys.readouterr().out)
    assert queued["sha256"] == __import__("hashlib").sha256(good.read_bytes()).hexdigest()


def test_export_sets_the_image_version(tmp_path: Path, capsys) -> None:
    assert neurehab(["keygen", "--out", str(tmp_path / "k")]) == 0
    capsys.readouterr()
    out = tmp_path / "v.img"
    assert neurehab(["export", str(ROOT / "dock" / "artifacts" / "kenv-hsac-s1"), "--out", str(out), "--key",
                     str(tmp_path / "k"), "--neuron", "sleaky", "--tau", "6", "--version", "2.3.4+5"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["version"] == "2.3.4+5" and load_image(out.read_bytes(), None).header.version == ImageVersion(2, 3, 4, 5)
    for bad in ("x", "1.2.3.4", "256.0.0", "-1"):
        with pytest.raises(SystemExit) as info:
            neurehab(["export", "r", "--out", str(out), "--key", "k", "--version", bad])
        assert info.value.code == 2


def test_one_image_has_one_sha256_everywhere(tmp_path: Path, capsys) -> None:
    """Finding 7: 'dock flash'/'dock devices' showed the file's SHA-256, 'coproc info', summaries and reports the
    trailer's (header + payload). Now every place shows the file's."""
    import hashlib

    dock = SigningKey.generate()
    (tmp_path / "dock.pub").write_bytes(public_key_pem(dock.public_key))
    img = tmp_path / "a.img"
    img.write_bytes(_image(dock))
    file_sha = hashlib.sha256(img.read_bytes()).hexdigest()
    capsys.readouterr()
    neurehab(["coproc", "info", str(img), "--trusted-key", str(tmp_path / "dock.pub"), "--json"])
    info = json.loads(capsys.readouterr().out)
    assert info["sha256"] == file_sha and info["payload_sha256"] != file_sha
    db = str(tmp_path / "dock.db")
    assert neurehab(["dock", "add-device", "--db", db, "--id", "c1", "--state-dir", str(tmp_path / "chair"),
                     "--trusted-key", str(tmp_path / "dock.pub")]) == 0
    capsys.readouterr()
    assert neurehab(["dock", "flash", str(img), "--device", "c1", "--db", db]) == 0
    assert json.loads(capsys.readouterr().out)["sha256"] == file_sha
    summary = tmp_path / "s.json"
    wheelchair([*QUICK, "--image", str(img), "--state-dir", str(tmp_path / "chair"), "--seconds", "0.2",
                "--summary", str(summary)])
    assert json.loads(summary.read_text())["image"]["sha256"] == file_sha


def test_dock_flash_refuses_an_image_for_an_env_no_wheelchair_runs(tmp_path: Path, capsys) -> None:
    dock = SigningKey.generate()
    (tmp_path / "dock.pub").write_bytes(public_key_pem(dock.public_key))
    spec = SpikingActorSpec.random(3, 1, (8,), seed=0, neuron=NeuronKind.SLEAKY, T=4, tau=2).replace(
        metadata={"env": "Pendulum-v1"})
    img = tmp_path / "pendulum.img"
    img.write_bytes(build_image(spec, Quantisation.INT8, dock, calibration=np.zeros((4, 3), np.float32)))
    db = str(tmp_path / "dock.db")
    assert neurehab(["dock", "add-device", "--db", db, "--id", "c1", "--identity-out", str(tmp_path / "id")]) == 0
    capsys.readouterr()
    assert neurehab(["dock", "flash", str(img), "--device", "c1", "--db", db, "--trusted-key", str(tmp_path / "dock.pub")]) == 1
    err = capsys.readouterr().err
    assert "'Pendulum-v1'" in err and "NeuRehab/Kinematic-v0" in err and len(err.strip().splitlines()) == 1
