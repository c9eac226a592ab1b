"""The one mapping between what the device measures and what the actor sees, and back to the stepper.

The real shoulder unit measures two cuff force sensors and counts stepper steps; it knows the last command
it issued. The environments build their observations from *simulated* readings with these functions and the
firmware builds them from CAN sensor frames with the same functions, so training and deployment can never
disagree about what the actor sees (ARCHITECTURE.md). Likewise the actor's output becomes a
:class:`StepperCommand` in one place.

Observation vectors are float32, normalised to roughly [-1, 1] and clipped to the bounds of the
environments' observation spaces (:data:`KINEMATIC_OBS_LOW` … :data:`DYNAMIC_OBS_HIGH`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.physics import ArmConfig, StepperConfig, dynamic_gravity_torque, dynamic_step

# KENV: [F_top/F_ref, F_bottom/F_ref, progress, last delay in [-1, 1], estimated τ_p / τ_ref]
KINEMATIC_OBS_LOW = np.array([0.0, 0.0, 0.0, -1.0, -5.0], dtype=np.float32)
KINEMATIC_OBS_HIGH = np.array([10.0, 10.0, 1.0, 1.0, 5.0], dtype=np.float32)
# DENV: [sin θ, cos θ, θ/θ*, τ_p / τ_ref, τ_s,prev / τ_max]  (the paper's five inputs, normalised)
#       + [θ_ref(t)/θ*, θ̇̂ / ω_peak]  (the prescribed pace: where the arm should be now, and how fast it moves)
DYNAMIC_OBS_LOW = np.array([-1.0, -1.0, -2.0, -5.0, 0.0, 0.0, -5.0], dtype=np.float32)
DYNAMIC_OBS_HIGH = np.array([1.0, 1.0, 2.0, 5.0, 1.0, 1.0, 5.0], dtype=np.float32)


class ReadingError(ValueError):
    """A sensor reading or actor output cannot be mapped (NaN, infinite, or out of its physical range)."""


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise ReadingError(f"{name} = {value!r} is not a finite number; check the sensor or the actor output")
    return value


def _clip_obs(values: list[float], low: np.ndarray, high: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(values, dtype=np.float32), low, high)


def reference_torque(arm: ArmConfig) -> float:
    """τ_ref = m·g·l, the arm's largest gravity torque: the unit of normalised torques."""
    return arm.mass_kg * arm.gravity * arm.length_m


def reference_force(arm: ArmConfig) -> float:
    """F_ref = τ_ref / r, the cuff force that holds the arm horizontal: the unit of normalised forces."""
    return reference_torque(arm) / arm.cuff_lever_m


def kinematic_observation(
    force_top_n: float,
    force_bottom_n: float,
    step_count: int,
    last_delay_ms: float,
    *,
    arm: ArmConfig,
    stepper: StepperConfig,
    delay_min_ms: float,
    delay_max_ms: float,
) -> np.ndarray:
    """KENV observation from the device's readings (float32, shape (5,)).

    ``[F_top/F_ref, F_bottom/F_ref, p, 2·(d_prev − d_min)/(d_max − d_min) − 1, τ̂_p/τ_ref]`` where
    p = step_count / steps_for_range is the progress, θ = step_count·Δθ_step, and the patient torque is
    estimated from the static balance τ̂_p = m·g·l·sin θ − r·(F_bottom − F_top) (the inertial term is left out:
    the device cannot measure acceleration, and it is small except at abrupt delay changes).
    """
    _finite("force_top_n", force_top_n)
    _finite("force_bottom_n", force_bottom_n)
    _finite("last_delay_ms", last_delay_ms)
    f_ref = reference_force(arm)
    tau_ref = reference_torque(arm)
    theta = step_count * stepper.step_rad
    tau_p_est = arm.mass_kg * arm.gravity * arm.length_m * math.sin(theta) - arm.cuff_lever_m * (force_bottom_n - force_top_n)
    d_norm = 2.0 * (last_delay_ms - delay_min_ms) / (delay_max_ms - delay_min_ms) - 1.0
    return _clip_obs(
        [force_top_n / f_ref, force_bottom_n / f_ref, step_count / stepper.steps_for_range, d_norm, tau_p_est / tau_ref],
        KINEMATIC_OBS_LOW,
        KINEMATIC_OBS_HIGH,
    )


