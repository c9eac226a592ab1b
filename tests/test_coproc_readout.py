"""The rate readout (``Readout.RATE``): header, image format 3 (LAST images unchanged, byte for byte), the
float32 emulator against the reference, int8 bit-exact against the integer reference and close to float32,
the early exit on the running rate, and the decoder's modelled cost."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from neuromorphic_coproc import (
    Accumulation,
    Coprocessor,
    Emulator,
    HiddenLayer,
    IntegerReference,
    MalformedPayload,
    NeuronKind,
    QuantisationError,
    QuantisedNetwork,
    Quantisation,
    ReferenceActor,
    SigningKey,
    SpecError,
    SpikingActorSpec,
    build_image,
    load_image,
    load_profile,
    quantise,
    worst_case_latency_us,
)
from neuromorphic_coproc.cli import info_main
from neuromorphic_coproc.image import TRAILER_SIZE, _arrays_of, describe, format_for, network_shape, pack_image
from neuromorphic_coproc.network import ActorHeader, EarlyExit, Readout

KEY = SigningKey.generate()
SMALL = (24, 20, 16)
RULE = EarlyExit(eps=0.05, m=2)
# the images of these LAST specs as build_image wrote them before the readout existed (SHA-256 of header + payload)
LAST_SPEC = SpikingActorSpec.random(5, 2, SMALL, seed=3, T=8)
EXIT_SPEC = SpikingActorSpec.random(5, 2, SMALL, seed=5, neuron=NeuronKind.SLEAKY, T=8, tau=6).replace(
    early_exit=EarlyExit(0.1, 1))
GOLDEN = {
    ("last", Quantisation.FLOAT32): "18aa21473f88df1cc11d2971d1aab9c80b4d7b55451f1fcf88880a262b93e8df",
    ("last", Quantisation.INT8): "9df81b78b551a35bab8ebd18ab94941000465e8d0a459d7fafb55771f7fad4a7",
    ("exit", Quantisation.FLOAT32): "6e6f25b6c4156a6c0391306863700a5eb8ff9b0a62deb862ba08be421298683b",
    ("exit", Quantisation.INT8): "d54f040c748d928d4f6e401733f5ae2ae63593be356ab152c13fdf9a8c216c99",
}


def _obs(n: int, dim: int, seed: int = 0, scale: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, dim)).astype(np.float32)


def _rate(neuron: NeuronKind = NeuronKind.LEAKY, seed: int = 7, **kw: object) -> SpikingActorSpec:
    base = SpikingActorSpec.random(4, 2, SMALL, seed=seed, neuron=neuron, tau=6, beta=0.9, action_scale=(2.0, 0.5), **kw)
    return base.replace(readout=Readout.RATE)


# ---------------------------------------------------------------------------------------------- header
def test_header_carries_the_readout_and_refuses_a_string() -> None:
    spec = _rate()
    assert spec.readout is Readout.RATE and LAST_SPEC.readout is Readout.LAST
    with pytest.raises(SpecError, match=r"readout must be a Readout \(Readout.LAST, Readout.RATE\), got 'rate'"):
        LAST_SPEC.replace(readout="rate")
    assert "readout" not in LAST_SPEC.header_json()  # LAST: the key is left out, as the early exit's
    assert spec.header_json()["readout"] == "rate"
    assert ActorHeader.header_from_json(spec.header_json())["readout"] is Readout.RATE
    assert ActorHeader.header_from_json(LAST_SPEC.header_json())["readout"] is Readout.LAST
    assert quantise(spec).readout is Readout.RATE and quantise(spec).dequantised().readout is Readout.RATE


# ---------------------------------------------------------------------------------------------- images
@pytest.mark.parametrize("quant", list(Quantisation))
def test_last_images_are_byte_for_byte_what_they_were(quant: Quantisation) -> None:
    for name, spec, fmt in (("last", LAST_SPEC, 1), ("exit", EXIT_SPEC, 2)):
        data = build_image(spec, quant, KEY)
        assert hashlib.sha256(data[:-TRAILER_SIZE]).hexdigest() == GOLDEN[(name, quant)]
        assert load_image(data, [KEY.public_key]).header.format_version == fmt == format_for(spec)


@pytest.mark.parametrize("quant", list(Quantisation))
@pytest.mark.parametrize("early_exit", [None, RULE])
def test_rate_image_round_trip_is_format_3(quant: Quantisation, early_exit: EarlyExit | None) -> None:
    spec = _rate(NeuronKind.SLEAKY).replace(early_exit=early_exit, metadata={"run": "rate"})
    img = load_image(build_image(spec, quant, KEY), [KEY.public_key], load_profile("reference-fp32"))
    assert img.header.format_version == 3 == format_for(spec)
    assert img.description["readout"] == "rate" and ("early_exit" in img.description) == (early_exit is not None)
    net = img.network
    assert net.readout is Readout.RATE and net.early_exit == early_exit and (net.neuron, net.tau) == (NeuronKind.SLEAKY, 6)
    assert img.shape.readout is Readout.RATE and img.shape.counts_spikes == (early_exit is None)
    if quant is Quantisation.FLOAT32:
        assert isinstance(net, SpikingActorSpec)
        for a, b in zip(_arrays_of(net), _arrays_of(spec)):
            assert a[0] == b[0]
            np.testing.assert_array_equal(a[1], b[1])
    else:
        assert isinstance(net, QuantisedNetwork)
        expected = quantise(spec)
        np.testing.assert_array_equal(net.mean.weight_q, expected.mean.weight_q)
        assert build_image(net, Quantisation.INT8, KEY) == build_image(spec, Quantisation.INT8, KEY)


def test_readout_needs_format_3_and_a_known_name() -> None:
    desc = describe(LAST_SPEC)
    arrays = _arrays_of(LAST_SPEC)
    cases = [
        (dict(desc, readout="rate"), 1, "description has a readout, which format 1 does not hold (format 3 does)"),
        (dict(desc, readout="last", early_exit=None), 2, "which format 2 does not hold"),
        (dict(desc, readout="banana"), 3, "readout must be one of 'last', 'rate', got 'banana'"),
        (dict(desc, readout=1), 3, "readout must be one of 'last', 'rate', got 1"),
        (dict(desc, readout="rate", extra=1), 3, "unknown key"),
        ({k: v for k, v in dict(desc, readout="rate").items() if k != "tau"}, 3, "lacks key"),
    ]
    for d, fmt, words in cases:
        with pytest.raises(MalformedPayload, match="payload check failed") as info:
            load_image(pack_image(d, arrays, KEY, flags=0, format_version=fmt), [KEY.public_key])
        assert words in str(info.value)
    # format 3 may carry either key or neither: absent is LAST, no early exit
    for d in (desc, dict(desc, readout="last"), dict(desc, early_exit=None), dict(desc, early_exit={"eps": 0.1, "m": 1})):
        net = load_image(pack_image(d, arrays, KEY, flags=0, format_version=3), [KEY.public_key]).network
        assert net.readout is Readout.LAST
        assert net.early_exit == (EarlyExit(0.1, 1) if d.get("early_exit") else None)
    assert pack_image(dict(desc, readout="rate"), arrays, KEY, flags=0)[4] == 3  # the default format follows the keys


def test_interface_and_cli_show_the_readout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for spec, name, fmt in ((_rate(), "rate", 3), (LAST_SPEC, "last", 1)):
        data = build_image(spec, Quantisation.INT8, KEY)
        assert Coprocessor([KEY.public_key]).load_image(data, 0).readout is Readout(name)
        path = tmp_path / f"{name}.img"
        path.write_bytes(data)
        assert info_main([str(path), "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["network"]["readout"] == name and report["format_version"] == fmt


# ---------------------------------------------------------------------------------------------- float32
@pytest.mark.parametrize("neuron", list(NeuronKind))
@pytest.mark.parametrize("accumulation", list(Accumulation))
def test_float32_rate_emulator_matches_reference(neuron: NeuronKind, accumulation: Accumulation) -> None:
    spec = _rate(neuron)
    em = Emulator(spec, accumulation=accumulation)
    ref32, ref64, last = ReferenceActor(spec, np.float32), ReferenceActor(spec, np.float64), Emulator(spec.replace(readout=Readout.LAST))
    moved = 0.0
    for o in _obs(40, 4, seed=3, scale=2.0):
        r = em.step(o)
        q32, q64 = ref32.step(o), ref64.step(o)
        assert r.action.dtype == np.float32 and r.mean.dtype == np.float32
        np.testing.assert_array_equal(np.asarray(r.counters.spikes), q32.spikes)
        np.testing.assert_allclose(r.action, q32.action, atol=1e-5, rtol=0)
        np.testing.assert_allclose(r.mean, q32.mean, atol=1e-5, rtol=0)
        if q64.min_threshold_distance > 1e-4:
            np.testing.assert_allclose(r.action, q64.action, atol=1e-5, rtol=0)
        moved = max(moved, float(np.abs(r.action - last.step(o).action).max()))
    assert moved > 0.01  # the readout is not the last step's spikes


def test_rate_over_one_time_step_is_the_last_readout() -> None:
    """With K = 1 the rate is the one step's spikes: RATE and LAST are the same function, float32 and int8."""
    last = SpikingActorSpec.random(4, 2, SMALL, seed=2, T=1)
    rate = last.replace(readout=Readout.RATE)
    for a, b in ((last, rate), (quantise(last), quantise(rate))):
        ea, eb = Emulator(a), Emulator(b)
        for o in _obs(10, 4, seed=1):
            np.testing.assert_array_equal(ea.step(o).action, eb.step(o).action)


