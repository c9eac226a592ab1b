"""Dock → coprocessor: keygen, export, and parity between the torch actor and the numpy emulator."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs
from dock.cli import export_main, keygen_main, train_main
from dock.image.export import ExportError, actor_to_spec
from dock.train.networks import AnnActor, SpikingActor
from dock.train.snn import NeuronKind as TorchNeuron
from tests.dyadic import dyadic_actor, dyadic_obs
from dock.train.snn import SpikingParams
from neuromorphic_coproc.emulator import Emulator
from neuromorphic_coproc.errors import UntrustedKey
from neuromorphic_coproc.image import load_image
from neuromorphic_coproc.keys import load_public_key
from neuromorphic_coproc.network import NeuronKind


def _actor(env_id: str, hidden=(64, 48), T: int = 16, seed: int = 0) -> tuple[SpikingActor, gym.Env]:
    torch.manual_seed(seed)
    env = gym.make(env_id)
    actor = SpikingActor(env.observation_space, env.action_space, hidden, SpikingParams(time_steps=T))
    with torch.no_grad():  # a trained actor's β and V_th have moved off their initial values
        for i, lif in enumerate(actor.snn.lifs):
            lif.beta.fill_(0.95 - 0.05 * i)
            lif.threshold.fill_(1.8 + 0.1 * i)
    return actor.eval(), env


def _observations(env: gym.Env, actor: SpikingActor, n_random: int, n_policy: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    space = env.observation_space
    rand = rng.uniform(space.low, space.high, size=(n_random, space.shape[0])).astype(np.float32)
    obs, _ = env.reset(seed=1)
    on_policy = []
    while len(on_policy) < n_policy:
        on_policy.append(obs)
        with torch.no_grad():
            a = actor.deterministic(torch.as_tensor(obs).unsqueeze(0))
        obs, _, term, trunc, _ = env.step(a[0].numpy())
        if term or trunc:
            obs, _ = env.reset()
    return np.concatenate([rand, np.asarray(on_policy, np.float32)])


@pytest.mark.parametrize("env_id", [envs.KINEMATIC_ID, envs.DYNAMIC_ID])
def test_float32_emulator_matches_torch_actions_and_spikes(env_id):
    actor, env = _actor(env_id)
    obs = _observations(env, actor, 600, 400)
    emu = Emulator(actor_to_spec(actor, NeuronKind.LEAKY), near_threshold_eps=1e-4)
    with torch.no_grad():
        torch_actions = actor.deterministic(torch.as_tensor(obs)).numpy()
        _, record = actor.decoded_per_step(torch.as_tensor(obs))
    max_err, spike_mismatch, near = 0.0, 0, 0
    for i, o in enumerate(obs):
        emu.reset()
        res = emu.step(o)
        max_err = max(max_err, float(np.abs(res.action - torch_actions[i]).max()))
        near += res.counters.near_threshold or 0
        with torch.no_grad():
            _, rec_i = actor.decoded_per_step(torch.as_tensor(o).unsqueeze(0))
        if list(res.counters.spikes_per_layer) != [int(c.sum()) for c in rec_i.counts]:
            spike_mismatch += 1
    assert max_err <= 1e-5, max_err
    # a spike can differ only where a membrane lies within float rounding of the threshold
    assert spike_mismatch <= near, (spike_mismatch, near)


def test_sleaky_carry_matches_between_torch_and_emulator():
    actor, env = _actor(envs.KINEMATIC_ID, seed=3)
    actor.set_neuron(TorchNeuron.SLEAKY, tau=6)
    emu = Emulator(actor_to_spec(actor), near_threshold_eps=1e-4)
    assert emu.network.neuron is NeuronKind.SLEAKY and emu.network.tau == 6
    obs, _ = env.reset(seed=2)
    actor.reset_mem()
    emu.reset()
    for _ in range(120):
        a_torch, rec, k = actor.act(torch.as_tensor(obs).unsqueeze(0), record=True)
        res = emu.step(obs)
        assert res.counters.time_steps == k
        np.testing.assert_allclose(res.action, a_torch[0].numpy(), atol=1e-5)
        obs, *_ = env.step(a_torch[0].numpy())


def test_keygen_export_and_verified_load_from_a_trained_run(tmp_path, capsys):
    run = tmp_path / "run"
    assert train_main(["--env", "kenv", "--algo", "hsac", "--config", "smoke", "--steps", "150", "--out", str(run), "--no-progress"]) == 0
    key = tmp_path / "keys" / "dock.key"
    assert keygen_main(["--out", str(key)]) == 0
    assert keygen_main(["--out", str(key)]) == 2  # never overwritten silently
    capsys.readouterr()
    for quant in ("int8", "float32"):
        img = tmp_path / f"actor-{quant}.img"
        assert export_main([str(run), "--out", str(img), "--key", str(key), "--quant", quant, "--neuron", "sleaky", "--tau", "2"]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["quant"] == quant and summary["neuron"] == "sleaky" and summary["tau"] == 2 and summary["T"] == 4
        loaded = load_image(img.read_bytes(), [load_public_key(str(key) + ".pub")])
        assert loaded.network.tau == 2
        assert loaded.description["metadata"]["env"] == envs.KINEMATIC_ID  # what `coproc run` checks --env against
    other = tmp_path / "other.key"
    keygen_main(["--out", str(other)])
    with pytest.raises(UntrustedKey):
        load_image((tmp_path / "actor-int8.img").read_bytes(), [load_public_key(str(other) + ".pub")])
    assert export_main([str(run), "--out", str(tmp_path / "x.img"), "--key", str(key), "--tau", "9"]) == 2
    assert "outside [1, T = 4]" in capsys.readouterr().err


def test_ann_actors_cannot_be_exported():
    env = gym.make(envs.KINEMATIC_ID)
    with pytest.raises(ExportError, match="ANN"):
        actor_to_spec(AnnActor(env.observation_space, env.action_space, (8,)))


# ------------------------------------------------------------------------------- the rate readout (RATE)
def _rate_actor(neuron: TorchNeuron, T: int = 8, seed: int = 0) -> SpikingActor:
    """A small RATE actor of short dyadic numbers: every sum (and c/8) is exact in float32 in any order, so
    torch and the emulator agree bit for bit at K = 8."""
    from neuromorphic_coproc.network import Readout

    return dyadic_actor(neuron, 5, 2, T, seed, Readout.RATE)


def _dyadic_obs(seed: int, n: int) -> np.ndarray:
    return dyadic_obs(np.random.default_rng(seed), n, 5)


@pytest.mark.parametrize("neuron", [TorchNeuron.LEAKY, TorchNeuron.SLEAKY])
def test_rate_readout_torch_and_emulator_agree(neuron):
    """The exported RATE actor runs in the emulator as torch runs it: K, spikes and actions over RL steps
    (SLeaky at τ = 6 carried; c/6 is not dyadic, so there within float rounding); through a signed
    format-3 image it is the same network."""
    from neuromorphic_coproc.image import build_image
    from neuromorphic_coproc.keys import SigningKey
    from neuromorphic_coproc.network import Readout
    from neuromorphic_coproc.quant import Quantisation

    actor = _rate_actor(neuron)
    if neuron is TorchNeuron.SLEAKY:
        actor.set_neuron(neuron, tau=6)
    spec = actor_to_spec(actor)
    assert spec.readout is Readout.RATE
    key = SigningKey.generate()
    img = load_image(build_image(spec, Quantisation.FLOAT32, key), [key.public_key])
    assert img.header.format_version == 3 and img.network.readout is Readout.RATE
    emu, loaded = Emulator(spec), Emulator(img.network)
    for o in _dyadic_obs(1, 12):
        a_torch, rec, k = actor.act(torch.from_numpy(o).unsqueeze(0), record=True)
        res = emu.step(o)
        assert res.counters.time_steps == k
        assert list(res.counters.spikes_per_layer) == [int(c.sum()) for c in rec.counts]
        np.testing.assert_allclose(res.action, a_torch[0].numpy(), atol=1e-6 if k == 8 else 1e-5, rtol=0)
        np.testing.assert_array_equal(loaded.step(o).action, res.action)


def test_export_of_a_rate_run_is_a_format_3_image(tmp_path, capsys):
    """A run trained with ``readout: rate`` exports as format 3 (the summary says so) and the loaded image's
    emulator acts as the run's torch actor."""
    from dock.train.run_folder import load_actor
    from neuromorphic_coproc.network import Readout

    config = tmp_path / "smoke-rate.yaml"
    config.write_text("total_steps: 400\nbuffer_size: 1000\nbatch_size: 32\nlearning_starts: 100\nhidden: [32, 32]\n"
                      "time_steps: 4\ncheckpoint_every: 200\ntorch_threads: 1\nreadout: rate\n")
    run = tmp_path / "run"
    assert train_main(["--env", "kenv", "--algo", "hsac", "--config", str(config), "--steps", "150", "--out", str(run),
                       "--no-progress"]) == 0
    key = tmp_path / "dock.key"
    assert keygen_main(["--out", str(key)]) == 0
    capsys.readouterr()
    img = tmp_path / "rate.img"
    assert export_main([str(run), "--out", str(img), "--key", str(key), "--quant", "float32"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["readout"] == "rate" and summary["format_version"] == 3
    loaded = load_image(img.read_bytes(), [load_public_key(str(key) + ".pub")])
    assert loaded.network.readout is Readout.RATE
    actor, _meta, env = load_actor(run)
    emu = Emulator(loaded.network)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        emu.reset()
        with torch.no_grad():
            a = actor.deterministic(torch.as_tensor(obs).unsqueeze(0))[0].numpy()
        np.testing.assert_allclose(emu.step(obs).action, a, atol=1e-5, rtol=0)
        obs, *_ = env.step(a)
