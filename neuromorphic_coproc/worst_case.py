"""The worst-case modelled latency of one inference of an image, under a chip profile.

The latency of an RL step is linear in its counts with non-negative coefficients
(:mod:`neuromorphic_coproc.profiles`)::

    latency = input_ops·t_in / c_1
            + Σ_t [ Σ_l (S[t,l−1]·n_l·t_syn + A[t,l]·t_act + (n_l − A[t,l])·t_inact) / c_l + t_sync ]
            + D·act_dim·t_syn / c_dec

so it is largest when every count is at its upper bound: K = T time steps (the first RL step after a reset
runs the full T; every later one at most tau ≤ T), every neuron of every hidden layer spiking at every
time step (S[t,l] = n_l), and every update active (A[t,l] = n_l; inactive instead in a layer where a
profile priced an inactive update above an active one, so the bound holds for any profile). D, the last
layer's spikes the decoder takes, is n_L on the first RL step with ``Readout.LAST`` (read at its last time
step only) and K·n_L with ``Readout.RATE`` (every spike counted or summed; the decoder's per-spike and
per-RL-step prices are the cost model's, by readout and early exit). An image with an adaptive early exit
reads the decoder at every time step of a later RL step, so for it the later step's worst case (K = tau,
D = tau·n_L) is priced too and the larger of the two returned.

These are the counts no real inference exceeds: the bound is what the firmware may wait for an inference
(its timing analysis), not what one typically takes.
"""

from __future__ import annotations

from neuromorphic_coproc.image import LoadedImage, network_shape
from neuromorphic_coproc.network import Readout, SpikingActorSpec
from neuromorphic_coproc.profiles import ChipProfile, CostModel, default_profile
from neuromorphic_coproc.quant import Quantisation, QuantisedNetwork

__all__ = ["worst_case_latency_us"]


def _bound(model: CostModel, hidden: tuple[int, ...], time_steps: int, decoder_spikes: int) -> float:
    spikes = [n * time_steps for n in hidden]
    # active updates: all of them where an active update costs at least an inactive one, else none
    active = [n * time_steps if t >= 0 else 0 for n, t in zip(hidden, model.active_time_ns)]
    return model.estimate(spikes, active, time_steps, decoder_spikes).latency_us


def worst_case_latency_us(
    network: SpikingActorSpec | QuantisedNetwork | LoadedImage, profile: ChipProfile | None = None
) -> float:
    """Largest modelled latency (µs) of any one RL step of ``network`` (or a loaded image's) on ``profile``
    (default: :func:`~neuromorphic_coproc.profiles.default_profile` of its quantisation), from the cost
    model with every neuron spiking at every time step of the longest inference (module docstring).
    Raises :class:`~neuromorphic_coproc.errors.ProfileLimitExceeded` if the network does not fit ``profile``."""
    net = network.network if isinstance(network, LoadedImage) else network
    shape = network_shape(net)
    chip = profile if profile is not None else default_profile(
        Quantisation.INT8 if isinstance(net, QuantisedNetwork) else Quantisation.FLOAT32)
    chip.check(shape)
    model = chip.cost_model(shape)
    hidden = shape.hidden
    first = net.time_steps(True)
    worst = _bound(model, hidden, first, hidden[-1] * (first if net.readout is Readout.RATE else 1))
    if net.early_exit is not None:
        k = net.time_steps(False)
        worst = max(worst, _bound(model, hidden, k, k * hidden[-1]))
    return worst
