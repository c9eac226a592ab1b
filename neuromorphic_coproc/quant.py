"""int8 quantisation of a spiking actor, with integer membranes and fixed-point β and thresholds.

Number formats (all integers signed two's complement unless noted; "unit" is the value of one LSB)
---------------------------------------------------------------------------------------------------
=========================  =========  ==================================================================
quantity                   format     meaning
=========================  =========  ==================================================================
weight ``Wq``              int8       ``Wq = clip(rint(W / s), −127, 127)``, ``s = max|W| / 127``
                                      per layer (``per_channel=False``) or per output neuron (True);
                                      −128 is never used, so the range is symmetric. ``rint`` rounds
                                      half to even. An all-zero layer / row gets ``s = 1``.
weight scale ``s``         float32    per layer (all rows equal) or per output neuron
observation ``xq``         int16      ``xq = clip(rint(x' · 2^e), −32767, 32767)``, ``e`` = the image's
                                      ``input_exp`` (power-of-two input scale ``2^−e``), chosen at
                                      export so that ``32767 · 2^−e ≥ input_range``; values beyond
                                      saturate (and are counted)
membrane ``H``             int24      unit ``u_j = s_j · 2^−F`` (F = the layer's ``frac_bits``, 0..8);
                                      saturates at ±(2^23 − 1), never wraps
bias ``bq``                int24      ``bq = rint(b / u)``
threshold ``θq``           int24      ``θq = rint(V_th / u)``; spike iff ``H > θq`` (strict)
decay ``βq``               u13 Q12    ``βq = rint(clamp(β, 0, 1) · 4096)`` ∈ [0, 4096]: a 12-bit
                                      fraction (Loihi's decay resolution) plus the exact value 1.0
decoder weight             int8       as the hidden weights (per decoder or per action channel)
decoder output             float32    LAST: ``mean = s_μ · (Wq_μ · s_L[K]) + b_μ`` — an exact integer
                                      spike sum, scaled by the ARM controller's FPU; b_μ stays float32.
                                      RATE: ``mean = (s_μ · (Wq_μ · c_L)) / K + b_μ`` with ``c_L =
                                      Σ_{t≤K} s_L[t]`` the integer spike counts (0..K per neuron); in this
                                      order, each operation one float32 rounding (below)
=========================  =========  ==================================================================

Decoder of ``Readout.RATE``. The device counts each last-layer neuron's spikes over the RL step (integers,
0..K) and forms ``acc = Wq_μ · c_L`` once, an exact integer with ``|acc| ≤ 127 · K · fan_in < 2^24``
(checked at export for K = T: "decoder fan-in … too large for exact spike sums"). The FPU then computes
``fl(fl(fl(s_μ · acc) / K) + b_μ)``: scale as for LAST, one correctly rounded division by the integer K (not
a multiplication by a rounded 1/K), then the bias. LAST is the same formula over the final time step alone
(counts s_L[K], divisor 1: exact, so not applied). At an early exit's step t the divisor is t (``mean[t]``
of ``c_L`` over 1..t; there the device keeps the running integer sum ``Σ_{t'≤t} Wq_μ · s_L[t']``, the same
integer).

Integer dynamics of one time step of hidden layer l (all integer operations)::

    acc     = Wq_l · s_{l-1}[t]                       hidden layers: spikes are 0/1, |acc| ≤ 127·fan_in
    I       = sat24((acc << F) + bq)                  exact (never saturates unless may_saturate)
    layer 1 (computed once per RL step; the input is constant over the K time steps):
    acc1    = Wq_1 · xq                               int8 × int16 products, summed exactly
    I1      = (acc1 << (F − e))  if F ≥ e  else  (acc1 + 2^(k−1)) >> k   with k = e − F (round half up)
    I1      = sat24(I1 + bq)
    H       = H · [not R]                             zero reset from the stored membrane
    H       = (βq · H + 2048) >> 12                   decay: round to nearest, ties toward +∞
                                                      (arithmetic shift = floor); exact for βq = 4096
    H       = sat24(H + I)
    s       = [H > θq]

``sat24(v) = clip(v, −(2^23 − 1), 2^23 − 1)``.

Choice of F (documented bound, checked at export): with ``I_max`` the largest |I| any neuron of the layer
can receive, the membrane stays in ``[−K·I_max, max(θq, 0) + I_max]`` (decay never increases |H|, a
neuron above threshold is reset before it integrates again, each RL step starts at 0 or at a membrane
with negatives cleared, and K ≤ T). F is the largest value in 0..8 with ``max(θq⁺ + I_max, T·I_max) ≤
2^23 − 1``, so saturation cannot occur. If even F = 0 does not satisfy it the layer is marked
``may_saturate`` and the emulator clips and counts saturations for it.

Layer 1 on the device: the observation enters as int16 graded input once per RL step (obs_dim × n_1
input operations); the resulting current is held for the RL step's K time steps like a per-neuron bias
current. (On Loihi the embedded cores can rewrite compartment biases between time steps.)

Exact integers in float BLAS: spike sums ``|acc| ≤ 127 · fan_in < 2^24`` are exact in float32 and layer 1's
``|acc1| ≤ 127 · 32767 · obs_dim`` is exact in float64, so the emulator carries these integers in float
arrays for speed; :class:`IntegerReference` is the pure-integer (int64) definition it is tested against.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from neuromorphic_coproc.errors import QuantisationError, SpecError
from neuromorphic_coproc.network import (
    ActorHeader,
    NeuronKind,
    Readout,
    SpikingActorSpec,
    check_action_scale,
    check_observation,
    squash_log_std,
)

WEIGHT_BITS: int = 8
WEIGHT_QMAX: int = 127
INPUT_BITS: int = 16
INPUT_QMAX: int = 32767
MEMBRANE_BITS: int = 24
MEMBRANE_MAX: int = 2 ** (MEMBRANE_BITS - 1) - 1
BETA_FRAC_BITS: int = 12
BETA_ONE: int = 1 << BETA_FRAC_BITS
MAX_FRAC_BITS: int = 8
DEFAULT_INPUT_RANGE: float = 16.0
"""Input range assumed when no calibration observations are given: normalised observations of a few units."""
FLOAT32_EXACT: int = 1 << 24


class Quantisation(enum.Enum):
    """Weight format of an image."""

    FLOAT32 = "float32"
    INT8 = "int8"


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class QuantisedLayer:
    """One int8 hidden layer (formats in the module docstring). Arrays are read-only."""

    weight_q: npt.NDArray[np.int8]
    weight_scale: npt.NDArray[np.float32]
    frac_bits: int
    bias_q: npt.NDArray[np.int32]
    threshold_q: npt.NDArray[np.int32]
    beta_q: int
    may_saturate: bool

    def __post_init__(self) -> None:
        out, _ = self.weight_q.shape
        for name, dtype in (("weight_scale", np.float32), ("bias_q", np.int32), ("threshold_q", np.int32)):
            arr = getattr(self, name)
            if arr.shape != (out,) or arr.dtype != dtype:
                raise SpecError(f"{name} must be {np.dtype(dtype).name} of shape ({out},), got {arr.dtype} {arr.shape}")
        if self.weight_q.dtype != np.int8:
            raise SpecError("weight_q must be int8")
        if not 0 <= self.beta_q <= BETA_ONE:
            raise SpecError(f"beta_q must lie in [0, {BETA_ONE}], got {self.beta_q}")
        if not 0 <= self.frac_bits <= MAX_FRAC_BITS:
            raise SpecError(f"frac_bits must lie in [0, {MAX_FRAC_BITS}], got {self.frac_bits}")
        if np.any(self.weight_q == -128):
            raise SpecError("weight_q uses -128; the symmetric range is [-127, 127]")
        if not (np.all(np.isfinite(self.weight_scale)) and np.all(self.weight_scale > 0)):
            raise SpecError("weight_scale must be positive and finite")
        for name in ("bias_q", "threshold_q"):
            if np.any(np.abs(getattr(self, name).astype(np.int64)) > MEMBRANE_MAX):
                raise SpecError(f"{name} exceeds the 24-bit membrane range")
        for name in ("weight_q", "weight_scale", "bias_q", "threshold_q"):
            object.__setattr__(self, name, _ro(getattr(self, name)))

    @property
    def unit(self) -> npt.NDArray[np.float64]:
        """Real value of one membrane LSB per neuron: ``u = s · 2^−F``."""
        return self.weight_scale.astype(np.float64) * 2.0**-self.frac_bits


def decoder_sum_too_large(fan_in: int, T: int, readout: Readout) -> str | None:
    """Why a decoder's integer sum ``Wq·c`` would not be exact in float32 (None when it is): its inputs reach
    1 (LAST: spikes) or T (RATE: spike counts), so ``127 · fan_in · that`` must stay below 2^24."""
    most = T if readout is Readout.RATE else 1
    if WEIGHT_QMAX * fan_in * most < FLOAT32_EXACT:
        return None
    per = f" × {most} time steps (readout {readout.value})" if most > 1 else ""
    return f"decoder fan-in {fan_in}{per} too large for exact spike sums"


@dataclass(frozen=True, eq=False)
class QuantisedDecoder:
    """An int8 decoder: ``y = weight_scale · (weight_q · s) + bias`` (float32 output) for LAST, and for
    RATE ``y = (weight_scale · (weight_q · c)) / K + bias`` from the spike counts ``c`` over K time steps."""

    weight_q: npt.NDArray[np.int8]
    weight_scale: npt.NDArray[np.float32]
    bias: npt.NDArray[np.float32]

    def __post_init__(self) -> None:
        act, _ = self.weight_q.shape
        if self.weight_q.dtype != np.int8 or np.any(self.weight_q == -128):
            raise SpecError("decoder weight_q must be int8 in [-127, 127]")
        for name in ("weight_scale", "bias"):
            arr = getattr(self, name)
            if arr.shape != (act,) or arr.dtype != np.float32 or not np.all(np.isfinite(arr)):
                raise SpecError(f"decoder {name} must be finite float32 of shape ({act},)")
        if not np.all(self.weight_scale > 0):
            raise SpecError("decoder weight_scale must be positive")
        for name in ("weight_q", "weight_scale", "bias"):
            object.__setattr__(self, name, _ro(getattr(self, name)))

    def decode(self, spikes: np.ndarray, steps: int | None = None) -> npt.NDArray[np.float32]:
        """``weight_scale · (weight_q · spikes) + bias`` with the spike sum exact (float32 result); with
        ``steps`` K, ``spikes`` are the counts over K time steps and the scaled sum is divided by K first
        (RATE, module docstring)."""
        acc = self.weight_q.astype(np.float32) @ spikes.astype(np.float32)
        y = self.weight_scale * acc
        if steps is not None:
            y = y / np.float32(steps)
        return (y + self.bias).astype(np.float32)


@dataclass(frozen=True, eq=False, kw_only=True)
class QuantisedNetwork(ActorHeader):
    """An int8 spiking actor: the integer counterpart of :class:`SpikingActorSpec`, with the same
    :class:`~neuromorphic_coproc.network.ActorHeader`.

    ``betas`` and ``thresholds`` keep the float values the integers were derived from (for reports);
    the device uses only the integer fields.
    """

    input_exp: int
    per_channel: bool
    layers: tuple[QuantisedLayer, ...]
    mean: QuantisedDecoder
    log_std: QuantisedDecoder
    action_scale: npt.NDArray[np.float32]
    action_bias: npt.NDArray[np.float32]
    obs_offset: npt.NDArray[np.float32]
    obs_scale: npt.NDArray[np.float32]
    betas: tuple[float, ...]
    thresholds: tuple[float, ...]
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not INPUT_EXP_RANGE[0] <= self.input_exp <= INPUT_EXP_RANGE[1]:
            raise SpecError(f"input_exp {self.input_exp} outside [{INPUT_EXP_RANGE[0]}, {INPUT_EXP_RANGE[1]}]")
        if len(self.layers) != len(self.hidden) or len(self.betas) != len(self.hidden):
            raise SpecError("one quantised layer, beta and threshold per hidden size")
        fan_in = self.obs_dim
        for i, (layer, size) in enumerate(zip(self.layers, self.hidden)):
            if layer.weight_q.shape != (size, fan_in):
                raise SpecError(f"layer {i} weight has shape {layer.weight_q.shape}, expected {(size, fan_in)}")
            fan_in = size
        for name, dec in (("mean", self.mean), ("log_std", self.log_std)):
            if dec.weight_q.shape != (self.act_dim, fan_in):
                raise SpecError(f"{name} decoder has shape {dec.weight_q.shape}, expected {(self.act_dim, fan_in)}")
        if (why := decoder_sum_too_large(fan_in, self.T, self.readout)) is not None:
            raise SpecError(why)
        for name, n in (("action_scale", self.act_dim), ("action_bias", self.act_dim), ("obs_offset", self.obs_dim), ("obs_scale", self.obs_dim)):
            arr = getattr(self, name)
            if arr.shape != (n,) or arr.dtype != np.float32 or not np.all(np.isfinite(arr)):
                raise SpecError(f"{name} must be finite float32 of shape ({n},)")
            object.__setattr__(self, name, _ro(arr))
        check_action_scale(self.action_scale)

    @property
    def input_range(self) -> float:
        """Largest |x'| representable: ``32767 · 2^−input_exp``."""
        return INPUT_QMAX * 2.0**-self.input_exp

    def dequantised(self) -> SpikingActorSpec:
        """The float network these integers represent (weights ``Wq·s``, biases ``bq·u``; β and V_th as
        carried). Per-channel thresholds differ slightly per neuron after rounding; the carried float
        threshold is used."""
        from neuromorphic_coproc.network import HiddenLayer

        layers = tuple(
            HiddenLayer(
                weight=(q.weight_q.astype(np.float64) * q.weight_scale[:, None]).astype(np.float32),
                bias=(q.bias_q * q.unit).astype(np.float32),
                beta=beta,
                threshold=thr,
            )
            for q, beta, thr in zip(self.layers, self.betas, self.thresholds)
        )

        def dec(d: QuantisedDecoder) -> np.ndarray:
            return (d.weight_q.astype(np.float64) * d.weight_scale[:, None]).astype(np.float32)

        return SpikingActorSpec(
            **self.header_fields(),
            layers=layers,
            mean_weight=dec(self.mean),
            mean_bias=self.mean.bias,
            log_std_weight=dec(self.log_std),
            log_std_bias=self.log_std.bias,
            action_scale=self.action_scale,
            action_bias=self.action_bias,
            obs_offset=self.obs_offset,
            obs_scale=self.obs_scale,
            metadata=dict(self.metadata),
        )


