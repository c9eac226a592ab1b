"""The numpy emulator of the neuromorphic coprocessor: one RL step of an actor image per call.

It runs the equations of :mod:`neuromorphic_coproc.network` (float32 images, in float32, element by
element in the torch twin's operation order) or of :mod:`neuromorphic_coproc.quant` (int8 images,
bit-exact integer arithmetic carried in float arrays; tested against
:class:`~neuromorphic_coproc.quant.IntegerReference`), counts what a chip would do, and prices it with a
:class:`~neuromorphic_coproc.profiles.ChipProfile`.

Event-driven accumulation. A hidden layer's input current at a time step is the sum of the weight columns
of the presynaptic neurons that spiked, ``I = Σ_{j: s_j = 1} W[:, j] + b``; its modelled cost is
spikes × fan-out synaptic operations, whatever the host does. The host evaluates layer by layer, each
over the K time steps of the RL step (layer l at step t needs only layer l−1 at step t), and forms a
layer's K input currents in one of three ways:

* ``Accumulation.EVENT``: per time step, gather the rows of a transposed weight copy for the spiking
  neurons and add them (``1ᵀ · Wᵀ[idx]``), so host time follows spikes;
* ``Accumulation.DENSE``: ``W · s[t]`` per time step (BLAS matrix-vector products), or for K ≥
  :data:`GEMM_MIN_STEPS` one matrix product ``S · Wᵀ`` of the (K, n) 0/1 spike matrix;
* ``Accumulation.AUTO`` (default): EVENT for RL steps shorter than :data:`GEMM_MIN_STEPS` (τ-length
  steps) or sparser than :data:`EVENT_CROSSOVER` (10 %), else the one matrix product. AUTO only ever
  reads the transposed weight copy, so a layer's weights occupy the cache once.

Measured on the 2-core development Xeon (OpenBLAS, one thread, other jobs running, 512 → 512 float32):
a matrix-vector product ≈ 11-13 µs whatever the rate; the row gather ≈ 7 µs at 10 % spikes, 16 µs at
30 %, 26 µs at 50 %; OpenBLAS's small-M matrix product ≈ 77 µs for K = 6 (it repacks the weights on
every call, so six matrix-vector products win inside the emulator) and ≈ 143 µs for K = 16 (where it
wins). Inside a full paper-size RL step (τ = 6, int8) the accumulation is ≈ 70 % of the time, and
EVENT beat six matrix-vector products there (289 against 296 µs, float32; 293 against 313 µs, int8),
while a per-step choice between them, which touches both weight layouts, was slower than either
(at the 10-30 % spike rates of these actors; above ~40 % DENSE would be the better choice).
``benchmarks/coproc.py --accumulation`` times the three modes.

For int8 images both give identical, exact integer sums (|Σ| < 2^24 in float32); for float32 images
they differ only in float rounding of the sum (as torch's own matrix product does).

The first layer's current ``W_1 x' + b_1`` is the same at every time step of an RL step (direct
encoding) and is computed once per RL step. The decoder is evaluated only at the last time step (OWS).
"""

from __future__ import annotations

import enum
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

EVENT_CROSSOVER: float = 0.10
"""Fraction of spiking presynaptic neurons below which AUTO gathers rows instead of a dense product."""
GEMM_MIN_STEPS: int = 10
"""From this many time steps on, DENSE / AUTO form the K currents with one matrix product (else per step)."""


class Accumulation(enum.Enum):
    """How the host forms a layer's spike-driven input current (results are the same; see module doc)."""

    EVENT = "event"
    DENSE = "dense"
    AUTO = "auto"


