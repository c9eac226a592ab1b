"""The numpy emulator of the neuromorphic coprocessor: one RL step of an actor image per call.

It runs the equations of :mod:`neuromorphic_coproc.network` (float32 images, in float32, in the torch
twin's operation order within each neuron update) or of :mod:`neuromorphic_coproc.quant` (int8 images,
bit-exact integer arithmetic carried in float arrays; tested against
:class:`~neuromorphic_coproc.quant.IntegerReference`), counts what a chip would do, and prices it with a
:class:`~neuromorphic_coproc.profiles.ChipProfile`.

Host evaluation order. A hidden layer has no recurrent weights: its input currents at the K time steps of
an RL step depend only on the previous layer's spikes at those steps, ``I_l = S_{l−1} · W_lᵀ + b_l`` with
``S_{l−1}`` the (K, n_{l−1}) 0/1 spike train. So the emulator runs layer by layer: one layer's LIF
recurrence over the K steps (elementwise per neuron, three vector operations a step), then the next
layer's K currents as ONE matrix product, which reads the weight matrix once per RL step instead of once
per time step. The modelled chip cost is event-driven whatever the host does: spikes × fan-out synaptic
operations (see :mod:`neuromorphic_coproc.profiles`). The product is formed in one of three ways (the
results are the same; see below):

* ``Accumulation.EVENT``: only the rows of ``Wᵀ`` of the presynaptic neurons that spiked at least once
  in the RL step are gathered and multiplied, ``S[:, a] · Wᵀ[a]``, so host time follows activity;
* ``Accumulation.DENSE``: ``S · Wᵀ`` over all rows;
* ``Accumulation.AUTO`` (default): EVENT when at most :data:`ACTIVE_CROSSOVER` of the presynaptic
  neurons were active in the RL step, else DENSE (gathering a row costs about as much as multiplying it).

int8 images in ``AUTO`` mode run both the currents and the recurrence in C where a compiler is found
(:mod:`neuromorphic_coproc.native`: the rows of the neurons that fired, summed from the int8 weights;
the same exact integers, so the same results); ``EVENT`` and ``DENSE`` stay numpy, and the tests compare
the modes.

A product is split into pieces of at most :data:`GEMM_PIECE_MNK` multiply-adds (see
:meth:`Emulator._product`): OpenBLAS's small-matrix kernel, which needs no packing, is twice as fast per
row at K = 6 as its general path.

Early exit (format-2 images, format 3 with the rate readout; :class:`~neuromorphic_coproc.network.EarlyExit`).
The host still runs the bound's K time steps layer by layer, then evaluates the mean decoder at every one of
them (one (K, n_L) product), finds the exit step e by the rule, and keeps time steps 1..e only: no layer takes anything from a later time
step or a later layer, so those are exactly what a chip stopping at e computed. The counters (time steps,
spikes, active updates, saturations), the modelled cost, the action and the SLeaky carry H[e] are those of
e; the decoder, read at every time step under the rule, is charged for the last layer's spikes at every time
step run. The host time is that of K steps (the chip's modelled time is that of e). With ``Readout.RATE``
mean[t] is that of the running rate: one cumulative sum of the (K, n_L) spike train (exact integers),
divided by t row by row.

Only the transposed weight layout ``Wᵀ`` (fan-in, fan-out) is kept (one copy of the weights in the cache).
The first layer's current ``W_1 x' + b_1`` is the same at every time step of an RL step (direct encoding)
and is computed once per RL step; without an early exit the decoder is evaluated once, at the last time
step: on s_L[K] (``Readout.LAST``, OWS) or on the spike counts c_L over the K steps (``Readout.RATE``:
float32 ``W_μ·fl(c_L/K) + b_μ``; int8 ``fl(s_μ·(Wq_μ·c_L))/K + b_μ``, :mod:`~neuromorphic_coproc.quant`).
The decoder's modelled cost follows the readout (:mod:`~neuromorphic_coproc.profiles`).

Exactness. int8 images: the weights are held as float32 integers (times 2^F where the largest row sum
``Σ_j |Wq[i, j]| · 2^F < 2^24``, which quantisation guarantees for every layer that cannot saturate; else
2^F is applied after the product). A product with 0/1 spikes has integer partial sums bounded by that row
sum, which float32 represents exactly, so the sum is exact in whatever order BLAS adds; layer 1's
int8 × int16 product is carried in float64 (exact below 2^53); RATE's decoder multiplies spike counts of
at most T, ``|Wq_μ·c_L| ≤ 127·T·n_L < 2^24`` (checked by quantisation), exact in float32 too. Membranes
are float32 where β = 1 and no saturation is possible (|H| < 2^23), else float64 (``H · βq / 4096`` is
exact in 53 bits). float32 images:
the products add in another order than torch's, so currents differ from the twin's by float rounding
(tested against :class:`~neuromorphic_coproc.network.ReferenceActor` at 1e-5); every neuron update
follows the twin's order.

Measured at paper size (5-512-512-384-1, int8, SLeaky, τ = 6, one BLAS thread; ``python
benchmarks/coproc.py --steps 100 --repeats 3 --skip-parity --skip-returns``, training runs paused, other
jobs still on the 2 cores): 329 µs per RL step against 679 µs for the per-time-step emulator this one
replaced, in runs of the same benchmark a minute apart. What remains is mostly Python calls into numpy:
three per layer and time step (update, reset, threshold; 54 at τ = 6) and about as many per RL step
around them; the two layer products, gathers included, are about a third of the time.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from neuromorphic_coproc import native
from neuromorphic_coproc.image import network_shape
from neuromorphic_coproc.network import NeuronKind, Readout, SpikingActorSpec, check_observation, exit_time_step
from neuromorphic_coproc.profiles import ChipProfile, CostModel, default_profile
from neuromorphic_coproc.quant import (
    BETA_ONE,
    FLOAT32_EXACT,
    INPUT_QMAX,
    MEMBRANE_MAX,
    QuantisedNetwork,
    Quantisation,
)

GEMM_PIECE_MNK: int = 1_000_000
"""Largest K·m·n of one matrix product; longer ones are split (see :meth:`Emulator._product`)."""
ACTIVE_CROSSOVER: float = 0.5
"""Fraction of active presynaptic neurons (spiked at least once in the RL step) up to which AUTO gathers
their weight rows; above it AUTO multiplies the whole matrix. Measured at paper size: gathering a row of
Wᵀ costs about as much as multiplying it (6×223 rows: 15 µs each, hot caches), and 0.4 to 0.75 timed
alike within the machine's noise."""


