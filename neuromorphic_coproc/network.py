"""The spiking actor the coprocessor runs: its description and a dense numpy reference of its forward pass.

The actor (paper, "Spiking Networks", eqs. 1-5, Algorithm 2; appendix: 512-512-384 hidden, T = 16, zero
reset, β = 1.0 and V_th = 2.0 at initialisation, direct encoding, OWS decoders) is described by a frozen
:class:`SpikingActorSpec`. Its torch twin lives in ``dock``; parity tests hold the two together, so the
equations below are the contract between them.

Forward pass of one RL step (snnTorch 1.0 ``Leaky`` with ``reset_mechanism="zero"``, ``reset_delay=True``)::

    x'        = (obs - obs_offset) * obs_scale                      observation normalisation (float32)
    s_0[t]    = x'                                   for every t    direct encoding
    I_l[t]    = W_l s_{l-1}[t] + b_l                                synaptic current of hidden layer l
    R_l[t]    = 1[H_l[t-1] > V_th,l]                                reset from the STORED membrane
    H_l[t]    = clamp(β_l, 0, 1) · (1 - R_l[t]) · H_l[t-1] + I_l[t]  zero reset, leak, integrate
    s_l[t]    = 1[H_l[t] > V_th,l]                                  strict '>' (snnTorch's Heaviside)
    d[t]      = s_L[t]                                Readout.LAST  the decoders' input: OWS (eq. 5),
              = r_L[t] = (1/t) · Σ_{t'≤t} s_L[t']      Readout.RATE  or the last layer's running rate
    mean[t]   = W_μ d[t] + b_μ                                      decoder
    action    = tanh(mean[K]) · action_scale + action_bias           deterministic action
    log_std   = -5 + 3.5 · (tanh(W_σ d[K] + b_σ) + 1)               carried in the image, unused on the device

for t = 1..K. The number of time steps of an RL step (as ``dock.train.networks.SpikingActor.act`` runs it):
both neurons run ``K = T`` on the first RL step after a reset and ``K = tau`` on later ones (the paper's
Table II: 16 + 749·6 = 4510 time steps per 750-step episode at τ = 6, Leaky or SLeaky; ``tau = T`` by
default, so a plain actor always runs T). The readout is the header's ``readout`` (:class:`Readout`; image
format 3 for RATE); in float32 ``r_L[t]`` is the integer spike count over 1..t divided by t, rounded once (as
torch's ``mean`` and ``cumsum / t`` give it on the CPU; CUDA's ``mean`` may differ by 1 ulp), then ``W_μ r_L + b_μ`` is a plain product. Membranes:

* ``NeuronKind.LEAKY``: ``H_l[0] = 0`` before every RL step.
* ``NeuronKind.SLEAKY`` (Sequent Leaky, Algorithm 2): ``H_l[0] = 0`` only at episode reset; after each RL
  step the membranes are carried with negatives cleared, ``H ← max(H, 0)`` (the ``continue`` call).

Adaptive early exit (optional; image format 2, or 3 with the rate readout; :class:`EarlyExit`). With (ε, m)
an RL step that is not an episode's first stops before its bound τ once the decoded output has settled::

    u[t]  = tanh(mean[t])                                   decoded action in half-range units, every t
                                                            (mean[t] of the readout: s_L[t] or r_L[t])
    c[1]  = 0;  c[t] = c[t-1] + 1 if max_a |u[t] - u[t-1]| < ε else 0     (in float32, strict '<')
    K     = the first t ≤ τ with c[t] ≥ m, else τ           (so K ≥ m + 1: m calm changes need m + 1 steps)

and everything after it is as if the RL step had K time steps: the action from mean[K], the SLeaky carry
H[K], spike and time-step counters over t = 1..K. An episode's first RL step runs all T time steps (the
charge-up; as with a fixed τ). ε = 0 never exits and m ≥ τ − 1 exits no earlier than τ: both are the plain
actor. The image's τ bounds the exit, so an early exit composes with a cut-off (τ = T: bounded by T).

Numbers: every array is float32 (as trained); β and V_th are Python floats (float32 values) per layer.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from neuromorphic_coproc.errors import ObservationError, SpecError

FloatArray = npt.NDArray[np.floating[Any]]

LOG_STD_MIN: float = -5.0
"""Lower bound of the squashed log standard deviation (CleanRL SAC)."""
LOG_STD_MAX: float = 2.0
"""Upper bound of the squashed log standard deviation (CleanRL SAC)."""

PAPER_HIDDEN: tuple[int, ...] = (512, 512, 384)
"""The paper's hidden sizes (appendix, actor network)."""
PAPER_T: int = 16
"""The paper's trained number of time steps."""


