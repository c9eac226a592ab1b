"""Patient torque profiles: how much, and when, the patient helps or resists the movement.

A profile gives the patient's torque τ_p (N·m, positive = raising the arm) as a function of the exercise
time t (s), the session time (s, accumulated over repetitions), the joint angle θ (rad) and velocity ω (rad/s):

* ``constant``:    τ = E
* ``sinusoidal``:  τ = E + A·sin(2π·f·t + φ)   (E and A both scaled by the repetition's effort scale)
* ``fatigue``:     τ = E·(φ_min + (1 − φ_min)·exp(−t_session/τ_f))   (effort fades over the session)
* ``resistance``:  τ = E − R·w(θ),  w a raised-cosine window over [θ_a, θ_b]  (the patient pushes back)

The assisting part (τ > 0) is then scaled by Hill's force–velocity factor ``max(0, 1 − ω/ω_max)``: a
patient cannot add force to an arm that moves faster than they can move it. At every reset the effort
scale is drawn from ``U(1 − jitter, 1 + jitter)`` with the environment's RNG, so a policy has to read the
patient from the force sensors rather than memorise one.

Profiles are YAML files; the shipped ones live in ``envs/patients/`` and are chosen by name
(``"constant"``, ``"sinusoidal"``, ``"fatigue"``, ``"resistance"``) or by path.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path

from envs.config import ConfigError, load_config, param, read_yaml
from envs.physics import hill_factor

PATIENT_DIR = Path(__file__).with_name("patients")


class PatientKind(enum.Enum):
    """Shape of the patient's torque over time and angle."""

    CONSTANT = "constant"
    SINUSOIDAL = "sinusoidal"
    FATIGUE = "fatigue"
    RESISTANCE = "resistance"


@dataclass(frozen=True)
class PatientProfile:
    """Parameters of a patient torque profile (see the module docstring for the formulas)."""

    kind: PatientKind = param(PatientKind.CONSTANT, "shape of the torque profile", choices=tuple(PatientKind))
    effort_nm: float = param(4.0, "E: the patient's steady assisting torque", unit="N·m", low=-30.0, high=30.0)
    amplitude_nm: float = param(0.0, "A: amplitude of the sinusoidal component", unit="N·m", low=0.0, high=30.0)
    frequency_hz: float = param(0.2, "f: frequency of the sinusoidal component", unit="Hz", low=0.0, high=20.0)
    phase_rad: float = param(0.0, "φ: phase of the sinusoidal component", unit="rad", low=-2 * math.pi, high=2 * math.pi)
    fatigue_time_s: float = param(60.0, "τ_f: time constant of effort fading over a session", unit="s", low=0.1, high=1e5)
    fatigue_floor: float = param(0.2, "φ_min: fraction of the effort left when fully fatigued", low=0.0, high=1.0)
    resistance_nm: float = param(0.0, "R: peak torque the patient applies against the motion", unit="N·m", low=0.0, high=30.0)
    resistance_start_rad: float = param(0.6, "θ_a: start of the resisted arc", unit="rad", low=0.0, high=math.pi)
    resistance_end_rad: float = param(1.1, "θ_b: end of the resisted arc", unit="rad", low=0.0, high=math.pi)
    omega_max_rad_s: float = param(1.2, "ω_max: speed at which the patient can no longer add force (Hill)", unit="rad/s", low=0.01, high=20.0)
    jitter: float = param(0.25, "relative spread of the effort scale drawn at each reset", low=0.0, high=0.9)

    def __post_init__(self) -> None:
        if self.resistance_end_rad <= self.resistance_start_rad and self.kind is PatientKind.RESISTANCE:
            raise ConfigError(
                f"config key 'resistance_end_rad' = {self.resistance_end_rad!r} must exceed "
                f"'resistance_start_rad' = {self.resistance_start_rad!r}"
            )

    def torque(self, t: float, session_t: float, theta: float, omega: float, scale: float = 1.0) -> float:
        """τ_p in N·m at exercise time ``t``, session time ``session_t``, angle ``theta`` and speed ``omega``."""
        kind = self.kind
        effort = self.effort_nm * scale
        if kind is PatientKind.CONSTANT:
            tau = effort
        elif kind is PatientKind.SINUSOIDAL:
            tau = effort + self.amplitude_nm * scale * math.sin(2.0 * math.pi * self.frequency_hz * t + self.phase_rad)
        elif kind is PatientKind.FATIGUE:
            fade = self.fatigue_floor + (1.0 - self.fatigue_floor) * math.exp(-session_t / self.fatigue_time_s)
            tau = effort * fade
        else:
            a, b = self.resistance_start_rad, self.resistance_end_rad
            w = 0.0
            if a < theta < b:
                w = 0.5 - 0.5 * math.cos(2.0 * math.pi * (theta - a) / (b - a))
            tau = effort - self.resistance_nm * scale * w
        if tau > 0.0:
            tau *= hill_factor(omega, self.omega_max_rad_s)
        return tau


def shipped_profiles() -> list[str]:
    """Names of the patient profiles shipped with the package."""
    return sorted(p.stem for p in PATIENT_DIR.glob("*.yaml"))


#: The fields only one kind's torque reads (the module docstring's formulas).
KIND_FIELDS: dict[PatientKind, tuple[str, ...]] = {
    PatientKind.SINUSOIDAL: ("amplitude_nm", "frequency_hz", "phase_rad"),
    PatientKind.FATIGUE: ("fatigue_time_s", "fatigue_floor"),
    PatientKind.RESISTANCE: ("resistance_nm", "resistance_start_rad", "resistance_end_rad"),
}


def _check_kind_given(doc: object, where: str) -> None:
    """A profile that sets a field only one kind reads must say ``kind``: without it the profile is the default
    ``constant`` one and the field would be ignored, silently (a "sinusoidal" patient that never oscillates)."""
    if not isinstance(doc, dict) or "kind" in doc:
        return
    for kind, names in KIND_FIELDS.items():
        used = [n for n in names if n in doc]
        if used:
            raise ConfigError(f"{where} sets {', '.join(used)} but no 'kind'; without one the profile is "
                              f"{PatientKind.CONSTANT.value!r}, which ignores them: add 'kind: {kind.value}'")


def load_patient(source: PatientProfile | str | Path | dict | None = None) -> PatientProfile:
    """A patient profile from an instance, a mapping, a shipped name, a YAML path, or ``None`` (constant). A
    mapping or file that sets a field only one kind reads must name its ``kind`` (:func:`_check_kind_given`)."""
    if source is None or isinstance(source, (PatientProfile, dict)):
        _check_kind_given(source, "patient profile")
        return load_config(PatientProfile, source)
    path = Path(source)
    if not path.suffix:
        path = PATIENT_DIR / f"{source}.yaml"
        if not path.is_file():
            raise ConfigError(
                f"unknown patient profile {str(source)!r}; shipped profiles: {', '.join(shipped_profiles())} "
                "(or give the path of a YAML file)"
            )
    cfg = load_config(PatientProfile, path)  # first: a file that is no YAML mapping is refused as such
    _check_kind_given(read_yaml(path), f"patient file {str(path)!r}")
    return cfg
