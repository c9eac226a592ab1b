"""Chip profiles: per-operation energy and time, limits, and the latency / energy model of an inference.

A profile is a YAML file (``profiles/*.yaml`` ships ``loihi`` and ``reference-fp32``) with exactly these
keys; unknown or missing keys are refused with a :class:`ProfileError` naming the key::

    name, description, source                                  strings
    energy_pj: {synaptic_op, neuron_update_active, neuron_update_inactive, input_op, time_step_sync}
    time_ns:   {synaptic_op, neuron_update_active, neuron_update_inactive, input_op, time_step_sync}
    static_power_mw                                            number ≥ 0
    limits: {quantisations: [int8|float32, ...], weight_bits, membrane_bits, decay_bits,
             max_neurons_per_layer, max_fan_in, max_time_steps, cores, neurons_per_core,
             synapse_bytes_per_core}                           (max_* may be null: no limit)

Mapping (how many cores a layer occupies): layer l with n_l neurons and fan-in f_l at b weight bits needs
``c_l = max(⌈n_l / neurons_per_core⌉, ⌈n_l · f_l · b/8 / synapse_bytes_per_core⌉)`` cores; the OWS mean
decoder is mapped the same way. The network must fit in ``cores``.

Cost model of one RL step (K time steps, hidden layers l = 1..L, counts from the emulator)::

    spikes S[t,l]; active updates A[t,l] (neurons whose membrane is non-zero after the update);
    inactive updates n_l − A[t,l] (the model is linear in A, so only A_l = Σ_t A[t,l] is needed)
    synops      = Σ_t Σ_{l<L} S[t,l] · n_{l+1}  +  D · f_dec  +  P_dec   (spikes × fan-out, then the decoder)
    input ops   = obs_dim · n_1                                          (graded input, once per RL step)
    E [pJ]      = e_syn·synops + e_in·input_ops + e_act·ΣA + e_inact·Σ(n−A) + e_sync·K + P_static·latency
    latency     = input_ops·t_in / c_1
                + Σ_t [ Σ_l (S[t,l−1]·n_l·t_syn + A[t,l]·t_act + (n_l − A[t,l])·t_inact) / c_l + t_sync ]
                + (D·f_dec + P_dec)·t_syn / c_dec

(with S[t,0] = 0: layer 1's input is the held input current). Layers run in sequence within a time step
(the equations propagate spikes through all layers in one step); a layer's work splits evenly over its
cores; every time step ends with a barrier. Energies are reported in µJ and latencies in µs.

The decoder (the mean decoder only; log_std is not computed on the device) takes D of the last layer's
spikes, each costing f_dec synaptic ops, plus P_dec synaptic ops once per RL step, by the network's readout
(:class:`~neuromorphic_coproc.network.Readout`) and early exit (:class:`NetworkShape`)::

    LAST                D = S[K,L]          f_dec = act_dim   P_dec = 0            eq. 5: read at K only
    LAST, early exit    D = Σ_t S[t,L]      f_dec = act_dim   P_dec = 0            read at every t (first RL
                                                                                   step of an episode: S[K,L])
    RATE                D = Σ_t S[t,L]      f_dec = 1         P_dec = act_dim·n_L  counters, one product at K
    RATE, early exit    D = Σ_t S[t,L]      f_dec = act_dim   P_dec = 0            a running sum, read every t

RATE without an early exit: every last-layer spike increments its neuron's counter (one accumulate, priced
as a synaptic op), and at K the decoder multiplies the act_dim × n_L weights by the counts once (one
multiply-accumulate per weight, priced as a synaptic op; the division by K and the bias are the ARM FPU's,
as the scale, and not charged). With an early exit mean[t] is needed at every t, so each last-layer spike
instead adds its decoder column to a running sum (act_dim accumulates; divided by t it is mean[t]) and no
counters are kept, on every RL step (the device is set up for the network, not the step).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from neuromorphic_coproc.errors import ProfileError, ProfileLimitExceeded
from neuromorphic_coproc.files import MAX_SMALL_BYTES, UserFileError, read_regular_file, shown
from neuromorphic_coproc.network import Readout
from neuromorphic_coproc.quant import Quantisation

_COST_KEYS = ("synaptic_op", "neuron_update_active", "neuron_update_inactive", "input_op", "time_step_sync")
_LIMIT_KEYS = (
    "quantisations",
    "weight_bits",
    "membrane_bits",
    "decay_bits",
    "max_neurons_per_layer",
    "max_fan_in",
    "max_time_steps",
    "cores",
    "neurons_per_core",
    "synapse_bytes_per_core",
)
_TOP_KEYS = ("name", "description", "source", "energy_pj", "time_ns", "static_power_mw", "limits")


@dataclass(frozen=True)
class OpCosts:
    """Cost of each operation kind, in one unit (pJ for energy, ns for time)."""

    synaptic_op: float
    neuron_update_active: float
    neuron_update_inactive: float
    input_op: float
    time_step_sync: float


@dataclass(frozen=True)
class ProfileLimits:
    """What a network must satisfy to be loaded. ``None`` means no limit."""

    quantisations: tuple[Quantisation, ...]
    weight_bits: int
    membrane_bits: int
    decay_bits: int
    max_neurons_per_layer: int | None
    max_fan_in: int | None
    max_time_steps: int | None
    cores: int
    neurons_per_core: int
    synapse_bytes_per_core: int


@dataclass(frozen=True)
class NetworkShape:
    """The sizes a profile checks and costs: hidden sizes, observation and action dims, T, quantisation;
    and what sets the decoder's cost (module docstring): the ``readout`` and whether there is an early exit."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...]
    T: int
    quant: Quantisation
    readout: Readout = Readout.LAST
    early_exit: bool = False

    @property
    def weight_bits(self) -> int:
        return 8 if self.quant is Quantisation.INT8 else 32

    @property
    def counts_spikes(self) -> bool:
        """Whether the decoder reads spike counters once at K (RATE without an early exit), not each spike."""
        return self.readout is Readout.RATE and not self.early_exit


