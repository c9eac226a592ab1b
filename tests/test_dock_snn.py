"""Spiking building blocks: exact parity with snnTorch, the hand-written BPTT, SLeaky carry, OWS, rates."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs
from dock.train import lif_kernel
from dock.train.networks import SpikingActor
from dock.train.snn import (
    FastSigmoidSpike,
    Leaky,
    NeuronKind,
    SLeaky,
    SpikingMLP,
    SpikingParams,
    lif_sequence,
    lif_sequence_reference,
    readout_final,
    readout_sequence,
    track_spike_weights,
)
from neuromorphic_coproc.network import EarlyExit, Readout


@pytest.fixture(params=["native", "torch"])
def lif_path(request):
    """Run a test on the native LIF kernel (skipped where it cannot be built) and on the torch path."""
    if request.param == "native" and lif_kernel.library() is None:
        pytest.skip(f"native LIF kernel unavailable: {lif_kernel.why_unavailable}")
    previous = lif_kernel.set_enabled(request.param == "native")
    yield request.param
    lif_kernel.set_enabled(previous)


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
def test_leaky_matches_snntorch_spikes_membranes_and_gradients(snntorch, lif_path, beta):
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


def test_spiking_mlp_matches_a_snntorch_network_with_the_same_weights(snntorch, lif_path):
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
def test_fused_bptt_equals_autograd_reference(lif_path, constant, beta):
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


def _lif_run(current, beta, mem0, bias, steps, spike_dtype, weights):
    """Spikes, final membrane and every input's gradient of one lif_sequence call under a fixed loss."""
    cur = current.clone().requires_grad_()
    be = torch.tensor(beta, requires_grad=True)
    th = torch.tensor(2.0, requires_grad=True)
    m0 = None if mem0 is None else mem0.clone().requires_grad_()
    b = None if bias is None else bias.clone().requires_grad_()
    s, m = lif_sequence(cur, be, th, m0, 10.0, steps, bias=b, spike_dtype=spike_dtype)
    ((s.float() * weights).sum() + 0.1 * (m**2).sum()).backward()
    grads = [t.grad for t in (cur, be, th, m0, b) if t is not None]
    return s, m, grads


@pytest.mark.parametrize("beta", [0.8, 1.4])
@pytest.mark.parametrize("case", ["float", "constant", "bf16-product", "bf16-spikes", "from-membrane"])
def test_native_kernel_equals_torch_path_in_every_mode(beta, case):
    if lif_kernel.library() is None:
        pytest.skip(f"native LIF kernel unavailable: {lif_kernel.why_unavailable}")
    torch.manual_seed(7)
    k, b, n = 9, 5, 70  # 350 neurons: not a whole number of the kernel's 64-neuron blocks
    constant = case == "constant"
    current = (torch.randn(b, n) if constant else torch.randn(k, b, n)) * 1.5 + 0.8
    bias = None
    if case == "bf16-product":
        current, bias = current.bfloat16(), torch.randn(n) * 0.3
    mem0 = torch.rand(b, n) * 3 if case == "from-membrane" else None
    spike_dtype = torch.bfloat16 if case in ("bf16-product", "bf16-spikes") else torch.float32
    weights = torch.randn(k, b, n)
    native = _lif_run(current, beta, mem0, bias, k if constant else None, spike_dtype, weights)
    previous = lif_kernel.set_enabled(False)
    try:
        reference = _lif_run(current, beta, mem0, bias, k if constant else None, spike_dtype, weights)
    finally:
        lif_kernel.set_enabled(previous)
    assert native[0].dtype == spike_dtype and torch.equal(native[0], reference[0])
    assert torch.equal(native[1], reference[1])
    for got, want in zip(native[2], reference[2]):
        assert got.dtype == want.dtype
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    if beta > 1.0:
        assert float(native[2][1]) == 0.0