# ---------------------------------------------------------------------------------------------- int8
@pytest.mark.parametrize("neuron", list(NeuronKind))
@pytest.mark.parametrize("per_channel", [False, True])
@pytest.mark.parametrize("early_exit", [None, RULE])
@pytest.mark.parametrize("readout", list(Readout))
def test_int8_rate_is_bit_exact_with_the_integer_reference(neuron: NeuronKind, per_channel: bool,
                                                          early_exit: EarlyExit | None, readout: Readout) -> None:
    """RATE, with and without an early exit (and LAST with one: the integer reference applies the rule too)."""
    spec = _rate(neuron, seed=3).replace(early_exit=early_exit, readout=readout)
    net = quantise(spec, per_channel=per_channel, input_range=2.0)
    ks = []
    for accumulation in Accumulation:
        em, ref = Emulator(net, accumulation=accumulation), IntegerReference(net)
        for i, o in enumerate(_obs(30, 4, seed=1, scale=3.0)):
            if i == 15:
                em.reset()
                ref.reset()
            r, q = em.step(o), ref.step(o)
            assert r.counters.time_steps == q.spikes.shape[0]
            np.testing.assert_array_equal(np.asarray(r.counters.spikes), q.spikes)
            assert r.counters.active_updates == q.active_updates
            np.testing.assert_array_equal(r.mean, q.mean)
            np.testing.assert_array_equal(r.action, q.action)
            expected = [np.maximum(m, 0) for m in q.membranes] if neuron is NeuronKind.SLEAKY else q.membranes
            for a, b in zip(em.membranes(), expected):
                np.testing.assert_array_equal(a, b)
            ks.append(r.counters.time_steps)
    if early_exit is not None:
        assert min(ks) < 6  # some RL steps stopped early