@dataclass(frozen=True)
class InferenceCounters:
    """What the chip did in one RL step.

    ``spikes[t][l]`` per time step t and hidden layer l; ``active_updates[l]`` per layer, summed over the
    time steps (updates that left a non-zero membrane; the rest are inactive updates); ``synops`` =
    Σ spikes × fan-out (the decoder counted at the last step only); ``input_ops`` = obs_dim × n_1 graded
    input operations; ``neuron_updates`` = K × Σ n_l. ``input_saturations``: observation entries clipped
    to the int16 input range (int8 images). ``membrane_saturations``: membrane or current values clipped
    to 24 bits (only possible in layers marked may_saturate). ``near_threshold``: membranes found within
    eps of the threshold after an update, summed over time steps and layers (float32 images, when the
    emulator was given ``near_threshold_eps``; else None).
    """

    time_steps: int
    spikes: tuple[tuple[int, ...], ...]
    active_updates: tuple[int, ...]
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
            "active_updates": list(self.active_updates),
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
    """Host-side copy of one layer, prepared for speed (buffers sized for T time steps)."""

    n: int
    w: np.ndarray  # (out, in): layer 1's matrix-vector product (float32; float64 integers for int8)
    wt: npt.NDArray[np.float32]  # (in, out) transposed: spike GEMM / row gathering; int8: integers · 2^F
    bias: np.ndarray  # float32 (float images) / integer-valued float32 or float64 (int8 images)
    thr: Any  # np.float32 scalar / integer-valued vector in the membrane dtype
    beta: Any  # float images: np.float32(clamp(β)); int8 images: βq / 4096 (exact dyadic)
    beta_q: int
    post_scale: float  # int8 images: 2^F when it could not be folded into wt exactly, else 1.0
    clip: bool  # int8 layer marked may_saturate
    mem: np.ndarray  # the carried membrane (n,): a view of hbuf[0]
    hbuf: np.ndarray  # (T+1, n) membrane history of one RL step; hbuf[0] = stored membrane
    keep: np.ndarray  # (T+1, n) 1 − R as 0/1 in the membrane dtype: keep[t] = [hbuf[t] <= V_th]
    spikes: npt.NDArray[np.float32]  # (T, n) spikes of one RL step


