"""Cross-checks of the NIR path by implementations we did not write: snnTorch's and Norse's readers run a graph
time step by time step, and every layer's spikes and every action are compared with our float32 emulator.

Three checks (docs/nir.md; ``benchmarks/nir_crosscheck.py`` measures them, ``tests/test_nir_crosscheck.py``
runs them small):

1. **ours → snnTorch**: a run's actor exported by :func:`neuromorphic_coproc.nir_graph.spec_to_graph`, loaded
   by ``snntorch.import_nir.import_from_nir``, against the emulator of the same spec, on observations recorded
   closed-loop in the run's environment;
2. **snnTorch → ours**: a network built and trained with snnTorch (``Leaky(reset_mechanism="zero")``, its
   default ``reset_delay=True``), written by ``snntorch.export_nir.export_to_nir``, imported by
   :func:`~neuromorphic_coproc.nir_graph.graph_to_spec`, against snnTorch running the trained network;
3. **Norse → ours**: a hand-built Affine–LIF–…–Affine graph in Norse's convention (R = 1), run by
   ``norse.torch.from_nir``, against the emulator of its import (dt = Norse's).

A graph is run the way the chip runs an RL step (:mod:`neuromorphic_coproc.nir_graph`, "What NIR cannot
express"): K = T on an episode's first RL step, τ later, or fewer under the early exit; Leaky states zeroed
before each RL step, SLeaky states carried with max(·, 0); the mean read at t = K (``last``) or averaged over
t = 1..K (``rate``); action = tanh(mean)·scale + bias. :func:`stack_trace` is that protocol, written once for
any :class:`StackNet`.
"""

from __future__ import annotations

import contextlib
import io
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from dock.image.export import actor_to_spec
from dock.train.run_folder import load_actor
from envs.episode import run_episode
from neuromorphic_coproc.emulator import Emulator
from neuromorphic_coproc.network import NeuronKind, Readout, SpikingActorSpec
from neuromorphic_coproc.nir_graph import neuron_nodes

NEAR_THRESHOLD = 1e-5
"""A membrane this close to V_th may fire in one float32 implementation and not in another (summation order)."""
RECORD_SEED = 60_000
"""First episode seed of the recorded observations (apart from training 0…, evaluation 10000…, validation 20000…)."""


@dataclass(frozen=True, eq=False)
class StepTrace:
    """One RL step of one implementation: the decoded mean and action (A,) and each layer's spikes (K, n) bool."""

    mean: np.ndarray
    action: np.ndarray
    spikes: tuple[np.ndarray, ...]
    near_threshold: int = 0  # the emulator's membranes within NEAR_THRESHOLD of V_th (0 for other stacks)
    first: bool = False  # an episode's first RL step


