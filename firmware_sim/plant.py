"""The plant: the environments' arm and patient, moved by the stepper's rotor and felt by the cuff's load cells.

Nothing here integrates physics of its own: the models are ``envs``' (:mod:`envs.physics`, the patient
profiles of :mod:`envs.patients`, and the env objects themselves). The plant only decides *which* of them
applies and feeds it the stepper's real motion, pulse by pulse, in virtual time (integer µs).

**Kinematic plant** (an actor trained on KENV). The shoulder angle is the rotor position times 0.12°.

* During an actor repetition (between :meth:`Plant.begin_repetition` and :meth:`Plant.end_repetition`), each
  forward pulse is one step of a :class:`envs.kinematic.KinematicEnv` (its own sensor noise off: the sensor
  nodes add theirs) with the delay the driver timed that pulse with, ``interval_us / 1000`` ms. The cuff
  forces are that env step's ``force_top``/``force_bottom`` and stay as they are until the next pulse (the
  KENV model has no state between steps). The env's rewards are summed: that is the repetition's return,
  measured by the same code that trained the actor.
* Outside a repetition (homing, extension, rest, a hold) and for backward pulses the same physics functions
  give the forces: ``F = cuff_forces(τ_g(θ) + τ_i − τ_p(t, θ, ω))`` with ``τ_g`` = ``kinematic_gravity_torque``,
  ``τ_i`` = ``kinematic_inertia_torque`` between the last two pulses (0 once the rotor has been still for two
  intervals) and the env's patient (``PatientState``: this repetition's effort scale and session clock).

**Dynamic plant** (an actor trained on DENV). The arm rides the cuff at the rotor's angle; the load cells feel
the arm's own net torque, as DENV's sensing does: ``F = cuff_forces(−(τ_p(t, θ, ω) + τ_pg(θ)))`` with
``τ_pg = dynamic_gravity_torque``, evaluated at the instant of each sample, ω the rotor's speed (one step
over the last pulse interval, 0 once still for two intervals). No return is reported for DENV actors: the
DENV reward is a function of the env's continuous pendulum state (θ, θ̇ integrated from the torque), which on
the wheelchair is replaced by the stepper's position; the session reports what the arm did instead.

Time ``t`` of the patient model is seconds since the current repetition began (since the plant was made
before the first one), as in the envs.
"""

from __future__ import annotations

import enum
import math
from dataclasses import replace
from typing import Any

import numpy as np

from envs import DYNAMIC_ID, KINEMATIC_ID, resolve_env_id
from envs.common import PatientState
from envs.dynamic import DynamicConfig, DynamicEnv
from envs.kinematic import KinematicConfig, KinematicEnv
from envs.patients import PatientProfile, load_patient
from neuromorphic_coproc.image import IMAGE_METADATA_ENV
from envs.physics import (
    cuff_forces,
    dynamic_gravity_torque,
    kinematic_gravity_torque,
    kinematic_inertia_torque,
)


class EnvKind(enum.Enum):
    """Which environment an actor was trained on (and so which observation and command mapping it needs)."""

    KINEMATIC = KINEMATIC_ID
    DYNAMIC = DYNAMIC_ID

    @classmethod
    def from_image_metadata(cls, metadata: dict[str, Any]) -> EnvKind:
        """The kind an image was exported for (its ``metadata.env``, an id or ``kenv``/``denv`` as
        :func:`envs.resolve_env_id` reads it); ``ValueError`` names an unknown env."""
        env = str(metadata.get(IMAGE_METADATA_ENV, ""))
        for kind in cls:
            if kind.value == resolve_env_id(env):
                return kind
        raise ValueError(
            f"the actor image was exported for env {env!r}; the wheelchair runs actors for "
            f"{', '.join(k.value for k in cls)}"
        )

    @property
    def short(self) -> str:
        return "kenv" if self is EnvKind.KINEMATIC else "denv"


def env_config(kind: EnvKind, patient: str | PatientProfile) -> KinematicConfig | DynamicConfig:
    """The env config the plant models: the env's defaults with its own sensor noise off."""
    name = patient if isinstance(patient, str) else "constant"
    if kind is EnvKind.KINEMATIC:
        return replace(KinematicConfig(), force_noise_n=0.0, patient=name)
    return replace(DynamicConfig(), force_noise_n=0.0, patient=name)