class Accumulation(enum.Enum):
    """How the host forms a layer's spike-driven input currents (results are the same; see module doc)."""

    EVENT = "event"
    DENSE = "dense"
    AUTO = "auto"


@dataclass(frozen=True)
class InferenceCounters:
    """What the chip did in one RL step.

    ``spikes[t][l]`` per time step t and hidden layer l; ``active_updates[l]`` per layer, summed over the
    time steps (updates that left a non-zero membrane; the rest are inactive updates); ``synops`` =
    Σ spikes × fan-out plus the decoder's ops (by readout and early exit, :mod:`~neuromorphic_coproc.profiles`:
    LAST without an exit counts the last step only); ``input_ops`` = obs_dim × n_1 graded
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


class _Layer:
    """Host-side copy of one hidden layer, prepared for speed (buffers sized for T time steps).

    ``h`` (T+1, n): the membranes of one RL step, ``h[0]`` the stored one; ``fired`` (T+1, n) bool,
    ``fired[t] = h[t] > V_th`` (so ``fired[t]`` is the reset R of step t+1); ``spikes`` (T, n) float32:
    ``fired[1:]`` as the 0/1 matrix the next layer's product takes. ``wt`` (fan-in, n) float32: the
    transposed weights (hidden layers after the first; layer 1 keeps ``w`` (n, obs_dim) for its one
    matrix-vector product per RL step); ``cur`` / ``acc`` (T, n): its input currents and product buffer.
    """

    def __init__(
        self,
        weight: np.ndarray,
        bias: np.ndarray,
        thr: Any,
        beta: float,
        decay: bool,
        dtype: type[np.floating[Any]],
        t_max: int,
        *,
        first: bool,
        integer: bool = False,
        post_scale: float = 1.0,
        clip: bool = False,
    ) -> None:
        n, fan_in = weight.shape
        self.n, self.fan_in = n, fan_in
        self.w = weight if first else None
        self.wt = None if first else np.ascontiguousarray(weight.T, np.float32)
        self.bias = bias
        self.thr = thr
        self.beta = beta  # float images: np.float32(clamp(β)); int8 images: βq / 4096 (an exact dyadic)
        self.decay = decay  # False for β = 1: the multiply is the identity and skipped
        self.integer = integer  # int8 layer: decay rounds, (βq·H + 2048) >> 12 == floor(H·βq/4096 + 1/2)
        self.post_scale = post_scale  # int8: 2^F when it could not be folded into wt exactly, else 1.0
        self.clip = clip  # int8 layer marked may_saturate
        self.h = np.zeros((t_max + 1, n), dtype)
        # the threshold as one contiguous row of the membrane's dtype (the native recurrence reads it so)
        thr_arr = np.asarray(thr)
        self.thr_row = (np.ascontiguousarray(np.broadcast_to(thr_arr, (n,)), dtype)
                        if thr_arr.dtype == np.dtype(dtype) else None)
        self.fired = np.zeros((t_max + 1, n), bool)
        self.spikes = np.zeros((t_max, n), np.float32)
        self.ones = np.ones(n, np.float32)  # spike counts per time step: spikes · 1
        self.cur = np.zeros((t_max, n), dtype) if integer and not first else None  # float32: acc is the current
        self.acc = None if first else np.zeros((t_max, n), np.float32)
        # row views made once: the per-time-step loop indexes nothing
        self.h_rows = list(self.h)
        self.ptr: _Pointers | None = None  # addresses of the buffers, for the native kernels (Emulator sets it)
        self.wq_t: np.ndarray | None = None  # int8 layers after the first: Wqᵀ (fan-in, n) int8, wt = wq_t·wq_scale
        self.wq_scale = 1.0
        self.fired_rows = list(self.fired)
        self.cur_rows = list(self.cur if self.cur is not None else self.acc) if not first else []


class _Pointers:
    """A layer's buffer addresses for :mod:`neuromorphic_coproc.native` (taken once: the buffers never move).
    ``Emulator`` keeps numpy for a layer whose buffers the kernels cannot take (``_Pointers.ok`` False)."""

    def __init__(self, layer: _Layer) -> None:
        h = layer.h
        self.double = h.dtype == np.float64
        ok = h.dtype in (np.float32, np.float64) and layer.thr_row is not None and layer.integer
        self.h = native.address(h)
        self.fired = native.address(layer.fired)
        self.spikes = native.address(layer.spikes)
        self.thr = native.address(layer.thr_row) if layer.thr_row is not None else 0
        self.cur = native.address(layer.cur) if layer.cur is not None else 0
        self.acc = native.address(layer.acc) if layer.acc is not None else 0
        self.wt = native.address(layer.wt) if layer.wt is not None else None
        self.wq = native.address(layer.wq_t) if layer.wq_t is not None else None
        self.tmp_array = np.zeros(layer.n + (layer.n + 1) // 2, np.int32)  # one step's int32 sums, int16 runs
        self.tmp = native.address(self.tmp_array)
        # the recurrence's counters per time step (spikes, nonzero membranes): _account reads them
        self.nspk_array = np.zeros(layer.spikes.shape[0], np.int64)
        self.nact_array = np.zeros(layer.spikes.shape[0], np.int64)
        self.nspk = native.address(self.nspk_array)
        self.nact = native.address(self.nact_array)
        self.counted = False  # the native recurrence filled the counters for the RL step in progress
        self.wq_scale = layer.wq_scale
        bias = self.bias_array = np.asarray(layer.bias)  # held here: the kernel reads it by address
        bias_ok = bias.dtype == h.dtype and bias.shape == (layer.n,) and bias.flags.c_contiguous
        self.bias = native.address(bias) if bias_ok else 0
        self.beta = float(layer.beta)
        self.maxv = float(MEMBRANE_MAX)
        self.ok = ok and bias_ok


class Emulator:
    """Runs one image's network an RL step at a time, with the SLeaky carry and episode reset.

    ``network`` is a :class:`SpikingActorSpec` (float32 image) or :class:`QuantisedNetwork` (int8).
    ``profile`` prices each inference (default: :func:`~neuromorphic_coproc.profiles.default_profile`);
    the network must fit it. ``near_threshold_eps`` (float32 images) counts membranes with
    ``|H − V_th| < eps``, the ones whose spike may differ from the torch twin's by float rounding.
    ``accumulation`` picks how the host forms the spike-driven currents (module docstring).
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
        self._carry = network.neuron is NeuronKind.SLEAKY
        self._rate = network.readout is Readout.RATE
        self._layers: list[_Layer] = []
        self._first = True
        self._mem_row = 0  # the row of each layer's h holding the membranes membranes() shows
        self._last_k = 0  # the time steps the last RL step ran (spike_trains())
        if isinstance(network, QuantisedNetwork):
            self._prepare_int(network)
        else:
            self._prepare_float(network)
        self._updates_per_step = int(sum(network.hidden))
        # one gather buffer for every layer: layer l+1's gathered rows overwrite layer l's, already used
        sizes = [layer.fan_in * layer.n for layer in self._layers[1:]]
        self._gather = np.zeros(max(sizes, default=0), np.float32)
        # int8, AUTO: the spike rows summed in C (neuromorphic_coproc.native; same sums, exact integers), else numpy
        self._native = (native.library() if self.quant is Quantisation.INT8 and accumulation is Accumulation.AUTO
                        else None)
        if self._native is not None:
            ptrs = [_Pointers(layer) for layer in self._layers]
            if all(q.ok for q in ptrs) and all(q.wq is not None and layer.cur is not None
                                               for q, layer in zip(ptrs[1:], self._layers[1:])):
                for q, layer in zip(ptrs, self._layers):
                    layer.ptr = q
            else:
                self._native = None  # a layout the kernels do not take: numpy throughout
        # layer 1's held current in C too (native.layer1), into one buffer the recurrence reads by address
        self._l1: tuple[int, int, int, int, np.ndarray, int] | None = None
        if self._native is not None:
            l0 = self._layers[0]
            w = l0.w
            assert l0.ptr is not None  # set above (native kept: every layer's bias already checked and addressed)
            if w is not None and w.dtype == np.float64 and w.flags.c_contiguous:
                held = np.zeros(l0.n, l0.h.dtype)
                self._xs = np.zeros(l0.fan_in, np.float32)
                self._l1 = (native.address(w), native.address(self._xs), l0.ptr.bias,
                            native.address(held), held, l0.n)

    # ------------------------------------------------------------------ preparation
    def _prepare_float(self, spec: SpikingActorSpec) -> None:
        t_max = spec.T
        for i, layer in enumerate(spec.layers):
            beta = np.float32(layer.beta_clamped)
            self._layers.append(
                _Layer(
                    np.ascontiguousarray(layer.weight, np.float32),
                    np.asarray(layer.bias, np.float32),
                    np.full(layer.out_features, layer.threshold, np.float32),  # a vector compares faster
                    beta,
                    bool(beta != 1.0),
                    np.float32,
                    t_max,
                    first=i == 0,
                )
            )
        self._mean_w = np.ascontiguousarray(spec.mean_weight, np.float32)
        self._mean_b = np.asarray(spec.mean_bias, np.float32)
        self._mean_scale = None

    def _prepare_int(self, net: QuantisedNetwork) -> None:
        t_max = net.T
        for i, q in enumerate(net.layers):
            # Membrane dtype: float32 carries every 24-bit integer exactly, and with βq = 4096 (no decay)
            # and no possible saturation every membrane stays below 2^23; decay products need float64.
            dtype = np.float32 if (q.beta_q == BETA_ONE and not q.may_saturate) else np.float64
            post = 1.0
            if i == 0:
                w = q.weight_q.astype(np.float64)  # int8 × int16 products, exact in float64
            else:
                w = q.weight_q.astype(np.float32)
                row_sum = int(np.abs(q.weight_q.astype(np.int64)).sum(axis=1).max(initial=0))
                if row_sum << q.frac_bits < FLOAT32_EXACT:
                    w = w * np.float32(2**q.frac_bits)  # exact: every partial sum is an integer below 2^24
                else:
                    post = float(2**q.frac_bits)
            layer = _Layer(
                w,
                q.bias_q.astype(dtype),
                q.threshold_q.astype(dtype),
                q.beta_q / BETA_ONE,
                q.beta_q != BETA_ONE,
                dtype,
                t_max,
                first=i == 0,
                integer=True,
                post_scale=post,
                clip=q.may_saturate,
            )
            if i > 0:  # the int8 weights themselves, for the native sum (wt = wq_t · wq_scale exactly)
                layer.wq_t = np.ascontiguousarray(q.weight_q.T, np.int8)
                layer.wq_scale = float(2**q.frac_bits) if post == 1.0 else 1.0
            self._layers.append(layer)
        self._mean_w = net.mean.weight_q.astype(np.float32)
        self._mean_b = net.mean.bias
        self._mean_scale = net.mean.weight_scale
        self._input_scale = 2.0**net.input_exp
        self._l1_shift = 2.0 ** (net.layers[0].frac_bits - net.input_exp)
        if self._l1_shift >= 1.0:  # a left shift: folded into the weights (powers of two, exact in float64)
            first = self._layers[0]
            assert first.w is not None
            first.w = first.w * self._l1_shift

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Episode reset: membranes to 0; the next RL step is an episode's first (SLeaky: T time steps)."""
        for layer in self._layers:
            layer.h[0] = 0
        self._mem_row = 0
        self._first = True

    @property
    def first_step(self) -> bool:
        """Whether the next RL step is the first of an episode (SLeaky runs T time steps on it)."""
        return self._first

    def membranes(self) -> tuple[np.ndarray, ...]:
        """Copies of the membranes: SLeaky the carried ones (negatives cleared), Leaky those at the end of
        the last RL step (they are zeroed before the next). float32 values; int8 images integer-valued."""
        return tuple(layer.h[self._mem_row].copy() for layer in self._layers)

    def spike_trains(self) -> tuple[np.ndarray, ...]:
        """Copies of the last RL step's spikes, one (K, n) bool array per layer (K the time steps it ran, up to
        an early exit): what a second implementation of the network is compared against (docs/nir.md)."""
        return tuple(layer.fired[1 : self._last_k + 1].copy() for layer in self._layers)

    # ------------------------------------------------------------------ one RL step
    def step(self, obs: Any) -> InferenceResult:
        """Run one RL step on ``obs``. A bad observation raises ObservationError and changes nothing.

        Arithmetic is IEEE's, as the chip's: a float32 image whose products overflow gets ±inf and NaN in its
        currents, membranes or action, silently (no numpy warning, which ``-W error`` would turn into an
        exception out of the inference); judging such an action is the caller's (the firmware stops on it).
        """
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._step(obs)

    def _step(self, obs: Any) -> InferenceResult:
        net = self.network
        x = check_observation(obs, net.obs_dim)  # before any state is touched
        x = (x - net.obs_offset) * net.obs_scale
        first = self._first
        k = net.time_steps(first)  # the bound: T on an episode's first RL step, else tau
        rule = None if first else net.early_exit
        int_mode = self.quant is Quantisation.INT8
        sat_in = sat_mem = 0
        l0 = self._layers[0]
        if int_mode:
            cur, sat_in, sat_mem = self._layer1_int(x)
        else:
            cur = l0.w @ x + l0.bias  # the same at every time step (direct encoding)
        sat_rows: list[np.ndarray] = []  # per layer after the first: saturations at each time step
        last = len(self._layers) - 1
        for li, layer in enumerate(self._layers):
            sat_rows.append(self._recur(layer, cur, li == 0, k))
            if li < last:
                cur, sat = self._currents(self._layers[li + 1], layer, k, int_mode)
                sat_rows.append(sat)
        # The early exit: every layer ran the bound's k time steps; a layer takes nothing from later time steps
        # or later layers, so time steps 1..e are exactly what a chip that stopped at e computed. Counters,
        # carry, cost and action are those of e; the host's work after e is discarded (module docstring).
        e = k if rule is None else exit_time_step(self._decoded_steps(k), rule, k)
        eps = self.near_threshold_eps
        near = 0
        counts: list[list[int]] = []
        active: list[int] = []
        for layer in self._layers:
            n_spikes, n_active = self._account(layer, e)
            counts.append(n_spikes)
            active.append(n_active)
            if eps is not None:
                near += int(np.count_nonzero(np.abs(layer.h[1 : e + 1] - layer.thr) < eps))
        sat_mem += sum(int(r[:e].sum()) for r in sat_rows if r is not None)
        k = self._last_k = e
        # every operand is float32, so are mean and action (no conversion copies)
        if self._rate:  # the spike counts c_L over the K steps, exact integers
            mean = self._decode_mean(np.add.reduce(self._layers[-1].spikes[:k], axis=0), np.float32(k))
        else:
            mean = self._decode_mean(self._layers[-1].spikes[k - 1])
        action = np.tanh(mean) * net.action_scale + net.action_bias
        self._first = False
        self._mem_row = 0 if self._carry else k
        per_layer = [sum(c) for c in counts]
        # with an early exit the decoder is read at every time step (to test the rule), else at the last one;
        # RATE counts (or sums) every last-layer spike of the RL step
        decoder_spikes = per_layer[-1] if rule is not None or self._rate else counts[-1][-1]
        est = self.cost_model.estimate(per_layer, active, k, decoder_spikes)
        counters = InferenceCounters(
            time_steps=k,
            spikes=tuple(zip(*counts)),
            active_updates=tuple(active),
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
        # x' · 2^e is exact in float32 (a power of two; an overflow to ±inf saturates like the huge value)
        xs = np.rint(x * self._input_scale)
        sat_in = 0
        if np.abs(xs).max() > INPUT_QMAX:
            sat_in = int(np.count_nonzero(np.abs(xs) > INPUT_QMAX))
            np.clip(xs, -INPUT_QMAX, INPUT_QMAX, out=xs)
        shift = self._l1_shift
        l1 = self._l1
        if l1 is not None and xs.dtype == np.float32:  # the same operations in one C call (native.layer1)
            w_at, xs_at, bias_at, held_at, held, n = l1
            self._xs[...] = xs
            sat = native.layer1(self._native, held.dtype == np.float64, w_at, xs_at, n, l0.fan_in, shift, bias_at,
                                l0.clip, float(MEMBRANE_MAX), held_at)
            return held, sat_in, int(sat)
        i1 = l0.w @ xs  # exact integers in float64 (a left shift by F − e already in the weights)
        if shift < 1.0:
            i1 = np.floor(i1 * shift + 0.5)  # (acc + 2^(k-1)) >> k
        i1 += l0.bias
        sat = 0
        if l0.clip:
            sat = int(np.count_nonzero(np.abs(i1) > MEMBRANE_MAX))
            np.clip(i1, -MEMBRANE_MAX, MEMBRANE_MAX, out=i1)
        return i1.astype(l0.h.dtype), sat_in, sat

    def _decoded_steps(self, k: int) -> np.ndarray:
        """u[t] = tanh(mean[t]) for t = 1..k (k, act) float32: the mean decoder at every time step, of s_L[t]
        (LAST) or of the running rate (RATE: the counts over 1..t, divided by t as at the end of an RL step)."""
        spikes = self._layers[-1].spikes[:k]
        if self._rate:  # c_L[t]: exact integers in float32, divided by t
            mean = self._decode_mean(np.cumsum(spikes, axis=0), np.arange(1, k + 1, dtype=np.float32)[:, None])
        else:
            mean = self._decode_mean(spikes)
        return np.tanh(mean.astype(np.float32))

    def _decode_mean(self, x: np.ndarray, steps: np.ndarray | np.float32 | None = None) -> np.ndarray:
        """The mean decoder of ``x`` [..., n_L] (spikes, or RATE's counts divided by ``steps``): float32
        ``W_μ·(x/steps) + b_μ``; int8 ``fl(s_μ·(Wq_μ·x))/steps + b_μ`` (module docstring)."""
        if self._mean_scale is None:
            return (x if steps is None else x / steps) @ self._mean_w.T + self._mean_b
        y = (x @ self._mean_w.T) * self._mean_scale
        return (y if steps is None else y / steps) + self._mean_b

    def _account(self, layer: _Layer, e: int) -> tuple[list[int], int]:
        """A layer's counts over time steps 1..e (spikes per step, active updates) and the SLeaky carry H[e]."""
        p = layer.ptr
        if p is not None and p.counted:  # the native recurrence counted them as it went (the same integers)
            counts = p.nspk_array[:e].tolist()
            n_active = sum(p.nact_array[:e].tolist())  # a few ints: a Python sum, not numpy's reduction machinery
        else:
            counts = (layer.spikes[:e] @ layer.ones).astype(np.int64).tolist()  # exact: integers below 2^24
            n_active = int(np.count_nonzero(layer.h[1 : e + 1]))
        if self._carry:
            np.maximum(layer.h[e], 0, out=layer.h[0])  # SLeaky continue: clear negatives, carry to the next RL step
        return counts, n_active

    def _recur(self, layer: _Layer, cur: np.ndarray, const: bool, k: int) -> np.ndarray | None:
        """K time steps of one layer: H[t] = β·(1 − R[t])·H[t−1] + I[t], R[t] = [H[t−1] > V_th].

        Fills ``layer.h[1:k+1]``, ``layer.fired[1:k+1]`` and ``layer.spikes[:k]`` and returns the saturated
        membranes at each time step (int8 layers marked may_saturate; None for the others); the counts and
        the carry are :meth:`_account`'s. ``const``: ``cur`` is one (n,) current held
        over the K steps (layer 1); else the currents are the layer's own (K, n) buffer, read by row.

        A reset neuron's new membrane is its input current alone: ``β·0 + I = I`` exactly (float32 and
        integer alike, for finite membranes), so the reset overwrites those entries with I after the update.
        """
        p = layer.ptr
        if self._native is not None and p is not None and cur.dtype == layer.h.dtype:
            # layer 1's held current is a new (n,) array each RL step; a later layer's is its own cur[:k]
            l1 = self._l1
            if not const:
                at = p.cur
            elif l1 is not None and cur is l1[4]:  # native.layer1's buffer: its address is known
                at = l1[3]
            else:
                at = native.address(np.ascontiguousarray(cur))
            sat_k = np.zeros(k, np.int64) if layer.clip else None
            native.recur(self._native, p.double, p.h, p.fired, p.spikes, at, not const, p.thr, layer.n, k, p.beta,
                         layer.decay, self._carry, p.maxv, None if sat_k is None else native.address(sat_k),
                         p.nspk, p.nact)
            p.counted = True
            return sat_k
        if p is not None:
            p.counted = False
        h, fired, thr, beta = layer.h_rows, layer.fired_rows, layer.thr, layer.beta
        cur_rows = layer.cur_rows  # the rows of cur when it is this layer's (K, n) buffer
        carry = self._carry
        if carry:
            np.greater(h[0], thr, out=fired[0])  # R from the stored membrane
        # Leaky: h[0] stays 0 (written only by reset), and a zero membrane needs no reset
        decay, rounding, clip = layer.decay, layer.integer, layer.clip
        sat = np.zeros(k, np.int64) if clip else None
        add, greater, putmask = np.add, np.greater, np.putmask
        # the ufuncs take their output positionally here: this loop is most of the host's Python calls
        for t in range(k):
            ht = h[t + 1]
            c = cur if const else cur_rows[t]
            if decay:
                np.multiply(h[t], beta, ht)  # float: clamp(β)·H; int8: H·βq/4096 (exact) …
                if rounding:
                    add(ht, 0.5, ht)  # … + 1/2, floor  ==  (βq·H + 2048) >> 12
                    np.floor(ht, ht)
                add(ht, c, ht)
            else:
                add(h[t], c, ht)
            if carry or t:
                putmask(ht, fired[t], c)  # zero reset: (1 − R)·H contributes nothing
            if clip:
                sat[t] = np.count_nonzero(np.abs(ht) > MEMBRANE_MAX)
                np.clip(ht, -MEMBRANE_MAX, MEMBRANE_MAX, out=ht)
            greater(ht, thr, fired[t + 1])
        np.copyto(layer.spikes[:k], layer.fired[1 : k + 1])  # 0/1 float32: the next layer's product takes it
        return sat

    def _currents(self, nxt: _Layer, prev: _Layer, k: int, int_mode: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The next layer's input currents (K, n) from ``prev``'s spike train (module docstring), and the
        saturated currents at each time step (int8 layers marked may_saturate; else None)."""
        spikes = prev.spikes[:k]
        acc = nxt.acc[:k]
        wt = nxt.wt
        assert wt is not None
        mode = self.accumulation
        if self._native is not None:
            # int8: the rows of the neurons that fired summed in C (exact integers), post-scale and bias added there
            q = nxt.ptr
            native.spike_currents(self._native, q.double, prev.ptr.fired + prev.n, k, prev.n, q.wq, nxt.n, q.wq_scale,
                                  nxt.post_scale, q.bias, q.cur, q.tmp)
            cur = nxt.cur[:k]
            sat = None
            if nxt.clip:
                sat = np.count_nonzero(np.abs(cur) > MEMBRANE_MAX, axis=1)
                np.clip(cur, -MEMBRANE_MAX, MEMBRANE_MAX, out=cur)
            return cur, sat
        else:
            idx = None
            if mode is not Accumulation.DENSE:
                idx = np.flatnonzero(np.logical_or.reduce(prev.fired[1 : k + 1], axis=0))
                if mode is Accumulation.AUTO and idx.size > ACTIVE_CROSSOVER * prev.n:
                    idx = None
            if idx is None:
                self._product(spikes, wt, acc)
            elif idx.size == 0:
                acc[...] = 0
            else:
                rows = self._gather[: idx.size * nxt.n].reshape(idx.size, nxt.n)
                np.take(wt, idx, axis=0, out=rows, mode="clip")  # indices are valid; 'clip' skips a buffered copy
                self._product(np.take(spikes, idx, axis=1), rows, acc)  # Σ over the active rows of Wᵀ
        if not int_mode:
            np.add(acc, nxt.bias, out=acc)
            return acc, None
        if nxt.post_scale != 1.0:
            acc *= np.float32(nxt.post_scale)  # a power of two: exact
        assert nxt.cur is not None
        cur = nxt.cur[:k]
        np.add(acc, nxt.bias, out=cur)  # exact integers (float32 only where no sum can reach 2^23)
        sat = None
        if nxt.clip:
            sat = np.count_nonzero(np.abs(cur) > MEMBRANE_MAX, axis=1)
            np.clip(cur, -MEMBRANE_MAX, MEMBRANE_MAX, out=cur)
        return cur, sat

    def _product(self, s: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
        """``out = s · rows`` for (K, m) · (m, n), in pieces of at most :data:`GEMM_PIECE_MNK` K·m·n.

        OpenBLAS multiplies small matrices (M·N·K ≤ 10^6) with a kernel that skips packing; above that its
        packing path is about twice as slow per row at K = 6 (measured: 6×320 @ 320×512 27 µs, 6×330 @
        330×512 56 µs), so a long product is split along m into equal pieces and summed.
        """
        k, m = s.shape
        pieces = -(-(k * m * out.shape[1]) // GEMM_PIECE_MNK)
        if pieces <= 1:
            np.matmul(s, rows, out=out)
            return
        size = -(-m // pieces)
        np.matmul(s[:, :size], rows[:size], out=out)
        for j in range(size, m, size):
            out += s[:, j : j + size] @ rows[j : j + size]
