"""The one closed-loop episode runner: reset, act, step, sum, stop at ``terminated`` or ``truncated``.

Every caller that runs a policy, a controller, a spiking actor or an image on the coprocessor closed around an
environment uses :func:`run_episode`; the kenv/denv names live once, in :data:`envs.ALIASES`
(:func:`envs.resolve_env_id`).

* ``act(obs) -> action``: any callable. An object with a ``reset()`` method (a controller, an SLeaky actor that
  carries its membrane) is reset before the episode's first step.
* ``on_step(step)``: an optional callback, called after every environment step with an :class:`EpisodeStep`;
  it is how callers record infos, spikes or latencies without a loop of their own.
* ``max_steps``: an optional cap (the episode then ends as truncated by the runner).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class EpisodeStep:
    """One environment step as the runner saw it (``index`` counts from 0)."""

    index: int
    obs: np.ndarray
    action: Any
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    info: dict


@dataclass(frozen=True)
class EpisodeResult:
    """Return (sum of rewards), length in steps, and how the episode ended."""

    episode_return: float
    length: int
    terminated: bool
    truncated: bool
    final_info: dict


def run_episode(
    env,
    act: Callable[[np.ndarray], Any],
    seed: int | None = None,
    on_step: Callable[[EpisodeStep], None] | None = None,
    max_steps: int | None = None,
    options: dict | None = None,
) -> EpisodeResult:
    """Run one episode of ``env`` under ``act`` from ``env.reset(seed=seed)``; see the module docstring."""
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps = {max_steps} must be at least 1 (or None for the env's own end)")
    reset = getattr(act, "reset", None)
    if callable(reset):
        reset()
    obs, info = env.reset(seed=seed, options=options)
    total, n = 0.0, 0
    terminated = truncated = False
    while True:
        action = act(obs)
        next_obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        if on_step is not None:
            on_step(EpisodeStep(n, obs, action, float(reward), next_obs, bool(terminated), bool(truncated), info))
        n += 1
        obs = next_obs
        if terminated or truncated:
            break
        if max_steps is not None and n >= max_steps:
            truncated = True
            break
    return EpisodeResult(total, n, bool(terminated), bool(truncated), info)
