"""The native spike accumulation (neuromorphic_coproc.native) gives the numpy path's results bit for bit.

The int8 emulator in AUTO mode sums the weight rows of the neurons that fired in C; the integer-reference
tests (test_coproc_quant.py) run on it. Here: it is used where it builds, the two paths agree on every counter,
action and membrane at the paper's size over an episode with resets, and float32 images never use it; the build's
``-march`` (``NEUREHAB_NATIVE_MARCH``) is validated, and these tests and the integer-reference ones pass again
with the AVX2 build (``x86-64-v3``, what ``benchmarks/... --isa avx2`` uses).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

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


# ------------------------------------------------------------------------------------------ -march
ROOT = Path(__file__).resolve().parents[1]
AVX2 = "x86-64-v3"


def test_the_march_value_is_validated() -> None:
    assert native.march({}) == "native" and native.march({native.MARCH_ENV: ""}) == "native"
    for good in (AVX2, "znver3", "haswell", "x86-64-v4", "armv8.2-a", "sapphirerapids"):
        assert native.march({native.MARCH_ENV: good}) == good
        assert f"-march={good}" in native.build_flags({native.MARCH_ENV: good})
    for bad in ("x86-64-v3 -o /tmp/evil", "$(touch /tmp/evil)", "native;ls", "`id`", "-fplugin=x.so", "a'b",
                "v3\n", "x" * 65, "ünï"):
        with pytest.raises(native.BadMarch) as err:
            native.march({native.MARCH_ENV: bad})
        assert repr(bad) in str(err.value) and "\n" not in str(err.value) and native.MARCH_ENV in str(err.value)


def test_a_bad_march_keeps_numpy_with_one_line(tmp_path: Path) -> None:
    probe = "from neuromorphic_coproc import native; print(native.library() is None, native.build_info())"
    env = {**os.environ, native.MARCH_ENV: f"{AVX2} -o {tmp_path}/evil.so", "NEUREHAB_CACHE": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.split() == ["True", "None"], proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and native.MARCH_ENV in proc.stderr and "numpy" in proc.stderr
    assert not (tmp_path / "evil.so").exists() and not list(tmp_path.rglob("*.so"))


@needs_native
def test_the_build_uses_the_march_it_is_given() -> None:
    info = native.build_info()
    assert info is not None and f"-march={native.march()}" in info["flags"] and Path(str(info["path"])).is_file()


@needs_native
@pytest.mark.skipif(native.march() == AVX2, reason="this is the AVX2 build's run")
def test_the_avx2_build_is_bit_exact_too() -> None:
    """This file and the integer-reference tests once more, with the kernels built for AVX2 without AVX-512."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_coproc_native.py",
                           "tests/test_coproc_quant.py", "-k", "native or bit_exact"], cwd=ROOT,
                          env={**os.environ, native.MARCH_ENV: AVX2}, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and " failed" not in proc.stdout
