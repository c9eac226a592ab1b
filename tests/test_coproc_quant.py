"""int8 quantisation: formats, bit-exactness against the pure-integer reference, and accuracy."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from neuromorphic_coproc import (
    Accumulation,
    Emulator,
    IntegerReference,
    NeuronKind,
    QuantisationError,
    QuantisedNetwork,
    SpikingActorSpec,
    load_profile,
    quantise,
)
from neuromorphic_coproc.emulator import GEMM_PIECE_MNK
from neuromorphic_coproc.quant import (
    BETA_ONE,
    INPUT_QMAX,
    MEMBRANE_MAX,
    decay,
    input_exponent,
    layer1_current,
)

SMALL = (24, 20, 16)
ARTIFACTS = Path(__file__).resolve().parents[1] / "dock" / "artifacts"


def _obs(n: int, dim: int, seed: int = 0, scale: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, dim)).astype(np.float32)


def test_weight_formats_per_layer_and_per_channel() -> None:
    spec = SpikingActorSpec.random(3, 2, SMALL, seed=0)
    for per_channel in (False, True):
        net = quantise(spec, per_channel=per_channel)
        for q, layer in zip(net.layers, spec.layers):
            assert q.weight_q.dtype == np.int8
            assert q.weight_q.min() >= -127 and q.weight_q.max() <= 127
            if per_channel:
                np.testing.assert_allclose(q.weight_scale, np.abs(layer.weight).max(1) / 127, rtol=1e-6)
                assert np.all(np.abs(q.weight_q).max(1) == 127)
            else:
                assert np.all(q.weight_scale == q.weight_scale[0])
                assert np.abs(q.weight_q).max() == 127
            deq = q.weight_q * q.weight_scale[:, None].astype(np.float64)
            assert np.max(np.abs(deq - layer.weight)) <= q.weight_scale.max() / 2 * (1 + 1e-6)
            assert q.beta_q == BETA_ONE
            np.testing.assert_allclose(q.threshold_q * q.unit, layer.threshold, rtol=1e-3)
            assert not q.may_saturate


def test_fixed_point_helpers() -> None:
    h = np.array([-5, -3, -1, 0, 1, 3, 5, MEMBRANE_MAX, -MEMBRANE_MAX], np.int64)
    np.testing.assert_array_equal(decay(h, BETA_ONE), h)  # β = 1 is exact
    np.testing.assert_array_equal(decay(h, 2048), [-2, -1, 0, 0, 1, 2, 3, 4194304, -4194303])  # ties to +∞
    np.testing.assert_array_equal(decay(h, 0), np.zeros_like(h))
    acc = np.array([-3, -2, -1, 0, 1, 2, 3], np.int64)
    np.testing.assert_array_equal(layer1_current(acc, 0, 1), [-1, -1, 0, 0, 1, 1, 2])  # round half up
    np.testing.assert_array_equal(layer1_current(acc, 3, 1), acc * 4)
    assert INPUT_QMAX * 2.0 ** -input_exponent(16.0) >= 16.0
    assert INPUT_QMAX * 2.0 ** -(input_exponent(16.0) + 1) < 16.0


def _assert_bit_exact(
    net: QuantisedNetwork, obs: np.ndarray, reset_at: int, modes: Sequence[Accumulation] = tuple(Accumulation)
) -> int:
    """Every accumulation mode against IntegerReference over ``obs``, with an episode reset at ``reset_at``:
    spikes per time step and layer, active updates, mean, action and membranes (SLeaky: the carried ones,
    over several RL steps). Returns the input saturations seen."""
    sat = 0
    for accumulation in modes:
        em = Emulator(net, accumulation=accumulation)
        ref = IntegerReference(net)
        for i, o in enumerate(obs):
            if i == reset_at:
                em.reset()
                ref.reset()
            r, q = em.step(o), ref.step(o)
            assert r.first_step == (i in (0, reset_at))
            assert r.counters.time_steps == q.spikes.shape[0] == (net.T if r.first_step else net.tau)
            np.testing.assert_array_equal(np.asarray(r.counters.spikes), q.spikes)
            assert r.counters.active_updates == q.active_updates
            np.testing.assert_array_equal(r.mean, q.mean)
            np.testing.assert_array_equal(r.action, q.action)
            expected = [np.maximum(m, 0) for m in q.membranes] if net.neuron is NeuronKind.SLEAKY else q.membranes
            for a, b in zip(em.membranes(), expected):
                np.testing.assert_array_equal(a, b)
            sat += r.counters.input_saturations
            assert r.counters.membrane_saturations == 0
    return sat


@pytest.mark.parametrize("neuron", list(NeuronKind))
@pytest.mark.parametrize("per_channel", [False, True])
@pytest.mark.parametrize("beta", [1.0, 0.83])
def test_int8_emulator_is_bit_exact_with_integer_reference(neuron: NeuronKind, per_channel: bool, beta: float) -> None:
    spec = SpikingActorSpec.random(4, 2, SMALL, seed=3, neuron=neuron, tau=5, beta=beta, action_scale=(1.5, 3.0))
    net = quantise(spec, per_channel=per_channel, input_range=2.0)  # covers |x| < 4
    obs = _obs(30, 4, seed=1, scale=5.0)  # some entries beyond the input range: saturate
    assert _assert_bit_exact(net, obs, reset_at=15) > 0


@pytest.mark.parametrize("beta, threshold", [(1.0, 2.0), (0.9, 2.0), (1.0, -0.5)])
def test_int8_paper_size_is_bit_exact(beta: float, threshold: float) -> None:
    """512-512-384 with SLeaky at τ = 6: the layer products are long enough to be split into pieces
    (K·m·n > GEMM_PIECE_MNK at K = 16 and for DENSE at K = 6). At V_th = 2 about 40 % of the neurons
    spike in an RL step (AUTO gathers their rows); at V_th = −0.5 about 65 % (AUTO multiplies all rows)."""
    spec = SpikingActorSpec.random(5, 1, seed=11, neuron=NeuronKind.SLEAKY, tau=6, beta=beta, threshold=threshold)
    net = quantise(spec, input_range=1.0)
    assert 6 * 512 * 512 > GEMM_PIECE_MNK
    _assert_bit_exact(net, _obs(12, 5, seed=5), reset_at=7)


def _trained_spec(run: str) -> SpikingActorSpec:
    pytest.importorskip("torch")
    from dock.image.export import actor_to_spec
    from dock.train.run_folder import load_actor

    actor, _meta, _env = load_actor(ARTIFACTS / run)
    return actor_to_spec(actor)


@pytest.mark.parametrize("run", ["kenv-hsac-s1", "pendulum-hsac-s1"])
def test_int8_trained_actors_are_bit_exact(run: str) -> None:
    """The shipped trained actors (their own β and V_th), calibrated on observations of the trained range,
    per layer and per channel, Leaky at T = 16 and SLeaky at τ = 6 carried over several RL steps."""
    spec = _trained_spec(run)
    rng = np.random.default_rng(0)
    # observations over the normalised box the actor was trained on, slightly beyond it
    obs = (spec.obs_offset + rng.uniform(-1.2, 1.2, (24, spec.obs_dim)) / spec.obs_scale).astype(np.float32)
    for variant in (spec, spec.replace(neuron=NeuronKind.SLEAKY, tau=6)):
        for per_channel in (False, True):
            net = quantise(variant, per_channel=per_channel, calibration=obs[:12])
            _assert_bit_exact(net, obs, reset_at=16, modes=(Accumulation.AUTO, Accumulation.DENSE))


def test_saturating_layer_clips_and_counts() -> None:
    spec = SpikingActorSpec.random(3, 1, (16, 16), seed=2)
    net = quantise(spec, input_range=30000.0)  # input scale 2^0: layer 1's bound exceeds 24 bits
    assert net.layers[0].may_saturate and not net.layers[1].may_saturate
    em, ref = Emulator(net), IntegerReference(net)
    saturations = 0
    for o in _obs(5, 3, seed=4, scale=30000.0):
        r, q = em.step(o), ref.step(o)
        np.testing.assert_array_equal(np.asarray(r.counters.spikes), q.spikes)
        np.testing.assert_array_equal(r.action, q.action)
        saturations += r.counters.membrane_saturations
        for m in em.membranes():
            assert np.all(np.abs(m) <= MEMBRANE_MAX)
    assert saturations > 0


def test_unrepresentable_threshold_is_refused() -> None:
    spec = SpikingActorSpec.random(3, 1, (8,), seed=0, threshold=1e9)
    with pytest.raises(QuantisationError, match="24-bit"):
        quantise(spec)


def _mean_action_error(a: object, b: object, obs: np.ndarray) -> float:
    ea, eb = Emulator(a, load_profile("reference-fp32")), Emulator(b, load_profile("reference-fp32"))
    return float(np.mean([np.abs(ea.step(o).action - eb.step(o).action).max() for o in obs]))


def test_int8_error_is_what_weight_rounding_implies() -> None:
    """int8 moves actions no more than float weights perturbed by noise of the rounding's size would,
    and the integer membrane / input formats add less than the weight rounding itself.

    (Spiking actors are sensitive: one flipped spike propagates, and more so with SLeaky's carry. The
    returns of int8 against float32 images are compared closed-loop in ``benchmarks/coproc.py``.)
    """
    from neuromorphic_coproc import HiddenLayer

    spec = SpikingActorSpec.random(5, 1, (128, 128, 96), seed=9)
    obs = _obs(60, 5, seed=2)
    net = quantise(spec, per_channel=True)
    rng = np.random.default_rng(0)
    noisy = spec.replace(
        layers=tuple(
            HiddenLayer(
                layer.weight + rng.normal(0, 1, layer.weight.shape).astype(np.float32) * (q.weight_scale[:, None] / np.sqrt(12)),
                layer.bias,
                layer.beta,
                layer.threshold,
            )
            for layer, q in zip(spec.layers, net.layers)
        )
    )
    int8_error = _mean_action_error(spec, net, obs)
    noise_error = _mean_action_error(spec, noisy, obs)
    assert 0 < int8_error < 2 * noise_error, (int8_error, noise_error)
    assert _mean_action_error(net.dequantised(), net, obs) < int8_error


def test_calibration_sets_input_range() -> None:
    spec = SpikingActorSpec.random(3, 1, (8,), seed=0)
    cal = np.array([[0.5, -3.0, 1.0], [0.1, 0.2, 0.3]], np.float32)
    net = quantise(spec, calibration=cal)
    assert net.input_range >= 3.0 and net.input_range < 6.0 + 1e-9


@pytest.mark.parametrize("neuron", list(NeuronKind))
def test_trained_like_parameters_negative_threshold_and_beta_above_one(neuron: NeuronKind) -> None:
    """Training moves V_th (even below zero) and β (even above 1, clamped where used): both paths agree."""
    from neuromorphic_coproc import HiddenLayer, ReferenceActor

    base = SpikingActorSpec.random(5, 1, (32, 24), seed=4, neuron=neuron, tau=6, action_scale=24.0, action_bias=26.0)
    l0, l1 = base.layers
    spec = base.replace(
        layers=(HiddenLayer(l0.weight, l0.bias, 1.0018, 2.11), HiddenLayer(l1.weight, l1.bias, 1.0018, -0.167))
    )
    net = quantise(spec)
    assert net.layers[0].beta_q == 4096 and net.layers[1].threshold_q[0] < 0
    em_f, ref_f = Emulator(spec), ReferenceActor(spec, np.float32)
    em_i, ref_i = Emulator(net), IntegerReference(net)
    for o in _obs(20, 5, seed=8):
        r, q = em_f.step(o), ref_f.step(o)
        np.testing.assert_array_equal(np.asarray(r.counters.spikes), q.spikes)
        np.testing.assert_allclose(r.action, q.action, atol=1e-5, rtol=0)
        ri, qi = em_i.step(o), ref_i.step(o)
        np.testing.assert_array_equal(np.asarray(ri.counters.spikes), qi.spikes)
        np.testing.assert_array_equal(ri.action, qi.action)
