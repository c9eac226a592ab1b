"""DENV — the dynamic shoulder environment: a torque-driven pendulum carrying the patient's arm.

## Description
The device link and the patient's arm — two uniform rods of mass m and length l — rotate about the
shoulder. The policy sets the system torque τ_s; gravity, friction and the patient act too (paper,
"Dynamic Environment")::

    τ_g = −½·m·g·l·sin θ,  τ_pg = −½·m·g·l·sin θ,  τ_f = −b·θ̇,  τ_p = patient profile
    τ_net = τ_s + τ_g + τ_p + τ_pg + τ_f
    θ̈ = 3·τ_net/(2·m·l²);  θ̇_{t+1} = θ̇_t + Δt·θ̈;  θ_{t+1} = θ_t + Δt·θ̇_{t+1}

In parallel the hand-only motion θ_h is integrated one step from the same state under the patient's
torque and the arm's gravity alone (:func:`envs.physics.hand_only_step`); the strain is
Δθ = θ_{t+1} − θ_h, the per-step gap between where the device takes the arm and where the patient would.

## Action space
``Box(0, τ_max, shape=(1,), float32)``: the system torque τ_s in **N·m** (default τ_max = 30 N·m; the arm
needs m·g·l = 22.3 N·m to be held horizontal). Finite values outside are clipped
(``info["action_clipped"]``); NaN, inf or a wrong shape raise :class:`envs.common.ActionError`.

## The prescribed pace
Like KENV, DENV prescribes the movement a therapist would: a minimum-jerk profile (Flash & Hogan 1985) from
the start angle θ0 to θ* over ``exercise_duration_s`` D (default 7.5 s, KENV's)::

    θ_ref(t) = θ0 + (θ* − θ0)·x(t/D),  x(s) = 10s³ − 15s⁴ + 6s⁵ (θ_ref = θ* from t = D on)

so the movement takes D and its peak speed is ω_peak = 1.875·(θ* − θ0)/D (≈ 0.38 rad/s ≈ 22 °/s for 90° in
7.5 s). The firmware's supervisor may enforce ``1.2·ω_peak`` as the speed limit. Without a prescribed pace
(the paper's reward, and ours until this version) trained policies reached θ* in 25–30 steps (≈ 60 °/s on
average): the distance-to-target penalty and the arrival bonus both reward rushing.

## Observation space
``Box(float32, shape=(7,))``: the paper's ``[sin θ, cos θ, θ, τ_p, τ_s,prev]`` and two of ours that make the
pace observable, built by :func:`envs.observation.dynamic_observation` from the device's readings: θ from
the stepper's step counter (quantised to 0.12°), τ_p reconstructed from the cuff forces (τ_p = r·F_net −
τ_pg), the last command, the reference angle now and the step counter's velocity over the last period:

| idx | value | bounds |
|---|---|---|
| 0, 1 | sin θ, cos θ | [-1, 1] |
| 2 | θ / θ* | [-2, 2] |
| 3 | τ_p / τ_ref (τ_ref = m·g·l) | [-5, 5] |
| 4 | τ_s,prev / τ_max | [0, 1] |
| 5 | θ_ref(t) / θ* (ours) | [0, 1] |
| 6 | θ̇̂ / (1.875·θ*/D), θ̇̂ = Δsteps·Δθ_step/Δt (ours) | [-5, 5] |

## Rewards
The paper's five penalties, with torques normalised by τ_max so the weights are comparable, the angle term
measured against the prescribed reference rather than the target, and a sixth of ours that enforces the
supervisor's speed limit::

    R_t = −( w_θ·|θ_t − θ_ref(t)| + w_v·θ̇_t² + w_τ·(τ_s/τ_max)² + w_h·|Δθ| + w_Δτ·|τ_s − τ_s,prev|/τ_max
             + w_over·max(0, |θ̇_t|/ω_peak − L) )

(the paper writes w_h·Δθ and |θ_t − θ*|; we penalise |Δθ| so that the device neither drags the hand ahead
nor holds it back, and the gap to the reference so that the pace is the prescribed one — from t = D on it is
the paper's term). L = ``speed_limit`` = 1.0: the reference itself never pays the speed term, and a policy
that sits just above where the charge starts still stays under 1.2·ω_peak, the limit the firmware's
supervisor enforces (with L = 1.2 a trained ASAC seed peaked at 1.25·ω_peak). On termination
a cost ``w_term·|θ̇|`` — the paper's termination cost equal to the velocity — is added, so the arm should
arrive slowly. Reaching θ* at time t earns the final progress term ``w_arr·max(0, 1 − |t − D|/(W·D))`` with
W = ``arrival_window`` = 0.2 (KENV's timing factor, narrowed to the pace tolerance: the paper combines shaped
terms with final progress terms; without one SAC settles into hovering below θ*) and is charged, for every
remaining step before D, the angle term the arm would have paid waiting at θ*, w_θ·(θ* − θ_ref(t_k)).
On falling below 0 the remaining steps are charged at ``w_θ·θ*`` each (ours: without it, dropping the arm at
once would end the episode and its penalties early).

Why the window and the speed term (this version): with the window W = 1 of the previous version, trained
policies tracked θ_ref until ≈ 5.5 s and then surged to θ* (arrival at 0.69–0.87·D, peak speed 1.3–2.5×
ω_peak). The last 2 s of the reference are its slow final approach, where each step costs ≈ 0.5 in holding
torque and strain, and arriving 1.8 s early cost only ≈ 24 of the 100 arrival reward: about what the
skipped steps would have cost, so SAC was indifferent to the surge. With W = 0.2 arriving at 0.8·D earns
nothing, so a surge costs the whole arrival reward, and the speed term charges any surge above the limit.

Training to the pace (this version changes the training, not the reward). The pace the firmware's supervisor
may enforce, measured by :mod:`envs.pace`: θ* reached within ±0.2·D of D, and a peak speed of at most
1.2·ω_peak over the steps where the device pushes (τ_s > 1 % of τ_max; it cannot brake a patient who lifts
faster on their own). With this reward, at the ``cpu`` config's 30k steps, single episodes still missed it:
the runs were still improving, and SAC's deterministic actor wobbles from checkpoint to checkpoint late in a
run (one ASAC seed: −3.3 at 50k steps, then −50.8 with two of ten episodes never arriving at 60k). So the DENV
procedure (``dock/configs/denv.yaml``, ``dock/configs/sweeps/denv-pace.yaml``) trains 60k steps, keeps the
actor every 10k steps, and makes the run's actor the kept one with the most validation episodes at the pace,
then the best return (``neurehab select --every 10000 --pace``; validation seeds 20000…, apart from the
evaluation seeds). A spiking actor trains with ``readout: rate`` (``dock/configs/denv-rate.yaml``): with
the paper's readout, the last hidden layer's 0/1 spikes at the final time step, its torque moved by up to
0.39·τ_max from one 50 ms step to the next, and 3 of 5 HSAC seeds exceeded the speed limit (1.27–1.33·ω_peak).
Reading the spike rate over the 16 time steps, it moves by at most 0.14·τ_max and all 5 seeds keep the pace.
benchmarks/RESULTS.md (DENV pace section) gives every seed's result, the final actors' beside them.

Reference returns over 20 seeds, patient ``constant`` (``python benchmarks/reference_returns.py``)::

    | env | controller | mean return | std | min | max | mean length |
    |---|---|---:|---:|---:|---:|---:|
    | denv | constant | -680.1 | 36.0 | -749.3 | -631.5 | 400.0 |
    | denv | random | -893.8 | 581.7 | -1874.8 | -364.4 | 161.9 |
    | denv | tracking | 13.1 | 7.8 | -2.0 | 28.5 | 164.7 |

(the tracking controller follows θ_ref with gravity compensation and a PD loop and arrives after ≈ 8.2 s).

## Starting state
θ ~ U(θ0_low, θ0_high) (default 0.02–0.1 rad), θ̇ = 0, τ_s,prev = 0; the patient's effort scale is drawn from
U(1 − jitter, 1 + jitter). Sessions work as in KENV (``options={"new_session": False}`` keeps the clock).

## Episode end
``terminated`` when θ leaves the safe range [0, θ*] (θ* = π/2 by default: reaching it completes the
exercise); ``truncated`` at ``max_steps`` (default 400 steps of Δt = 50 ms).

## Arguments
``gymnasium.make("NeuRehab/Dynamic-v0", config=None, patient=None, render_mode=None)`` as for KENV.

## Info
Every reward term and the physics: θ, ω, θ_h, strain, τ_s, τ_g, τ_pg, τ_p, τ_f, τ_net, both forces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from envs.common import PatientState, RenderMixin, SessionMixin, noisy_forces, scalar_action
from envs.config import ConfigError, load_config, param
from envs.observation import (
    DYNAMIC_OBS_HIGH,
    DYNAMIC_OBS_LOW,
    MINIMUM_JERK_PEAK,
    dynamic_observation,
    dynamic_reference_angle,
    reference_force,
)
from envs.patients import PatientProfile
from envs.population import PatientPopulation, load_patients
from envs.physics import ArmConfig, StepperConfig, cuff_forces, dynamic_gravity_torque, dynamic_step, hand_only_step
from envs.render import ArmScene


@dataclass(frozen=True)
class DynamicRewardWeights:
    """Weights of DENV's reward terms (see :mod:`envs.dynamic`)."""

    angle: float = param(2.0, "w_θ: penalty per rad of distance to the prescribed reference θ_ref(t)", low=0.0, high=1e3)
    velocity: float = param(2.0, "w_v: squared-velocity penalty", low=0.0, high=1e3)
    torque: float = param(0.5, "w_τ: squared normalised torque penalty", low=0.0, high=1e3)
    strain: float = param(5.0, "w_h: strain penalty per rad of |Δθ|", low=0.0, high=1e4)
    torque_change: float = param(2.0, "w_Δτ: normalised torque-change penalty", low=0.0, high=1e3)
    termination: float = param(20.0, "w_term: termination cost per rad/s of arrival speed", low=0.0, high=1e4)
    arrival: float = param(100.0, "w_arr: final progress reward for reaching θ* at t = D (less the further from D)", low=0.0, high=1e5)
    arrival_window: float = param(0.2, "W: the arrival reward falls to 0 at |t − D| = W·D (the pace tolerance)", low=0.01, high=10.0)
    overspeed: float = param(10.0, "w_over: penalty per unit of |θ̇|/ω_peak above L", low=0.0, high=1e4)
    speed_limit: float = param(1.0, "L: speed above which the speed term charges, as a multiple of the minimum-jerk peak ω_peak", low=0.1, high=100.0)


