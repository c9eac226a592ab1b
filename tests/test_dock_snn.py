"""Spiking building blocks: exact parity with snnTorch, the hand-written BPTT, SLeaky carry, OWS, rates."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import envs
from dock.networks import SpikingActor
from dock.snn import (
    FastSigmoidSpike,
    Leaky,
    NeuronKind,
    SLeaky,
    SpikingMLP,
    SpikingParams,
    lif_sequence,
    lif_sequence_reference,
)


@pytest.fixture
def snntorch():
    """snnTorch, for the parity tests only (they skip without it; the rest of this file never needs it)."""
    return pytest.importorskip("snntorch")


def _snntorch_layer(snntorch, beta: float, threshold: float):
    return snntorch.Leaky(
        beta=beta, threshold=threshold, learn_beta=True, learn_threshold=True, reset_mechanism="zero",
        spike_grad=snntorch.surrogate.fast_sigmoid(slope=10),
    )


@pytest.mark.parametrize("beta", [1.0, 0.93, 0.5])
def test_leaky_matches_snntorch_spikes_membranes_and_gradients(snntorch, beta):
    torch.manual_seed(0)
    k, b, n = 16, 12, 40
    current = torch.randn(k, b, n) * 1.2 + 0.9
    ref = _snntorch_layer(snntorch, beta, 2.0)
    cur_ref = current.clone().requires_grad_()
    mem = ref.init_leaky()
    spikes, mems = [], []
    for t in range(k):
        s, mem = ref(cur_ref[t], mem)
        spikes.append(s)
        mems.append(mem)
    s_ref = torch.stack(spikes)

    ours = Leaky(SpikingParams(beta_init=beta, threshold_init=2.0))
    cur = current.clone().requires_grad_()
    s_ours, m_ours = ours(cur, torch.zeros(b, n))
    assert torch.equal(s_ours, s_ref)
    assert torch.equal(m_ours, mems[-1])
    w = torch.randn_like(s_ref)
    (s_ref * w).sum().backward()
    (s_ours * w).sum().backward()
    torch.testing.assert_close(cur.grad, cur_ref.grad, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ours.threshold.grad, ref.threshold.grad, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ours.beta.grad, ref.beta.grad, rtol=1e-4, atol=1e-4)


def test_spiking_mlp_matches_a_snntorch_network_with_the_same_weights(snntorch):
    torch.manual_seed(1)
    params = SpikingParams(time_steps=16)
    net = SpikingMLP(5, (64, 48), params)
    fcs = net.fcs
    lifs = [_snntorch_layer(snntorch, 1.0, 2.0) for _ in fcs]
    x = torch.rand(7, 5) * 2 - 1
    mems = [lif.init_leaky() for lif in lifs]
    last = []
    for _ in range(16):
        h = x
        for i, (fc, lif) in enumerate(zip(fcs, lifs)):
            h, mems[i] = lif(fc(h), mems[i])
        last.append(h)
    ours = net(x)
    assert torch.equal(ours, torch.stack(last))


@pytest.mark.parametrize("constant", [False, True])
@pytest.mark.parametrize("beta", [0.8, 1.0, 1.4])
def test_fused_bptt_equals_autograd_reference(constant, beta):
    torch.manual_seed(2)
    k, b, n = 12, 6, 20
    base = (torch.randn(b, n) if constant else torch.randn(k, b, n)) * 1.5 + 0.8
    start = torch.rand(b, n) * 3
    results = []
    for fn in (lif_sequence, lif_sequence_reference):
        cur = base.clone().requires_grad_()
        be = torch.tensor(beta, requires_grad=True)
        th = torch.tensor(2.0, requires_grad=True)
        m0 = start.clone().requires_grad_()
        s, m = fn(cur, be, th, m0, 10.0, k if constant else None)
        torch.manual_seed(3)
        loss = (s * torch.randn_like(s)).sum() + 0.1 * (m**2).sum()
        loss.backward()
        results.append((s, m, cur.grad, be.grad, th.grad, m0.grad))
    (s1, m1, *g1), (s2, m2, *g2) = results
    assert torch.equal(s1, s2) and torch.equal(m1, m2)
    for a, r in zip(g1, g2):
        torch.testing.assert_close(a, r, rtol=1e-5, atol=1e-5)
    if beta > 1.0:
        assert float(g1[1]) == 0.0  # clamp(β, 0, 1) passes no gradient outside [0, 1]


def test_fast_sigmoid_surrogate_gradient():
    x = torch.tensor([-1.0, 0.0, 0.25], requires_grad=True)
    y = FastSigmoidSpike.apply(x, 10.0)
    assert y.tolist() == [0.0, 0.0, 1.0]  # strictly above threshold
    y.sum().backward()
    assert x.grad.tolist() == pytest.approx([1 / 11**2, 1.0, 1 / 3.5**2])


def test_sleaky_carries_clamped_membrane_and_resets_at_episode_end():
    torch.manual_seed(4)
    params = SpikingParams(time_steps=4)
    net = SpikingMLP(3, (16,), params, neuron=NeuronKind.SLEAKY)
    x = torch.randn(2, 3)
    first = net(x)
    mem = net._last_mems[0].clone()
    net.continue_()
    lif = net.lifs[0]
    assert isinstance(lif, SLeaky) and lif.carrying
    assert torch.equal(lif.initial(mem), mem.clamp_min(0.0))
    # the next pass starts from the carried state: same as running the recurrence from it explicitly
    current = net.fcs[0](x)
    expect, _ = lif_sequence(current, lif.beta, lif.threshold, mem.clamp_min(0.0), lif.slope, 2)
    assert torch.equal(net(x, steps=2), expect)
    net.reset_mem()
    assert not net.carrying
    assert torch.equal(net(x), first)


def test_every_layer_spikes_at_initialisation_with_the_paper_sizes():
    torch.manual_seed(0)
    env = gym.make(envs.KINEMATIC_ID)
    actor = SpikingActor(env.observation_space, env.action_space, (512, 512, 384), SpikingParams())
    obs = torch.as_tensor([env.observation_space.sample() for _ in range(64)])
    _, record = actor.decoded_per_step(obs)
    rates = [c.sum().item() / (16 * 64 * n) for c, n in zip(record.counts, (512, 512, 384))]
    assert all(r > 0.005 for r in rates), rates


def test_actor_decodes_at_every_time_step_and_can_stop_early():
    torch.manual_seed(5)
    env = gym.make(envs.DYNAMIC_ID)
    actor = SpikingActor(env.observation_space, env.action_space, (32, 24), SpikingParams(time_steps=8))
    obs = torch.as_tensor([env.observation_space.sample() for _ in range(3)])
    per_step, record = actor.decoded_per_step(obs)
    assert per_step.shape == (8, 3, 1) and len(record.counts) == 2 and record.counts[0].shape == (8,)
    with torch.no_grad():
        assert torch.allclose(per_step[-1], actor.deterministic(obs))
        assert torch.allclose(per_step[4], actor.deterministic(obs, steps=5))
    low, high = float(env.action_space.low[0]), float(env.action_space.high[0])
    assert per_step.min() >= low and per_step.max() <= high


def test_deployment_inference_runs_T_then_tau_with_sleaky():
    torch.manual_seed(6)
    env = gym.make(envs.KINEMATIC_ID)
    actor = SpikingActor(env.observation_space, env.action_space, (32, 24), SpikingParams(time_steps=16))
    actor.set_neuron(NeuronKind.SLEAKY, tau=6)
    actor.reset_mem()
    obs = torch.as_tensor(env.observation_space.sample()).unsqueeze(0)
    steps = [actor.act(obs, record=True)[2] for _ in range(3)]
    assert steps == [16, 6, 6]
    actor.reset_mem()
    assert actor.act(obs, record=True)[2] == 16
    actor.set_neuron(NeuronKind.LEAKY, tau=6)
    actor.reset_mem()
    assert [actor.act(obs, record=True)[2] for _ in range(3)] == [16, 6, 6]  # 16 + 749·6 = 4510 per episode
    with pytest.raises(ValueError, match="tau"):
        actor.set_neuron(NeuronKind.SLEAKY, tau=17)
