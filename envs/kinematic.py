"""KENV — the kinematic shoulder environment: a stepper motor raises the arm one 0.12° step per RL step.

## Description
The shoulder unit's stepper (1.8° per motor step through a 1:15 gearbox, 0.12° at the shoulder) lifts
the arm from rest (θ = 0, hanging) to full flexion (θ = π/2). The motion is fixed — every RL step is one
motor step, so an episode is exactly 750 steps — and the policy chooses only *when* the next step happens:
the delay d_t between steps. Forces at the joint follow from the motion and the patient (see
:mod:`envs.physics`): gravity τ_g = m·g·l·sin θ, inertia τ_i = ⅓·m·l²·Δω/Δt, the patient's torque τ_p
(a profile from :mod:`envs.patients`, scaled by Hill's force–velocity factor) and the assist-as-needed
motor torque τ_m = max(0, τ_g + τ_i − τ_p). The cuff's two force sensors read the interaction.

## Action space
``Box(d_min, d_max, shape=(1,), float32)``: the delay d_t in **milliseconds** before the next motor step
(default [2, 50] ms, i.e. 1.05 to 0.042 rad/s at the shoulder). Finite values outside the box are clipped
(``info["action_clipped"]``); NaN, inf or a wrong shape raise :class:`envs.common.ActionError`.

## Observation space
``Box(float32, shape=(5,))`` built by :func:`envs.observation.kinematic_observation` from the readings
the real device has — both cuff force sensors, the step counter and its last command:

| idx | value | bounds |
|---|---|---|
| 0 | top cuff force / F_ref (arm pushing up against the device) | [0, 10] |
| 1 | bottom cuff force / F_ref (device lifting the arm) | [0, 10] |
| 2 | progress p = step / 750 (θ = p·π/2) | [0, 1] |
| 3 | last delay, mapped [d_min, d_max] → [-1, 1] | [-1, 1] |
| 4 | patient torque estimated from the static balance / τ_ref | [-5, 5] |

F_ref = m·g·l / r (the cuff force holding the arm horizontal), τ_ref = m·g·l.

## Rewards
The paper's five terms plus a per-step progress term and a final progress term:

    R_t = w_prog − w_sp·E_sp − w_pb·E_pb − w_sf·E_sf − w_acc·E_acc + w_pi·E_pi   (+ w_final·E_final at the end)

* E_sp = min(1, |ln(d_t / d*_t)| / ln(d_max/d_min)) — speed-profile adherence: d*_t is the delay that
  follows a minimum-jerk profile (Flash & Hogan 1985) of the prescribed exercise duration, clipped to the
  action range; the log makes "twice too fast" and "twice too slow" cost the same.
* E_pb = max(0, −τ_p)/τ_ref · ω/ω*_peak — patient blocking: moving while the patient pushes against it.
* E_sf = min(5, max(0, τ_m − τ_safe)/τ_safe) — over-forcing: motor torque beyond the safe limit, which only
  abrupt accelerations or a resisting patient cause (gravity alone stays below τ_safe by default).
* E_acc = |d_t − d_{t−1}| / (d_max − d_min) — smoothness of the delay sequence.
* E_pi = min(1, max(0, τ_p)/τ_ref) — the patient's own effort; Hill's law makes it fall with speed.
* E_final = max(0, 1 − |t_end − D|/D) on the last step — the exercise completed in the prescribed time D.

The weights are fields of :class:`KinematicConfig`. Reference returns over 20 seeds, patient ``constant``
(``python benchmarks/reference_returns.py``; controllers in :mod:`envs.controllers`)::

    | env | controller | mean return | std | min | max | mean length |
    |---|---|---:|---:|---:|---:|---:|
    | kenv | constant | 2116.7 | 16.7 | 2085.8 | 2140.4 | 750.0 |
    | kenv | random | 1187.7 | 58.4 | 1072.2 | 1311.6 | 750.0 |
    | kenv | tracking | 4114.3 | 13.5 | 4089.4 | 4133.3 | 750.0 |

A constant mid-range delay gets about half of what tracking the target profile gets and random delays
about a quarter less again (the paper's KENV: ~2600 untrained against ~3700 trained).

## Starting state
θ = 0 at rest, the previous delay d_max (the stepper idles slowly), the patient's effort scale drawn from
U(1 − jitter, 1 + jitter). ``reset(options={"new_session": False})`` keeps the session clock running
(for the ``fatigue`` profile); a seeded reset or ``new_session: True`` starts a new session.

## Episode end
``terminated`` after the 750th step (the arm at π/2). There is no truncation.

## Arguments
``gymnasium.make("NeuRehab/Kinematic-v0", config=None, patient=None, render_mode=None)``: ``config`` is a
:class:`KinematicConfig`, a mapping or a YAML path; ``patient`` a profile name, path or
:class:`~envs.patients.PatientProfile` (overrides ``config.patient``).

## Info
Every reward term (``E_sp`` … ``E_final``, ``r_*`` weighted) and the physics: θ, ω, τ_g, τ_i, τ_m, τ_p,
both forces, the target delay, elapsed time.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from envs.common import PatientState, RenderMixin, SessionMixin, noisy_forces, scalar_action
from envs.config import ConfigError, load_config, param
from envs.observation import (
    KINEMATIC_OBS_HIGH,
    KINEMATIC_OBS_LOW,
    kinematic_observation,
    minimum_jerk_position,
    reference_force,
    reference_torque,
)
from envs.patients import PatientProfile
from envs.population import PatientPopulation, load_patients
from envs.physics import (
    ArmConfig,
    StepperConfig,
    assist_as_needed,
    cuff_forces,
    kinematic_gravity_torque,
    kinematic_inertia_torque,
)
from envs.render import ArmScene


@dataclass(frozen=True)
class KinematicRewardWeights:
    """Weights of KENV's reward terms (see :mod:`envs.kinematic`)."""

    progress: float = param(5.0, "w_prog: reward per motor step completed", low=0.0, high=1e3)
    speed_profile: float = param(6.0, "w_sp: speed-profile deviation penalty", low=0.0, high=1e3)
    patient_block: float = param(4.0, "w_pb: moving-while-blocked penalty", low=0.0, high=1e3)
    over_force: float = param(2.0, "w_sf: over-forcing penalty", low=0.0, high=1e3)
    delay_change: float = param(3.0, "w_acc: delay-change (smoothness) penalty", low=0.0, high=1e3)
    patient_effort: float = param(1.0, "w_pi: patient-effort reward", low=0.0, high=1e3)
    final: float = param(300.0, "w_final: reward for finishing in the prescribed duration", low=0.0, high=1e5)


