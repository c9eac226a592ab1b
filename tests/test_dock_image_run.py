"""An image closed-loop on the emulated coprocessor (:mod:`dock.image.closed_loop`) and ``neurehab coproc run``'s refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs
from neuromorphic_coproc.image import IMAGE_METADATA_ENV
from dock.image.closed_loop import ImageRunError, Inference, check_env, run_image_closed_loop
from neurehab.cli import main as neurehab
from neuromorphic_coproc import Emulator, NeuronKind, Quantisation, SigningKey, SpikingActorSpec, build_image, load_image
from neuromorphic_coproc.keys import generate_keypair, save_keypair
from neuromorphic_coproc.profiles import default_profile


def _kenv_spec(metadata: dict[str, str]) -> SpikingActorSpec:
    """A small SLeaky actor shaped for KENV (5 observations → a delay in [2, 50] ms)."""
    space = gym.make(envs.KINEMATIC_ID).action_space
    spec = SpikingActorSpec.random(5, 1, (16, 12), seed=4, neuron=NeuronKind.SLEAKY, T=8, tau=3)
    return spec.replace(action_scale=(space.high - space.low) / 2, action_bias=(space.high + space.low) / 2,
                        metadata=metadata)


KEY = SigningKey.generate()
IMAGE = build_image(_kenv_spec({IMAGE_METADATA_ENV: envs.KINEMATIC_ID}), Quantisation.INT8, KEY,
                    calibration=np.random.default_rng(0).uniform(0, 1, (64, 5)).astype(np.float32))


def test_the_run_is_the_emulator_closed_around_the_env_in_virtual_time() -> None:
    seen: list[Inference] = []
    run = run_image_closed_loop(IMAGE, "kenv", episodes=2, seed=3, trusted_keys=[KEY.public_key], max_steps=25,
                                on_inference=seen.append)
    # the same episodes by hand: reset, emulator step, env step; the clock advances by ⌈latency⌉ (≥ 1 µs)
    net = load_image(IMAGE, [KEY.public_key]).network
    emu, env = Emulator(net, default_profile(Quantisation.INT8)), gym.make(envs.KINEMATIC_ID)
    returns, spikes, steps, now = [], [], [], 0
    for ep in range(2):
        obs, _ = env.reset(seed=3 + ep)
        emu.reset()
        total = 0.0
        for _ in range(25):
            res = emu.step(obs)
            spikes.append(res.counters.total_spikes)
            steps.append(res.counters.time_steps)
            now += max(1, math.ceil(res.latency_us))
            obs, r, term, trunc, _ = env.step(res.action)
            total += float(r)
        returns.append(total)
    assert run.returns == returns
    assert run.spikes.tolist() == spikes and run.time_steps.tolist() == steps
    assert run.virtual_time_us == now
    assert [e.rl_steps for e in run.episodes] == [25, 25] and all(e.truncated for e in run.episodes)
    assert [e.time_steps for e in run.episodes] == [8 + 24 * 3] * 2  # T on the first RL step, τ afterwards
    assert [(i.episode, i.step) for i in seen] == [(e, s) for e in range(2) for s in range(25)]
    assert all(i.done_us > i.started_us for i in seen)
    report = run.to_dict(file="x.img")
    assert report["env"] == envs.KINEMATIC_ID and report["image"]["file"] == "x.img"
    assert report["per_rl_step"]["spikes"]["mean"] == pytest.approx(float(np.mean(spikes)))
    json.dumps(report, allow_nan=False)  # a plain JSON document


def test_an_image_refuses_an_env_other_than_the_one_it_was_exported_for() -> None:
    with pytest.raises(ImageRunError, match=r"exported for NeuRehab/Kinematic-v0, not NeuRehab/Dynamic-v0: run it with --env kenv"):
        check_env(envs.KINEMATIC_ID, envs.DYNAMIC_ID)
    check_env(envs.KINEMATIC_ID, envs.DYNAMIC_ID, force_env=True)
    check_env("kenv", envs.KINEMATIC_ID)  # an alias recorded by an older export is the same env
    check_env(None, envs.DYNAMIC_ID)  # an image that records no env runs anywhere its shapes fit
    with pytest.raises(ImageRunError, match="--force"):
        run_image_closed_loop(IMAGE, "denv", trusted_keys=[KEY.public_key], max_steps=2)


@pytest.mark.parametrize("kwargs", [{"episodes": 0}, {"max_steps": -5}])
def test_bad_counts_are_refused(kwargs: dict) -> None:
    with pytest.raises(ImageRunError, match="at least 1"):
        run_image_closed_loop(IMAGE, "kenv", trusted_keys=[KEY.public_key], **kwargs)


# ------------------------------------------------------------------------------------------- the command
@pytest.fixture()
def image_file(tmp_path: Path) -> tuple[Path, Path]:
    pem, _ = generate_keypair()
    _, pub = save_keypair(tmp_path / "dock", pem)
    img = tmp_path / "kenv.img"
    img.write_bytes(build_image(_kenv_spec({IMAGE_METADATA_ENV: envs.KINEMATIC_ID}), Quantisation.FLOAT32, SigningKey.from_file(tmp_path / "dock")))
    return img, pub


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_run_refuses_an_unknown_env_in_one_line(image_file, capsys) -> None:
    img, pub = image_file
    assert neurehab(["coproc", "run", str(img), "--env", "kenvv", "--trusted-key", str(pub)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "'kenvv'" in line and "kenv, denv" in line


def test_run_refuses_the_wrong_env_unless_forced(image_file, capsys) -> None:
    img, pub = image_file
    assert neurehab(["coproc", "run", str(img), "--env", "denv", "--trusted-key", str(pub)]) == 2
    assert "--force" in _one_error_line(capsys.readouterr().err)
    # forced, the image runs if its shapes fit the env, and is refused by shape if they do not
    rc = neurehab(["coproc", "run", str(img), "--env", "denv", "--force", "--max-steps", "3", "--trusted-key", str(pub), "--json"])
    out, err = capsys.readouterr()
    if gym.make(envs.DYNAMIC_ID).observation_space.shape == (5,):
        assert rc == 0 and json.loads(out)["env"] == envs.DYNAMIC_ID
    else:
        assert rc == 2 and "expects observations (5,)" in _one_error_line(err)


@pytest.mark.parametrize("flag", ["--max-steps", "--episodes"])
def test_run_refuses_counts_below_one(image_file, capsys, flag: str) -> None:
    img, pub = image_file
    with pytest.raises(SystemExit) as exc:
        neurehab(["coproc", "run", str(img), "--env", "kenv", flag, "-5", "--trusted-key", str(pub)])
    assert exc.value.code == 2
    assert f"argument {flag}: -5 must be at least 1" in capsys.readouterr().err


def test_run_reports_per_episode_and_per_step(image_file, capsys) -> None:
    img, pub = image_file
    assert neurehab(["coproc", "run", str(img), "--env", "kenv", "--episodes", "2", "--max-steps", "6", "--trusted-key", str(pub), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [e["rl_steps"] for e in report["episodes"]] == [6, 6] and [e["seed"] for e in report["episodes"]] == [0, 1]
    assert report["image"]["quant"] == "float32" and report["image"]["profile"] == "reference-fp32"