@dataclass(frozen=True)
class DynamicConfig:
    """Every constant of DENV; load from YAML with :func:`envs.config.load_config`."""

    arm: ArmConfig = param(ArmConfig(), "arm anthropometry and cuff")
    stepper: StepperConfig = param(StepperConfig(), "stepper whose step counter measures θ")
    patient: str = param("constant", "patient profile: a shipped name or a YAML path")
    dt_s: float = param(0.05, "Δt: integration and control period", unit="s", low=1e-4, high=1.0)
    max_steps: int = param(400, "steps before truncation", low=1, high=1_000_000)
    torque_max_nm: float = param(30.0, "τ_max: largest system torque", unit="N·m", low=0.1, high=500.0)
    friction: float = param(0.5, "b: viscous friction at the joint", unit="N·m·s/rad", low=0.0, high=100.0)
    target_angle_rad: float = param(math.pi / 2, "θ*: target angle and top of the safe range", unit="rad", low=0.05, high=math.pi)
    exercise_duration_s: float = param(7.5, "D: duration of the prescribed minimum-jerk movement θ0 → θ*", unit="s", low=0.1, high=600.0)
    initial_angle_low_rad: float = param(0.02, "lower bound of the random initial angle", unit="rad", low=0.0, high=math.pi)
    initial_angle_high_rad: float = param(0.10, "upper bound of the random initial angle", unit="rad", low=0.0, high=math.pi)
    force_noise_n: float = param(0.2, "standard deviation of the cuff force sensors' noise", unit="N", low=0.0, high=50.0)
    weights: DynamicRewardWeights = param(DynamicRewardWeights(), "reward weights")

    def __post_init__(self) -> None:
        if not self.initial_angle_low_rad <= self.initial_angle_high_rad < self.target_angle_rad:
            raise ConfigError(
                "config keys 'initial_angle_low_rad' ≤ 'initial_angle_high_rad' < 'target_angle_rad' must hold, got "
                f"{self.initial_angle_low_rad!r}, {self.initial_angle_high_rad!r}, {self.target_angle_rad!r}"
            )