@dataclass(frozen=True)
class KinematicConfig:
    """Every constant of KENV; load from YAML with :func:`envs.config.load_config`."""

    arm: ArmConfig = param(ArmConfig(), "arm anthropometry and cuff")
    stepper: StepperConfig = param(StepperConfig(), "stepper and gearbox")
    patient: str = param("constant", "patient profile: a shipped name or a YAML path")
    delay_min_ms: float = param(2.0, "d_min: shortest delay between motor steps", unit="ms", low=0.1, high=1000.0)
    delay_max_ms: float = param(50.0, "d_max: longest delay between motor steps", unit="ms", low=0.2, high=5000.0)
    exercise_duration_s: float = param(7.5, "D: duration of the minimum-jerk target profile", unit="s", low=0.1, high=600.0)
    safe_motor_torque_nm: float = param(24.0, "τ_safe: motor torque above which the device over-forces", unit="N·m", low=0.1, high=500.0)
    force_noise_n: float = param(0.2, "standard deviation of the cuff force sensors' noise", unit="N", low=0.0, high=50.0)
    weights: KinematicRewardWeights = param(KinematicRewardWeights(), "reward weights")

    def __post_init__(self) -> None:
        if self.delay_max_ms <= self.delay_min_ms:
            raise ConfigError(
                f"config key 'delay_max_ms' = {self.delay_max_ms!r} must exceed 'delay_min_ms' = {self.delay_min_ms!r}"
            )


