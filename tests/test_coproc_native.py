"""The native spike accumulation (neuromorphic_coproc.native) gives the numpy path's results bit for bit.

The int8 emulator in AUTO mode sums the weight rows of the neurons that fired in C; the integer-reference
tests (test_coproc_quant.py) run on it. Here: it is used where it builds, the two paths agree on every counter,
action and membrane at the paper's size over an episode with resets, and float32 images never use it.
"""

from __future__ import annotations

import numpy as np
import pytest

from neuromorphic_coproc import Accumulation, Emulator, NeuronKind, SpikingActorSpec, native, quantise

needs_native = pytest.mark.skipif(native.library() is None, reason="no C compiler: the emulator uses numpy")


def _run(net, obs: np.ndarray, on: bool):
    native.set_enabled(on)
    try:
        em = Emulator(net, accumulation=Accumulation.AUTO)
    finally:
        native.set_enabled(True)
    assert (em._native is not None) == on
    out = []
    for i, o in enumerate(obs):
        if i == 20:
            em.reset()
        r = em.step(o)
        out.append((r.action.tobytes(), r.mean.tobytes(), r.counters, em.membranes()))
    return out


@needs_native
@pytest.mark.parametrize("neuron", list(NeuronKind))
def test_native_and_numpy_agree_at_paper_size(neuron: NeuronKind) -> None:
    spec = SpikingActorSpec.random(5, 1, (512, 512, 384), seed=2, neuron=neuron, tau=6)
    obs = np.random.default_rng(0).uniform(-3, 3, size=(40, 5)).astype(np.float32)
    net = quantise(spec, calibration=obs)
    a, b = _run(net, obs, True), _run(net, obs, False)
    for (act_a, mean_a, c_a, mem_a), (act_b, mean_b, c_b, mem_b) in zip(a, b):
        assert act_a == act_b and mean_a == mean_b and c_a == c_b
        # equal values (a zero current may be +0.0 here where BLAS forms -0.0)
        for x, y in zip(mem_a, mem_b):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)


def test_float32_images_keep_the_blas_product() -> None:
    spec = SpikingActorSpec.random(5, 1, (32, 32), seed=1, neuron=NeuronKind.SLEAKY, tau=6)
    assert Emulator(spec)._native is None
    assert Emulator(quantise(spec, input_range=2.0), accumulation=Accumulation.EVENT)._native is None


@needs_native
@pytest.mark.parametrize("beta, input_range", [(0.9, None), (1.0, 30000.0), (0.83, 30000.0)])
def test_native_recurrence_variants_count_as_numpy_does(beta: float, input_range: float | None) -> None:
    # decay (β < 1: the rounding floor) and clipping (a saturating layer) take other branch-free loops of the
    # kernel: its per-step counters (spikes, nonzero membranes: active updates) must still be numpy's
    spec = SpikingActorSpec.random(5, 1, (96, 64), seed=4, neuron=NeuronKind.SLEAKY, tau=6, beta=beta)
    scale = 30000.0 if input_range else 3.0
    obs = np.random.default_rng(1).uniform(-scale, scale, size=(30, 5)).astype(np.float32)
    net = quantise(spec, input_range=input_range) if input_range else quantise(spec, calibration=obs)
    assert bool(input_range) == net.layers[0].may_saturate
    a, b = _run(net, obs, True), _run(net, obs, False)
    assert sum(c.membrane_saturations for _, _, c, _ in a) > 0 or not input_range
    for (act_a, mean_a, c_a, mem_a), (act_b, mean_b, c_b, mem_b) in zip(a, b):
        assert act_a == act_b and mean_a == mean_b and c_a == c_b
        for x, y in zip(mem_a, mem_b):
            np.testing.assert_array_equal(x, y)


@needs_native
def test_native_currents_with_a_post_scale_and_a_saturating_later_layer() -> None:
    # A network quantise() never makes but an image may carry: layer 2's sums reach 2^24 once shifted by its
    # 2^8 fraction, so the shift is applied after the float32 product (post_scale 256), and layer 2 saturates.
    # The kernel's post-scale, bias add and the clip after it must give numpy's results and the reference's.
    import dataclasses

    from neuromorphic_coproc.quant import IntegerReference

    spec = SpikingActorSpec.random(5, 1, (600, 64), seed=3, neuron=NeuronKind.SLEAKY, tau=6, beta=0.9)
    obs = np.random.default_rng(0).uniform(-3, 3, size=(30, 5)).astype(np.float32)
    net = quantise(spec, calibration=obs)
    l2 = net.layers[1]
    wq = np.where(np.random.default_rng(1).random(l2.weight_q.shape) < 0.5, 127, -127).astype(np.int8)
    net = dataclasses.replace(net, layers=(net.layers[0], dataclasses.replace(l2, weight_q=wq, frac_bits=8,
                                                                               may_saturate=True)))
    em = Emulator(net)
    assert em._native is not None and em._layers[1].post_scale == 256.0 and em._layers[1].clip
    a, b = _run(net, obs, True), _run(net, obs, False)
    assert sum(c.membrane_saturations for _, _, c, _ in a) > 0
    for (act_a, mean_a, c_a, mem_a), (act_b, mean_b, c_b, mem_b) in zip(a, b):
        assert act_a == act_b and mean_a == mean_b and c_a == c_b
        for x, y in zip(mem_a, mem_b):
            np.testing.assert_array_equal(x, y)
    em, ref = Emulator(net), IntegerReference(net)
    for o in obs[:20]:
        r, q = em.step(o), ref.step(o)
        np.testing.assert_array_equal(np.asarray(r.counters.spikes), q.spikes)
        np.testing.assert_array_equal(r.action, q.action)