class Emulator:
    """Runs one image's network an RL step at a time, with the SLeaky carry and episode reset.

    ``network`` is a :class:`SpikingActorSpec` (float32 image) or :class:`QuantisedNetwork` (int8).
    ``profile`` prices each inference (default: :func:`~neuromorphic_coproc.profiles.default_profile`);
    the network must fit it. ``near_threshold_eps`` (float32 images) counts membranes with
    ``|H − V_th| < eps``, the ones whose spike may differ from the torch twin's by float rounding.

    Host evaluation order: layer by layer, each over all K time steps of the RL step (a feed-forward
    network's layer l at step t needs only layer l−1 at step t), so the Python work per time step is
    three or four vector operations and each layer's spike-driven currents for the K steps are formed in
    one call. This is the order the dock's torch actor uses too; the numbers are those of the equations.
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
        self._layers: list[_Layer] = []
        self._first = True
        self._last_spikes = np.zeros(network.hidden[-1], np.float32)
        if isinstance(network, QuantisedNetwork):
            self._prepare_int(network)
        else:
            self._prepare_float(network)
        self._updates_per_step = int(sum(network.hidden))
        self._ones = np.ones(max(network.hidden), np.float32)
        self._sizes = np.asarray(network.hidden, np.int64)

    @classmethod
    def from_image(cls, image: LoadedImage, profile: ChipProfile | None = None, **kwargs: Any) -> Emulator:
        return cls(image.network, profile, **kwargs)

    # ------------------------------------------------------------------ preparation
    def _buffers(self, n: int, dtype: type[np.floating[Any]]) -> dict[str, np.ndarray]:
        t = self.network.T
        hbuf = np.zeros((t + 1, n), dtype)
        return {
            "mem": hbuf[0],  # a view: the stored membrane is the history's first row
            "hbuf": hbuf,
            "keep": np.zeros((t + 1, n), dtype),
            "spikes": np.zeros((t, n), np.float32),
        }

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
                    beta=np.float32(layer.beta_clamped),
                    beta_q=0,
                    post_scale=1.0,
                    clip=False,
                    **self._buffers(layer.out_features, np.float32),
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
            # Membrane dtype: float32 carries every 24-bit integer exactly, and with βq = 4096 (no decay)
            # and no possible saturation every sum stays below 2^23; decay products need float64.
            dtype = np.float32 if (q.beta_q == BETA_ONE and not q.may_saturate) else np.float64
            self._layers.append(
                _Layer(
                    n=q.weight_q.shape[0],
                    w=w if i > 0 else q.weight_q.astype(np.float64),
                    wt=np.ascontiguousarray(w.T),
                    bias=q.bias_q.astype(dtype),
                    thr=q.threshold_q.astype(dtype),
                    beta=q.beta_q / BETA_ONE,
                    beta_q=q.beta_q,
                    post_scale=post,
                    clip=q.may_saturate,
                    **self._buffers(q.weight_q.shape[0], dtype),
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
        """Copies of the carried membranes (float32 values; for int8 images integer-valued float arrays)."""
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
        int_mode = self.quant is Quantisation.INT8
        sat_in = sat_mem = 0
        if int_mode:
            cur, sat_in, sat_mem = self._layer1_int(x)
        else:
            l0 = self._layers[0]
            cur = l0.w @ x + l0.bias  # the same at every time step (direct encoding)
        const = True
        eps = self.near_threshold_eps
        near = 0
        leaky = net.neuron is NeuronKind.LEAKY
        spike_rows, active_rows = [], []
        n_layers = len(self._layers)
        spikes = self._layers[0].spikes
        for li, layer in enumerate(self._layers):
            if leaky:
                layer.mem[...] = 0
            spikes, n_spikes, n_active, sat = self._recur(layer, cur, const, k, int_mode, not leaky)
            sat_mem += sat
            spike_rows.append(n_spikes)
            active_rows.append(n_active)
            if eps is not None:
                near += int(np.count_nonzero(np.abs(layer.hbuf[1 : k + 1] - layer.thr) < eps))
            if li + 1 < n_layers:
                cur, sat = self._currents(self._layers[li + 1], spikes, n_spikes, k, int_mode)
                sat_mem += sat
                const = False
        s_last = spikes[k - 1].copy()
        if int_mode:
            mean = (self._mean_scale * (self._mean_w @ s_last) + self._mean_b).astype(np.float32)
        else:
            mean = self._mean_w @ s_last + self._mean_b
        action = (np.tanh(mean) * net.action_scale + net.action_bias).astype(np.float32)
        self._first = False
        self._last_spikes = s_last
        spike_mat = np.stack(spike_rows, axis=1).astype(np.int64)  # (K, L)
        per_layer = spike_mat.sum(axis=0).tolist()
        est = self.cost_model.estimate(per_layer, active_rows, k, int(spike_mat[-1, -1]))
        counters = InferenceCounters(
            time_steps=k,
            spikes=tuple(map(tuple, spike_mat.tolist())),
            active_updates=tuple(active_rows),
            synops=est.synops,
            input_ops=est.input_ops,
            neuron_updates=k * self._updates_per_step,
            input_saturations=sat_in,
            membrane_saturations=sat_mem,
            near_threshold=near if eps is not None else None,
        )
        return InferenceResult(action, mean, counters, est.latency_us, est.energy_uj, first)

    def _layer1_int(self, x: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Layer 1's held current in membrane units: int16 input, exact integer product, rounding shift."""
        l0 = self._layers[0]
        xs = np.rint(x.astype(np.float64) * self._input_scale)
        sat_in = int(np.count_nonzero(np.abs(xs) > INPUT_QMAX))
        if sat_in:
            np.clip(xs, -INPUT_QMAX, INPUT_QMAX, out=xs)
        acc1 = l0.w @ xs  # exact integers in float64
        shift = self._l1_shift
        i1 = acc1 * shift if shift >= 1.0 else np.floor(acc1 * shift + 0.5)  # (acc + 2^(k-1)) >> k
        i1 += l0.bias
        sat = 0
        if l0.clip:
            sat = int(np.count_nonzero(np.abs(i1) > MEMBRANE_MAX))
            np.clip(i1, -MEMBRANE_MAX, MEMBRANE_MAX, out=i1)
        return i1.astype(l0.mem.dtype), sat_in, sat

    @staticmethod
    def _recur(layer: _Layer, cur: np.ndarray, const: bool, k: int, int_mode: bool, carry: bool) -> tuple[np.ndarray, np.ndarray, int, int]:
        """K time steps of one layer: H[t] = β·(1 − R[t])·H[t−1] + I[t], R[t] = [H[t−1] > V_th].

        Returns the spikes (K, n) float32, the spike counts per time step (K,), the active updates over
        the K steps, and the number of saturated membranes (int8 layers marked may_saturate).
        """
        h, keep, thr = layer.hbuf, layer.keep, layer.thr  # h[0] is the stored membrane
        np.less_equal(h[0], thr, out=keep[0])  # 1 − R from the stored membrane
        beta, bq = layer.beta, layer.beta_q
        decay = (bq != BETA_ONE) if int_mode else (beta != 1.0)
        clip = layer.clip
        sat = 0
        for t in range(k):
            ht = h[t + 1]
            np.multiply(h[t], keep[t], out=ht)  # zero reset: (1 − R)·H
            if decay:
                np.multiply(ht, beta, out=ht)  # float: clamp(β)·…; int8: H·βq/4096 (exact) …
                if int_mode:
                    np.add(ht, 0.5, out=ht)  # … + 1/2, floor  ==  (βq·H + 2048) >> 12
                    np.floor(ht, out=ht)
            np.add(ht, cur if const else cur[t], out=ht)
            if clip:
                sat += int(np.count_nonzero(np.abs(ht) > MEMBRANE_MAX))
                np.clip(ht, -MEMBRANE_MAX, MEMBRANE_MAX, out=ht)
            np.less_equal(ht, thr, out=keep[t + 1])
        kept = keep[1 : k + 1]
        spikes = layer.spikes[:k]
        np.subtract(1, kept, out=spikes, casting="same_kind")
        n_spikes = layer.n - kept.sum(axis=1)
        n_active = int(np.count_nonzero(h[1 : k + 1]))
        if carry:
            np.maximum(h[k], 0, out=h[0])  # SLeaky continue: clear negatives, carry to the next RL step
        else:
            h[0] = h[k]  # Leaky: kept only for inspection; zeroed before the next RL step
        return spikes, n_spikes, n_active, sat

    def _currents(self, nxt: _Layer, spikes: np.ndarray, per_step: np.ndarray, k: int, int_mode: bool) -> tuple[np.ndarray, int]:
        """Input currents (K, n) of the next layer: the sums of the weight columns of the spiking neurons."""
        mode = self.accumulation
        if mode is Accumulation.DENSE:
            if k >= GEMM_MIN_STEPS:
                acc = spikes @ nxt.wt  # one matrix product for the K steps
            else:
                acc = np.empty((k, nxt.n), np.float32)
                for t in range(k):
                    np.matmul(nxt.w, spikes[t], out=acc[t])  # W · s (matrix-vector, no packing)
        elif mode is Accumulation.AUTO and k >= GEMM_MIN_STEPS and per_step.sum() >= EVENT_CROSSOVER * spikes.size:
            acc = spikes @ nxt.wt
        else:  # EVENT, and AUTO for short or sparse RL steps: touches only the transposed copy
            acc = np.empty((k, nxt.n), np.float32)
            ones = self._ones
            for t in range(k):
                idx = np.flatnonzero(spikes[t])
                if idx.size:
                    np.matmul(ones[: idx.size], nxt.wt[idx], out=acc[t])  # Σ of the spiking rows of Wᵀ
                else:
                    acc[t] = 0
        if not int_mode:
            acc += nxt.bias
            return acc, 0
        if nxt.post_scale != 1.0:
            acc *= np.float32(nxt.post_scale)  # a power of two: exact
        cur = acc + nxt.bias  # exact integers (float32 only where no sum can reach 2^23)
        sat = 0
        if nxt.clip:
            sat = int(np.count_nonzero(np.abs(cur) > MEMBRANE_MAX))
            np.clip(cur, -MEMBRANE_MAX, MEMBRANE_MAX, out=cur)
        return cur, sat


def run_steps(emulator: Emulator, observations: Sequence[Any]) -> list[InferenceResult]:
    """Reset, then run one RL step per observation (convenience for tests and reports)."""
    emulator.reset()
    return [emulator.step(o) for o in observations]
