"""Evaluating a trained actor: deterministic-policy episodes through the one runner, :func:`envs.episode.run_episode`.

The policy is the actor's deterministic action a = tanh(μ(s))·scale + bias. A spiking actor runs as the
device would (:meth:`dock.train.networks.SpikingActor.act`: all T time steps on an episode's first RL step, τ
afterwards; SLeaky carries its membrane), and each RL step's spikes (summed over layers and time steps) and
time steps are recorded.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from dock.train.config import EVAL_SEED
from dock.train.snn import NeuronKind
from envs.episode import run_episode


class DeterministicPolicy:
    """``act(obs) -> action`` for :func:`run_episode`: the actor's deterministic action, as numpy.

    ``reset()`` (called by the runner before each episode) clears a spiking actor's membranes; ``spikes`` and
    ``time_steps`` collect, per RL step, a spiking actor's total spikes and the time steps it ran.
    """

    def __init__(self, actor: nn.Module) -> None:
        self.actor = actor
        self.spiking = bool(getattr(actor, "spiking", False))
        self.spikes: list[float] = []
        self.time_steps: list[int] = []

    def reset(self) -> None:
        if self.spiking:
            self.actor.reset_mem()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs_t = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
        if self.spiking:
            action, rec, k = self.actor.act(obs_t, record=True)
            self.spikes.append(sum(rec.per_layer_total))
            self.time_steps.append(k)
        else:
            with torch.no_grad():
                action = self.actor.deterministic(obs_t)
        return action[0].numpy()


def evaluation_policy(actor: nn.Module, neuron: str | None = None, timesteps: int | None = None) -> DeterministicPolicy:
    """The actor's deterministic policy as evaluations run it: a spiking actor with ``neuron`` (default Leaky) and
    cut-off ``timesteps`` (default T); an ANN actor refuses both (``ValueError``)."""
    policy = DeterministicPolicy(actor)
    if policy.spiking:
        actor.set_neuron(NeuronKind(neuron) if neuron is not None else NeuronKind.LEAKY, timesteps)
    elif neuron is not None or timesteps is not None:
        raise ValueError("--neuron and --timesteps apply to spiking actors only; this run's actor is an ANN")
    return policy


def evaluate(actor: nn.Module, env: gym.Env, episodes: int, seed: int = EVAL_SEED, neuron: str | None = None,
             timesteps: int | None = None) -> dict[str, Any]:
    """``episodes`` deterministic-policy episodes from seeds ``seed, seed + 1, …``.

    ``neuron`` (``leaky``/``sleaky``, default Leaky) and ``timesteps`` (the cut-off τ ≤ T, default T) set how a
    spiking actor runs; for an ANN actor they are refused (``ValueError``). Returns mean/std return, mean
    length, per RL step the mean spikes and time steps (``None`` for an ANN), ``episodes`` and every return.
    """
    policy = evaluation_policy(actor, neuron, timesteps)
    results = [run_episode(env, policy, seed + ep) for ep in range(episodes)]
    returns = [r.episode_return for r in results]
    lengths = [r.length for r in results]
    return {
        "mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)), "mean_length": float(np.mean(lengths)),
        "spikes_per_step": float(np.mean(policy.spikes)) if policy.spikes else None,
        "timesteps_per_step": float(np.mean(policy.time_steps)) if policy.time_steps else None, "episodes": episodes,
        "returns": [float(r) for r in returns],
    }
