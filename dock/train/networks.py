"""Actors and critics for SAC: ANN (ReLU) and spiking (Leaky + OWS) variants, shapes as in the paper's appendix.

* :class:`AnnActor` / :class:`SpikingActor` — squashed Gaussian policies. The sampled pre-squash action
  u ~ N(μ, σ) becomes a = tanh(u)·action_scale + action_bias; log σ is squashed into [−5, 2] by a tanh
  (CleanRL's parametrisation). The spiking actor's μ and log σ are two OWS decoders of the last hidden
  layer's spikes at the final time step (the paper's), or of their mean over the time steps
  (``readout: rate``, :func:`dock.train.snn.readout_sequence`).
* :class:`TwinQ` — the two ANN Q-networks evaluated as one batched network (stacked weights, ``baddbmm``):
  the same maths as two separate MLPs, half the kernel launches.
* :class:`TwinSpikingQ` — two spiking Q-networks for SSAC (direct-encoded (s, a), OWS scalar output).

Observations pass through a fixed affine normalisation (``obs_offset``, ``obs_scale`` buffers) derived from
the observation space where it is bounded, identity otherwise; it travels with the actor into the image.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from dock.train.mixed_precision import Bf16Weights
from dock.train.snn import NeuronKind, SpikingMLP, SpikingParams, ows_fan_in_init, readout_final

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


def observation_normalisation(space: gym.spaces.Box) -> tuple[np.ndarray, np.ndarray]:
    """(offset, scale) mapping a bounded observation box onto [−1, 1]; identity on unbounded dimensions."""
    low = space.low.astype(np.float64)
    high = space.high.astype(np.float64)
    bounded = np.isfinite(low) & np.isfinite(high) & (high - low < 1e6) & (high > low)
    # unbounded dimensions become [−1, 1] before the arithmetic: the identity, and no ``inf + (−inf)`` warning
    # (every Gymnasium MuJoCo task declares its observation box as (−inf, inf))
    lo, hi = np.where(bounded, low, -1.0), np.where(bounded, high, 1.0)
    offset = (hi + lo) / 2.0
    scale = 2.0 / (hi - lo)
    return offset.astype(np.float32), scale.astype(np.float32)


class _PolicyHead(nn.Module):
    """Shared squashed-Gaussian machinery; subclasses produce (mean, log_std) from normalised observations."""

    def _init_buffers(self, obs_space: gym.spaces.Box, act_space: gym.spaces.Box) -> None:
        offset, scale = observation_normalisation(obs_space)
        self.register_buffer("obs_offset", torch.as_tensor(offset))
        self.register_buffer("obs_scale", torch.as_tensor(scale))
        high = torch.as_tensor(act_space.high, dtype=torch.float32)
        low = torch.as_tensor(act_space.low, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2.0)
        self.register_buffer("action_bias", (high + low) / 2.0)

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_offset) * self.obs_scale

    @staticmethod
    def squash_log_std(raw: torch.Tensor) -> torch.Tensor:
        return LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1.0)

    def get_action(self, obs: torch.Tensor, **kw) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(sampled action, its log-probability [B, 1], deterministic action)."""
        mean, log_std = self(obs, **kw)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        y = torch.tanh(u)
        action = y * self.action_scale + self.action_bias
        # log N(u; μ, σ) − log|da/du|, summed over action dimensions
        log_prob = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        log_prob = log_prob - torch.log(self.action_scale * (1 - y.pow(2)) + 1e-6)
        return action, log_prob.sum(1, keepdim=True), torch.tanh(mean) * self.action_scale + self.action_bias

    def deterministic(self, obs: torch.Tensor, **kw) -> torch.Tensor:
        mean, _ = self(obs, **kw)
        return torch.tanh(mean) * self.action_scale + self.action_bias


