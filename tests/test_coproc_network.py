"""The spiking actor's description, the dense reference, and the float32 emulator against both."""

from __future__ import annotations

import numpy as np
import pytest

from neuromorphic_coproc import (
    Accumulation,
    Emulator,
    HiddenLayer,
    NeuronKind,
    ObservationError,
    ReferenceActor,
    SpecError,
    SpikingActorSpec,
)

SMALL = (24, 20, 16)


def _obs(n: int, dim: int, seed: int = 0, scale: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, dim)).astype(np.float32)


def test_spec_validates_shapes_and_values() -> None:
    spec = SpikingActorSpec.random(3, 2, SMALL, seed=0)
    assert spec.hidden == SMALL and spec.T == 16 and spec.tau == 16 and spec.neuron is NeuronKind.LEAKY
    assert not spec.layers[0].weight.flags.writeable
    with pytest.raises(SpecError, match="tau"):
        spec.replace(tau=17)
    with pytest.raises(SpecError, match="mean_weight"):
        spec.replace(mean_weight=np.zeros((2, 5), np.float32))
    with pytest.raises(SpecError, match="layer 1 weight"):
        bad = HiddenLayer(np.zeros((20, 23), np.float32), np.zeros(20, np.float32), 1.0, 2.0)
        spec.replace(layers=(spec.layers[0], bad, spec.layers[2]))
    with pytest.raises(SpecError, match="NaN"):
        HiddenLayer(np.full((2, 2), np.nan, np.float32), np.zeros(2, np.float32), 1.0, 2.0)
    with pytest.raises(SpecError, match="finite"):
        HiddenLayer(np.zeros((2, 2), np.float32), np.zeros(2, np.float32), float("inf"), 2.0)


def test_random_actor_spikes_in_every_layer_at_paper_size() -> None:
    spec = SpikingActorSpec.random(5, 1, seed=3)
    assert spec.hidden == (512, 512, 384)
    ref = ReferenceActor(spec, np.float32)
    out = ref.step(_obs(1, 5, seed=1)[0])
    rates = out.spikes.sum(axis=0) / (spec.T * np.asarray(spec.hidden))
    assert np.all(rates > 0.01), rates


def test_time_steps_first_step_T_then_tau_for_both_neurons() -> None:
    for neuron, first in ((NeuronKind.SLEAKY, 16), (NeuronKind.LEAKY, 16)):
        spec = SpikingActorSpec.random(3, 1, SMALL, seed=1, neuron=neuron, tau=5)
        em = Emulator(spec)
        ks = [em.step(o).counters.time_steps for o in _obs(4, 3)]
        assert ks == [first, 5, 5, 5]
        em.reset()
        assert em.step(_obs(1, 3)[0]).counters.time_steps == first
    # 750 RL steps of KENV at tau = 6 with SLeaky: 16 + 749·6 = 4510 time steps (paper, Table II)
    em = Emulator(SpikingActorSpec.random(3, 1, (4,), seed=0, neuron=NeuronKind.SLEAKY, tau=6))
    assert sum(em.step(o).counters.time_steps for o in _obs(750, 3)) == 4510


def test_leaky_resets_membranes_every_rl_step_sleaky_carries() -> None:
    obs = _obs(3, 3, seed=2)
    leaky = SpikingActorSpec.random(3, 1, SMALL, seed=4, neuron=NeuronKind.LEAKY)
    a = ReferenceActor(leaky)
    first = a.step(obs[0])
    a.step(obs[1])
    again = a.step(obs[0])  # Leaky with tau = T: same observation, same answer
    np.testing.assert_array_equal(first.action, again.action)
    sleaky = leaky.replace(neuron=NeuronKind.SLEAKY)
    em = Emulator(sleaky)
    em.step(obs[0])
    assert all(np.all(m >= 0) for m in em.membranes())  # negatives cleared by the carry
    assert any(np.any(m > 0) for m in em.membranes())


@pytest.mark.parametrize("neuron", list(NeuronKind))
@pytest.mark.parametrize("accumulation", list(Accumulation))
def test_float32_emulator_matches_reference(neuron: NeuronKind, accumulation: Accumulation) -> None:
    spec = SpikingActorSpec.random(4, 2, SMALL, seed=7, neuron=neuron, tau=6, beta=0.9, action_scale=(2.0, 0.5))
    em = Emulator(spec, accumulation=accumulation)
    ref32 = ReferenceActor(spec, np.float32)
    ref64 = ReferenceActor(spec, np.float64)
    for o in _obs(40, 4, seed=3, scale=2.0):
        r = em.step(o)
        q32, q64 = ref32.step(o), ref64.step(o)
        assert r.action.dtype == np.float32
        np.testing.assert_allclose(r.action, q32.action, atol=1e-5, rtol=0)
        np.testing.assert_array_equal(np.asarray(r.counters.spikes), q32.spikes)
        if q64.min_threshold_distance > 1e-4:  # away from float rounding of the threshold
            np.testing.assert_allclose(r.action, q64.action, atol=1e-5, rtol=0)


def test_float32_paper_size_matches_reference() -> None:
    spec = SpikingActorSpec.random(5, 1, seed=11, neuron=NeuronKind.SLEAKY, tau=6)
    em = Emulator(spec, near_threshold_eps=1e-5)
    ref = ReferenceActor(spec, np.float32)
    worst = 0.0
    for o in _obs(60, 5, seed=5):
        r, q = em.step(o), ref.step(o)
        worst = max(worst, float(np.max(np.abs(r.action - q.action))))
        assert r.counters.near_threshold is not None
    assert worst <= 1e-5


def test_near_threshold_counter() -> None:
    spec = SpikingActorSpec.random(3, 1, SMALL, seed=2)
    assert Emulator(spec).step(_obs(1, 3)[0]).counters.near_threshold is None
    everything = Emulator(spec, near_threshold_eps=1e9).step(_obs(1, 3)[0]).counters
    assert everything.near_threshold == everything.neuron_updates


def test_counters_are_consistent() -> None:
    spec = SpikingActorSpec.random(3, 2, SMALL, seed=5, tau=4)
    em = Emulator(spec)
    em.step(_obs(1, 3)[0])
    c = em.step(_obs(1, 3, seed=1)[0]).counters
    spikes = np.asarray(c.spikes)
    assert spikes.shape == (4, 3)
    assert c.spikes_per_layer == tuple(spikes.sum(0))
    assert c.spikes_per_time_step == tuple(spikes.sum(1))
    assert c.total_spikes == spikes.sum()
    fan_out = np.array([SMALL[1], SMALL[2], 0])
    assert c.synops == int((spikes.sum(0) * fan_out).sum() + spikes[-1, -1] * 2)
    assert c.neuron_updates == 4 * sum(SMALL)
    assert c.input_ops == 3 * SMALL[0]
    assert np.all(np.asarray(c.active_updates) <= 4 * np.asarray(SMALL))


def test_bad_observation_refused_without_touching_state() -> None:
    spec = SpikingActorSpec.random(3, 1, SMALL, seed=1, neuron=NeuronKind.SLEAKY, tau=4)
    em = Emulator(spec)
    em.step(_obs(1, 3)[0])
    before = em.membranes()
    for bad in ([np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0], np.zeros((2, 3)), ["a", "b", "c"], None):
        with pytest.raises(ObservationError):
            em.step(bad)
    assert not em.first_step
    for a, b in zip(before, em.membranes()):
        np.testing.assert_array_equal(a, b)
    assert em.step(_obs(1, 3)[0]).counters.time_steps == 4