@dataclass(frozen=True)
class CostEstimate:
    """Modelled cost of one inference."""

    latency_us: float
    energy_uj: float
    synops: int
    input_ops: int


@dataclass(frozen=True)
class ChipProfile:
    """A chip's per-operation costs and limits (see the module docstring for the model)."""

    name: str
    description: str
    source: str
    energy_pj: OpCosts
    time_ns: OpCosts
    static_power_mw: float
    limits: ProfileLimits

    # ------------------------------------------------------------------ mapping and limits
    def layer_cores(self, n_out: int, fan_in: int, weight_bits: int) -> int:
        """Cores one layer occupies: by neuron count and by synaptic memory."""
        lim = self.limits
        by_neurons = math.ceil(n_out / lim.neurons_per_core)
        by_memory = math.ceil(n_out * fan_in * weight_bits / 8 / lim.synapse_bytes_per_core)
        return max(1, by_neurons, by_memory)

    def mapping(self, shape: NetworkShape) -> tuple[tuple[int, ...], int]:
        """Cores per hidden layer and cores of the mean decoder."""
        fan_ins = (shape.obs_dim,) + shape.hidden[:-1]
        cores = tuple(self.layer_cores(n, f, shape.weight_bits) for n, f in zip(shape.hidden, fan_ins))
        return cores, self.layer_cores(shape.act_dim, shape.hidden[-1], shape.weight_bits)

    def check(self, shape: NetworkShape) -> None:
        """Raise :class:`ProfileLimitExceeded` naming the first limit the network exceeds."""
        lim = self.limits
        name = self.name
        if shape.quant not in lim.quantisations:
            allowed = ", ".join(q.value for q in lim.quantisations)
            raise ProfileLimitExceeded(f"profile {name!r} runs {allowed} images, not {shape.quant.value}")
        if shape.weight_bits > lim.weight_bits:
            raise ProfileLimitExceeded(
                f"weights have {shape.weight_bits} bits; profile {name!r} allows at most {lim.weight_bits}"
            )
        fan_ins = (shape.obs_dim,) + shape.hidden[:-1]
        for i, (n, f) in enumerate(zip(shape.hidden, fan_ins)):
            if lim.max_neurons_per_layer is not None and n > lim.max_neurons_per_layer:
                raise ProfileLimitExceeded(
                    f"layer {i} has {n} neurons; profile {name!r} allows {lim.max_neurons_per_layer} per layer"
                )
            if lim.max_fan_in is not None and f > lim.max_fan_in:
                raise ProfileLimitExceeded(f"layer {i} has fan-in {f}; profile {name!r} allows {lim.max_fan_in}")
        if lim.max_fan_in is not None and shape.hidden[-1] > lim.max_fan_in:
            raise ProfileLimitExceeded(
                f"decoder has fan-in {shape.hidden[-1]}; profile {name!r} allows {lim.max_fan_in}"
            )
        if lim.max_time_steps is not None and shape.T > lim.max_time_steps:
            raise ProfileLimitExceeded(f"T = {shape.T} time steps; profile {name!r} allows {lim.max_time_steps}")
        layer_cores, dec_cores = self.mapping(shape)
        total = sum(layer_cores) + dec_cores
        if total > lim.cores:
            raise ProfileLimitExceeded(f"network needs {total} cores; profile {name!r} has {lim.cores}")

    # ------------------------------------------------------------------ cost model
    def cost_model(self, shape: NetworkShape) -> CostModel:
        """The model of the module docstring, precomputed for one network (it is linear in the counts)."""
        layer_cores, dec_cores = self.mapping(shape)
        te, tt = self.energy_pj, self.time_ns
        sizes = shape.hidden
        # coefficient of Σ_t S[t,l] (spikes of layer l feed layer l+1; the last layer feeds the decoder only at K)
        spike_time = tuple(
            sizes[i + 1] * tt.synaptic_op / layer_cores[i + 1] if i + 1 < len(sizes) else 0.0 for i in range(len(sizes))
        )
        spike_energy = tuple(sizes[i + 1] * te.synaptic_op if i + 1 < len(sizes) else 0.0 for i in range(len(sizes)))
        active_time = tuple((tt.neuron_update_active - tt.neuron_update_inactive) / c for c in layer_cores)
        per_step_time = sum(n * tt.neuron_update_inactive / c for n, c in zip(sizes, layer_cores)) + tt.time_step_sync
        per_step_energy = sum(sizes) * te.neuron_update_inactive + te.time_step_sync
        input_ops = shape.obs_dim * sizes[0]
        per_read = 1 if shape.counts_spikes else shape.act_dim  # f_dec: a counter increment, or a column
        product = shape.act_dim * sizes[-1] if shape.counts_spikes else 0  # P_dec: the counts × weights, at K
        return CostModel(
            spike_time_ns=spike_time,
            spike_energy_pj=spike_energy,
            active_time_ns=active_time,
            active_energy_pj=te.neuron_update_active - te.neuron_update_inactive,
            step_time_ns=per_step_time,
            step_energy_pj=per_step_energy,
            input_ops=input_ops,
            input_time_ns=input_ops * tt.input_op / layer_cores[0],
            input_energy_pj=input_ops * te.input_op,
            decoder_fan_out=per_read,
            decoder_time_ns=per_read * tt.synaptic_op / dec_cores,
            decoder_energy_pj=per_read * te.synaptic_op,
            product_synops=product,
            product_time_ns=product * tt.synaptic_op / dec_cores,
            product_energy_pj=product * te.synaptic_op,
            fan_out=tuple(sizes[1:]) + (0,),
            static_power_mw=self.static_power_mw,
        )