def test_int8_rate_decoder_is_the_documented_order_of_operations() -> None:
    """mean = fl(fl(s·(Wq·c)) / K) + b from the spike counts c (quant module docstring)."""
    net = quantise(_rate(seed=4))
    counts = np.array([0, 1, 5, 6, 3, 2, 6, 0, 1, 1, 4, 6, 6, 2, 0, 5], np.int64)
    acc = (net.mean.weight_q.astype(np.int64) @ counts).astype(np.float32)
    want = (net.mean.weight_scale * acc) / np.float32(6) + net.mean.bias
    assert want.dtype == np.float32
    np.testing.assert_array_equal(net.mean.decode(counts, 6), want)


def _mean_action_error(a: object, b: object, obs: np.ndarray) -> float:
    ea, eb = Emulator(a, load_profile("reference-fp32")), Emulator(b, load_profile("reference-fp32"))
    return float(np.mean([np.abs(ea.step(o).action - eb.step(o).action).max() for o in obs]))


def test_int8_rate_error_is_what_weight_rounding_implies() -> None:
    """As test_coproc_quant's LAST test: int8 moves RATE actions no more than float weights perturbed by noise of
    the rounding's size, and the integer formats add less than the weight rounding itself."""
    spec = SpikingActorSpec.random(5, 1, (128, 128, 96), seed=9).replace(readout=Readout.RATE)
    obs = _obs(60, 5, seed=2)
    net = quantise(spec, per_channel=True)
    rng = np.random.default_rng(0)
    noisy = spec.replace(layers=tuple(
        HiddenLayer(layer.weight + rng.normal(0, 1, layer.weight.shape).astype(np.float32) * (q.weight_scale[:, None] / np.sqrt(12)),
                    layer.bias, layer.beta, layer.threshold)
        for layer, q in zip(spec.layers, net.layers)))
    int8_error = _mean_action_error(spec, net, obs)
    noise_error = _mean_action_error(spec, noisy, obs)
    assert 0 < int8_error < 2 * noise_error, (int8_error, noise_error)
    assert _mean_action_error(net.dequantised(), net, obs) < int8_error


def test_rate_decoder_sums_must_stay_exact() -> None:
    """|Wq·c| ≤ 127·T·n_L must stay below 2^24: the counts reach T (here 127·65·2048 ≥ 2^24 > 127·2048)."""
    spec = SpikingActorSpec.random(3, 1, (2048,), seed=0, T=65, gain=1.0)
    quantise(spec)
    with pytest.raises(QuantisationError, match=r"decoder fan-in 2048 × 65 time steps \(readout rate\) too large"):
        quantise(spec.replace(readout=Readout.RATE))