def test_kernel_splits_work_across_threads_without_changing_results(monkeypatch):
    if lif_kernel.library() is None:
        pytest.skip(f"native LIF kernel unavailable: {lif_kernel.why_unavailable}")
    torch.manual_seed(8)
    current = (torch.randn(6, 7, 50) * 1.5 + 0.8).bfloat16()
    bias, weights = torch.randn(50) * 0.3, torch.randn(6, 7, 50)
    one = _lif_run(current, 0.9, None, bias, None, torch.bfloat16, weights)
    monkeypatch.setattr(lif_kernel, "PARALLEL_MIN_WORK", 0)
    threads = torch.get_num_threads()
    torch.set_num_threads(3)
    try:
        assert len(lif_kernel._shares(350, 6)) == 3
        three = _lif_run(current, 0.9, None, bias, None, torch.bfloat16, weights)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(one[0], three[0]) and torch.equal(one[1], three[1])
    for a, b in zip(one[2], three[2]):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_missing_compiler_falls_back_to_torch_with_one_line(monkeypatch, capsys):
    monkeypatch.setattr(lif_kernel, "_lib", None)
    monkeypatch.setattr(lif_kernel, "_tried", False)
    monkeypatch.setattr(lif_kernel, "why_unavailable", None)
    monkeypatch.setattr(lif_kernel.shutil, "which", lambda name: None)
    assert lif_kernel.library() is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no C compiler" in err[0] and "torch implementation" in err[0]
    torch.manual_seed(9)
    cur = torch.randn(5, 3, 8) * 1.5 + 0.8
    one = lif_sequence(cur, torch.tensor(0.9), torch.tensor(2.0), None, 10.0)
    two = lif_sequence_reference(cur, torch.tensor(0.9), torch.tensor(2.0), torch.zeros(3, 8), 10.0)
    assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1])