class Plant:
    """Arm + patient at the shoulder; see the module docstring for the models.

    ``seed`` seeds the env model (the patient's effort scale per repetition); the first repetition's reset is
    ``reset(seed=seed)``, later ones continue the session (``new_session: False``), so a single repetition
    is exactly ``env.reset(seed=seed)`` of a stand-alone env.
    """

    def __init__(self, kind: EnvKind, patient: str | PatientProfile = "constant", seed: int = 0) -> None:
        self.kind = kind
        profile = load_patient(patient)
        cfg = env_config(kind, patient)
        self.env: KinematicEnv | DynamicEnv = KinematicEnv(cfg, patient=profile) if kind is EnvKind.KINEMATIC else DynamicEnv(cfg, patient=profile)
        self.cfg = cfg
        self.arm = cfg.arm
        self.step_rad = cfg.stepper.step_rad
        self.seed = seed
        self.patient: PatientState = self.env.patient
        self.position = 0  # rotor position in steps (the truth; the driver's encoder reads it)
        self.repetitions = 0
        self.in_repetition = False
        self.rep_start_us = 0
        self.rewards: list[float] = []
        self.env_done = False
        self._last_pulse_us: int | None = None
        self._last_interval_us = 1
        self._omega = 0.0
        self._tau_i = 0.0
        self._held: tuple[float, float] | None = None  # KENV env forces held between pulses
        self.pulses = 0
        self.late_pulses = 0  # pulses of a repetition's continuing motion that came later than their interval
        self.max_lateness_us = 0

    # ------------------------------------------------------------------ repetitions (evaluation bookkeeping)
    def begin_repetition(self, t_us: int) -> None:
        """An actor repetition starts at ``t_us`` (the arm is at rest): reset the env model, draw the patient."""
        if self.repetitions == 0:
            self.env.reset(seed=self.seed)
        else:
            self.env.reset(options={"new_session": False})
        self.repetitions += 1
        self.in_repetition = True
        self.rep_start_us = t_us
        self.rewards = []
        self.env_done = False
        if self.kind is EnvKind.KINEMATIC:
            if self.position == 0:
                env = self.env
                self._held = (env.force_top, env.force_bottom)
            else:  # not at rest: the KENV model does not apply; fall back to the physics functions
                self.env_done = True

    def end_repetition(self) -> float:
        """The repetition is over (target reached, timed out or stopped); returns its return so far."""
        self.in_repetition = False
        self._held = None
        return float(sum(self.rewards))

    @property
    def episode_return(self) -> float:
        """Sum of the env's rewards over the current (or last) repetition (kinematic plant)."""
        return float(sum(self.rewards))

    # ------------------------------------------------------------------ the rotor
    @property
    def theta(self) -> float:
        """Shoulder angle in rad."""
        return self.position * self.step_rad

    def _rep_time_s(self, t_us: int) -> float:
        return (t_us - self.rep_start_us) / 1e6

    def on_pulse(self, direction: int, t_us: int, interval_us: int) -> None:
        """The rotor moved one step (``direction`` ±1) at ``t_us``, ``interval_us`` after the driver's reference."""
        interval_us = max(1, int(interval_us))
        self.pulses += 1
        last = self._last_pulse_us
        if self.in_repetition and last is not None and last >= self.rep_start_us:
            gap = t_us - last - interval_us
            if gap > 0:  # the driver restarted from standstill: the command came after the step was due
                self.late_pulses += 1
                self.max_lateness_us = max(self.max_lateness_us, gap)
        omega_prev = self.omega(t_us)
        self.position += direction
        omega = direction * self.step_rad / (interval_us / 1e6)
        env = self.env
        if (
            self.kind is EnvKind.KINEMATIC
            and self.in_repetition
            and not self.env_done
            and direction > 0
            and env.step_count < env.steps
        ):
            _, reward, terminated, _, info = env.step(np.array([interval_us / 1000.0], dtype=np.float64))
            self.rewards.append(float(reward))
            self._held = (float(info["force_top"]), float(info["force_bottom"]))
            self.env_done = bool(terminated)
            self._tau_i = float(info["tau_i"])
        else:
            if self.kind is EnvKind.KINEMATIC and self.in_repetition:
                self.env_done = True  # the env episode cannot follow this motion any more
                self._held = None
            self._tau_i = kinematic_inertia_torque(self.arm, omega_prev, omega, interval_us / 1e6)
        self._omega = omega
        self._last_pulse_us = t_us
        self._last_interval_us = interval_us

    def _still_since(self, t_us: int) -> bool:
        """Whether the rotor has been still for two pulse intervals (the arm is then at rest)."""
        return self._last_pulse_us is None or t_us - self._last_pulse_us > 2 * self._last_interval_us

    def omega(self, t_us: int) -> float:
        """The rotor's speed in rad/s at ``t_us`` (0 once still for two intervals)."""
        return 0.0 if self._still_since(t_us) else self._omega

    # ------------------------------------------------------------------ what the load cells feel
    def forces(self, t_us: int) -> tuple[float, float]:
        """(F_top, F_bottom) in N at ``t_us``, before the sensors' noise and ADC."""
        if self._held is not None:
            return self._held
        theta = self.theta
        moving = not self._still_since(t_us)
        omega = self._omega if moving else 0.0
        tau_p = self.patient.torque(self._rep_time_s(t_us), theta, omega)
        if self.kind is EnvKind.KINEMATIC:
            tau_i = self._tau_i if moving else 0.0
            return cuff_forces(self.arm, kinematic_gravity_torque(self.arm, theta) + tau_i - tau_p)
        return cuff_forces(self.arm, -(tau_p + dynamic_gravity_torque(self.arm, theta)))

    def target_steps(self) -> int:
        """Steps from rest to the exercise's target angle (the env's range / θ*)."""
        if self.kind is EnvKind.KINEMATIC:
            return self.cfg.stepper.steps_for_range
        return int(math.ceil(self.cfg.target_angle_rad / self.step_rad - 1e-9))