def dynamic_observation(
    force_top_n: float,
    force_bottom_n: float,
    step_count: int,
    last_torque_nm: float,
    *,
    prev_step_count: int,
    reference_angle_rad: float,
    arm: ArmConfig,
    stepper: StepperConfig,
    target_angle_rad: float,
    torque_max_nm: float,
    dt_s: float,
    peak_speed_rad_s: float,
) -> np.ndarray:
    """DENV observation from the device's readings (float32, shape (7,)): the paper's five inputs and the pace.

    ``[sin θ, cos θ, θ/θ*, τ_p/τ_ref, τ_s,prev/τ_max, θ_ref/θ*, θ̇̂/ω_peak]`` with θ = step_count·Δθ_step (the
    stepper's position, so the angle is quantised to 0.12°) and the patient torque reconstructed as in the
    paper's hardware mapping: τ_p + τ_pg = r·F_net, F_net = F_top − F_bottom, τ_pg = −½·m·g·l·sin θ, so
    τ_p = r·F_net − τ_pg. The last two are ours (the prescribed pace, :mod:`envs.dynamic`): θ_ref is the
    minimum-jerk reference angle now (:func:`dynamic_reference_angle`) and θ̇̂ = (step_count − prev_step_count)·
    Δθ_step/Δt the velocity the step counter shows over the last control period (resolution 2.4 °/s at 50 ms),
    normalised by ω_peak, the reference's peak speed. The firmware computes both from the same readings.
    """
    _finite("force_top_n", force_top_n)
    _finite("force_bottom_n", force_bottom_n)
    _finite("last_torque_nm", last_torque_nm)
    _finite("reference_angle_rad", reference_angle_rad)
    theta = step_count * stepper.step_rad
    tau_p = arm.cuff_lever_m * (force_top_n - force_bottom_n) - dynamic_gravity_torque(arm, theta)
    omega_est = (step_count - prev_step_count) * stepper.step_rad / dt_s
    return _clip_obs(
        [math.sin(theta), math.cos(theta), theta / target_angle_rad, tau_p / reference_torque(arm), last_torque_nm / torque_max_nm,
         reference_angle_rad / target_angle_rad, omega_est / peak_speed_rad_s],
        DYNAMIC_OBS_LOW,
        DYNAMIC_OBS_HIGH,
    )


def minimum_jerk_position(s: float) -> float:
    """Position progress x(s) = 10s³ − 15s⁴ + 6s⁵ at normalised time s (clipped to [0, 1]) (Flash & Hogan 1985)."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


#: Peak speed of a minimum-jerk movement, in units of range/duration (at s = ½: 30·(¼)²).
MINIMUM_JERK_PEAK = 1.875


def dynamic_reference_angle(elapsed_s: float, start_angle_rad: float, target_angle_rad: float, duration_s: float) -> float:
    """θ_ref(t) = θ0 + (θ* − θ0)·x(t/D): DENV's prescribed minimum-jerk movement, θ* from t = D on."""
    return start_angle_rad + (target_angle_rad - start_angle_rad) * minimum_jerk_position(elapsed_s / duration_s)


@dataclass(frozen=True)
class StepperCommand:
    """What the controller sends the stepper driver: move to ``target_step`` in ``steps`` pulses.

    ``step_interval_us`` is the time between pulses; ``duration_us`` the time the move takes (for a move of
    zero steps, the time to hold position before the next command).
    """

    target_step: int
    steps: int
    step_interval_us: int
    duration_us: int


def kinematic_command(delay_ms: float, step_count: int, *, delay_min_ms: float, delay_max_ms: float) -> StepperCommand:
    """KENV action → one forward motor step after ``delay_ms`` (clipped to [d_min, d_max])."""
    _finite("delay_ms", delay_ms)
    d = min(max(delay_ms, delay_min_ms), delay_max_ms)
    us = int(round(d * 1000.0))
    return StepperCommand(target_step=step_count + 1, steps=1, step_interval_us=us, duration_us=us)


def dynamic_command(
    torque_nm: float,
    step_count: int,
    omega_rad_s: float,
    force_top_n: float,
    force_bottom_n: float,
    *,
    arm: ArmConfig,
    stepper: StepperConfig,
    friction: float,
    dt_s: float,
    torque_max_nm: float,
) -> tuple[StepperCommand, float]:
    """DENV action → (stepper move to the next angle within Δt, the device's new velocity estimate).

    The paper's hardware mapping: the device knows θ (step counter), its own θ̇ estimate, and measures
    τ_p + τ_pg = r·F_net; it forms τ_net = τ_s + τ_g + (τ_p + τ_pg) − b·θ̇ and integrates one step with
    :func:`envs.physics.dynamic_step` — the same function DENV integrates with — to find θ_{t+1}, then
    moves the stepper to the nearest step of θ_{t+1} in Δt.
    """
    _finite("torque_nm", torque_nm)
    _finite("omega_rad_s", omega_rad_s)
    tau_s = min(max(torque_nm, 0.0), torque_max_nm)
    theta = step_count * stepper.step_rad
    tau_patient_side = arm.cuff_lever_m * (force_top_n - force_bottom_n)
    tau_net = tau_s + dynamic_gravity_torque(arm, theta) + tau_patient_side - friction * omega_rad_s
    theta_next, omega_next, _ = dynamic_step(arm, theta, omega_rad_s, tau_net, dt_s)
    target = int(round(theta_next / stepper.step_rad))
    steps = target - step_count
    duration_us = int(round(dt_s * 1e6))
    interval = duration_us // abs(steps) if steps else duration_us
    return StepperCommand(target_step=target, steps=steps, step_interval_us=interval, duration_us=duration_us), omega_next