class DynamicEnv(SessionMixin, RenderMixin, gym.Env):
    __doc__ = __doc__
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}
    _title = "NeuRehab DENV"

    def __init__(
        self,
        config: DynamicConfig | dict | str | Path | None = None,
        patient: PatientProfile | PatientPopulation | str | Path | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.cfg = load_config(DynamicConfig, config)
        self.patient = PatientState(load_patients(patient if patient is not None else self.cfg.patient))
        self.render_mode = render_mode
        cfg = self.cfg
        self.action_space = gym.spaces.Box(np.float32(0.0), np.float32(cfg.torque_max_nm), shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(DYNAMIC_OBS_LOW, DYNAMIC_OBS_HIGH, dtype=np.float32)
        self.step_rad = cfg.stepper.step_rad
        # The observation's speed unit: the reference's peak speed for a movement over the whole range.
        self.peak_speed_rad_s = MINIMUM_JERK_PEAK * cfg.target_angle_rad / cfg.exercise_duration_s
        self._obs_kw = dict(arm=cfg.arm, stepper=cfg.stepper, target_angle_rad=cfg.target_angle_rad, torque_max_nm=cfg.torque_max_nm,
                            dt_s=cfg.dt_s, peak_speed_rad_s=self.peak_speed_rad_s)
        self._reset_state(0.0)

    def _reset_state(self, theta: float) -> None:
        self.theta = theta
        self.omega = 0.0
        self.t = 0.0
        self.steps_taken = 0
        self.tau_prev = 0.0
        self.force_top = 0.0
        self.force_bottom = 0.0
        self.theta_h = theta
        self.theta0 = theta
        self.theta_ref = theta  # θ_ref(t) at the current time (θ_ref(0) = θ0); step() advances it
        self.step_count_prev = self._step_count()
        self._done = False

    def _step_count(self) -> int:
        return int(round(self.theta / self.step_rad))

    def reference_angle(self, t: float) -> float:
        """θ_ref(t): the prescribed minimum-jerk angle t seconds into this repetition."""
        return dynamic_reference_angle(t, self.theta0, self.cfg.target_angle_rad, self.cfg.exercise_duration_s)

    def _observe(self) -> np.ndarray:
        return dynamic_observation(self.force_top, self.force_bottom, self._step_count(), self.tau_prev,
                                   prev_step_count=self.step_count_prev, reference_angle_rad=self.theta_ref,
                                   **self._obs_kw)

    def _sense(self, tau_p: float, theta: float) -> tuple[float, float]:
        # The arm presses on the cuff with its own net torque τ_p + τ_pg: the device-on-arm torque is its negative.
        f_top, f_bottom = cuff_forces(self.cfg.arm, -(tau_p + dynamic_gravity_torque(self.cfg.arm, theta)))
        return noisy_forces(self.np_random, f_top, f_bottom, self.cfg.force_noise_n)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        new_session = self.patient.new_session(options.get("new_session"), seeded=seed is not None)
        elapsed = self.t
        cfg = self.cfg
        theta0 = float(self.np_random.uniform(cfg.initial_angle_low_rad, cfg.initial_angle_high_rad))
        self._reset_state(theta0)
        self.patient.start_repetition(self.np_random, new_session, elapsed)
        tau_p = self.patient.torque(0.0, theta0, 0.0)
        self.force_top, self.force_bottom = self._sense(tau_p, theta0)
        if self.render_mode == "human":
            self.render()
        return self._observe(), {"theta": theta0, "omega": 0.0, "tau_p": tau_p, "patient": self.patient.describe()}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("step() called after the episode ended; call reset() first")
        cfg, w, arm = self.cfg, self.cfg.weights, self.cfg.arm
        tau_s, clipped = scalar_action(action, "DENV action (torque in N·m)", 0.0, cfg.torque_max_nm)
        theta, omega = self.theta, self.omega
        tau_g = dynamic_gravity_torque(arm, theta)
        tau_pg = tau_g
        tau_p = self.patient.torque(self.t, theta, omega)
        tau_f = -cfg.friction * omega
        tau_net = tau_s + tau_g + tau_p + tau_pg + tau_f
        theta_next, omega_next, alpha = dynamic_step(arm, theta, omega, tau_net, cfg.dt_s)
        theta_h = hand_only_step(arm, theta, omega, tau_p, cfg.dt_s)
        strain = theta_next - theta_h

        # Penalties are evaluated on the state reached by this action, θ_{t+1} and θ̇_{t+1}.
        t_next = self.t + cfg.dt_s
        theta_ref = self.reference_angle(t_next)
        e_theta = abs(theta_next - theta_ref)
        e_v = omega_next * omega_next
        e_tau = (tau_s / cfg.torque_max_nm) ** 2
        e_h = abs(strain)
        e_dtau = abs(tau_s - self.tau_prev) / cfg.torque_max_nm
        r_theta, r_v, r_tau = -w.angle * e_theta, -w.velocity * e_v, -w.torque * e_tau
        r_h, r_dtau = -w.strain * e_h, -w.torque_change * e_dtau
        e_over = max(0.0, abs(omega_next) / self.peak_speed_rad_s - w.speed_limit)
        r_over = -w.overspeed * e_over

        self.steps_taken += 1
        self.t += cfg.dt_s
        fell = theta_next < 0.0
        arrived = theta_next >= cfg.target_angle_rad
        terminated = fell or arrived
        truncated = not terminated and self.steps_taken >= cfg.max_steps
        r_term = -w.termination * abs(omega_next) if terminated else 0.0
        r_fall = -w.angle * cfg.target_angle_rad * (cfg.max_steps - self.steps_taken) if fell else 0.0
        window_s = w.arrival_window * cfg.exercise_duration_s
        r_arrival = w.arrival * max(0.0, 1.0 - abs(self.t - cfg.exercise_duration_s) / window_s) if arrived else 0.0
        r_early = -w.angle * self._gap_until_duration(self.t) if arrived else 0.0
        reward = r_theta + r_v + r_tau + r_h + r_dtau + r_over + r_term + r_fall + r_arrival + r_early

        self.step_count_prev = self._step_count()
        self.theta, self.omega, self.theta_h, self.tau_prev = theta_next, omega_next, theta_h, tau_s
        self.theta_ref = theta_ref
        self._done = terminated or truncated
        tau_p_next = self.patient.torque(self.t, theta_next, omega_next)
        self.force_top, self.force_bottom = self._sense(tau_p_next, theta_next)
        info = {
            "theta": theta_next, "omega": omega_next, "alpha": alpha, "theta_h": theta_h, "strain": strain, "t": self.t,
            "theta_ref": theta_ref, "tau_s": tau_s, "tau_g": tau_g, "tau_pg": tau_pg, "tau_p": tau_p, "tau_f": tau_f, "tau_net": tau_net,
            "force_top": self.force_top, "force_bottom": self.force_bottom, "action_clipped": clipped,
            "E_theta": e_theta, "E_v": e_v, "E_tau": e_tau, "E_h": e_h, "E_dtau": e_dtau, "E_over": e_over,
            "r_theta": r_theta, "r_v": r_v, "r_tau": r_tau, "r_h": r_h, "r_dtau": r_dtau, "r_over": r_over, "r_term": r_term, "r_fall": r_fall, "r_arrival": r_arrival, "r_early": r_early,
            "arrived": arrived, "fell": fell,
        }
        if self.render_mode == "human":
            self.render()
        return self._observe(), float(reward), terminated, truncated, info

    def set_state(self, theta: float, omega: float, t: float, tau_prev: float, theta0: float) -> None:
        """Place the arm at a recorded state — angle θ (rad), speed θ̇ (rad/s), exercise time t (s), the last
        command τ_s,prev (N·m) and the repetition's start angle θ0 (rad) — so that the next :meth:`step` computes
        the reward of an action taken there. The dock reconstructs uploaded transitions this way
        (``dock.finetune.device``): DENV's own step prices what the wheelchair did, with no second copy of the reward."""
        self._reset_state(theta0)
        self.theta, self.omega, self.t, self.tau_prev = float(theta), float(omega), float(t), float(tau_prev)
        self.theta_h = self.theta
        self.theta_ref = self.reference_angle(self.t)
        self.step_count_prev = self._step_count()

    def _gap_until_duration(self, t: float) -> float:
        """Σ (θ* − θ_ref(t_k)) over the control instants t_k in (t, D]: what waiting at θ* would have cost."""
        cfg = self.cfg
        remaining = int(math.floor((cfg.exercise_duration_s - t) / cfg.dt_s + 1e-9))
        return sum(cfg.target_angle_rad - self.reference_angle(t + k * cfg.dt_s) for k in range(1, remaining + 1))

    def _scene(self) -> ArmScene:
        return ArmScene(
            theta=self.theta,
            target_theta=self.cfg.target_angle_rad,
            force_top_n=self.force_top,
            force_bottom_n=self.force_bottom,
            force_full_scale_n=1.5 * reference_force(self.cfg.arm),
            progress=min(1.0, max(0.0, self.theta / self.cfg.target_angle_rad)),
        )
