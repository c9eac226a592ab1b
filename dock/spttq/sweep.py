"""SPTTQ's sweep: a trained spiking actor at every cut-off k = T..1, with Leaky and with SLeaky neurons.

For each neuron and cut-off, ``episodes`` deterministic-policy episodes run from the same seeds
(``seed, seed + 1, …`` for every k), exactly as the device runs them: an episode's first RL step runs all T
time steps, later RL steps k (both neurons; SLeaky carries its membrane between RL steps and resets at episode
start), so a 750-step KENV episode at k = 6 costs 16 + 749·6 = 4510 time steps. The rules that pick τ and the
neuron from the rows live in :mod:`dock.spttq.rules`.

Backends (:class:`Backend`):

* ``torch``: the episodes of one cut-off run as a batch in lockstep — one list of environments stepped
  together, one batched :meth:`~dock.train.networks.SpikingActor.act` call per RL step; an episode that ends drops out
  of the batch (its rows of the SLeaky carry go with it). Per-episode spike counts per layer are read with
  forward hooks on the actor's neuron modules (the actor's :class:`~dock.train.snn.SpikeRecord` sums over the batch);
  the per-time-step decoded outputs of the k = T rows come from the record's last-layer spikes through the
  actor's OWS mean decoder. Latency and energy: the chip profile's model (:mod:`dock.spttq.pricing`).
* ``int8``: the run is exported as a signed int8 image (:func:`dock.image.export.export_run`, a throw-away key),
  verified and loaded, and each cut-off runs on :class:`neuromorphic_coproc.Emulator` — what the chip executes,
  with its exact counters, latency and energy. The emulator steps one network state at a time (no batched
  emulation), so this backend runs the episodes one after another; it gives no per-time-step outputs, so the
  ``variance`` rule and the stable-point statistics need ``torch``.

Early-exit rows (``exits``, :mod:`dock.spttq.early_exit`): for each (ε, m) and neuron, RL steps after an
episode's first stop by the rule (bounded by T), on either backend; the row's ``cutoff`` is the bound T and its
``exit_eps``/``exit_m`` say which rule; its time steps and spikes are what ran, per episode and RL step.

Per row: mean/std of return and episode length; spikes per RL step (mean, max, per layer), per time step
(total spikes / total time steps), time steps per RL step and per episode, synaptic operations, and the
modelled latency and energy per inference (mean and max over every RL step) and energy per episode.
Behaviour (k = T rows, torch): each RL step's stable point — the first time step (1..T) after which the decoded
output stays within ε·(action half-range) of its final value (ε = ``stable_eps``); steps whose output only
settles at the last time step are "unstable" — and the output variance V(k) of :mod:`dock.spttq.rules`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from dock.image.export import export_run
from dock.progress import progress_bar
from dock.spttq.early_exit import EarlyExitPolicy
from dock.spttq.pricing import ENERGY_UJ, LATENCY_US, AffinePricing
from dock.spttq.rules import SweepRow
from dock.train.config import EVAL_SEED
from dock.train.networks import SpikingActor
from dock.train.run_folder import load_actor, make_run_env
from dock.train.snn import NeuronKind, SLeaky
from neuromorphic_coproc.emulator import Emulator
from neuromorphic_coproc.errors import ProfileLimitExceeded
from neuromorphic_coproc.image import load_image, network_shape
from neuromorphic_coproc.keys import generate_keypair, public_key_from_private_pem, save_keypair
from neuromorphic_coproc.network import EarlyExit, NeuronKind as ChipNeuron, Readout
from neuromorphic_coproc.profiles import ChipProfile, NetworkShape, load_profile
from neuromorphic_coproc.quant import Quantisation

DEFAULT_EPISODES = 50
DEFAULT_STABLE_EPS = 0.01
#: RL steps of episode 0 whose per-time-step outputs are kept for the ``lines``/``derivative`` figures
SAMPLE_STEPS = 200


class Backend(enum.Enum):
    """What runs the sweep: the torch actor (batched) or the exported int8 image on the emulator."""

    TORCH = "torch"
    INT8 = "int8"


class OptimizeError(ValueError):
    """The sweep cannot run as asked (an ANN actor, a cut-off outside [1, T], a profile it does not fit)."""


@dataclass
class Sweep:
    """A finished sweep: its rows (neuron-major, k descending) and the behaviour statistics (JSON-able)."""

    rows: list[SweepRow]
    T: int
    backend: Backend
    episodes: int
    seed: int
    profile: str
    behaviour: dict[str, Any] = field(default_factory=dict)


def cutoff_list(T: int, cutoffs: Sequence[int] | None = None) -> list[int]:
    """The cut-offs to evaluate, descending: all of T..1, or the given ones plus T (the baseline needs it)."""
    if cutoffs is None:
        return list(range(T, 0, -1))
    bad = [k for k in cutoffs if not 1 <= k <= T]
    if bad:
        raise OptimizeError(f"cut-off {bad[0]} is outside [1, T = {T}]")
    return sorted(set(cutoffs) | {T}, reverse=True)


def episode_time_steps(length: int, T: int, k: int) -> int:
    """Time steps of an episode of ``length`` RL steps at cut-off k: T + (length − 1)·k (the first RL step runs T)."""
    return T + (length - 1) * k if length > 0 else 0


# ---------------------------------------------------------------------------------------------- accumulators
class _RowStats:
    """Sums over one (neuron, k) row's inferences, and per-episode totals."""

    def __init__(self, sizes: Sequence[int], episodes: int, T: int, k: int) -> None:
        self.n_layers = len(sizes)
        self.returns = np.zeros(episodes)
        self.lengths = np.zeros(episodes, np.int64)
        self.ep_time_steps = np.zeros(episodes, np.int64)
        self.ep_energy = np.zeros(episodes)
        self.spikes_layer = np.zeros(self.n_layers)
        self.inferences = 0
        self.time_steps = 0
        self.synops = 0.0
        self.latency = 0.0
        self.energy = 0.0
        self.spikes_max = 0.0
        self.latency_max = 0.0
        self.energy_max = 0.0
        self.first_profile = np.zeros(T)
        self.first_count = 0
        self.later_profile = np.zeros(k)
        self.later_count = 0

    def add(self, rows: np.ndarray, spikes: np.ndarray, k: int | np.ndarray, priced: np.ndarray,
            per_time: np.ndarray) -> None:
        """``rows`` (n,) episode indices; ``spikes`` (n, L) per layer; ``k`` the time steps each inference ran
        (one for all, or (n,) under an early exit); ``priced`` (n, 3); ``per_time`` (K,) summed over the n
        inferences, K the time steps the longest of them could run."""
        n = rows.size
        totals = spikes.sum(axis=1)
        steps = np.broadcast_to(np.asarray(k, np.int64), (n,))
        self.spikes_layer += spikes.sum(axis=0)
        self.inferences += n
        self.time_steps += int(steps.sum())
        self.ep_time_steps[rows] += steps
        k = per_time.size
        self.synops += float(priced[:, 2].sum())
        self.latency += float(priced[:, LATENCY_US].sum())
        self.energy += float(priced[:, ENERGY_UJ].sum())
        self.ep_energy[rows] += priced[:, ENERGY_UJ]
        self.spikes_max = max(self.spikes_max, float(totals.max()))
        self.latency_max = max(self.latency_max, float(priced[:, LATENCY_US].max()))
        self.energy_max = max(self.energy_max, float(priced[:, ENERGY_UJ].max()))
        if k == self.first_profile.size and self.first_count == 0:
            self.first_profile += per_time
            self.first_count += n
        elif k == self.later_profile.size:
            self.later_profile += per_time
            self.later_count += n
        else:  # the first RL step of a later episode (the int8 backend runs episodes one after another)
            self.first_profile += per_time
            self.first_count += n

    def row(self, neuron: NeuronKind, k: int, T: int, source: str, variance: float,
            rule: EarlyExit | None = None) -> SweepRow:
        inf = max(self.inferences, 1)
        total_spikes = float(self.spikes_layer.sum())
        return SweepRow(
            neuron=neuron, cutoff=k, T=T, source=source, episodes=int(self.returns.size),
            mean_return=float(self.returns.mean()), std_return=float(self.returns.std()),
            mean_length=float(self.lengths.mean()), std_length=float(self.lengths.std()),
            spikes_per_rl_step=total_spikes / inf, spikes_per_rl_step_max=self.spikes_max,
            spikes_per_layer=tuple(float(s) / inf for s in self.spikes_layer),
            spikes_per_time_step=total_spikes / max(self.time_steps, 1),
            time_steps_per_rl_step=self.time_steps / inf, time_steps_per_episode=float(self.ep_time_steps.mean()),
            synops_per_rl_step=self.synops / inf,
            latency_us=self.latency / inf, latency_max_us=self.latency_max,
            energy_uj=self.energy / inf, energy_max_uj=self.energy_max,
            energy_per_episode_uj=float(self.ep_energy.mean()),
            output_variance=variance, returns=tuple(float(r) for r in self.returns),
            exit_eps=None if rule is None else rule.eps, exit_m=None if rule is None else rule.m,
        )

    def profiles(self) -> dict[str, list[float]]:
        """Mean spikes at each time step of the first RL step and of the later ones (figure avgSpikes)."""
        first = (self.first_profile / self.first_count).tolist() if self.first_count else []
        later = (self.later_profile / self.later_count).tolist() if self.later_count else []
        return {"first": first, "later": later}