# ---------------------------------------------------------------------------------------------- quantise
def _weight_scales(w: np.ndarray, per_channel: bool) -> npt.NDArray[np.float32]:
    absmax = np.abs(w.astype(np.float64)).max(axis=1) if per_channel else np.full(w.shape[0], np.abs(w).max())
    scale = (absmax / WEIGHT_QMAX).astype(np.float32)
    scale[~(scale > 0)] = np.float32(1.0)
    return scale


def _quantise_weights(w: np.ndarray, scale: np.ndarray) -> npt.NDArray[np.int8]:
    q = np.rint(w.astype(np.float64) / scale.astype(np.float64)[:, None])
    return np.clip(q, -WEIGHT_QMAX, WEIGHT_QMAX).astype(np.int8)


#: The input scale's exponents an image holds: 2^−e for e in this range (``QuantisedNetwork.input_exp``).
INPUT_EXP_RANGE = (-32, 32)


def input_exponent(input_range: float) -> int:
    """Largest e with ``32767 · 2^−e ≥ input_range`` (so the range is covered without saturation), kept within
    :data:`INPUT_EXP_RANGE`: a range beyond ``32767 · 2^32`` cannot be covered and is refused."""
    if not (math.isfinite(input_range) and input_range > 0):
        raise QuantisationError(f"input range must be positive and finite, got {input_range}")
    lo, hi = INPUT_EXP_RANGE
    e = int(math.floor(math.log2(INPUT_QMAX / input_range)))
    if e < lo:
        raise QuantisationError(f"input range {input_range:g} is beyond the {INPUT_QMAX * 2.0**-lo:g} an int8 image's "
                                "input scale covers; check the calibration observations or --input-range")
    return min(e, hi)


