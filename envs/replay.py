"""What a device did, priced by an env's own reward: the rewards of a recorded DENV repetition.

A wheelchair records, per RL step k, the observation it acted on and the torque it commanded. The observation
carries the state DENV's reward needs (:func:`envs.observation.dynamic_observation`): θ_k/θ* from the step
counter, the patient torque reconstructed from the cuff forces τ_p,k/τ_ref, the last command τ_s,k−1/τ_max and
the step counter's speed θ̇̂_k/ω_unit; the exercise time is t_k = k·Δt and the repetition's start angle θ0 is
record 0's θ. Step k is priced by :meth:`envs.dynamic.DynamicEnv.step` from that state
(:meth:`~envs.dynamic.DynamicEnv.set_state`) under record k's torque, the patient's torque held at τ_p,k over
the step — the same code that trained the actor, no second copy of the reward.

The records' state is the device's, not the simulator's continuous one: θ is quantised to the stepper's step
(0.12°) and θ̇ is the step counter's mean over the last period. So:

* a step with a successor ended nothing (the repetition went on), and the reward terms only an episode's end pays
  (termination cost, fall, arrival, early arrival: :data:`TERMINAL_TERMS`) are left out of it even where the
  quantised angle (θ* read within half a step below it) makes DENV's step end there;
* the last record has no successor: its step is priced in full and kept only where DENV's step from it ends the
  episode (θ* reached, or the arm fallen); otherwise the repetition's last step is unpriced.

One implementation, used by the dock (``dock.finetune.device.dynamic_transitions``: the uploaded transitions' rewards)
and by the wheelchair (its DENV repetitions' return).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from envs.dynamic import DynamicConfig, DynamicEnv
from envs.observation import MINIMUM_JERK_PEAK, reference_torque

#: DENV's reward terms that only an episode's end pays (envs.dynamic: termination cost, fall, arrival, early arrival)
TERMINAL_TERMS = ("r_term", "r_fall", "r_arrival", "r_early")
#: DENV observation indices the pricing reads (envs.dynamic's observation table)
OBS_THETA, OBS_TAU_P, OBS_TAU_PREV, OBS_SPEED = 2, 3, 4, 6


class _HeldTorque:
    """A stand-in for DENV's patient that returns the recorded torque of the step being priced."""

    value = 0.0

    def torque(self, t: float, theta: float, omega: float) -> float:
        return self.value


@dataclass(frozen=True)
class PricedStep:
    """One recorded step's reward under DENV's own step, and whether it ended the episode."""

    index: int
    reward: float
    terminated: bool
    arrived: bool


class DynamicPricer:
    """Prices recorded DENV repetitions (module docstring) with one env of ``cfg`` (its sensor noise off)."""

    def __init__(self, cfg: DynamicConfig | None = None) -> None:
        self.cfg = cfg or DynamicConfig()
        self.env = DynamicEnv(replace(self.cfg, force_noise_n=0.0))
        self.env.reset(seed=0)
        self._patient = _HeldTorque()
        self.env.patient = self._patient
        cfg = self.cfg
        self.tau_ref = reference_torque(cfg.arm)
        self.speed_unit = MINIMUM_JERK_PEAK * cfg.target_angle_rad / cfg.exercise_duration_s
        self.low, self.high = float(self.env.action_space.low[0]), float(self.env.action_space.high[0])

    def price(self, obs: np.ndarray, actions: np.ndarray) -> list[PricedStep]:
        """The priced steps of one repetition: ``obs`` (n, 7) and ``actions`` (n, 1) in record order."""
        cfg, env = self.cfg, self.env
        obs = np.asarray(obs, np.float64)
        n = len(obs)
        out: list[PricedStep] = []
        if n == 0:
            return out
        theta = obs[:, OBS_THETA] * cfg.target_angle_rad
        for k in range(n):
            action = np.clip(np.asarray(actions[k], np.float32), self.low, self.high)
            env.set_state(theta[k], obs[k, OBS_SPEED] * self.speed_unit, k * cfg.dt_s,
                          obs[k, OBS_TAU_PREV] * cfg.torque_max_nm, theta[0])
            self._patient.value = float(obs[k, OBS_TAU_P] * self.tau_ref)
            _, reward, terminated, _, info = env.step(action)
            last = k == n - 1
            if last and not terminated:
                break
            if not last:  # the repetition went on: whatever the quantised state says, this step ended nothing
                reward -= sum(info[term] for term in TERMINAL_TERMS)
                terminated = False
            out.append(PricedStep(k, float(reward), bool(terminated), bool(terminated and info["arrived"])))
        return out

    def clipped(self, action: np.ndarray) -> np.ndarray:
        """The env's action clip of a recorded action."""
        return np.clip(np.asarray(action, np.float32), self.low, self.high)
