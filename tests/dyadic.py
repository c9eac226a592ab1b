"""Small spiking actors whose every sum is exact in float32, for bit-for-bit torch ↔ emulator tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from dock.train.networks import SpikingActor
from dock.train.snn import NeuronKind, SpikingParams
from neuromorphic_coproc.network import Readout


def dyadic(t: torch.Tensor, bits: int = 5) -> torch.Tensor:
    """``t`` rounded to multiples of 2^-bits."""
    return torch.round(t * 2**bits) / 2**bits


def dyadic_actor(neuron: NeuronKind, obs_dim: int, act_dim: int, T: int, seed: int = 0,
                 readout: Readout = Readout.LAST) -> SpikingActor:
    """A 24-16 actor whose weights, biases, β (0.75) and V_th (1.0) are short dyadic numbers and whose
    normalisation is the identity: with dyadic inputs every sum is exact in float32 in any order, so torch and
    the emulator produce the same spikes bit for bit."""
    torch.manual_seed(seed)
    box = gym.spaces.Box(-1.0, 1.0, (obs_dim,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    actor = SpikingActor(box, act, (24, 16), SpikingParams(time_steps=T, readout=readout))
    with torch.no_grad():
        for fc, lif in zip(actor.snn.fcs, actor.snn.lifs):
            fc.weight.copy_(dyadic(fc.weight))
            fc.bias.copy_(dyadic(fc.bias))
            lif.beta.fill_(0.75)
            lif.threshold.fill_(1.0)
        for dec in (actor.dec_mean, actor.dec_logstd):
            dec.weight.copy_(dyadic(dec.weight, 6))
            dec.bias.copy_(dyadic(dec.bias, 6))
        actor.obs_offset.zero_()
        actor.obs_scale.fill_(1.0)
    actor.set_neuron(neuron)
    return actor.eval()


def dyadic_obs(rng: np.random.Generator, n: int, obs_dim: int) -> np.ndarray:
    """``n`` observations with entries in {−1, −7/8, …, 1}."""
    return (rng.integers(-8, 9, size=(n, obs_dim)) / 8).astype(np.float32)
