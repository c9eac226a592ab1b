"""The numpy emulator of the neuromorphic coprocessor: one RL step of an actor image per call.

It runs the equations of :mod:`neuromorphic_coproc.network` (float32 images, in float32, element by
element in the torch twin's operation order) or of :mod:`neuromorphic_coproc.quant` (int8 images,
bit-exact integer arithmetic carried in float arrays; tested against
:class:`~neuromorphic_coproc.quant.IntegerReference`), counts what a chip would do, and prices it with a
:class:`~neuromorphic_coproc.profiles.ChipProfile`.

Event-driven accumulation. A hidden layer's input current at a time step is the sum of the weight columns
of the presynaptic neurons that spiked, ``I = Σ_{j: s_j = 1} W[:, j] + b``; its modelled cost is
spikes × fan-out synaptic operations. On the host the same sum can be formed two ways:

* ``Accumulation.EVENT``: gather the rows of a transposed weight copy for the spiking neurons and add them
  (``1ᵀ · Wᵀ[idx]``), so host time follows spikes;
* ``Accumulation.DENSE``: ``W · s`` with s the 0/1 spike vector (one BLAS matrix-vector product);
* ``Accumulation.AUTO`` (default): EVENT when fewer than :data:`EVENT_CROSSOVER` of the presynaptic
  neurons spiked, else DENSE. Measured here (2-core Xeon, OpenBLAS, 512×512 float32, one thread):
  DENSE 12.7 µs regardless of rate; EVENT 7.1 µs at 10 % spikes, 16.0 µs at 30 %, 25.5 µs at 50 %
  (``benchmarks/coproc.py --accumulation`` re-measures it).

For int8 images both give identical, exact integer sums (|Σ| < 2^24 in float32); for float32 images
they differ only in float rounding of the sum (as torch's own matrix product does).

The first layer's current ``W_1 x' + b_1`` is the same at every time step of an RL step (direct
encoding) and is computed once per RL step. The decoder is evaluated only at the last time step (OWS).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from neuromorphic_coproc.image import LoadedImage, network_shape
from neuromorphic_coproc.network import NeuronKind, SpikingActorSpec, check_observation, squash_log_std
from neuromorphic_coproc.profiles import ChipProfile, CostModel, default_profile
from neuromorphic_coproc.quant import (
    BETA_ONE,
    FLOAT32_EXACT,
    INPUT_QMAX,
    MEMBRANE_MAX,
    WEIGHT_QMAX,
    QuantisedNetwork,
    Quantisation,
)

EVENT_CROSSOVER: float = 0.15
"""Fraction of spiking presynaptic neurons below which AUTO gathers rows instead of a dense product."""


class Accumulation(enum.Enum):
    """How the host forms a layer's spike-driven input current (results are the same; see module doc)."""

    EVENT = "event"
    DENSE = "dense"
    AUTO = "auto"


@dataclass(frozen=True)
class InferenceCounters:
    """What the chip did in one RL step.

    ``spikes[t][l]`` and ``active_updates[t][l]`` per time step t and hidden layer l; ``synops`` =
    Σ spikes × fan-out (the decoder counted at the last step only); ``input_ops`` = obs_dim × n_1 graded
    input operations; ``neuron_updates`` = K × Σ n_l. ``input_saturations``: observation entries clipped
    to the int16 input range (int8 images). ``membrane_saturations``: membrane or current values clipped
    to 24 bits (only possible in layers marked may_saturate). ``near_threshold``: membranes found within
    eps of the threshold after an update, summed over time steps and layers (float32 images, when the
    emulator was given ``near_threshold_eps``; else None).
    """

    time_steps: int
    spikes: tuple[tuple[int, ...], ...]
    active_updates: tuple[tuple[int, ...], ...]
    synops: int
    input_ops: int
    neuron_updates: int
    input_saturations: int = 0
    membrane_saturations: int = 0
    near_threshold: int | None = None

    @property
    def spikes_per_layer(self) -> tuple[int, ...]:
        return tuple(int(sum(col)) for col in zip(*self.spikes))

    @property
    def spikes_per_time_step(self) -> tuple[int, ...]:
        return tuple(int(sum(row)) for row in self.spikes)

    @property
    def total_spikes(self) -> int:
        """All spikes of the RL step, over time steps and layers (the paper's Table II 'Total Spikes')."""
        return int(sum(sum(row) for row in self.spikes))

    def as_dict(self) -> dict[str, Any]:
        return {
            "time_steps": self.time_steps,
            "spikes": [list(r) for r in self.spikes],
            "spikes_per_layer": list(self.spikes_per_layer),
            "total_spikes": self.total_spikes,
            "active_updates": [list(r) for r in self.active_updates],
            "synops": self.synops,
            "input_ops": self.input_ops,
            "neuron_updates": self.neuron_updates,
            "input_saturations": self.input_saturations,
            "membrane_saturations": self.membrane_saturations,
            "near_threshold": self.near_threshold,
        }