def calibration_array(calibration: npt.ArrayLike, obs_dim: int) -> npt.NDArray[np.float32]:
    """``calibration`` as float32 observations of shape (N ≥ 1, ``obs_dim``), every entry a finite real number;
    else :class:`QuantisationError` naming what is wrong (the shape is not reshaped: rows of another width would
    be read as the wrong observations)."""
    arr = np.asarray(calibration)
    if arr.dtype.kind not in "iuf":
        raise QuantisationError(f"calibration observations are {arr.dtype} values; give real numbers (float32)")
    if arr.ndim != 2 or arr.shape[1] != obs_dim or arr.shape[0] < 1:
        raise QuantisationError(f"calibration observations have shape {arr.shape}; expected (N, {obs_dim}) with N ≥ 1")
    with np.errstate(over="ignore"):  # beyond float32 becomes inf, refused below
        obs = arr.astype(np.float32)
    bad = ~np.isfinite(obs)
    if bad.any():
        row = int(np.flatnonzero(bad.any(axis=1))[0])
        raise QuantisationError(f"calibration observations hold {int(bad.sum())} NaN or infinite entries (or values "
                                f"beyond float32), the first in row {row}; give finite observations")
    return obs


def quantise(
    spec: SpikingActorSpec,
    *,
    per_channel: bool = False,
    input_range: float | None = None,
    calibration: npt.ArrayLike | None = None,
) -> QuantisedNetwork:
    """Quantise ``spec`` to the int8 formats of the module docstring.

    The input scale comes from ``input_range`` if given, else from ``max |x'|`` over ``calibration``
    observations (shape (N, obs_dim), normalised here with the spec's offset and scale), else
    :data:`DEFAULT_INPUT_RANGE`. Raises :class:`QuantisationError` when a threshold or bias does not fit
    the 24-bit membrane even with F = 0, or when a fan-in is too large for exact float32 spike sums.
    """
    if input_range is None and calibration is not None:
        obs = calibration_array(calibration, spec.obs_dim)
        x = (obs - spec.obs_offset) * spec.obs_scale
        input_range = float(np.abs(x).max())
        if not input_range > 0:
            input_range = DEFAULT_INPUT_RANGE
    e = input_exponent(DEFAULT_INPUT_RANGE if input_range is None else float(input_range))
    layers = []
    for i, layer in enumerate(spec.layers):
        fan_in = layer.in_features
        if WEIGHT_QMAX * fan_in >= FLOAT32_EXACT:
            raise QuantisationError(f"layer {i}: fan-in {fan_in} too large for exact 24-bit spike sums")
        scale = _weight_scales(layer.weight, per_channel)
        wq = _quantise_weights(layer.weight, scale)
        s64 = scale.astype(np.float64)
        row_abs = np.abs(wq.astype(np.int64)).sum(axis=1).astype(np.float64)
        if i == 0:
            row_abs = row_abs * INPUT_QMAX * 2.0**-e  # |acc1 · 2^-e| bound, in weight units
        bias_units = np.abs(layer.bias.astype(np.float64)) / s64  # |b| in weight units (F = 0)
        thr_units = layer.threshold / s64
        chosen: int | None = None
        for f in range(MAX_FRAC_BITS, -1, -1):
            i_max = float(np.max(2.0**f * (row_abs + bias_units))) + 1.0
            thr_pos = float(np.max(np.maximum(np.rint(thr_units * 2.0**f), 0)))
            if max(thr_pos + i_max, spec.T * i_max) <= MEMBRANE_MAX:
                chosen = f
                break
        may_saturate = chosen is None
        f = 0 if chosen is None else chosen
        bias_q = np.rint(layer.bias.astype(np.float64) / s64 * 2.0**f)
        thr_q = np.rint(thr_units * 2.0**f)
        if np.any(np.abs(thr_q) > MEMBRANE_MAX) or np.any(np.abs(bias_q) > MEMBRANE_MAX):
            raise QuantisationError(
                f"layer {i}: threshold {layer.threshold} or a bias does not fit the 24-bit membrane at weight scale"
                f" {float(s64.min()):.3g}"
            )
        beta_q = int(np.rint(layer.beta_clamped * BETA_ONE))
        layers.append(
            QuantisedLayer(
                weight_q=wq,
                weight_scale=scale,
                frac_bits=f,
                bias_q=bias_q.astype(np.int32),
                threshold_q=thr_q.astype(np.int32),
                beta_q=beta_q,
                may_saturate=may_saturate,
            )
        )

    def dec(w: np.ndarray, b: np.ndarray) -> QuantisedDecoder:
        if (why := decoder_sum_too_large(w.shape[1], spec.T, spec.readout)) is not None:
            raise QuantisationError(why)
        scale = _weight_scales(w, per_channel)
        return QuantisedDecoder(weight_q=_quantise_weights(w, scale), weight_scale=scale, bias=np.asarray(b, np.float32))

    return QuantisedNetwork(
        **spec.header_fields(),
        input_exp=e,
        per_channel=per_channel,
        layers=tuple(layers),
        mean=dec(spec.mean_weight, spec.mean_bias),
        log_std=dec(spec.log_std_weight, spec.log_std_bias),
        action_scale=spec.action_scale,
        action_bias=spec.action_bias,
        obs_offset=spec.obs_offset,
        obs_scale=spec.obs_scale,
        betas=tuple(layer.beta for layer in spec.layers),
        thresholds=tuple(layer.threshold for layer in spec.layers),
        metadata=dict(spec.metadata),
    )