def minimum_jerk_speed(progress: np.ndarray) -> np.ndarray:
    """Minimum-jerk speed, in units of range/duration, as a function of *position* progress p ∈ [0, 1].

    x(s) = 10s³ − 15s⁴ + 6s⁵ and v(s) = 30s² − 60s³ + 30s⁴ over normalised time s; we invert x(s) = p
    by bisection (x is monotonic) because KENV indexes its steps by position, not by time.
    """
    p = np.clip(np.asarray(progress, dtype=np.float64), 0.0, 1.0)
    lo, hi = np.zeros_like(p), np.ones_like(p)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        x = mid**3 * (10.0 - 15.0 * mid + 6.0 * mid**2)
        below = x < p
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    s = 0.5 * (lo + hi)
    return 30.0 * s**2 * (1.0 - s) ** 2


@functools.lru_cache(maxsize=32)
def target_delays_ms(steps: int, step_rad: float, range_rad: float, duration_s: float, d_min: float, d_max: float) -> tuple[float, ...]:
    """d*_k for k = 0 … steps−1: the delay that follows the minimum-jerk profile, evaluated mid-step."""
    p = (np.arange(steps) + 0.5) / steps
    omega = minimum_jerk_speed(p) * range_rad / duration_s
    d = np.clip(1000.0 * step_rad / np.maximum(omega, 1e-12), d_min, d_max)
    return tuple(float(x) for x in d)