class _OutputStats:
    """Per-time-step decoded outputs of full-T RL steps: stable points, V(k), sample trajectories."""

    def __init__(self, T: int, eps: float) -> None:
        self.T = T
        self.eps = eps
        self.histogram = np.zeros(T + 1, np.int64)  # index j = stable point j (1..T)
        self.var_sum = np.zeros(T)  # Σ over RL steps of the suffix variance from time step k (index k − 1)
        self.count = 0
        self.samples: list[list[float]] = []
        self.sample_points: list[int] = []

    def add(self, u: torch.Tensor, sample_col: int | None, scale: np.ndarray, bias: np.ndarray) -> None:
        """``u`` (T, n, A): tanh of the decoded mean at every time step (the action in half-range units)."""
        u = u.double()
        T = u.shape[0]
        dev = (u - u[-1]).abs().amax(dim=2)  # (T, n)
        within = (dev <= self.eps).to(torch.int64)
        tail = within.flip(0).cumprod(0).sum(0)  # time steps at the end inside ε (≥ 1: the last one)
        points = (T - tail + 1).numpy()
        self.histogram += np.bincount(points, minlength=T + 1)
        c1 = u.flip(0).cumsum(0).flip(0)
        c2 = (u * u).flip(0).cumsum(0).flip(0)
        length = torch.arange(T, 0, -1, dtype=torch.float64)[:, None, None]
        var = (c2 / length - (c1 / length) ** 2).clamp_min(0.0).mean(dim=2)  # (T, n)
        self.var_sum += var.sum(dim=1).numpy()
        self.count += u.shape[1]
        if sample_col is not None and len(self.samples) < SAMPLE_STEPS:
            y = u[:, sample_col, 0].numpy() * float(scale[0]) + float(bias[0])
            self.samples.append([float(v) for v in y])
            self.sample_points.append(int(points[sample_col]))

    def variance(self) -> np.ndarray:
        return self.var_sum / max(self.count, 1)

    def summary(self) -> dict[str, Any]:
        hist = self.histogram[1:]
        n = int(hist.sum())
        mean = float((np.arange(1, self.T + 1) * hist).sum() / n) if n else math.nan
        return {
            "histogram": hist.tolist(), "mean": mean,
            "stable_fraction": float(hist[:-1].sum() / n) if n else math.nan,
            "output_variance": self.variance().tolist(),
            "samples": self.samples, "sample_stable_points": self.sample_points,
        }