class StackNet(Protocol):
    """One network of another stack, driven a time step at a time."""

    def zero(self) -> None:
        """Every neuron state to zero (an episode's reset; a Leaky RL step's start)."""

    def carry(self) -> None:
        """SLeaky between RL steps: every membrane to max(v, 0)."""

    def tick(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """One time step on the (normalised) input: the output vector and each layer's spikes (1-D bool)."""


# ---------------------------------------------------------------------------------------------- our side
def emulator_trace(spec: SpikingActorSpec, episodes: Sequence[np.ndarray]) -> list[StepTrace]:
    """The float32 emulator of ``spec`` on each episode's observations (reset at each episode's start)."""
    emu = Emulator(spec, near_threshold_eps=NEAR_THRESHOLD)
    out: list[StepTrace] = []
    for obs_seq in episodes:
        emu.reset()
        for obs in obs_seq:
            r = emu.step(obs)
            out.append(StepTrace(np.array(r.mean, np.float32), np.array(r.action, np.float32), emu.spike_trains(),
                                 int(r.counters.near_threshold or 0), r.first_step))
    return out


def stack_trace(net: StackNet, spec: SpikingActorSpec, episodes: Sequence[np.ndarray]) -> list[StepTrace]:
    """Another stack's ``net`` run by the chip's RL-step protocol (module docstring), with the header, readout,
    early exit, normalisation and action map of ``spec`` (the graph's metadata, read by our import)."""
    act = spec.act_dim
    out: list[StepTrace] = []
    for obs_seq in episodes:
        net.zero()
        first = True
        for obs in obs_seq:
            if spec.neuron is NeuronKind.LEAKY:
                net.zero()
            x = ((np.asarray(obs, np.float32) - spec.obs_offset) * spec.obs_scale).astype(np.float32)
            k, k_first = spec.time_steps(first), first
            rule = None if first else spec.early_exit
            outs: list[np.ndarray] = []
            spikes: list[list[np.ndarray]] = [[] for _ in spec.hidden]
            prev_u, calm, mean = None, 0, np.zeros(act, np.float32)
            for _ in range(k):
                y, s = net.tick(x)
                outs.append(np.asarray(y[:act], np.float32))
                for li, layer_spikes in enumerate(s):
                    spikes[li].append(layer_spikes)
                mean = outs[-1] if spec.readout is Readout.LAST else np.mean(np.stack(outs), axis=0, dtype=np.float32)
                if rule is not None:
                    u = np.tanh(mean).astype(np.float32)
                    if prev_u is not None:
                        calm = calm + 1 if float(np.abs(u - prev_u).max()) < np.float32(rule.eps) else 0
                    prev_u = u
                    if calm >= rule.m:
                        break
            if spec.neuron is NeuronKind.SLEAKY:
                net.carry()
            first = False
            action = (np.tanh(mean) * spec.action_scale + spec.action_bias).astype(np.float32)
            out.append(StepTrace(mean, action, tuple(np.stack(s) for s in spikes), first=k_first))
    return out


def compare(reference: Sequence[StepTrace], other: Sequence[StepTrace]) -> dict[str, Any]:
    """Figures of two traces of the same RL steps: max |Δaction| and |Δmean| (all steps, and the steps whose
    spikes agree everywhere), spike mismatches per layer (neuron × time-step entries that differ), the
    reference's spikes per layer, RL steps whose time-step count or spikes differ, and of those the ones in
    which either trace's emulator saw a membrane within :data:`NEAR_THRESHOLD` of V_th (where float32 rounding
    of a long sum decides the spike) — and each episode's first mismatching RL step counted apart, since under
    SLeaky a flipped spike changes the carried membranes and so later RL steps."""
    if len(reference) != len(other):
        raise ValueError(f"traces of {len(reference)} and {len(other)} RL steps")
    n_layers = len(reference[0].spikes) if reference else 0
    mismatch = [0] * n_layers
    total = [0] * n_layers
    k_diff = steps_diff = near_diff = first_diff = first_near = 0
    max_act = max_mean = max_act_agree = 0.0
    seen_in_episode = False
    for a, b in zip(reference, other):
        if a.first:
            seen_in_episode = False
        d_act = float(np.max(np.abs(a.action.astype(np.float64) - b.action)))
        max_act = max(max_act, d_act)
        max_mean = max(max_mean, float(np.max(np.abs(a.mean.astype(np.float64) - b.mean))))
        near = a.near_threshold + b.near_threshold > 0
        if a.spikes[0].shape[0] != b.spikes[0].shape[0]:
            k_diff += 1
            differs = True
        else:
            differs = False
            for li, (sa, sb) in enumerate(zip(a.spikes, b.spikes)):
                m = int(np.count_nonzero(sa != sb))
                mismatch[li] += m
                total[li] += int(np.count_nonzero(sa))
                differs = differs or m > 0
        steps_diff += differs
        near_diff += differs and near
        if differs and not seen_in_episode:
            first_diff += 1
            first_near += near
            seen_in_episode = True
        if not differs:
            max_act_agree = max(max_act_agree, d_act)
    return {"rl_steps": len(reference), "max_action_diff": max_act, "max_mean_diff": max_mean,
            "max_action_diff_where_spikes_agree": max_act_agree, "spike_mismatches": mismatch,
            "reference_spikes": total, "rl_steps_with_spike_mismatch": steps_diff,
            "of_which_near_threshold": near_diff, "episodes_with_mismatch": first_diff,
            "first_mismatches_near_threshold": first_near, "rl_steps_with_other_K": k_diff}


def record_observations(run_dir: Path, observations: int, max_steps: int) -> tuple[SpikingActorSpec, list[np.ndarray]]:
    """A run's spec and at least ``observations`` observations recorded closed-loop with its float32 emulator
    in the run's environment: whole episodes (seeds :data:`RECORD_SEED`, …; at most ``max_steps`` RL steps
    each) until there are enough."""
    actor, _meta, env = load_actor(run_dir)
    spec = actor_to_spec(actor)
    emu = Emulator(spec)
    recorded: list[np.ndarray] = []
    ep = 0
    while sum(len(r) for r in recorded) < observations:
        obs_seq: list[np.ndarray] = []
        emu.reset()

        def act(obs: np.ndarray) -> np.ndarray:
            obs_seq.append(np.asarray(obs, np.float32))
            return emu.step(obs).action

        run_episode(env, act, RECORD_SEED + ep, max_steps=max_steps)
        recorded.append(np.stack(obs_seq))
        ep += 1
    return spec, recorded


# ---------------------------------------------------------------------------------------------- snnTorch
class SnnTorchNet:
    """A torch module whose neurons are snnTorch ``Leaky`` modules with ``init_hidden=True`` (the state lives in
    each module's ``mem``), e.g. what ``import_from_nir`` returns or an ``nn.Sequential`` built with snnTorch."""

    def __init__(self, module: torch.nn.Module, leaky: Sequence[torch.nn.Module]) -> None:
        self.module = module.eval()
        self.leaky = list(leaky)
        self._spikes: list[np.ndarray | None] = [None] * len(self.leaky)
        for i, m in enumerate(self.leaky):
            m.register_forward_hook(self._hook(i))

    def _hook(self, i: int):
        def hook(_m: torch.nn.Module, _inp: Any, out: Any) -> None:
            spk = out[0] if isinstance(out, tuple) else out
            self._spikes[i] = spk.detach().numpy().reshape(-1) > 0
        return hook

    def zero(self) -> None:
        for m in self.leaky:
            m.mem = torch.zeros(0)  # snnTorch re-creates zeros of the input's shape at the next call

    def carry(self) -> None:
        for m in self.leaky:
            m.mem = m.mem.clamp(min=0)

    def tick(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        with torch.no_grad():
            y = self.module(torch.from_numpy(np.asarray(x, np.float32)))
        y = y[0] if isinstance(y, tuple) else y
        return y.detach().numpy().reshape(-1), list(self._spikes)


def snntorch_from_nir(graph: Any) -> SnnTorchNet:
    """snnTorch's own reader (``import_from_nir``) on ``graph``; neurons in the graph's chain order."""
    from snntorch import Leaky  # lazy: an optional extra (nir-check)
    from snntorch.import_nir import import_from_nir

    order = neuron_nodes(graph)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = _quiet(import_from_nir, graph)
    mods = dict(module.named_modules())
    leaky = [mods[name] for name in order]
    if not all(isinstance(m, Leaky) for m in leaky):
        raise TypeError(f"snnTorch mapped the neurons to {[type(m).__name__ for m in leaky]}, not Leaky")
    return SnnTorchNet(module, leaky)


def _quiet(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """snnTorch's reader prints progress lines; keep them out of the benchmark's and the tests' output."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


def train_snntorch_actor(obs_dim: int, hidden: Sequence[int], act_dim: int, T: int, *, steps: int, seed: int,
                         beta: float = 0.85, threshold: float = 1.0) -> tuple[torch.nn.Sequential, list[Any]]:
    """A spiking regressor built and trained with snnTorch alone: ``Linear → Leaky(reset_mechanism="zero")`` per
    hidden layer, then a ``Linear`` decoder read at the last of T time steps (direct encoding), trained by BPTT
    with snnTorch's default surrogate for ``steps`` Adam steps to map x to tanh(A·x) for a fixed random A.
    β and V_th are per-neuron tensors: with scalars ``export_to_nir`` writes 0-d LIF parameters that its own
    ``infer_types`` rejects (docs/nir.md). Returns the network and its Leaky modules."""
    import snntorch as snn  # lazy: an optional extra (nir-check)

    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    mods: list[torch.nn.Module] = []
    leaky = []
    fan_in = obs_dim
    for h in hidden:
        lin = torch.nn.Linear(fan_in, h)
        with torch.no_grad():  # the project's init gain (ARCHITECTURE.md): every layer fires
            lin.weight.mul_(3.0)
            lin.bias.mul_(3.0)
        lif = snn.Leaky(beta=torch.full((h,), beta), threshold=torch.full((h,), threshold), reset_mechanism="zero",
                        init_hidden=True)
        mods += [lin, lif]
        leaky.append(lif)
        fan_in = h
    mods.append(torch.nn.Linear(fan_in, act_dim))
    net = torch.nn.Sequential(*mods)
    target_map = torch.randn(act_dim, obs_dim, generator=gen) / math.sqrt(obs_dim)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(steps):
        x = torch.randn(64, obs_dim, generator=gen)
        for m in leaky:
            m.mem = torch.zeros(0)
        for _t in range(T):
            y = net(x)
        loss = torch.mean((y - torch.tanh(x @ target_map.T)) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
    for m in leaky:
        m.mem = torch.zeros(0)
    return net.eval(), leaky


def snntorch_export(net: torch.nn.Module, obs_dim: int) -> Any:
    """snnTorch's own writer: ``export_to_nir`` with an unbatched sample (a batched one gives the input node
    shape [1, obs_dim], which ``infer_types`` rejects; docs/nir.md)."""
    from snntorch.export_nir import export_to_nir  # lazy: an optional extra (nir-check)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _quiet(export_to_nir, net, torch.zeros(obs_dim))


# ---------------------------------------------------------------------------------------------- Norse
class NorseNet:
    """A graph run by Norse's reader (``norse.torch.from_nir``): nirtorch's executor with Norse's LIF cells,
    the state passed in and out of each call."""

    def __init__(self, graph: Any, dt: float) -> None:
        import norse.torch as norse  # lazy: an optional extra (nir-check)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.module = norse.from_nir(graph, dt=dt).eval()
        self.order = neuron_nodes(graph)
        mods = dict(self.module.named_modules())
        self._spikes: dict[str, np.ndarray] = {}
        for name in self.order:
            mods[name].register_forward_hook(self._hook(name))
        self.state: Any = None

    def _hook(self, name: str):
        def hook(_m: torch.nn.Module, _inp: Any, out: Any) -> None:
            self._spikes[name] = out[0].detach().numpy().reshape(-1) > 0
        return hook

    def zero(self) -> None:
        self.state = None  # Norse starts each cell at v = v_leak (0 here)

    def carry(self) -> None:
        if self.state is None:
            return
        for name in self.order:
            (cell_state,) = self.state.state[name]
            self.state.state[name] = (cell_state._replace(v=cell_state.v.clamp(min=0)),)

    def tick(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        with torch.no_grad():
            y, self.state = self.module(torch.from_numpy(np.asarray(x, np.float32)), self.state)
        return y.detach().numpy().reshape(-1), [self._spikes[n] for n in self.order]


def norse_graph(obs_dim: int, hidden: Sequence[int], act_dim: int, *, seed: int, tau: float = 0.01,
                threshold: float = 0.2, dt: float = 1e-3) -> Any:
    """A hand-built Affine → LIF → … → Affine graph in Norse's convention (R = 1, v_leak = 0: its ``from_nir``
    warns on any other R), weights drawn so that every layer fires at ``tau``/``dt``."""
    import nir  # lazy: an optional extra (nir-check)

    rng = np.random.default_rng(seed)
    nodes: dict[str, Any] = {"input": nir.Input(input_type={"input": np.array([obs_dim])})}
    edges = []
    prev, fan_in = "input", obs_dim
    gain = 1.0 / (dt / tau)  # undo the input's dt/τ so the membranes reach V_th
    for i, h in enumerate(hidden):
        bound = 3.0 * threshold * gain / math.sqrt(fan_in)
        nodes[f"fc{i}"] = nir.Affine(weight=rng.uniform(-bound, bound, (h, fan_in)).astype(np.float32),
                                     bias=rng.uniform(-bound, bound, h).astype(np.float32))
        nodes[f"lif{i}"] = nir.LIF(tau=np.full(h, tau, np.float32), r=np.ones(h, np.float32),
                                   v_leak=np.zeros(h, np.float32), v_threshold=np.full(h, threshold, np.float32),
                                   v_reset=np.zeros(h, np.float32))
        edges += [(prev, f"fc{i}"), (f"fc{i}", f"lif{i}")]
        prev, fan_in = f"lif{i}", h
    bound = 1.0 / math.sqrt(fan_in)
    nodes["decoder"] = nir.Affine(weight=rng.uniform(-bound, bound, (act_dim, fan_in)).astype(np.float32),
                                  bias=rng.uniform(-bound, bound, act_dim).astype(np.float32))
    nodes["output"] = nir.Output(output_type={"output": np.array([act_dim])})
    edges += [(prev, "decoder"), ("decoder", "output")]
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata={})


def random_episodes(obs_dim: int, episodes: int, steps: int, seed: int) -> list[np.ndarray]:
    """Standard-normal observations, ``episodes`` × ``steps`` (for networks not tied to an environment)."""
    rng = np.random.default_rng(seed)
    return [rng.standard_normal((steps, obs_dim)).astype(np.float32) for _ in range(episodes)]