class NeuronKind(enum.StrEnum):
    """Hidden-neuron model: snnTorch Leaky with zero reset, or the paper's Sequent Leaky (state carried).

    A string enum: a member is its name in the image description (``"leaky"``), so summaries holding it
    serialise to JSON as that name.
    """

    LEAKY = "leaky"
    SLEAKY = "sleaky"


class Readout(enum.StrEnum):
    """What the decoders read from the last hidden layer: the paper's OWS (its spikes at the final time step)
    or their rate (the mean of its spikes over the time steps run).

    ``LAST`` (the paper's eq. 5): ``mean[t] = W_μ s_L[t] + b_μ``, the action from ``mean[K]``.
    ``RATE`` (ours): ``r_L[t] = (1/t)·Σ_{t'≤t} s_L[t']`` and ``mean[t] = W_μ r_L[t] + b_μ``. A decoded value
    moves by ``W_i/K`` when one neuron fires once more or less, not by ``W_i``: on DENV the paper's readout
    moves the torque by up to 0.39·τ_max from one 50 ms RL step to the next (benchmarks/RESULTS.md, DENV pace).
    The device keeps one spike counter per last-layer neuron (it counts spikes already) and divides once.
    A string enum: a member is its name in the image description.
    """

    LAST = "last"
    RATE = "rate"


