"""Arm, stepper and patient physics of the shoulder joint — written once, used by the envs and the firmware plant.

Angles are in radians, measured from the arm hanging straight down (θ = 0) upwards in flexion;
torques in N·m, positive in the direction of raising the arm; forces in N; times in seconds unless a
name says ``_ms`` or ``_us``.

Two models, as in the paper ("Simulation Behaviour"):

* **Kinematic** (KENV): the stepper fixes the motion, one motor step per RL step; forces follow from it::

      τ_g = m·g·l·sin θ                 (gravity load the device must hold)
      τ_i = ⅓·m·l²·Δω/Δt                (inertia of the arm, accelerating with the step rate)
      τ_m = max(0, τ_g + τ_i − τ_p)     (assist-as-needed motor torque)

* **Dynamic** (DENV): a pendulum driven by the system torque τ_s::

      τ_g  = −½·m·g·l·sin θ  (device link),  τ_pg = −½·m·g·l·sin θ  (patient arm),  τ_f = −b·θ̇
      τ_net = τ_s + τ_g + τ_p + τ_pg + τ_f
      θ̈ = 3·τ_net / (2·m·l²);  θ̇ ← θ̇ + Δt·θ̈;  θ ← θ + Δt·θ̇      (semi-implicit Euler, paper's order)

  The 2·m·l²/3 inertia is that of two uniform rods of mass m and length l (device link and patient arm)
  rotating about the shoulder, which is why τ_g and τ_pg each carry ½·m·g·l.

Cuff force sensors: the arm rests in a cuff at lever arm r from the shoulder. The **bottom** sensor reads
the device pushing the arm up, the **top** sensor the arm pushing up against the device. With
interaction torque τ_int (device on arm), ``F_bottom = max(0, τ_int)/r`` and ``F_top = max(0, −τ_int)/r``,
so ``r·(F_bottom − F_top) = τ_int`` — the paper's ``τ_p + τ_pg = r·F_net`` with F_net = F_top − F_bottom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from envs.config import param

GRAVITY = 9.81


@dataclass(frozen=True)
class ArmConfig:
    """Anthropometry of the exercised arm and the cuff that carries it."""

    mass_kg: float = param(3.5, "mass of upper arm + forearm + hand (≈5 % of a 70 kg body)", unit="kg", low=0.1, high=30.0, low_open=True)
    length_m: float = param(0.65, "distance from the shoulder to the hand", unit="m", low=0.1, high=1.5)
    cuff_lever_m: float = param(0.30, "distance from the shoulder to the force-sensing cuff", unit="m", low=0.02, high=1.5)
    gravity: float = param(GRAVITY, "gravitational acceleration", unit="m/s²", low=0.0, high=30.0)


@dataclass(frozen=True)
class StepperConfig:
    """Stepper motor and gearbox at the shoulder (paper: 1.8° motor, 1:15 gearbox)."""

    motor_step_deg: float = param(1.8, "full-step angle of the motor", unit="deg", low=0.01, high=15.0)
    gear_ratio: float = param(15.0, "gearbox reduction between motor and shoulder", low=1.0, high=500.0)
    range_rad: float = param(math.pi / 2, "exercise range from rest to full flexion", unit="rad", low=0.05, high=math.pi)

    @property
    def step_rad(self) -> float:
        """Shoulder angle per motor step (0.12° = 2.094 mrad by default)."""
        return math.radians(self.motor_step_deg) / self.gear_ratio

    @property
    def steps_for_range(self) -> int:
        """Motor steps from 0 to ``range_rad`` (750 by default)."""
        return int(round(self.range_rad / self.step_rad))


def kinematic_gravity_torque(arm: ArmConfig, theta: float) -> float:
    """τ_g = m·g·l·sin θ, the gravity load of the arm at the shoulder (KENV)."""
    return arm.mass_kg * arm.gravity * arm.length_m * math.sin(theta)


def kinematic_inertia_torque(arm: ArmConfig, omega_prev: float, omega: float, dt: float) -> float:
    """τ_i = ⅓·m·l²·(ω − ω_prev)/Δt, the torque that accelerates the arm between two steps (KENV)."""
    return arm.mass_kg * arm.length_m**2 / 3.0 * (omega - omega_prev) / dt


def assist_as_needed(tau_g: float, tau_i: float, tau_p: float) -> float:
    """τ_m = max(0, τ_g + τ_i − τ_p): the motor supplies only what the patient does not."""
    return max(0.0, tau_g + tau_i - tau_p)


def cuff_forces(arm: ArmConfig, interaction_torque: float) -> tuple[float, float]:
    """(F_top, F_bottom) in N from the device-on-arm interaction torque; both are non-negative."""
    f = interaction_torque / arm.cuff_lever_m
    return (-f if f < 0.0 else 0.0), (f if f > 0.0 else 0.0)


def interaction_torque_from_forces(arm: ArmConfig, force_top: float, force_bottom: float) -> float:
    """r·(F_bottom − F_top): the inverse of :func:`cuff_forces`."""
    return arm.cuff_lever_m * (force_bottom - force_top)


def dynamic_gravity_torque(arm: ArmConfig, theta: float) -> float:
    """τ_g = τ_pg = −½·m·g·l·sin θ (DENV, each of the device link and the patient arm)."""
    return -0.5 * arm.mass_kg * arm.gravity * arm.length_m * math.sin(theta)


def dynamic_step(arm: ArmConfig, theta: float, omega: float, tau_net: float, dt: float) -> tuple[float, float, float]:
    """One integration step of the paper: returns (θ_{t+1}, θ̇_{t+1}, θ̈_t).

    θ̈ = 3·τ_net/(2·m·l²); θ̇_{t+1} = θ̇_t + Δt·θ̈; θ_{t+1} = θ_t + Δt·θ̇_{t+1}.
    """
    alpha = 3.0 * tau_net / (2.0 * arm.mass_kg * arm.length_m**2)
    omega_next = omega + dt * alpha
    return theta + dt * omega_next, omega_next, alpha


def hand_only_step(arm: ArmConfig, theta: float, omega: float, tau_p: float, dt: float) -> float:
    """Where the hand alone would be after Δt from the same state, under its own torque and gravity.

    The patient arm alone is one rod (inertia ⅓·m·l²) driven by τ_p + τ_pg; the strain Δθ = θ_{t+1} − θ_h
    is then the per-step deviation between the device-driven and the patient-driven motion.
    """
    alpha_h = 3.0 * (tau_p + dynamic_gravity_torque(arm, theta)) / (arm.mass_kg * arm.length_m**2)
    return theta + dt * (omega + dt * alpha_h)


def hill_factor(omega: float, omega_max: float) -> float:
    """Hill's force–velocity relation, linearised: a muscle's concentric force falls to 0 at ω_max.

    Returns a factor in [0, 1] applied to the patient's *assisting* effort: a patient cannot push an arm
    that moves faster than they can move it, so a fast device takes the effort away from them.
    """
    if omega <= 0.0:
        return 1.0
    return max(0.0, 1.0 - omega / omega_max)
