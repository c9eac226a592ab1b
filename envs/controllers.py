"""Reference controllers for KENV and DENV: the baselines a trained policy must beat.

Each is a callable ``controller(obs) -> action`` with ``reset()`` between episodes, and reads only the
observation — what a policy sees — so its returns are a fair yardstick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.dynamic import DynamicConfig, DynamicEnv
from envs.episode import run_episode
from envs.kinematic import KinematicConfig, KinematicEnv, minimum_jerk_position
from envs.observation import reference_torque
from envs.patients import PatientProfile


class ConstantController:
    """Always the middle of the action range."""

    def __init__(self, env) -> None:
        space = env.action_space
        self.action = ((space.low + space.high) / 2).astype(np.float32)

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.action


class RandomController:
    """Uniformly random actions from a seeded generator."""

    def __init__(self, env, seed: int = 0) -> None:
        self.low, self.high = env.action_space.low, env.action_space.high
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(np.float32)


class KinematicTrackingController:
    """Follows KENV's minimum-jerk target profile: the delay the profile asks for at the observed progress."""

    def __init__(self, env: KinematicEnv) -> None:
        base = env.unwrapped
        self.targets = base._targets
        self.steps = base.steps

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        k = min(int(round(float(obs[2]) * self.steps)), self.steps - 1)
        return np.array([self.targets[k]], dtype=np.float32)


class DynamicTrackingController:
    """Gravity compensation plus a PD loop on a minimum-jerk reference angle, from observations only.

    τ_s = m·g·l·sin θ − τ̂_p + K_p·(θ_ref(t) − θ) − K_d·θ̇̂, with θ̇̂ from successive observed angles.
    """

    def __init__(self, env: DynamicEnv, duration_s: float | None = None, kp: float = 60.0, kd: float = 15.0) -> None:
        base = env.unwrapped
        cfg = base.cfg
        self.cfg = cfg
        self.tau_ref = reference_torque(cfg.arm)
        # the env's prescribed duration by default: the controller moves at the pace DENV rewards
        self.duration_s = cfg.exercise_duration_s if duration_s is None else duration_s
        self.kp, self.kd = kp, kd
        self.reset()

    def reset(self) -> None:
        self.t = 0.0
        self.theta_prev: float | None = None
        self.theta0 = 0.0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        theta = float(obs[2]) * cfg.target_angle_rad
        if self.theta_prev is None:
            self.theta_prev, self.theta0 = theta, theta
        omega = (theta - self.theta_prev) / cfg.dt_s
        self.theta_prev = theta
        self.t += cfg.dt_s
        ref = self.theta0 + (cfg.target_angle_rad - self.theta0) * minimum_jerk_position(self.t / self.duration_s)
        return np.array([self.law(theta, float(obs[3]) * self.tau_ref, ref, omega)], dtype=np.float32)

    def law(self, theta: float, tau_p: float, ref: float, omega: float) -> float:
        """The control law (class docstring) at angle θ (rad), patient-torque estimate τ̂_p (N·m), reference
        θ_ref (rad) and speed estimate θ̇̂ (rad/s): τ_s in N·m, clipped to [0, τ_max]."""
        tau = self.tau_ref * math.sin(theta) - tau_p + self.kp * (ref - theta) - self.kd * omega
        return min(max(tau, 0.0), self.cfg.torque_max_nm)


def make_controller(name: str, env, seed: int = 0):
    """``constant``, ``random`` or ``tracking`` for the env's kind."""
    base = env.unwrapped
    if name == "constant":
        return ConstantController(env)
    if name == "random":
        return RandomController(env, seed)
    if name == "tracking":
        if isinstance(base, KinematicEnv):
            return KinematicTrackingController(env)
        if isinstance(base, DynamicEnv):
            return DynamicTrackingController(env)
        raise ValueError(f"there is no tracking controller for {type(base).__name__}; use --controller constant or random")
    raise ValueError(f"unknown controller {name!r}; choose constant, random or tracking")


def rollout(env, controller, seed: int, record: bool = False) -> tuple[float, int, list[dict]]:
    """One episode of ``controller`` from ``env.reset(seed=seed)``: (return, length, infos if ``record``)."""
    infos: list[dict] = []
    result = run_episode(env, controller, seed, on_step=(lambda step: infos.append(step.info)) if record else None)
    return result.episode_return, result.length, infos


@dataclass(frozen=True)
class ReferenceReturns:
    """The constant and tracking controllers' mean returns on one patient: the yardstick of a normalised score."""

    constant: float
    tracking: float
    episodes: int

    def score(self, episode_return: float) -> float | None:
        """(R − R_constant) / (R_tracking − R_constant): 0 the constant controller, 1 the tracking controller
        (above 1: better than it); ``None`` when the two references coincide."""
        span = self.tracking - self.constant
        return None if span == 0 else (episode_return - self.constant) / span


def reference_returns(patient: PatientProfile | str, config: DynamicConfig | KinematicConfig, episodes: int = 3
                      ) -> ReferenceReturns:
    """Both reference controllers' mean returns over ``episodes`` deterministic episodes (seeds 0, 1, …) of the env
    of ``config`` with ``patient``."""
    env = (DynamicEnv if isinstance(config, DynamicConfig) else KinematicEnv)(config, patient=patient)
    constant, tracking = controller_means(env, episodes)
    env.close()
    return ReferenceReturns(constant, tracking, episodes)


def controller_means(env, episodes: int, seed: int = 0) -> tuple[float, float]:
    """The constant and the tracking controller's mean returns over ``episodes`` episodes of ``env`` (seeds
    ``seed``, ``seed + 1``, …): the two references of a normalised score."""
    means = []
    for name in ("constant", "tracking"):
        ctl = make_controller(name, env)
        means.append(sum(rollout(env, ctl, seed + i)[0] for i in range(episodes)) / episodes)
    return means[0], means[1]
