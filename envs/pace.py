"""DENV's prescribed pace, measured on one episode: did the arm reach θ*, when, and how fast did the device move it.

The pace is the one :mod:`envs.dynamic` prescribes — a minimum-jerk movement from θ0 to θ* over D — and a
policy moves at it when, in an episode (the training issue's goal, and what the firmware's supervisor may
enforce):

* θ* is reached (``info["arrived"]``);
* the movement time t_arrival is within ±``PACE_TOLERANCE``·D of D;
* the peak speed is at most ``PEAK_LIMIT``·ω_peak, ω_peak = 1.875·(θ* − θ0)/D, over the steps where the device
  could still have eased off (τ_s > ``AT_LOWER_BOUND``·τ_max). The device can only push (τ_s ∈ [0, τ_max]), so
  a patient who lifts the arm faster on their own while it already gives nothing moves at their own speed:
  the whole-episode peak is kept beside it.

Beside the pace, one diagnostic: the largest one-step change of the device's torque, |τ_s − τ_s,prev|/τ_max. A
spiking actor decodes its torque from spike counts, and a neuron that fires once more or once less in an RL
step moves the torque in a jump; a jump mid-movement shows as a one-step speed peak.

One implementation, read by ``benchmarks/denv_pace.py`` (the table) and :mod:`dock.train.selection` (choosing a
run's actor on validation episodes with ``--pace``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from envs.episode import EpisodeStep, run_episode
from envs.observation import MINIMUM_JERK_PEAK

PACE_TOLERANCE = 0.2  #: movement time within ±20 % of D
PEAK_LIMIT = 1.2  #: peak speed at most 1.2× the minimum-jerk peak
AT_LOWER_BOUND = 0.01  #: τ_s ≤ 1 % of τ_max: the device gives (almost) nothing and cannot slow the arm further


@dataclass(frozen=True)
class PacedEpisode:
    """One DENV episode's return, arrival, movement time / D (``None`` without arrival), peak speeds / ω_peak and
    the largest one-step torque change / τ_max."""

    episode_return: float
    arrived: bool
    length: int
    time_over_duration: float | None
    peak_over_min_jerk: float
    device_peak_over_min_jerk: float
    torque_jump_max: float = 0.0

    @property
    def on_time(self) -> bool:
        return self.time_over_duration is not None and abs(self.time_over_duration - 1.0) <= PACE_TOLERANCE

    @property
    def at_pace(self) -> bool:
        """Reached θ*, on time, and no faster than the limit where the device pushed."""
        return self.arrived and self.on_time and self.device_peak_over_min_jerk <= PEAK_LIMIT


def paced_episode(env: gym.Env, act: Callable[[np.ndarray], Any], seed: int) -> PacedEpisode:
    """Run one episode of DENV ``env`` under ``act`` from ``seed`` (the one runner) and measure its pace."""
    base = env.unwrapped
    cfg = base.cfg
    peak = [0.0, 0.0]  # whole episode, steps where the device pushed
    torque = [0.0, 0.0]  # the previous step's τ_s, the largest jump so far

    def watch(step: EpisodeStep) -> None:
        peak[0] = max(peak[0], abs(step.info["omega"]))
        if step.info["tau_s"] > AT_LOWER_BOUND * cfg.torque_max_nm:  # the device could still have eased off
            peak[1] = max(peak[1], abs(step.info["omega"]))
        if step.index > 0:  # the first command's jump from rest is the lift-off, not a burst
            torque[1] = max(torque[1], abs(step.info["tau_s"] - torque[0]) / cfg.torque_max_nm)
        torque[0] = step.info["tau_s"]

    res = run_episode(env, act, seed, on_step=watch)
    omega_peak = MINIMUM_JERK_PEAK * (cfg.target_angle_rad - base.theta0) / cfg.exercise_duration_s
    arrived = bool(res.final_info.get("arrived", False))
    return PacedEpisode(
        episode_return=res.episode_return, arrived=arrived, length=res.length,
        time_over_duration=res.final_info["t"] / cfg.exercise_duration_s if arrived else None,
        peak_over_min_jerk=peak[0] / omega_peak, device_peak_over_min_jerk=peak[1] / omega_peak,
        torque_jump_max=torque[1],
    )