# ---------------------------------------------------------------------------------------------- early exit
@pytest.mark.parametrize("neuron", list(NeuronKind))
def test_early_exit_on_the_running_rate_matches_the_reference(neuron: NeuronKind) -> None:
    spec = _rate(neuron, seed=5).replace(early_exit=RULE)
    em, ref = Emulator(spec), ReferenceActor(spec, np.float32)
    ks = []
    for o in _obs(30, 4, seed=6):
        r, q = em.step(o), ref.step(o)
        assert r.counters.time_steps == len(q.spikes)
        np.testing.assert_array_equal(np.asarray(r.counters.spikes), q.spikes)
        np.testing.assert_allclose(r.action, q.action, atol=1e-5, rtol=0)
        ks.append(r.counters.time_steps)
    assert ks[0] == 16 and min(ks[1:]) < 6 and len(set(ks[1:])) > 1
    # ε = 0 never exits: the plain RATE actor, number for number
    a, b = Emulator(spec.replace(early_exit=None)), Emulator(spec.replace(early_exit=EarlyExit(0.0, 1)))
    for o in _obs(10, 4, seed=7):
        ra, rb = a.step(o), b.step(o)
        assert ra.counters.spikes == rb.counters.spikes
        np.testing.assert_array_equal(ra.action, rb.action)


# ---------------------------------------------------------------------------------------------- cost
@pytest.mark.parametrize("early_exit", [None, RULE])
def test_rate_decoder_cost_counts_then_multiplies_or_sums(early_exit: EarlyExit | None) -> None:
    """RATE: one counter increment per last-layer spike and one act·n_L product at K; with an early exit
    a running sum of act_dim per spike (profiles module docstring). Everything else is LAST's model."""
    spec = _rate(NeuronKind.SLEAKY).replace(early_exit=early_exit)
    p = load_profile("reference-fp32")
    em = Emulator(spec, p)
    shape = network_shape(spec)
    _, dec_cores = p.mapping(shape)
    base = p.cost_model(network_shape(spec.replace(readout=Readout.LAST, early_exit=None)))
    act, n_last = spec.act_dim, spec.hidden[-1]
    for o in _obs(5, 4, seed=1):
        r = em.step(o)
        c = r.counters
        spikes = np.asarray(c.spikes)
        d = int(spikes[:, -1].sum())  # every last-layer spike of the RL step
        rest = base.estimate(list(c.spikes_per_layer), list(c.active_updates), c.time_steps, 0)
        per_spike, product = (1, act * n_last) if early_exit is None else (act, 0)
        assert c.synops == rest.synops + d * per_spike + product
        extra_ns = (d * per_spike + product) * p.time_ns.synaptic_op / dec_cores
        assert math.isclose(r.latency_us, rest.latency_us + extra_ns * 1e-3, rel_tol=1e-12)
        assert math.isclose(r.energy_uj, rest.energy_uj + (d * per_spike + product) * p.energy_pj.synaptic_op * 1e-6,
                            rel_tol=1e-12)


@pytest.mark.parametrize("early_exit", [None, RULE])
def test_worst_case_prices_every_last_layer_spike_for_rate(early_exit: EarlyExit | None) -> None:
    spec = _rate(NeuronKind.SLEAKY).replace(early_exit=early_exit)
    model = load_profile("reference-fp32").cost_model(network_shape(spec))
    full = [n * spec.T for n in spec.hidden]
    want = model.estimate(full, full, spec.T, spec.T * spec.hidden[-1]).latency_us
    assert worst_case_latency_us(spec) == pytest.approx(want, rel=1e-12)
    assert worst_case_latency_us(spec) > worst_case_latency_us(spec.replace(readout=Readout.LAST, early_exit=None))


def test_a_quantised_rate_network_beyond_exact_spike_sums_is_refused_on_load_too():
    """quantise() refuses it; a QuantisedNetwork built another way (an image's payload) is refused the same."""
    import dataclasses

    from neuromorphic_coproc.errors import QuantisationError, SpecError
    from neuromorphic_coproc.network import Readout, SpikingActorSpec
    from neuromorphic_coproc.quant import quantise

    spec = SpikingActorSpec.random(3, 1, (2100,), T=64)  # 127 · 2100 · 64 ≥ 2^24
    net = quantise(spec)  # LAST: counts are 0/1, within bounds
    with pytest.raises(QuantisationError, match="2100 × 64 time steps"):
        quantise(spec.replace(readout=Readout.RATE))
    with pytest.raises(SpecError, match="too large for exact spike sums"):
        dataclasses.replace(net, readout=Readout.RATE)


def test_spiking_params_take_the_readouts_name_and_refuse_others():
    from dock.train.snn import SpikingParams
    from neuromorphic_coproc.network import Readout

    assert SpikingParams(readout="rate").readout is Readout.RATE
    with pytest.raises(ValueError, match="'sum'"):
        SpikingParams(readout="sum")