class AnnActor(_PolicyHead):
    """ReLU MLP actor (ASAC): hidden layers as configured, then linear heads for μ and log σ."""

    spiking = False

    def __init__(self, obs_space: gym.spaces.Box, act_space: gym.spaces.Box, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self._init_buffers(obs_space, act_space)
        dims = (int(np.prod(obs_space.shape)),) + tuple(hidden)
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.body = nn.Sequential(*layers)
        act_dim = int(np.prod(act_space.shape))
        self.fc_mean = nn.Linear(dims[-1], act_dim)
        self.fc_logstd = nn.Linear(dims[-1], act_dim)

        self.bf16: Bf16Weights | None = None  # set by use_bf16_matmul: hidden-layer products in bfloat16

    def use_bf16_matmul(self, on: bool) -> None:
        """Hidden-to-hidden products in bfloat16 (:mod:`dock.train.mixed_precision`); first layer and heads float32."""
        self.bf16 = Bf16Weights() if on else None

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.normalise(obs)
        if self.bf16 is None:
            h = self.body(h)
        else:
            for i, layer in enumerate(self.body):
                if isinstance(layer, nn.Linear) and i > 0:  # the first layer (few inputs) stays float32
                    h = self.bf16.linear(h, layer.weight, layer.bias)
                else:
                    h = layer(h)
        return self.fc_mean(h), self.squash_log_std(self.fc_logstd(h))


class SpikingActor(_PolicyHead):
    """Spiking actor (HSAC, SSAC): Leaky layers, direct encoding, two OWS decoders (μ and log σ).

    ``forward(obs, steps=K)`` runs K ≤ T time steps (default T). ``decoded_per_step(obs, steps)`` returns
    the decoded mean at every time step and the spike counts, for SPTTQ and the reports.
    For deployment-style inference, :meth:`set_neuron` picks Leaky or SLeaky and the cut-off τ; call
    :meth:`reset_mem` at episode start; :meth:`act` runs T time steps on the first RL step and τ afterwards
    (paper, Table II), and with SLeaky carries the membrane between RL steps.
    """

    spiking = True

    def __init__(self, obs_space: gym.spaces.Box, act_space: gym.spaces.Box, hidden: tuple[int, ...], params: SpikingParams) -> None:
        super().__init__()
        self._init_buffers(obs_space, act_space)
        self.params = params
        self.snn = SpikingMLP(int(np.prod(obs_space.shape)), tuple(hidden), params)
        act_dim = int(np.prod(act_space.shape))
        self.dec_mean = nn.Linear(hidden[-1], act_dim)
        self.dec_logstd = nn.Linear(hidden[-1], act_dim)
        ows_fan_in_init(self.dec_mean)
        ows_fan_in_init(self.dec_logstd)
        self.neuron = NeuronKind.LEAKY
        self.tau = params.time_steps
        self._episode_start = True

    def forward(self, obs: torch.Tensor, steps: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        last = readout_final(self.snn(self.normalise(obs), steps), self.params.readout)
        return self.dec_mean(last), self.squash_log_std(self.dec_logstd(last))

    def decoded_per_step(self, obs: torch.Tensor, steps: int | None = None):
        """(mean action at every time step [K, B, A] after squashing and scaling, SpikeRecord)."""
        _, record = self.snn(self.normalise(obs), steps, record=True)
        mean = self.dec_mean(record.last_spikes)
        return torch.tanh(mean) * self.action_scale + self.action_bias, record

    # -- deployment-style inference (SPTTQ + SLeaky) -------------------------------------------------
    def set_neuron(self, neuron: NeuronKind, tau: int | None = None) -> None:
        if tau is not None and not 1 <= tau <= self.params.time_steps:
            raise ValueError(f"tau must be in [1, {self.params.time_steps}], got {tau}")
        self.neuron = neuron
        self.tau = self.params.time_steps if tau is None else tau
        self.snn.set_neuron(neuron)
        self.reset_mem()  # a new neuron or cut-off starts a new episode: no stale carried membranes

    def reset_mem(self) -> None:
        """Episode start: clear carried membranes; the next RL step runs all T time steps."""
        self.snn.reset_mem()
        self._episode_start = True

    @torch.no_grad()
    def act(self, obs: torch.Tensor, record: bool = False):
        """One RL step as the device runs it: K = T on an episode's first step, τ afterwards (both neurons)."""
        steps = self.params.time_steps if self._episode_start else self.tau
        self._episode_start = False
        spikes, rec = self.snn(self.normalise(obs), steps, record=True)
        if self.neuron is NeuronKind.SLEAKY:
            self.snn.continue_()
        action = torch.tanh(self.dec_mean(readout_final(spikes, self.params.readout))) * self.action_scale + self.action_bias
        return (action, rec, steps) if record else action


class TwinQ(nn.Module):
    """Two ReLU Q-networks Q(s, a) with stacked weights, evaluated together: output [2, B, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], n: int = 2) -> None:
        super().__init__()
        dims = (obs_dim + act_dim,) + tuple(hidden) + (1,)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:]):
            w = torch.empty(n, a, b)
            bias = torch.empty(n, 1, b)
            for i in range(n):
                # nn.Linear's default init, per network
                lin = nn.Linear(a, b)
                w[i] = lin.weight.detach().t()
                bias[i, 0] = lin.bias.detach()
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(bias))
        self.n = n
        self.bf16: Bf16Weights | None = None  # set by use_bf16_matmul

    def use_bf16_matmul(self, on: bool) -> None:
        """Hidden-to-hidden products in bfloat16 (:mod:`dock.train.mixed_precision`). The first layer (observation
        and action in) and the last (→ Q) stay float32: Q values and TD errors keep float32's resolution (bf16
        would round a Q of 500 to steps of 2)."""
        self.bf16 = Bf16Weights() if on else None

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action], 1).unsqueeze(0).expand(self.n, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if self.bf16 is not None and 0 < i < last:
                x = self.bf16.matmul(x, w) + b
            else:
                x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x


class TwinSpikingQ(nn.Module):
    """Two spiking Q-networks (SSAC): direct-encoded (s, a), Leaky layers, an OWS decoder to Q. Output [2, B, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], params: SpikingParams, n: int = 2) -> None:
        super().__init__()
        self.nets = nn.ModuleList(SpikingMLP(obs_dim + act_dim, tuple(hidden), params) for _ in range(n))
        self.decs = nn.ModuleList(nn.Linear(hidden[-1], 1) for _ in range(n))
        for d in self.decs:
            ows_fan_in_init(d)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action], 1)
        # the critics keep the paper's OWS readout of the last time step: ``readout`` is the actor's
        return torch.stack([dec(net(x)[-1]) for net, dec in zip(self.nets, self.decs)])