@dataclass(frozen=True)
class CostModel:
    """Latency and energy of an RL step as a linear function of its counts (see the module docstring)."""

    spike_time_ns: tuple[float, ...]
    spike_energy_pj: tuple[float, ...]
    active_time_ns: tuple[float, ...]
    active_energy_pj: float
    step_time_ns: float
    step_energy_pj: float
    input_ops: int
    input_time_ns: float
    input_energy_pj: float
    decoder_fan_out: int
    decoder_time_ns: float
    decoder_energy_pj: float
    fan_out: tuple[int, ...]
    static_power_mw: float
    product_synops: int = 0
    product_time_ns: float = 0.0
    product_energy_pj: float = 0.0

    def estimate(
        self,
        spikes_per_layer: Sequence[int],
        active_per_layer: Sequence[int],
        time_steps: int,
        last_step_output_spikes: int,
    ) -> CostEstimate:
        """Cost of one RL step from per-layer totals over its time steps, K, and D, the last layer's spikes
        the decoder takes (``last_step_output_spikes``: S[K, L], or Σ_t S[t, L]; module docstring)."""
        d = last_step_output_spikes
        lat = self.input_time_ns + time_steps * self.step_time_ns + d * self.decoder_time_ns + self.product_time_ns
        en = self.input_energy_pj + time_steps * self.step_energy_pj + d * self.decoder_energy_pj + self.product_energy_pj
        synops = d * self.decoder_fan_out + self.product_synops
        for s, a, st, se, at, fo in zip(
            spikes_per_layer, active_per_layer, self.spike_time_ns, self.spike_energy_pj, self.active_time_ns, self.fan_out
        ):
            lat += s * st + a * at
            en += s * se + a * self.active_energy_pj
            synops += s * fo
        en += self.static_power_mw * lat  # mW · ns = pJ
        return CostEstimate(latency_us=lat * 1e-3, energy_uj=en * 1e-6, synops=synops, input_ops=self.input_ops)


# ---------------------------------------------------------------------------------------------- loading
#: Largest cost a profile may give one operation (pJ or ns) and largest static power (mW): a million times any
#: published chip's, and small enough that the cost of the largest image stays a finite float.
MAX_COST = 1e9


def _number(section: str, key: str, value: Any) -> float:
    where = f"{section}.{key}" if section else key
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0 <= value <= MAX_COST:
        raise ProfileError(f"profile key {where} must be a number in [0, {MAX_COST:g}], got {shown(value)}")
    return float(value)