def test_failed_build_falls_back_and_says_why(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(lif_kernel, "_lib", None)
    monkeypatch.setattr(lif_kernel, "_tried", False)
    monkeypatch.setattr(lif_kernel, "why_unavailable", None)
    monkeypatch.setenv("NEUREHAB_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    assert lif_kernel.library() is None
    assert "failed" in lif_kernel.why_unavailable
    assert "native LIF kernel unavailable" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing half-built left in the cache


def _reference_low_precision(net: SpikingMLP, x: torch.Tensor) -> torch.Tensor:
    """A bfloat16-product SpikingMLP written with plain autograd: F.linear on bfloat16 casts, then the step-by-step
    recurrence (what the fused products and kernels must reproduce)."""
    k_steps = net.params.time_steps
    spikes = None
    for i, (fc, lif) in enumerate(zip(net.fcs, net.lifs)):
        if i == 0:
            spikes, _ = lif_sequence_reference(fc(x), lif.beta, lif.threshold, torch.zeros(x.shape[0], fc.out_features),
                                               lif.slope, k_steps)
        else:
            flat = spikes.reshape(-1, spikes.shape[-1])
            current = torch.nn.functional.linear(flat.bfloat16(), fc.weight.bfloat16()).float() + fc.bias
            current = current.reshape(k_steps, x.shape[0], -1)
            spikes, _ = lif_sequence_reference(current, lif.beta, lif.threshold, torch.zeros_like(current[0]),
                                               lif.slope)
    return spikes


def test_bf16_spike_products_match_a_plain_autograd_network(lif_path):
    torch.manual_seed(10)
    net = SpikingMLP(6, (64, 64, 48), SpikingParams(time_steps=8))
    net.low_precision = True
    x = torch.rand(11, 6) * 2 - 1
    w = torch.randn(8, 11, 48)
    ours = net(x)
    (ours * w).sum().backward()
    got = {name: p.grad.clone() for name, p in net.named_parameters()}
    net.zero_grad()
    ref = _reference_low_precision(net, x)
    (ref * w).sum().backward()
    assert ours.dtype == torch.float32 and torch.equal(ours, ref)
    for name, p in net.named_parameters():
        # the same bfloat16 roundings of the same products: differences are float32 summation order
        torch.testing.assert_close(got[name], p.grad, rtol=1e-3, atol=1e-3, msg=name)


def test_bf16_weight_copies_are_cast_once_per_optimiser_step():
    torch.manual_seed(11)
    net = SpikingMLP(4, (32, 32, 16), SpikingParams(time_steps=4))
    net.low_precision = True
    x = torch.rand(3, 4)
    untracked = SpikingMLP(4, (32, 32, 16), SpikingParams(time_steps=4))
    untracked.low_precision = True
    untracked.load_state_dict(net.state_dict())
    for _ in range(2):
        untracked(x)
    assert untracked._bf16.casts == 4  # no optimiser hook: two weights cast at every pass
    opt = torch.optim.Adam(net.parameters(), lr=0.05, fused=True)
    track_spike_weights(net, opt)
    for _ in range(3):
        net(x)
    assert net._bf16.casts == 2  # cast once, reused by the next passes
    net(x).sum().backward()
    opt.step()  # fused Adam: no version bump, so only the hook tells the copies are stale
    after = net(x)
    assert net._bf16.casts == 4
    untracked.load_state_dict(net.state_dict())
    assert torch.equal(after, untracked(x))


def test_rate_readout_is_the_running_mean_of_the_last_layers_spikes():
    spikes = torch.tensor([[[1.0, 0.0]], [[0.0, 0.0]], [[1.0, 1.0]], [[1.0, 0.0]]])  # [K=4, B=1, N=2]
    assert torch.equal(readout_sequence(spikes, Readout.LAST), spikes)
    rate = readout_sequence(spikes, Readout.RATE)
    assert torch.allclose(rate[:, 0], torch.tensor([[1.0, 0.0], [0.5, 0.0], [2 / 3, 1 / 3], [0.75, 0.25]]))
    assert torch.allclose(readout_final(spikes, Readout.RATE), rate[-1])
    assert torch.equal(readout_final(spikes, Readout.LAST), spikes[-1])


@pytest.mark.parametrize("readout", list(Readout))
def test_actor_decodes_its_readout_in_training_evaluation_deployment_and_early_exit(readout):
    torch.manual_seed(11)
    env = gym.make(envs.DYNAMIC_ID)
    actor = SpikingActor(env.observation_space, env.action_space, (32, 24), SpikingParams(time_steps=8, readout=readout))
    obs = torch.as_tensor(np.stack([env.observation_space.sample() for _ in range(3)]))
    spikes = actor.snn(actor.normalise(obs))
    expected = spikes[-1] if readout is Readout.LAST else spikes.mean(0)
    mean, _ = actor(obs)
    assert torch.allclose(mean, actor.dec_mean(expected))
    mean.sum().backward()  # the readout is differentiable: gradients reach the first layer
    assert actor.snn.fcs[0].weight.grad.abs().sum() > 0
    with torch.no_grad():
        per_step, _ = actor.decoded_per_step(obs)
        assert torch.allclose(per_step[-1], actor.deterministic(obs))
        assert torch.allclose(per_step[4], actor.deterministic(obs, steps=5))
        assert torch.allclose(actor.act(obs), actor.deterministic(obs))  # first RL step: T time steps
        never = EarlyExit(eps=0.0, m=1)  # ε = 0 never exits: the whole bound, as forward
        rec = actor.snn.forward_early_exit(actor.normalise(obs), 8, actor.dec_mean, never)
        assert torch.allclose(rec.last_spikes, expected)


def test_ssac_critics_keep_the_papers_readout_whatever_the_actors():
    from dock.train.networks import TwinSpikingQ

    torch.manual_seed(2)
    q = TwinSpikingQ(3, 1, (16, 8), SpikingParams(time_steps=6, readout=Readout.RATE))
    obs, act = torch.rand(4, 3), torch.rand(4, 1)
    x = torch.cat([obs, act], 1)
    want = torch.stack([dec(net(x)[-1]) for net, dec in zip(q.nets, q.decs)])
    assert torch.equal(q(obs, act), want)