# ------------------------------------------------------------------------------- pure-integer reference
def quantise_input(x: np.ndarray, input_exp: int) -> tuple[npt.NDArray[np.int64], int]:
    """``xq = clip(rint(x · 2^e), −32767, 32767)`` as int64, and how many entries saturated."""
    v = np.rint(x.astype(np.float64) * 2.0**input_exp)
    n_sat = int(np.count_nonzero(np.abs(v) > INPUT_QMAX))
    return np.clip(v, -INPUT_QMAX, INPUT_QMAX).astype(np.int64), n_sat


def layer1_current(acc: npt.NDArray[np.int64], frac_bits: int, input_exp: int) -> npt.NDArray[np.int64]:
    """``acc · 2^(F − e)``: a left shift, or a right shift rounding half up (see module docstring)."""
    k = input_exp - frac_bits
    if k <= 0:
        return acc << (-k)
    return (acc + (1 << (k - 1))) >> k


def decay(h: npt.NDArray[np.int64], beta_q: int) -> npt.NDArray[np.int64]:
    """``(βq · H + 2048) >> 12``: round to nearest, ties toward +∞; identity for βq = 4096."""
    return (beta_q * h + (1 << (BETA_FRAC_BITS - 1))) >> BETA_FRAC_BITS


def sat24(v: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Saturate to the signed 24-bit membrane range ±(2^23 − 1)."""
    return np.clip(v, -MEMBRANE_MAX, MEMBRANE_MAX)


@dataclass(frozen=True, eq=False)
class IntegerStep:
    """One RL step of :class:`IntegerReference`."""

    action: npt.NDArray[np.float32]
    mean: npt.NDArray[np.float32]
    spikes: npt.NDArray[np.int64]  # (K, L)
    membranes: tuple[npt.NDArray[np.int64], ...]  # after the RL step, before the SLeaky carry
    active_updates: tuple[int, ...]  # per layer: updates over the K steps that left a non-zero membrane


class IntegerReference:
    """Pure int64 definition of the int8 dynamics (module docstring), written for clarity, not speed: the
    readout of the network's header and its early exit (the rule of :mod:`neuromorphic_coproc.network`,
    tested time step by time step on ``u[t] = tanh(mean[t])``) included."""

    def __init__(self, net: QuantisedNetwork) -> None:
        self.net = net
        self._mem = [np.zeros(h, np.int64) for h in net.hidden]
        self._first = True

    def reset(self) -> None:
        self._mem = [np.zeros(h, np.int64) for h in self.net.hidden]
        self._first = True

    def _decode(self, dec: QuantisedDecoder, s: np.ndarray, fired: np.ndarray, steps: int) -> npt.NDArray[np.float32]:
        """The decoder at time step ``steps``: of s_L[t] (LAST) or of the counts over 1..t (RATE)."""
        return dec.decode(fired, steps) if self.net.readout is Readout.RATE else dec.decode(s)

    def step(self, obs: Sequence[float] | np.ndarray) -> IntegerStep:
        net = self.net
        x = check_observation(obs, net.obs_dim)
        x = (x - net.obs_offset) * net.obs_scale
        xq, _ = quantise_input(x, net.input_exp)
        k = net.time_steps(self._first)
        rule = None if self._first else net.early_exit
        mem = [np.zeros(h, np.int64) for h in net.hidden] if net.neuron is NeuronKind.LEAKY else [m.copy() for m in self._mem]
        q1 = net.layers[0]
        i1 = sat24(layer1_current(q1.weight_q.astype(np.int64) @ xq, q1.frac_bits, net.input_exp) + q1.bias_q)
        spikes = np.zeros((k, len(net.layers)), np.int64)
        active = [0] * len(net.layers)
        s = np.zeros(net.hidden[-1], np.int64)
        fired = np.zeros(net.hidden[-1], np.int64)  # Σ_{t'≤t} s_L[t']: the counters RATE decodes
        prev_u, calm, ran = None, 0, k
        for t in range(k):
            cur = i1
            for li, q in enumerate(net.layers):
                thr = q.threshold_q.astype(np.int64)
                h = mem[li]
                h = np.where(h > thr, 0, h)
                h = decay(h, q.beta_q)
                h = sat24(h + cur)
                mem[li] = h
                active[li] += int(np.count_nonzero(h))
                s = (h > thr).astype(np.int64)
                spikes[t, li] = int(s.sum())
                if li + 1 < len(net.layers):
                    nq = net.layers[li + 1]
                    cur = sat24(((nq.weight_q.astype(np.int64) @ s) << nq.frac_bits) + nq.bias_q)
            fired += s
            if rule is not None:
                u = np.tanh(self._decode(net.mean, s, fired, t + 1))
                if prev_u is not None:
                    calm = calm + 1 if float(np.abs(u - prev_u).max()) < np.float32(rule.eps) else 0
                prev_u = u
                if calm >= rule.m:
                    ran = t + 1
                    spikes = spikes[:ran]
                    break
        mean = self._decode(net.mean, s, fired, ran)
        action = (np.tanh(mean) * net.action_scale + net.action_bias).astype(np.float32)
        out = IntegerStep(
            action=action, mean=mean, spikes=spikes, membranes=tuple(m.copy() for m in mem), active_updates=tuple(active)
        )
        if net.neuron is NeuronKind.SLEAKY:
            self._mem = [np.maximum(m, 0) for m in mem]
        self._first = False
        return out

    def log_std(self, spikes_last: np.ndarray, steps: int | None = None) -> np.ndarray:
        """The squashed log-std of the last layer's spikes at K (LAST) or of its counts over ``steps`` K (RATE)."""
        return squash_log_std(self.net.log_std.decode(spikes_last, steps))
