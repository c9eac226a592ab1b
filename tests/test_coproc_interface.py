"""The ARM-side command interface in virtual time, and the ``neurehab coproc`` CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from neuromorphic_coproc import (
    CommandError,
    Coprocessor,
    DeviceState,
    Emulator,
    HashMismatch,
    NeuronKind,
    ObservationError,
    Quantisation,
    SigningKey,
    SpikingActorSpec,
    UntrustedKey,
    build_image,
    save_keypair,
)
from neuromorphic_coproc.keys import generate_keypair

KEY = SigningKey.generate()
SPEC = SpikingActorSpec.random(3, 1, (16, 16, 12), seed=2, neuron=NeuronKind.SLEAKY, tau=4, action_scale=2.0)
IMAGE = build_image(SPEC, Quantisation.INT8, KEY)


def test_command_sequence_in_virtual_time() -> None:
    dev = Coprocessor([KEY.public_key])
    assert dev.state(0) is DeviceState.EMPTY
    with pytest.raises(CommandError, match="empty"):
        dev.write_observation([0.0, 0.0, 0.0], 0)
    summary = dev.load_image(IMAGE, 10)
    assert summary.quant is Quantisation.INT8 and summary.T == 16 and summary.tau == 4 and summary.profile == "loihi"
    assert dev.state(10) is DeviceState.IDLE
    with pytest.raises(CommandError, match="start"):
        dev.start(10)
    reference = Emulator(dev.image.network)
    now = 20
    for i, obs in enumerate(np.random.default_rng(0).uniform(-1, 1, (5, 3))):
        dev.write_observation(obs, now)
        assert dev.state(now) is DeviceState.READY
        done_at = dev.start(now)
        expected = reference.step(obs)
        assert done_at == now + max(1, math.ceil(expected.latency_us))
        assert dev.state(now) is DeviceState.BUSY and not dev.done(done_at - 1)
        with pytest.raises(CommandError, match="busy"):
            dev.read_action(done_at - 1)
        with pytest.raises(CommandError, match="busy"):
            dev.write_observation(obs, done_at - 1)
        assert dev.done(done_at)
        np.testing.assert_array_equal(dev.read_action(done_at), expected.action)
        res = dev.read_counters(done_at)
        assert res.counters.time_steps == (16 if i == 0 else 4)
        assert res.first_step is (i == 0)
        now = done_at + 100
    assert dev.status(now).inferences == 5
    with pytest.raises(CommandError, match="backwards"):
        dev.state(now - 1)
    dev.reset_state(now)
    dev.write_observation([0.1, 0.2, 0.3], now)
    now = dev.start(now)
    assert dev.read_counters(now).counters.time_steps == 16


def test_bad_observation_changes_nothing() -> None:
    dev = Coprocessor([KEY.public_key])
    dev.load_image(IMAGE, 0)
    dev.write_observation([0.5, -0.5, 0.1], 0)
    t = dev.start(0)
    mem = dev.emulator.membranes()
    dev.write_observation([0.2, 0.2, 0.2], t)
    for bad in ([np.nan, 0.0, 0.0], [1.0, 2.0]):
        with pytest.raises(ObservationError):
            dev.write_observation(bad, t)
    assert dev.state(t) is DeviceState.READY  # the earlier latch survives
    for a, b in zip(mem, dev.emulator.membranes()):
        np.testing.assert_array_equal(a, b)
    t2 = dev.start(t)
    reference = Emulator(dev.image.network)
    reference.step([0.5, -0.5, 0.1])
    np.testing.assert_array_equal(dev.read_action(t2), reference.step([0.2, 0.2, 0.2]).action)


def test_refused_image_keeps_the_old_one() -> None:
    dev = Coprocessor([KEY.public_key])
    dev.load_image(IMAGE, 0)
    sha = dev.status(0).image.sha256
    with pytest.raises(UntrustedKey):
        dev.load_image(build_image(SPEC, Quantisation.INT8, SigningKey.generate()), 1)
    bad = bytearray(IMAGE)
    bad[100] ^= 1
    with pytest.raises(HashMismatch):
        dev.load_image(bytes(bad), 2)
    assert dev.status(3).image.sha256 == sha and dev.state(3) is DeviceState.IDLE


# ------------------------------------------------------------------------------------------------- CLI
def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``neurehab coproc ARGV``: ``info`` is the chip package's command, ``run`` the dock's."""
    from neurehab.cli import main

    rc = main(["coproc", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture()
def files(tmp_path: Path) -> tuple[Path, Path]:
    pem, _ = generate_keypair()
    _, pub = save_keypair(tmp_path / "KEY", pem)
    img = tmp_path / "actor.img"
    img.write_bytes(build_image(SPEC, Quantisation.INT8, SigningKey.from_file(tmp_path / "KEY")))
    return img, pub


def test_cli_info(files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    img, pub = files
    rc, out, _ = _cli(["info", str(img), "--trusted-key", str(pub), "--json"], capsys)
    assert rc == 0
    report = json.loads(out)
    assert report["verified"] == "signature valid, signer trusted" and report["fits_profile"] and report["quant"] == "int8"
    assert report["network"]["neuron"] == "sleaky"
    rc, out, _ = _cli(["info", str(img)], capsys)
    # no trusted key: the signature checks out against the image's own key, which proves nothing about the signer
    assert rc == 0 and "verified: signature valid, signer not checked" in out and "verified: True" not in out
    other = img.with_name("other.pub")
    other.write_bytes(SigningKey.generate().public_key)
    rc, out, _ = _cli(["info", str(img), "--trusted-key", str(other)], capsys)
    assert rc == 1 and "trusted key check failed" in out


def test_cli_run_pendulum(files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("gymnasium")
    img, pub = files
    argv = ["run", str(img), "--env", "Pendulum-v1", "--episodes", "2", "--max-steps", "15", "--trusted-key", str(pub), "--json"]
    rc, out, _ = _cli(argv, capsys)
    assert rc == 0
    report = json.loads(out)
    assert [e["rl_steps"] for e in report["episodes"]] == [15, 15]
    assert report["episodes"][0]["time_steps"] == 16 + 14 * 4
    assert report["per_rl_step"]["latency_us"]["mean"] > 0 and report["per_rl_step"]["energy_uj"]["mean"] > 0
    assert report["image"]["profile"] == "loihi"
    rc, out, _ = _cli(argv[:-1], capsys)
    assert rc == 0 and "return: mean" in out and "µs" in out


def test_cli_run_refusals(files: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    img, pub = files
    rc, _, err = _cli(["run", str(img), "--env", "Pendulum-v1", "--episodes", "1"], capsys)
    assert rc == 2 and "no trusted keys" in err
    rc, _, err = _cli(["run", str(img), "--env", "Pendulum-v1", "--episodes", "1", "--trusted-key", str(pub), "--profile", "reference-fp32", "--env", "CartPole-v1"], capsys)
    assert rc == 2
    bad = img.with_name("bad.img")
    bad.write_bytes(img.read_bytes()[:-3])
    rc, _, err = _cli(["run", str(bad), "--env", "Pendulum-v1", "--episodes", "1", "--trusted-key", str(pub)], capsys)
    assert rc == 1 and "size check failed" in err