def _frozen_array(value: Any, name: str, ndim: int) -> npt.NDArray[np.float32]:
    arr = np.array(value, dtype=np.float32, copy=True)
    if arr.ndim != ndim:
        raise SpecError(f"{name} must have {ndim} dimension(s), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SpecError(f"{name} has NaN or infinite entries")
    arr.setflags(write=False)
    return arr


def check_action_scale(scale: npt.NDArray[np.float32]) -> None:
    """The action scale is the half-range of the env's action box, so every entry is positive: zero would make
    the actor a constant and a negative one turn assistance into resistance. :class:`SpecError` otherwise (both
    network kinds check it, so no image holds such a scale)."""
    if not np.all(scale > 0):
        raise SpecError(f"action_scale must be positive (the half-range of the action box), got {scale.tolist()[:4]}")


@dataclass(frozen=True, eq=False)
class HiddenLayer:
    """One spiking hidden layer: ``weight`` float32 (out, in), ``bias`` float32 (out,), scalar β and V_th.

    β is stored as trained; it is clamped to [0, 1] where it is used (as snnTorch does).
    """

    weight: npt.NDArray[np.float32]
    bias: npt.NDArray[np.float32]
    beta: float
    threshold: float

    def __post_init__(self) -> None:
        w = _frozen_array(self.weight, "weight", 2)
        b = _frozen_array(self.bias, "bias", 1)
        if b.shape[0] != w.shape[0]:
            raise SpecError(f"bias has {b.shape[0]} entries for a weight with {w.shape[0]} outputs")
        for name in ("beta", "threshold"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise SpecError(f"{name} must be finite, got {v}")
            object.__setattr__(self, name, float(np.float32(v)))
        object.__setattr__(self, "weight", w)
        object.__setattr__(self, "bias", b)

    @property
    def out_features(self) -> int:
        return int(self.weight.shape[0])

    @property
    def in_features(self) -> int:
        return int(self.weight.shape[1])

    @property
    def beta_clamped(self) -> float:
        """clamp(β, 0, 1), as used in the membrane update."""
        return min(max(self.beta, 0.0), 1.0)


EXIT_EPS_MAX: float = 2.0
"""Largest meaningful ε: u is in (−1, 1), so no change reaches 2 (ε = 2 exits as early as m allows)."""
EXIT_M_MAX: int = 1 << 16
"""Largest m an image may carry (no T is larger either)."""


@dataclass(frozen=True)
class EarlyExit:
    """The adaptive early exit's settings (module docstring): tolerance ``eps`` on the change of u per time
    step (a fraction of the action half-range, 0 ≤ ε ≤ 2; compared in float32) and ``m`` ≥ 1, the
    consecutive calm time steps that stop an RL step. Construction validates and raises :class:`SpecError`."""

    eps: float
    m: int

    def __post_init__(self) -> None:
        eps = self.eps
        if isinstance(eps, bool) or not isinstance(eps, (int, float, np.floating)) or not math.isfinite(float(eps)) \
                or not 0.0 <= float(eps) <= EXIT_EPS_MAX:
            raise SpecError(f"early-exit eps must be a number in [0, {EXIT_EPS_MAX}], got {eps!r}")
        m = self.m
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or not 1 <= int(m) <= EXIT_M_MAX:
            raise SpecError(f"early-exit m must be an integer in [1, {EXIT_M_MAX}], got {m!r}")
        object.__setattr__(self, "eps", float(eps))  # compared as float32 where it is used (both twins)
        object.__setattr__(self, "m", int(m))

    def as_json(self) -> dict[str, Any]:
        return {"eps": self.eps, "m": self.m}

    def __str__(self) -> str:
        return f"ε = {self.eps:g}, m = {self.m}"


def exit_time_step(u: FloatArray, rule: EarlyExit | None, bound: int) -> int:
    """K of an RL step under ``rule`` (module docstring) from u[t] (rows t = 1..≥bound, columns the action
    dimensions, float32); ``bound`` without a rule."""
    if rule is None or bound <= rule.m:
        return bound
    u = np.asarray(u, np.float32)[:bound]
    calm = np.abs(np.diff(u, axis=0)).max(axis=1) < np.float32(rule.eps)  # calm[j]: the change into t = j + 2
    run = 0
    for j, c in enumerate(calm.tolist()):
        run = run + 1 if c else 0
        if run >= rule.m:
            return j + 2
    return bound


@dataclass(frozen=True, eq=False, kw_only=True)
class ActorHeader:
    """The network header: the fields every actor description carries, declared once here.

    ``obs_dim``, ``act_dim``, ``hidden`` (hidden-layer sizes, paper 512-512-384), ``neuron`` kind, ``T``
    (trained time steps), ``tau`` (SPTTQ cut-off, 1 ≤ tau ≤ T), ``early_exit`` (:class:`EarlyExit`, or
    None: every RL step after the first runs tau time steps) and ``readout`` (:class:`Readout`, what the
    decoders read; the paper's ``LAST`` by default). :class:`SpikingActorSpec`, the int8
    ``QuantisedNetwork`` and the command interface's ``ImageSummary`` extend it; the image description
    holds it as JSON (:meth:`header_json`, :meth:`header_from_json`). Construction validates it and raises
    :class:`SpecError` (integers are converted to ``int``, ``hidden`` to a tuple).
    """

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...]
    neuron: NeuronKind
    T: int
    tau: int
    early_exit: EarlyExit | None = None
    readout: Readout = Readout.LAST

    def __post_init__(self) -> None:
        if self.early_exit is not None and not isinstance(self.early_exit, EarlyExit):
            raise SpecError(f"early_exit must be an EarlyExit or None, got {self.early_exit!r}")
        if not isinstance(self.readout, Readout):
            allowed = ", ".join(f"Readout.{r.name}" for r in Readout)
            raise SpecError(f"readout must be a Readout ({allowed}), got {self.readout!r}")
        if not isinstance(self.neuron, NeuronKind):
            raise SpecError(f"neuron must be a NeuronKind, got {self.neuron!r}")
        for name in ("obs_dim", "act_dim", "T", "tau"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < 1:
                raise SpecError(f"{name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.tau > self.T:
            raise SpecError(f"tau ({self.tau}) must not exceed T ({self.T})")
        hidden = tuple(int(h) for h in self.hidden)
        if not hidden or any(h < 1 for h in hidden):
            raise SpecError(f"hidden sizes must be positive, got {hidden}")
        object.__setattr__(self, "hidden", hidden)

    def time_steps(self, first_step: bool) -> int:
        """K of an RL step: T on the first RL step after a reset, tau afterwards (both neurons)."""
        return time_steps(self.neuron, self.T, self.tau, first_step)

    def header_fields(self) -> dict[str, Any]:
        """The header as keyword arguments, to build another description of the same network from it."""
        return {name: getattr(self, name) for name in HEADER_FIELDS}

    def header_json(self) -> dict[str, Any]:
        """The header as the image description's JSON holds it (``neuron`` by name, ``hidden`` a list,
        ``early_exit`` as ``{"eps", "m"}``, ``readout`` by name; a key is left out at its default, no early
        exit or ``Readout.LAST``, so a network without either has a format-1 header)."""
        out = self.header_fields()
        out.update(neuron=self.neuron.value, hidden=list(self.hidden))
        if self.early_exit is None:
            del out["early_exit"]
        else:
            out["early_exit"] = self.early_exit.as_json()
        if self.readout is Readout.LAST:
            del out["readout"]
        else:
            out["readout"] = self.readout.value
        return out

    @staticmethod
    def header_from_json(desc: Mapping[str, Any]) -> dict[str, Any]:
        """Keyword arguments from a description's header entries (the inverse of :meth:`header_json`;
        the image parser has checked their types and bounds; no ``early_exit`` key: none; no ``readout``
        key: ``Readout.LAST``)."""
        out = {name: desc[name] for name in HEADER_FIELDS if name not in ("early_exit", "readout")}
        out.update(neuron=NeuronKind(desc["neuron"]), hidden=tuple(desc["hidden"]))
        ee = desc.get("early_exit")
        out["early_exit"] = None if ee is None else EarlyExit(eps=ee["eps"], m=ee["m"])
        out["readout"] = Readout(desc.get("readout", Readout.LAST.value))
        return out


HEADER_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(ActorHeader))
"""The header's field names, in declaration order (the keys the image description holds them under)."""


@dataclass(frozen=True, eq=False, kw_only=True)
class SpikingActorSpec(ActorHeader):
    """Everything the device needs to run a spiking SAC actor (see the module docstring for the equations).

    Fields: the :class:`ActorHeader` (``obs_dim``, ``act_dim``, ``hidden``, ``neuron``, ``T``, ``tau``,
    ``early_exit``, ``readout``), ``layers`` (one :class:`HiddenLayer` each), the decoders (of d[t], by the
    readout) ``mean_weight`` (act, hidden[-1]) / ``mean_bias`` (act,) and ``log_std_weight`` /
    ``log_std_bias``, ``action_scale`` / ``action_bias`` (act,), and observation normalisation
    ``obs_offset`` / ``obs_scale`` (obs,) with ``x' = (obs - obs_offset) * obs_scale``.
    Construction validates every shape and value and raises :class:`SpecError` on any inconsistency.
    Arrays are copied to read-only float32.
    """

    layers: tuple[HiddenLayer, ...]
    mean_weight: npt.NDArray[np.float32]
    mean_bias: npt.NDArray[np.float32]
    log_std_weight: npt.NDArray[np.float32]
    log_std_bias: npt.NDArray[np.float32]
    action_scale: npt.NDArray[np.float32]
    action_bias: npt.NDArray[np.float32]
    obs_offset: npt.NDArray[np.float32]
    obs_scale: npt.NDArray[np.float32]
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        hidden = self.hidden
        layers = tuple(self.layers)
        if len(layers) != len(hidden):
            raise SpecError(f"{len(layers)} layers given for hidden sizes {hidden}")
        fan_in = self.obs_dim
        for i, (layer, size) in enumerate(zip(layers, hidden)):
            if not isinstance(layer, HiddenLayer):
                raise SpecError(f"layer {i} must be a HiddenLayer")
            if layer.weight.shape != (size, fan_in):
                raise SpecError(f"layer {i} weight has shape {layer.weight.shape}, expected {(size, fan_in)}")
            fan_in = size
        object.__setattr__(self, "layers", layers)
        shapes = {
            "mean_weight": (self.act_dim, hidden[-1]),
            "mean_bias": (self.act_dim,),
            "log_std_weight": (self.act_dim, hidden[-1]),
            "log_std_bias": (self.act_dim,),
            "action_scale": (self.act_dim,),
            "action_bias": (self.act_dim,),
            "obs_offset": (self.obs_dim,),
            "obs_scale": (self.obs_dim,),
        }
        for name, shape in shapes.items():
            arr = _frozen_array(getattr(self, name), name, len(shape))
            if arr.shape != shape:
                raise SpecError(f"{name} has shape {arr.shape}, expected {shape}")
            object.__setattr__(self, name, arr)
        check_action_scale(self.action_scale)
        meta = dict(self.metadata)
        for k, v in meta.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise SpecError("metadata must map str to str")
        object.__setattr__(self, "metadata", meta)

    # ------------------------------------------------------------------ helpers
    def replace(self, **changes: Any) -> SpikingActorSpec:
        """A copy with some fields changed (e.g. ``neuron=NeuronKind.SLEAKY, tau=6``), validated again."""
        values = {f: getattr(self, f) for f in self.__dataclass_fields__}
        values.update(changes)
        return SpikingActorSpec(**values)

    @classmethod
    def random(
        cls,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = PAPER_HIDDEN,
        seed: int = 0,
        *,
        neuron: NeuronKind = NeuronKind.LEAKY,
        T: int = PAPER_T,
        tau: int | None = None,
        gain: float = 3.0,
        beta: float = 1.0,
        threshold: float = 2.0,
        action_scale: Sequence[float] | float = 1.0,
        action_bias: Sequence[float] | float = 0.0,
    ) -> SpikingActorSpec:
        """An untrained actor whose every layer spikes: weights and biases ~ U(±gain/√fan_in).

        ``gain = 1`` is PyTorch's default ``nn.Linear`` initialisation, which leaves the third layer of a
        512-512-384 actor nearly silent at V_th = 2 (ARCHITECTURE.md); ``gain = 3`` (default) makes all
        layers fire. Decoders use PyTorch's default (gain 1). β = 1.0 and V_th = 2.0 as in the paper.
        """
        rng = np.random.default_rng(seed)
        layers = []
        fan_in = obs_dim
        for size in hidden:
            bound = gain / math.sqrt(fan_in)
            layers.append(
                HiddenLayer(
                    weight=rng.uniform(-bound, bound, size=(size, fan_in)).astype(np.float32),
                    bias=rng.uniform(-bound, bound, size=(size,)).astype(np.float32),
                    beta=beta,
                    threshold=threshold,
                )
            )
            fan_in = size
        bound = 1.0 / math.sqrt(fan_in)

        def dec() -> tuple[np.ndarray, np.ndarray]:
            return (
                rng.uniform(-bound, bound, size=(act_dim, fan_in)).astype(np.float32),
                rng.uniform(-bound, bound, size=(act_dim,)).astype(np.float32),
            )

        mw, mb = dec()
        lw, lb = dec()
        return cls(
            obs_dim=obs_dim,
            act_dim=act_dim,
            hidden=tuple(hidden),
            neuron=neuron,
            T=T,
            tau=T if tau is None else tau,
            layers=tuple(layers),
            mean_weight=mw,
            mean_bias=mb,
            log_std_weight=lw,
            log_std_bias=lb,
            action_scale=np.broadcast_to(np.asarray(action_scale, np.float32), (act_dim,)),
            action_bias=np.broadcast_to(np.asarray(action_bias, np.float32), (act_dim,)),
            obs_offset=np.zeros(obs_dim, np.float32),
            obs_scale=np.ones(obs_dim, np.float32),
        )


def time_steps(neuron: NeuronKind, T: int, tau: int, first_step: bool) -> int:
    """K of an RL step: T on the first RL step of an episode (charge-up), tau otherwise — for both neurons.

    The paper's Table II counts 16 + 749·6 = 4510 time steps for a 750-step episode at τ = 6 with Leaky
    and with SLeaky alike ("the first RL step also runs for all T time steps").
    """
    return T if first_step else tau


def squash_log_std(raw: FloatArray) -> FloatArray:
    """``log_std = LOG_STD_MIN + 0.5·(LOG_STD_MAX − LOG_STD_MIN)·(tanh(raw) + 1)`` (CleanRL SAC)."""
    t = np.tanh(raw)
    return LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (t + 1)


def check_observation(obs: Any, obs_dim: int) -> npt.NDArray[np.float32]:
    """Validate an observation: shape (obs_dim,) (or (1, obs_dim)), real numeric, all finite.

    Returns a float32 copy. Raises :class:`ObservationError` without side effects otherwise.
    """
    try:
        arr = np.asarray(obs)
    except Exception as exc:  # noqa: BLE001 - anything un-array-like is a bad observation
        raise ObservationError(f"observation is not array-like: {exc}") from None
    if arr.dtype.kind not in "fiub":
        raise ObservationError(f"observation dtype {arr.dtype} is not real numeric")
    if arr.shape == (1, obs_dim):
        arr = arr[0]
    if arr.shape != (obs_dim,):
        raise ObservationError(f"observation has shape {arr.shape}, expected ({obs_dim},)")
    out = arr.astype(np.float32)
    if not np.isfinite(out).all():
        bad = np.flatnonzero(~np.isfinite(out)).tolist()
        raise ObservationError(f"observation has NaN or infinite entries at indices {bad}")
    return out


@dataclass(frozen=True, eq=False)
class ReferenceOutput:
    """One RL step of :class:`ReferenceActor`: action, decoded mean / log-std, spike counts (K, L)."""

    action: FloatArray
    mean: FloatArray
    log_std: FloatArray
    spikes: npt.NDArray[np.int64]
    min_threshold_distance: float


class ReferenceActor:
    """Dense, plain-numpy reference of the module-docstring equations, for tests (not for speed).

    ``dtype=np.float32`` follows the torch twin's float32 operation order element by element
    (``(1 − R)·H``, then ``clamp(β)·…``, then ``+ I``; RATE: ``r = fl(c/t)``); ``np.float64`` gives a
    higher-precision reference.
    """

    def __init__(self, spec: SpikingActorSpec, dtype: type[np.floating[Any]] = np.float64) -> None:
        self.spec = spec
        self.dtype = np.dtype(dtype)
        self._first = True
        self._mem = [np.zeros(h, self.dtype) for h in spec.hidden]

    def reset(self) -> None:
        """Episode reset: membranes to zero; the next RL step is an episode's first."""
        self._first = True
        for m in self._mem:
            m[...] = 0

    def step(self, obs: Any) -> ReferenceOutput:
        spec, dt = self.spec, self.dtype
        x = check_observation(obs, spec.obs_dim)
        x = ((x - spec.obs_offset) * spec.obs_scale).astype(dt)
        k = spec.time_steps(self._first)
        if spec.neuron is NeuronKind.LEAKY:
            mem = [np.zeros(h, dt) for h in spec.hidden]
        else:
            mem = [m.copy() for m in self._mem]
        weights = [(layer.weight.astype(dt), layer.bias.astype(dt)) for layer in spec.layers]
        betas = [dt.type(layer.beta_clamped) for layer in spec.layers]
        thresholds = [dt.type(layer.threshold) for layer in spec.layers]
        counts = np.zeros((k, len(spec.layers)), np.int64)
        min_dist = math.inf
        rule = None if self._first else spec.early_exit
        rate = spec.readout is Readout.RATE
        fired = np.zeros(spec.hidden[-1], np.int64)  # RATE: Σ_{t'≤t} s_L[t'], the last layer's spike counts
        prev_u, calm = None, 0
        s = d = x
        for t in range(k):
            s = x
            for i, ((w, b), beta, thr) in enumerate(zip(weights, betas, thresholds)):
                cur = w @ s + b
                reset = (mem[i] > thr).astype(dt)
                mem[i] = beta * ((1 - reset) * mem[i]) + cur
                s = (mem[i] > thr).astype(dt)
                counts[t, i] = int(s.sum())
                min_dist = min(min_dist, float(np.min(np.abs(mem[i] - thr))))
            if rate:
                fired += s.astype(np.int64)
            d = fired.astype(dt) / dt.type(t + 1) if rate else s  # the decoders' input d[t]
            if rule is not None:  # the early exit, written out time step by time step (u in float32)
                d32 = fired.astype(np.float32) / np.float32(t + 1) if rate else s.astype(np.float32)
                u = np.tanh(spec.mean_weight.astype(np.float32) @ d32 + spec.mean_bias)
                if prev_u is not None:
                    calm = calm + 1 if float(np.abs(u - prev_u).max()) < np.float32(rule.eps) else 0
                prev_u = u
                if calm >= rule.m:
                    counts = counts[: t + 1]
                    break
        mean = spec.mean_weight.astype(dt) @ d + spec.mean_bias.astype(dt)
        raw_ls = spec.log_std_weight.astype(dt) @ d + spec.log_std_bias.astype(dt)
        action = np.tanh(mean) * spec.action_scale.astype(dt) + spec.action_bias.astype(dt)
        if spec.neuron is NeuronKind.SLEAKY:
            self._mem = [np.maximum(m, 0) for m in mem]
        self._first = False
        return ReferenceOutput(action, mean, squash_log_std(raw_ls), counts, min_dist)