def _integer(section: str, key: str, value: Any, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ProfileError(f"profile key {section}.{key} must be a positive integer, got {shown(value)}")
    return int(value)


def _exact_keys(section: str, data: Any, keys: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise ProfileError(f"profile section {section or '(top level)'} must be a mapping, got {type(data).__name__}")
    where = f"{section}." if section else ""
    for key in data:
        if key not in keys:
            raise ProfileError(f"unknown profile key {shown(where + str(key))[1:-1]}; allowed keys: {', '.join(keys)}")
    for key in keys:
        if key not in data:
            raise ProfileError(f"missing profile key {where}{key}")
    return data


def profile_from_dict(data: Any) -> ChipProfile:
    """Build a :class:`ChipProfile` from parsed YAML, refusing unknown / missing keys and bad values."""
    top = _exact_keys("", data, _TOP_KEYS)
    for key in ("name", "description", "source"):
        if not isinstance(top[key], str):
            raise ProfileError(f"profile key {key} must be a string, got {shown(top[key])}")
    costs = {}
    for section in ("energy_pj", "time_ns"):
        sec = _exact_keys(section, top[section], _COST_KEYS)
        costs[section] = OpCosts(**{k: _number(section, k, sec[k]) for k in _COST_KEYS})
    lim = _exact_keys("limits", top["limits"], _LIMIT_KEYS)
    quants = lim["quantisations"]
    if not isinstance(quants, list) or not quants:
        raise ProfileError("profile key limits.quantisations must be a non-empty list")
    try:
        qs = tuple(Quantisation(q) for q in quants)
    except ValueError:
        raise ProfileError(
            f"profile key limits.quantisations has {quants!r}; allowed: {[q.value for q in Quantisation]}"
        ) from None
    limits = ProfileLimits(
        quantisations=qs,
        weight_bits=_integer("limits", "weight_bits", lim["weight_bits"]),  # type: ignore[arg-type]
        membrane_bits=_integer("limits", "membrane_bits", lim["membrane_bits"]),  # type: ignore[arg-type]
        decay_bits=_integer("limits", "decay_bits", lim["decay_bits"]),  # type: ignore[arg-type]
        max_neurons_per_layer=_integer("limits", "max_neurons_per_layer", lim["max_neurons_per_layer"], True),
        max_fan_in=_integer("limits", "max_fan_in", lim["max_fan_in"], True),
        max_time_steps=_integer("limits", "max_time_steps", lim["max_time_steps"], True),
        cores=_integer("limits", "cores", lim["cores"]),  # type: ignore[arg-type]
        neurons_per_core=_integer("limits", "neurons_per_core", lim["neurons_per_core"]),  # type: ignore[arg-type]
        synapse_bytes_per_core=_integer("limits", "synapse_bytes_per_core", lim["synapse_bytes_per_core"]),  # type: ignore[arg-type]
    )
    return ChipProfile(
        name=top["name"],
        description=top["description"],
        source=top["source"],
        energy_pj=costs["energy_pj"],
        time_ns=costs["time_ns"],
        static_power_mw=_number("", "static_power_mw", top["static_power_mw"]),
        limits=limits,
    )


def builtin_profiles() -> tuple[str, ...]:
    """Names of the profiles shipped in ``neuromorphic_coproc/profiles``."""
    folder = resources.files("neuromorphic_coproc") / "profiles"
    return tuple(sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml")))


def load_profile(name_or_path: str | Path) -> ChipProfile:
    """Load a built-in profile by name (``"loihi"``) or a YAML file by path."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        try:
            raw = read_regular_file(path, "profile", MAX_SMALL_BYTES)
            text = raw.decode("utf-8")
        except UserFileError as exc:
            raise ProfileError(str(exc)) from None
        except UnicodeDecodeError as exc:
            raise ProfileError(f"profile {str(path)!r} is not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    else:
        res = resources.files("neuromorphic_coproc") / "profiles" / f"{name_or_path}.yaml"
        if not res.is_file():
            raise ProfileError(f"no built-in profile {name_or_path!r}; built-in: {', '.join(builtin_profiles())}")
        text = res.read_text(encoding="utf-8")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()
        raise ProfileError(f"profile {name_or_path} is not valid YAML: {' '.join(first[:1] + first[-1:])}") from None
    except RecursionError:
        raise ProfileError(f"profile {name_or_path} nests too deeply to be a chip profile") from None
    except ValueError as exc:  # an integer of more than 4300 digits
        raise ProfileError(f"profile {name_or_path} holds a value YAML cannot load: {str(exc)[:100]}") from None
    try:
        return profile_from_dict(data)
    except ProfileError as exc:  # name the file: a command may read two profiles (--profile, a budget's)
        raise ProfileError(f"profile {str(name_or_path)!r}: {exc}") from None


def default_profile(quant: Quantisation) -> ChipProfile:
    """``loihi`` for int8 images, ``reference-fp32`` (Loihi's costs, float32 allowed) for float32 ones."""
    return load_profile("loihi" if quant is Quantisation.INT8 else "reference-fp32")