# ---------------------------------------------------------------------------------------------- torch
class _SpikeTap:
    """Forward hooks on the neuron modules of ``actor.snn``: per-episode (batch row) spike counts per layer and
    per time step of the last forward pass. Attach after :meth:`SpikingActor.set_neuron` (which replaces them)."""

    def __init__(self, actor: SpikingActor) -> None:
        self.actor = actor
        self.rows: list[torch.Tensor | None] = []
        self.per_time: list[torch.Tensor | None] = []
        self.last_layer_final: torch.Tensor | None = None
        self._handles: list[Any] = []

    def attach(self) -> None:
        self.detach()
        n = len(self.actor.snn.lifs)
        self.rows, self.per_time = [None] * n, [None] * n
        for i, lif in enumerate(self.actor.snn.lifs):
            self._handles.append(lif.register_forward_hook(self._hook(i, i == n - 1)))

    def _hook(self, i: int, last: bool):
        def hook(_module, _inputs, output) -> None:
            spikes = output[0].detach()  # (K, B, N)
            self.rows[i] = spikes.sum(dim=(0, 2))
            self.per_time[i] = spikes.sum(dim=(1, 2))
            if last:  # what the decoder is charged for: the final step's spikes, or (rate) every one counted
                rate = self.actor.params.readout is Readout.RATE
                self.last_layer_final = spikes.sum(dim=(0, 2)) if rate else spikes[-1].sum(dim=1)
        return hook

    def detach(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, L) spikes per layer, (K,) spikes per time step (all layers, all rows), (n,) final last-layer spikes."""
        if any(r is None for r in self.rows) or self.last_layer_final is None:
            raise OptimizeError("cannot count spikes per episode: the actor's neuron modules were not called "
                                "(dock.train.snn changed how SpikingMLP runs its layers)")
        rows = torch.stack(self.rows, dim=1).numpy().astype(np.float64)  # type: ignore[arg-type]
        per_time = torch.stack(self.per_time).sum(0).numpy().astype(np.float64)  # type: ignore[arg-type]
        out = self.last_layer_final.numpy().astype(np.float64)
        self.rows = [None] * len(self.rows)
        self.per_time = [None] * len(self.per_time)
        self.last_layer_final = None
        return rows, per_time, out


def keep_carried_rows(actor: SpikingActor, keep: torch.Tensor, batch: int) -> None:
    """Drop finished episodes from the SLeaky carry: keep rows ``keep`` of a ``batch``-row carried membrane."""
    for fc, lif in zip(actor.snn.fcs, actor.snn.lifs):
        if isinstance(lif, SLeaky) and lif.carrying:
            carried = lif.initial(torch.zeros(batch, fc.out_features))
            lif.continue_(carried.index_select(0, keep))  # already ≥ 0: continue_'s clamp changes nothing


def _torch_row(actor: SpikingActor, env_list: list[gym.Env], seeds: Sequence[int], neuron: NeuronKind, k: int,
               pricing: AffinePricing, bar, outputs: _OutputStats | None, max_steps: int | None = None) -> _RowStats:
    """One (neuron, k): every episode in lockstep, one batched actor call per RL step (at most ``max_steps``)."""
    T = actor.params.time_steps
    actor.set_neuron(neuron, k)  # resets the membranes: the first act runs T time steps
    tap = _SpikeTap(actor)
    tap.attach()
    sizes = tuple(fc.out_features for fc in actor.snn.fcs)
    stats = _RowStats(sizes, len(seeds), T, k)
    scale = actor.action_scale.numpy()
    bias = actor.action_bias.numpy()
    obs = np.stack([np.asarray(e.reset(seed=s)[0], np.float32) for e, s in zip(env_list, seeds)])
    live = np.arange(len(env_list))
    checked = False
    try:
        while live.size:
            action, rec, steps = actor.act(torch.from_numpy(obs[live]), record=True)
            spikes, per_time, out_spikes = tap.take()
            if not checked:  # the hooks see exactly what the record counts
                if not np.allclose(spikes.sum(axis=0), rec.per_layer_total):
                    raise OptimizeError("per-episode spike counts disagree with the actor's SpikeRecord")
                checked = True
            stats.add(live, spikes, steps, pricing.price(spikes, None, steps, out_spikes), per_time)
            if outputs is not None and steps == T:
                with torch.no_grad():
                    u = torch.tanh(actor.dec_mean(rec.last_spikes))
                outputs.add(u, 0 if live[0] == 0 else None, scale, bias)
            live = _step_lockstep(actor, env_list, obs, live, action.numpy(), stats, max_steps)
            bar.update(1)
    finally:
        tap.detach()
    return stats


def _step_lockstep(actor: SpikingActor, env_list: list[gym.Env], obs: np.ndarray, live: np.ndarray, act: np.ndarray,
                   stats: _RowStats, max_steps: int | None) -> np.ndarray:
    """Step every live episode with its row of ``act``; drop the ended ones (and their carried SLeaky rows).
    Returns the episodes still live."""
    done = np.zeros(live.size, bool)
    for j, i in enumerate(live):
        nxt, reward, term, trunc, _ = env_list[i].step(act[j])
        stats.returns[i] += float(reward)
        stats.lengths[i] += 1
        obs[i] = nxt
        done[j] = term or trunc or (max_steps is not None and stats.lengths[i] >= max_steps)
    if done.any():
        keep = np.flatnonzero(~done)
        keep_carried_rows(actor, torch.from_numpy(keep), live.size)
        live = live[keep]
    return live


def _torch_exit_row(actor: SpikingActor, env_list: list[gym.Env], seeds: Sequence[int], neuron: NeuronKind,
                    rule: EarlyExit, pricing: AffinePricing, bar, max_steps: int | None = None) -> _RowStats:
    """One (neuron, ε, m) early-exit row, bounded by T: every episode in lockstep, as :func:`_torch_row`."""
    T = actor.params.time_steps
    actor.set_neuron(neuron, T)
    policy = EarlyExitPolicy(actor, rule)
    policy.reset()
    stats = _RowStats(tuple(fc.out_features for fc in actor.snn.fcs), len(seeds), T, T)
    obs = np.stack([np.asarray(e.reset(seed=s)[0], np.float32) for e, s in zip(env_list, seeds)])
    live = np.arange(len(env_list))
    first = True
    while live.size:
        action, rec = policy.act(torch.from_numpy(obs[live]))
        spikes = rec.spikes.numpy().astype(np.float64)
        steps = rec.steps.numpy()
        # the decoder is read at every time step under the rule; on the first RL step only at the last (a rate
        # readout: its counters count every last-layer spike of the step)
        if first:
            out_t = rec.spikes[:, -1] if actor.params.readout is Readout.RATE else rec.last_spikes.sum(dim=1)
        else:
            out_t = rec.decoder_spikes
        out = out_t.numpy().astype(np.float64)
        first = False
        stats.add(live, spikes, steps, pricing.price(spikes, None, steps, out), rec.per_time.sum(dim=1).numpy())
        live = _step_lockstep(actor, env_list, obs, live, action.numpy(), stats, max_steps)
        bar.update(1)
    return stats


def _sweep_torch(actor: SpikingActor, meta: dict[str, Any], cutoffs: list[int], neurons: Sequence[NeuronKind],
                 seeds: Sequence[int], pricing: AffinePricing, bar, stable_eps: float,
                 max_steps: int | None, exits: Sequence[EarlyExit] = (),
                 exit_pricing: AffinePricing | None = None) -> tuple[list[SweepRow], dict]:
    T = actor.params.time_steps
    env_list = [make_run_env(meta) for _ in seeds]
    rows, behaviour = [], {"stable_points": {}, "spikes_per_time_step": {}, "returns": {}}
    for neuron in neurons:
        outputs = _OutputStats(T, stable_eps)
        variance = np.full(T, math.nan)
        for k in cutoffs:
            bar.set_description(f"{neuron.value} k={k}")
            stats = _torch_row(actor, env_list, seeds, neuron, k, pricing, bar, outputs if k == T else None, max_steps)
            if k == T:
                variance = outputs.variance()
                behaviour["stable_points"][neuron.value] = outputs.summary()
            rows.append(stats.row(neuron, k, T, Backend.TORCH.value, float(variance[k - 1])))
            behaviour["spikes_per_time_step"].setdefault(neuron.value, {})[str(k)] = stats.profiles()
            behaviour["returns"].setdefault(neuron.value, {})[str(k)] = list(rows[-1].returns)
            _set_total(bar, len(rows), len(cutoffs) * len(neurons))
        for rule in exits:
            bar.set_description(f"{neuron.value} exit ε={rule.eps:g} m={rule.m}")
            stats = _torch_exit_row(actor, env_list, seeds, neuron, rule, exit_pricing or pricing, bar, max_steps)
            rows.append(stats.row(neuron, T, T, Backend.TORCH.value, math.nan, rule))
            behaviour["returns"].setdefault(neuron.value, {})[exit_key(rule)] = list(rows[-1].returns)
    for e in env_list:
        e.close()
    actor.set_neuron(NeuronKind.LEAKY)
    return rows, behaviour


# ---------------------------------------------------------------------------------------------- int8
def exported_int8_network(run_dir: Path):
    """The run exported exactly as ``neurehab export --quant int8`` does, signed with a throw-away key, then
    verified and loaded: the :class:`~neuromorphic_coproc.quant.QuantisedNetwork` the chip would run."""
    with tempfile.TemporaryDirectory(prefix="neurehab-optimize-") as tmp:
        pem, _ = generate_keypair()
        key, _pub = save_keypair(Path(tmp) / "sweep.key", pem)
        image = Path(tmp) / "actor-int8.img"
        export_run(Path(run_dir), image, key, Quantisation.INT8)
        return load_image(image.read_bytes(), [public_key_from_private_pem(pem)]).network


def exit_key(rule: EarlyExit) -> str:
    """How an early-exit row is named in ``behaviour.json`` beside the cut-offs: ``exit:ε:m``."""
    return f"exit:{rule.eps:g}:{rule.m}"


def _sweep_int8(network, meta: dict[str, Any], cutoffs: list[int], neurons: Sequence[NeuronKind],
                seeds: Sequence[int], profile: ChipProfile, bar, max_steps: int | None,
                exits: Sequence[EarlyExit] = ()) -> tuple[list[SweepRow], dict]:
    T = network.T
    env = make_run_env(meta)
    rows, behaviour = [], {"stable_points": {}, "spikes_per_time_step": {}, "returns": {}}
    runs = [(k, None) for k in cutoffs] + [(T, rule) for rule in exits]
    for neuron in neurons:
        for k, rule in runs:
            bar.set_description(f"int8 {neuron.value} " + (f"k={k}" if rule is None else f"exit ε={rule.eps:g} m={rule.m}"))
            emulator = Emulator(dataclasses.replace(network, neuron=ChipNeuron(neuron.value), tau=k, early_exit=rule),
                                profile)
            stats = _RowStats(network.hidden, len(seeds), T, k)
            for ep, seed in enumerate(seeds):
                emulator.reset()
                obs, _ = env.reset(seed=seed)
                idx = np.array([ep])
                while True:
                    res = emulator.step(obs)
                    c = res.counters
                    spikes = np.asarray([c.spikes_per_layer], np.float64)
                    priced = np.array([[res.latency_us, res.energy_uj, float(c.synops)]])
                    per_time = np.asarray(c.spikes_per_time_step, np.float64)
                    if rule is not None:  # an early exit ran e ≤ the bound's time steps: the rest had no spikes
                        per_time = np.pad(per_time, (0, (T if res.first_step else k) - per_time.size))
                    stats.add(idx, spikes, c.time_steps, priced, per_time)
                    obs, reward, term, trunc, _ = env.step(res.action)
                    stats.returns[ep] += float(reward)
                    stats.lengths[ep] += 1
                    bar.update(1)
                    if term or trunc or (max_steps is not None and stats.lengths[ep] >= max_steps):
                        break
            rows.append(stats.row(neuron, k, T, Backend.INT8.value, math.nan, rule))
            name = str(k) if rule is None else exit_key(rule)
            if rule is None:
                behaviour["spikes_per_time_step"].setdefault(neuron.value, {})[name] = stats.profiles()
            behaviour["returns"].setdefault(neuron.value, {})[name] = list(rows[-1].returns)
            _set_total(bar, len(rows), len(runs) * len(neurons))
    env.close()
    return rows, behaviour


# ---------------------------------------------------------------------------------------------- entry
class _NoBar:
    n = 0
    total = None

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_description(self, _text: str) -> None:
        pass

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        pass


def _set_total(bar, done_rows: int, all_rows: int) -> None:
    """Once a row has finished, the steps per row are known: size the bar for all rows."""
    if bar.total is None and done_rows:
        bar.total = int(round(bar.n / done_rows * all_rows))
        bar.refresh()


def run_sweep(
    run_dir: Path,
    *,
    backend: Backend = Backend.TORCH,
    episodes: int = DEFAULT_EPISODES,
    seed: int = EVAL_SEED,
    cutoffs: Sequence[int] | None = None,
    neurons: Sequence[NeuronKind] = (NeuronKind.LEAKY, NeuronKind.SLEAKY),
    profile: ChipProfile | None = None,
    stable_eps: float = DEFAULT_STABLE_EPS,
    max_steps: int | None = None,
    progress: bool = True,
    exits: Sequence[EarlyExit] = (),
) -> Sweep:
    """Sweep a run's actor (module docstring). Episode i of every row resets with ``seed + i``; ``max_steps``
    caps each episode (quick checks; the env's own end otherwise). ``exits``: an early-exit row (bounded by T,
    :mod:`dock.spttq.early_exit`) for each (ε, m) and neuron, after that neuron's cut-offs.

    Raises :class:`OptimizeError` for an ANN actor, a cut-off outside [1, T] or a network the profile cannot
    hold; :class:`~envs.config.ConfigError` / :class:`~dock.train.checkpoint.CheckpointError` for a bad run dir.
    """
    if episodes < 1:
        raise OptimizeError(f"episodes must be at least 1, got {episodes}")
    if max_steps is not None and max_steps < 1:
        raise OptimizeError(f"max_steps must be at least 1, got {max_steps}")
    if not 0.0 < stable_eps < 1.0:
        raise OptimizeError(f"the stable-point tolerance {stable_eps} must be in (0, 1) (a fraction of the action half-range)")
    actor, meta, env = load_actor(Path(run_dir))
    env.close()
    if not getattr(actor, "spiking", False):
        raise OptimizeError(f"run {str(run_dir)!r} has an ANN actor ({meta['algo']}); SPTTQ needs a spiking actor "
                            "(an hsac or ssac run)")
    T = actor.params.time_steps
    ks = cutoff_list(T, cutoffs)
    profile = profile or load_profile("loihi")
    sizes = tuple(fc.out_features for fc in actor.snn.fcs)
    # torch counts are priced as the int8 image would run them, on a profile that only runs float32 as float32
    quants = profile.limits.quantisations
    quant = Quantisation.INT8 if backend is Backend.INT8 or Quantisation.INT8 in quants else quants[0]
    shape = NetworkShape(obs_dim=actor.snn.fcs[0].in_features, act_dim=actor.dec_mean.out_features, hidden=sizes, T=T,
                         quant=quant, readout=actor.params.readout)
    try:
        profile.check(shape)
    except ProfileLimitExceeded as exc:
        raise OptimizeError(f"the actor does not fit chip profile {profile.name!r}: {exc}") from None
    seeds = [seed + i for i in range(episodes)]
    if progress:  # a tqdm bar on a terminal, one line per row and per 10 % in a log or pipe (dock.progress)
        bar = progress_bar(None, unit="step", stream=sys.stderr)
    else:
        bar = _NoBar()
    try:
        if backend is Backend.TORCH:
            pricing = AffinePricing.probe(profile.cost_model(shape), sizes)
            # a rate readout under an early exit decodes at every time step: priced as such (profiles docstring)
            exit_pricing = AffinePricing.probe(profile.cost_model(dataclasses.replace(shape, early_exit=True)), sizes)
            rows, behaviour = _sweep_torch(actor, meta, ks, neurons, seeds, pricing, bar, stable_eps, max_steps, exits,
                                           exit_pricing)
        else:
            network = exported_int8_network(Path(run_dir))
            try:
                profile.check(network_shape(network))
            except ProfileLimitExceeded as exc:
                raise OptimizeError(f"the int8 image does not fit chip profile {profile.name!r}: {exc}") from None
            rows, behaviour = _sweep_int8(network, meta, ks, neurons, seeds, profile, bar, max_steps, exits)
    finally:
        bar.close()
    behaviour.update({"stable_eps": stable_eps, "T": T, "max_steps": max_steps, "action_scale": actor.action_scale.tolist(),
                      "action_bias": actor.action_bias.tolist()})
    return Sweep(rows=rows, T=T, backend=backend, episodes=episodes, seed=seed, profile=profile.name, behaviour=behaviour)