class KinematicEnv(SessionMixin, RenderMixin, gym.Env):
    __doc__ = __doc__
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30}
    _title = "NeuRehab KENV"

    def __init__(
        self,
        config: KinematicConfig | dict | str | Path | None = None,
        patient: PatientProfile | PatientPopulation | str | Path | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.cfg = load_config(KinematicConfig, config)
        self.patient = PatientState(load_patients(patient if patient is not None else self.cfg.patient))
        self.render_mode = render_mode
        cfg = self.cfg
        self.steps = cfg.stepper.steps_for_range
        self.step_rad = cfg.stepper.step_rad
        self.action_space = gym.spaces.Box(np.float32(cfg.delay_min_ms), np.float32(cfg.delay_max_ms), shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(KINEMATIC_OBS_LOW, KINEMATIC_OBS_HIGH, dtype=np.float32)
        self._targets = target_delays_ms(self.steps, self.step_rad, cfg.stepper.range_rad, cfg.exercise_duration_s, cfg.delay_min_ms, cfg.delay_max_ms)
        self._tau_ref = reference_torque(cfg.arm)
        self._f_ref = reference_force(cfg.arm)
        peak_omega = 1.875 * cfg.stepper.range_rad / cfg.exercise_duration_s
        self._omega_peak = min(peak_omega, self.step_rad / (cfg.delay_min_ms / 1000.0))
        self._obs_kw = dict(arm=cfg.arm, stepper=cfg.stepper, delay_min_ms=cfg.delay_min_ms, delay_max_ms=cfg.delay_max_ms)
        self._reset_state()

    def _reset_state(self) -> None:
        self.step_count = 0
        self.t = 0.0
        self.omega = 0.0
        self.last_delay_ms = self.cfg.delay_max_ms
        self.force_top = 0.0
        self.force_bottom = 0.0
        self._last_info: dict[str, Any] = {}

    def _observe(self) -> np.ndarray:
        return kinematic_observation(self.force_top, self.force_bottom, self.step_count, self.last_delay_ms, **self._obs_kw)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        new_session = self.patient.new_session(options.get("new_session"), seeded=seed is not None)
        elapsed = self.t
        self._reset_state()
        self.patient.start_repetition(self.np_random, new_session, elapsed)
        # At rest the arm hangs in the cuff: no gravity torque, the patient may push up against the stopped stepper.
        tau_p = self.patient.torque(0.0, 0.0, 0.0)
        self.force_top, self.force_bottom = cuff_forces(self.cfg.arm, -tau_p)
        info = {"theta": 0.0, "omega": 0.0, "tau_p": tau_p, "target_delay_ms": self._targets[0], "patient": self.patient.describe()}
        if self.render_mode == "human":
            self.render()
        return self._observe(), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.step_count >= self.steps:
            raise RuntimeError("step() called after the episode ended; call reset() first")
        cfg, w = self.cfg, self.cfg.weights
        d_ms, clipped = scalar_action(action, "KENV action (delay in ms)", cfg.delay_min_ms, cfg.delay_max_ms)
        dt = d_ms / 1000.0
        omega_prev = self.omega
        omega = self.step_rad / dt
        self.step_count += 1
        self.t += dt
        theta = self.step_count * self.step_rad

        tau_g = kinematic_gravity_torque(cfg.arm, theta)
        tau_i = kinematic_inertia_torque(cfg.arm, omega_prev, omega, dt)
        tau_p = self.patient.torque(self.t, theta, omega)
        tau_m = assist_as_needed(tau_g, tau_i, tau_p)
        f_top, f_bottom = cuff_forces(cfg.arm, tau_g + tau_i - tau_p)
        f_top, f_bottom = noisy_forces(self.np_random, f_top, f_bottom, cfg.force_noise_n)

        d_star = self._targets[self.step_count - 1]
        e_sp = min(1.0, abs(math.log(d_ms / d_star)) / math.log(cfg.delay_max_ms / cfg.delay_min_ms))
        e_pb = max(0.0, -tau_p) / self._tau_ref * omega / self._omega_peak
        e_sf = min(5.0, max(0.0, tau_m - cfg.safe_motor_torque_nm) / cfg.safe_motor_torque_nm)
        e_acc = abs(d_ms - self.last_delay_ms) / (cfg.delay_max_ms - cfg.delay_min_ms)
        e_pi = min(1.0, max(0.0, tau_p) / self._tau_ref)
        terminated = self.step_count >= self.steps
        e_final = max(0.0, 1.0 - abs(self.t - cfg.exercise_duration_s) / cfg.exercise_duration_s) if terminated else 0.0
        r_sp, r_pb, r_sf = -w.speed_profile * e_sp, -w.patient_block * e_pb, -w.over_force * e_sf
        r_acc, r_pi, r_final = -w.delay_change * e_acc, w.patient_effort * e_pi, w.final * e_final
        reward = w.progress + r_sp + r_pb + r_sf + r_acc + r_pi + r_final

        self.omega = omega
        self.last_delay_ms = d_ms
        self.force_top, self.force_bottom = f_top, f_bottom
        info = {
            "theta": theta, "omega": omega, "t": self.t, "delay_ms": d_ms, "target_delay_ms": d_star,
            "tau_g": tau_g, "tau_i": tau_i, "tau_m": tau_m, "tau_p": tau_p,
            "force_top": f_top, "force_bottom": f_bottom, "action_clipped": clipped,
            "E_sp": e_sp, "E_pb": e_pb, "E_sf": e_sf, "E_acc": e_acc, "E_pi": e_pi, "E_final": e_final,
            "r_progress": w.progress, "r_sp": r_sp, "r_pb": r_pb, "r_sf": r_sf, "r_acc": r_acc, "r_pi": r_pi,
            "r_final": r_final,
        }
        self._last_info = info
        if self.render_mode == "human":
            self.render()
        return self._observe(), float(reward), terminated, False, info

    def target_theta_at(self, t: float) -> float:
        """Where the minimum-jerk target has the arm at exercise time ``t`` (for rendering and plots)."""
        return self.cfg.stepper.range_rad * minimum_jerk_position(t / self.cfg.exercise_duration_s)

    def _scene(self) -> ArmScene:
        return ArmScene(
            theta=self.step_count * self.step_rad,
            target_theta=self.target_theta_at(self.t),
            force_top_n=self.force_top,
            force_bottom_n=self.force_bottom,
            force_full_scale_n=1.5 * self._f_ref,
            progress=self.step_count / self.steps,
        )