@dataclass(frozen=True, eq=False)
class InferenceResult:
    """One RL step: the action (float32, env units), the decoded mean, counters and modelled cost."""

    action: npt.NDArray[np.float32]
    mean: npt.NDArray[np.float32]
    counters: InferenceCounters
    latency_us: float
    energy_uj: float
    first_step: bool


@dataclass
class _Layer:
    """Host-side copy of one layer, prepared for speed."""

    n: int
    w: npt.NDArray[np.float32]  # (out, in) dense; int8 images: integer values · 2^F when exact
    wt: npt.NDArray[np.float32]  # (in, out) transposed copy for row gathering
    bias: np.ndarray  # float32 (float images) / float64 integer-valued (int8 images)
    thr: Any  # np.float32 scalar / float64 vector
    beta: float  # float images: clamp(β) as float32 value; int8 images: βq / 4096
    beta_q: int
    post_scale: float  # int8 images: 2^F when it could not be folded into w, else 1.0
    clip: bool  # int8 layer marked may_saturate
    mem: np.ndarray
    reset: npt.NDArray[np.bool_]


class Emulator:
    """Runs one image's network an RL step at a time, with the SLeaky carry and episode reset.

    ``network`` is a :class:`SpikingActorSpec` (float32 image) or :class:`QuantisedNetwork` (int8).
    ``profile`` prices each inference (default: :func:`~neuromorphic_coproc.profiles.default_profile`);
    the network must fit it. ``near_threshold_eps`` (float32 images) counts membranes with
    ``|H − V_th| < eps``, the ones whose spike may differ from the torch twin's by float rounding.
    """

    def __init__(
        self,
        network: SpikingActorSpec | QuantisedNetwork,
        profile: ChipProfile | None = None,
        *,
        accumulation: Accumulation = Accumulation.AUTO,
        near_threshold_eps: float | None = None,
    ) -> None:
        self.network = network
        self.quant = Quantisation.INT8 if isinstance(network, QuantisedNetwork) else Quantisation.FLOAT32
        self.shape = network_shape(network)
        self.profile = default_profile(self.quant) if profile is None else profile
        self.profile.check(self.shape)
        self.cost_model: CostModel = self.profile.cost_model(self.shape)
        self.accumulation = accumulation
        self.near_threshold_eps = near_threshold_eps if self.quant is Quantisation.FLOAT32 else None
        self._crossover = [max(1, int(math.ceil(EVENT_CROSSOVER * n))) for n in (network.obs_dim,) + tuple(network.hidden)]
        self._layers: list[_Layer] = []
        self._first = True
        self._last_spikes = np.zeros(network.hidden[-1], np.float32)
        if isinstance(network, QuantisedNetwork):
            self._prepare_int(network)
        else:
            self._prepare_float(network)
        self._updates_per_step = int(sum(network.hidden))

    @classmethod
    def from_image(cls, image: LoadedImage, profile: ChipProfile | None = None, **kwargs: Any) -> Emulator:
        return cls(image.network, profile, **kwargs)

    # ------------------------------------------------------------------ preparation
    def _prepare_float(self, spec: SpikingActorSpec) -> None:
        for layer in spec.layers:
            w = np.ascontiguousarray(layer.weight, np.float32)
            self._layers.append(
                _Layer(
                    n=layer.out_features,
                    w=w,
                    wt=np.ascontiguousarray(w.T),
                    bias=np.asarray(layer.bias, np.float32),
                    thr=np.float32(layer.threshold),
                    beta=float(np.float32(layer.beta_clamped)),
                    beta_q=0,
                    post_scale=1.0,
                    clip=False,
                    mem=np.zeros(layer.out_features, np.float32),
                    reset=np.zeros(layer.out_features, np.bool_),
                )
            )
        self._mean_w = np.ascontiguousarray(spec.mean_weight, np.float32)
        self._mean_b = np.asarray(spec.mean_bias, np.float32)
        self._mean_scale = None

    def _prepare_int(self, net: QuantisedNetwork) -> None:
        for i, q in enumerate(net.layers):
            fan_in = q.weight_q.shape[1]
            w = q.weight_q.astype(np.float32)
            post = 1.0
            if i > 0:
                if WEIGHT_QMAX * fan_in * 2**q.frac_bits < FLOAT32_EXACT:
                    w = w * np.float32(2**q.frac_bits)  # exact: integers below 2^24
                else:
                    post = float(2**q.frac_bits)
            self._layers.append(
                _Layer(
                    n=q.weight_q.shape[0],
                    w=w if i > 0 else q.weight_q.astype(np.float64),
                    wt=np.ascontiguousarray(w.T),
                    bias=q.bias_q.astype(np.float64),
                    thr=q.threshold_q.astype(np.float64),
                    beta=q.beta_q / BETA_ONE,
                    beta_q=q.beta_q,
                    post_scale=post,
                    clip=q.may_saturate,
                    mem=np.zeros(q.weight_q.shape[0], np.float64),
                    reset=np.zeros(q.weight_q.shape[0], np.bool_),
                )
            )
        self._mean_w = net.mean.weight_q.astype(np.float32)
        self._mean_b = net.mean.bias
        self._mean_scale = net.mean.weight_scale
        self._input_scale = 2.0**net.input_exp
        self._l1_shift = 2.0 ** (net.layers[0].frac_bits - net.input_exp)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Episode reset: membranes to 0; the next RL step is an episode's first (SLeaky: T time steps)."""
        for layer in self._layers:
            layer.mem[...] = 0
        self._first = True

    @property
    def first_step(self) -> bool:
        """Whether the next RL step is the first of an episode (SLeaky runs T time steps on it)."""
        return self._first

    def membranes(self) -> tuple[np.ndarray, ...]:
        """Copies of the carried membranes (float32 values, or integer-valued float64 for int8 images)."""
        return tuple(layer.mem.copy() for layer in self._layers)

    def last_log_std(self) -> npt.NDArray[np.float32]:
        """The log-std decoder on the last RL step's final spikes (the device itself never needs it)."""
        net = self.network
        if isinstance(net, QuantisedNetwork):
            raw = net.log_std.decode(self._last_spikes)
        else:
            raw = net.log_std_weight @ self._last_spikes + net.log_std_bias
        return np.asarray(squash_log_std(raw), np.float32)

    # ------------------------------------------------------------------ one RL step
    def step(self, obs: Any) -> InferenceResult:
        """Run one RL step on ``obs``. A bad observation raises ObservationError and changes nothing."""
        net = self.network
        x = check_observation(obs, net.obs_dim)  # before any state is touched
        x = (x - net.obs_offset) * net.obs_scale
        first = self._first
        k = net.time_steps(first)
        layers = self._layers
        leaky = net.neuron is NeuronKind.LEAKY
        for layer in layers:
            if leaky:
                layer.mem[...] = 0
            np.greater(layer.mem, layer.thr, out=layer.reset)  # R from the stored membrane
        if self.quant is Quantisation.INT8:
            spikes, active, sat_in, sat_mem, s_last = self._run_int(x, k)
            near = None
            mean = (self._mean_scale * (self._mean_w @ s_last) + self._mean_b).astype(np.float32)
        else:
            spikes, active, near, s_last = self._run_float(x, k)
            sat_in = sat_mem = 0
            mean = self._mean_w @ s_last + self._mean_b
        action = (np.tanh(mean) * net.action_scale + net.action_bias).astype(np.float32)
        if not leaky:
            for layer in layers:
                np.maximum(layer.mem, 0, out=layer.mem)  # SLeaky continue: clear negatives, carry
        self._first = False
        self._last_spikes = s_last
        per_layer = [sum(col) for col in zip(*spikes)]
        act_per_layer = [sum(col) for col in zip(*active)]
        est = self.cost_model.estimate(per_layer, act_per_layer, k, spikes[-1][-1])
        counters = InferenceCounters(
            time_steps=k,
            spikes=tuple(tuple(r) for r in spikes),
            active_updates=tuple(tuple(r) for r in active),
            synops=est.synops,
            input_ops=est.input_ops,
            neuron_updates=k * self._updates_per_step,
            input_saturations=sat_in,
            membrane_saturations=sat_mem,
            near_threshold=near,
        )
        return InferenceResult(action, mean, counters, est.latency_us, est.energy_uj, first)

    def _accumulate(self, layer: _Layer, s: np.ndarray, n_spk: int, limit: int) -> np.ndarray:
        mode = self.accumulation
        if mode is Accumulation.DENSE or (mode is Accumulation.AUTO and n_spk >= limit):
            return layer.w @ s.astype(np.float32)
        idx = np.flatnonzero(s)
        if idx.size == 0:
            return np.zeros(layer.n, np.float32)
        return np.ones(idx.size, np.float32) @ layer.wt[idx]

    def _run_float(self, x: np.ndarray, k: int) -> tuple[list[list[int]], list[list[int]], int | None, np.ndarray]:
        layers = self._layers
        l0 = layers[0]
        i1 = l0.w @ x + l0.bias  # same at every time step (direct encoding)
        eps = self.near_threshold_eps
        near = 0
        spikes: list[list[int]] = []
        active: list[list[int]] = []
        crossover = self._crossover
        s = l0.reset
        for _ in range(k):
            cur = i1
            row_s: list[int] = []
            row_a: list[int] = []
            for li, layer in enumerate(layers):
                h = layer.mem
                np.copyto(h, 0, where=layer.reset)  # (1 − R) · H
                if layer.beta != 1.0:
                    np.multiply(h, np.float32(layer.beta), out=h)
                np.add(h, cur, out=h)
                s = layer.reset
                np.greater(h, layer.thr, out=s)
                n_spk = int(np.count_nonzero(s))
                row_s.append(n_spk)
                row_a.append(int(np.count_nonzero(h)))
                if eps is not None:
                    near += int(np.count_nonzero(np.abs(h - layer.thr) < eps))
                if li + 1 < len(layers):
                    nxt = layers[li + 1]
                    cur = self._accumulate(nxt, s, n_spk, crossover[li + 1])
                    cur += nxt.bias
            spikes.append(row_s)
            active.append(row_a)
        return spikes, active, (near if eps is not None else None), s.astype(np.float32)

    def _run_int(self, x: np.ndarray, k: int) -> tuple[list[list[int]], list[list[int]], int, int, np.ndarray]:
        layers = self._layers
        l0 = layers[0]
        xs = np.rint(x.astype(np.float64) * self._input_scale)
        sat_in = int(np.count_nonzero(np.abs(xs) > INPUT_QMAX))
        if sat_in:
            np.clip(xs, -INPUT_QMAX, INPUT_QMAX, out=xs)
        acc1 = l0.w @ xs  # exact integers in float64
        shift = self._l1_shift
        if shift >= 1.0:
            i1 = acc1 * shift
        else:
            i1 = np.floor(acc1 * shift + 0.5)  # (acc + 2^(k-1)) >> k
        i1 += l0.bias
        sat_mem = int(np.count_nonzero(np.abs(i1) > MEMBRANE_MAX))
        if sat_mem:
            np.clip(i1, -MEMBRANE_MAX, MEMBRANE_MAX, out=i1)
        spikes: list[list[int]] = []
        active: list[list[int]] = []
        crossover = self._crossover
        s = l0.reset
        for _ in range(k):
            cur = i1
            row_s: list[int] = []
            row_a: list[int] = []
            for li, layer in enumerate(layers):
                h = layer.mem
                np.copyto(h, 0, where=layer.reset)
                bq = layer.beta_q
                if bq != BETA_ONE:
                    if bq == 0:
                        h[...] = 0
                    else:  # (βq·H + 2048) >> 12 == floor(H·βq/4096 + 1/2), exact in float64
                        np.multiply(h, layer.beta, out=h)
                        np.add(h, 0.5, out=h)
                        np.floor(h, out=h)
                np.add(h, cur, out=h)
                if layer.clip:
                    sat_mem += int(np.count_nonzero(np.abs(h) > MEMBRANE_MAX))
                    np.clip(h, -MEMBRANE_MAX, MEMBRANE_MAX, out=h)
                s = layer.reset
                np.greater(h, layer.thr, out=s)
                n_spk = int(np.count_nonzero(s))
                row_s.append(n_spk)
                row_a.append(int(np.count_nonzero(h)))
                if li + 1 < len(layers):
                    nxt = layers[li + 1]
                    acc = self._accumulate(nxt, s, n_spk, crossover[li + 1])
                    if nxt.post_scale != 1.0:
                        acc = acc * np.float32(nxt.post_scale)
                    cur = acc + nxt.bias  # float64, exact integers
                    if nxt.clip:
                        sat_mem += int(np.count_nonzero(np.abs(cur) > MEMBRANE_MAX))
                        np.clip(cur, -MEMBRANE_MAX, MEMBRANE_MAX, out=cur)
            spikes.append(row_s)
            active.append(row_a)
        return spikes, active, sat_in, sat_mem, s.astype(np.float32)


def run_steps(emulator: Emulator, observations: Sequence[Any]) -> list[InferenceResult]:
    """Reset, then run one RL step per observation (convenience for tests and reports)."""
    emulator.reset()
    return [emulator.step(o) for o in observations]
