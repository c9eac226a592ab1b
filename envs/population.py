"""A patient population: a distribution over patient profiles that the envs draw a patient from at reset.

Every shipped actor used to be trained on one patient (``constant``) and failed patients a PD controller
handles (a resisted arc, fast fatigue). A population is what a clinic sends to one device: each reset draws a
patient — a profile of :mod:`envs.patients` — with the env's RNG, so the draw is fixed by the reset's seed and
training, validation and evaluation can keep their seeds apart (:mod:`dock.train.config`: training uses its run seed,
validation ``20000 + i``, evaluation ``10000 + i``, held-out population draws ``30000 + i``).

The draw, in this order from one ``numpy.random.Generator`` (so a population file fixes it exactly):

1. **kind** ∝ ``weights`` (``constant``, ``sinusoidal``, ``fatigue``, ``resistance``);
2. **effort** E ~ U(``effort_nm``): from a patient who barely carries the arm to one who lifts much of it;
3. **shape**, for the kind drawn:

   * ``sinusoidal``: A ~ U(``amplitude_nm``), f ~ U(``frequency_hz``), φ ~ U(−π, π) (effort that comes and goes);
   * ``fatigue``: τ_f ~ U(``fatigue_time_s``) (fast to slow), φ_min ~ U(``fatigue_floor``), and the point of
     the session the repetition starts at, t_s ~ U(``session_offset_s``) (a fresh or a tired patient);
   * ``resistance``: R ~ U(``resistance_nm``) over an arc [θ_a, θ_a + w] with θ_a ~ U(``arc_start_rad``),
     w ~ U(``arc_width_rad``), clipped to end at ``arc_end_max_rad`` (a painful arc anywhere in the range);

4. **speed**: ω_max ~ U(``omega_max_rad_s``) (Hill's factor: how fast the patient can still help);
5. **jitter** ~ U(``jitter``): the per-repetition spread of the effort scale the profile then draws.

A draw's profile is what ``info["patient"]`` of the reset reports (its fields, by :func:`envs.config.to_dict`),
so an evaluation can say which patients an actor failed. A reset with ``options={"new_session": False}``
keeps the patient and continues their session (a second repetition of the same person); any other reset draws.

The shipped population ``clinic`` (``envs/populations/clinic.yaml``) keeps the patient torque within what the
device can serve: the worst draw — least effort with the strongest resistance near the top of the arc, at
jitter 1.3 — asks 22.3 + 1.3·(7 − 0) ≈ 31 N·m against τ_max = 30 N·m at horizontal, so a few draws at the
edge are beyond any controller; benchmarks/population.py reports how often the tracking controller itself
arrives, and the goals are stated relative to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.config import ConfigError, load_config, param
from envs.patients import PatientKind, PatientProfile

POPULATION_DIR = Path(__file__).with_name("populations")
#: the marker of a population file among patient files: ``kind: population``
POPULATION_KIND = "population"

Range = tuple[float, float]


@dataclass(frozen=True)
class KindWeights:
    """Relative frequency of each profile kind in the population (need not sum to 1)."""

    constant: float = param(1.0, "weight of steady-effort patients", low=0.0, high=1e6)
    sinusoidal: float = param(1.0, "weight of patients whose effort oscillates", low=0.0, high=1e6)
    fatigue: float = param(1.0, "weight of patients whose effort fades over the session", low=0.0, high=1e6)
    resistance: float = param(1.0, "weight of patients who resist over an arc", low=0.0, high=1e6)

    def probabilities(self) -> np.ndarray:
        w = np.array([self.constant, self.sinusoidal, self.fatigue, self.resistance], dtype=np.float64)
        if not w.sum() > 0.0:
            raise ConfigError("config key 'weights' must give at least one profile kind a positive weight")
        return w / w.sum()


_KIND_ORDER = (PatientKind.CONSTANT, PatientKind.SINUSOIDAL, PatientKind.FATIGUE, PatientKind.RESISTANCE)


@dataclass(frozen=True)
class PatientPopulation:
    """The distribution a population file declares (see the module docstring for the draw)."""

    kind: str = param(POPULATION_KIND, "marks the file as a population (not a single profile)", choices=(POPULATION_KIND,))
    weights: KindWeights = param(KindWeights(), "relative frequency of each profile kind")
    effort_nm: Range = param((0.0, 6.0), "E ~ U(low, high): the patient's steady assisting torque", unit="N·m")
    amplitude_nm: Range = param((1.0, 4.0), "A ~ U: amplitude of an oscillating effort", unit="N·m")
    frequency_hz: Range = param((0.1, 0.6), "f ~ U: frequency of an oscillating effort", unit="Hz")
    fatigue_time_s: Range = param((8.0, 90.0), "τ_f ~ U: how fast effort fades (fast to slow fatigue)", unit="s")
    fatigue_floor: Range = param((0.0, 0.5), "φ_min ~ U: the fraction of effort left when fully fatigued")
    session_offset_s: Range = param((0.0, 60.0), "t_s ~ U: session time already exercised when the repetition starts", unit="s")
    resistance_nm: Range = param((2.0, 7.0), "R ~ U: peak torque against the motion over the resisted arc", unit="N·m")
    arc_start_rad: Range = param((0.1, 1.2), "θ_a ~ U: where the resisted arc begins", unit="rad")
    arc_width_rad: Range = param((0.3, 0.8), "w ~ U: width of the resisted arc", unit="rad")
    arc_end_max_rad: float = param(1.55, "the resisted arc ends at most here", unit="rad", low=0.0, high=math.pi)
    omega_max_rad_s: Range = param((0.8, 2.0), "ω_max ~ U: speed at which the patient can no longer help (Hill)", unit="rad/s")
    jitter: Range = param((0.1, 0.3), "jitter ~ U: per-repetition spread of the effort scale")

    def __post_init__(self) -> None:
        for name in ("effort_nm", "amplitude_nm", "frequency_hz", "fatigue_time_s", "fatigue_floor", "session_offset_s",
                     "resistance_nm", "arc_start_rad", "arc_width_rad", "omega_max_rad_s", "jitter"):
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and low <= high):
                raise ConfigError(f"config key {name!r} = {[low, high]!r} must be a finite range [low, high] with low ≤ high")
        self.weights.probabilities()
        # every draw must be a valid profile: check each kind at the ranges' corners once, here, rather than
        # failing at some reset in the middle of a training run
        for kind in _KIND_ORDER:
            for corner in (0, 1):
                self._profile(kind, {k: getattr(self, k)[corner] for k in _SHAPE_KEYS})

    def draw(self, rng: np.random.Generator) -> tuple[PatientProfile, float]:
        """One patient: the profile and the session time (s) their repetition starts at."""
        kind = _KIND_ORDER[int(rng.choice(len(_KIND_ORDER), p=self.weights.probabilities()))]
        values = {k: float(rng.uniform(*getattr(self, k))) for k in _SHAPE_KEYS}
        values["phase_rad"] = float(rng.uniform(-math.pi, math.pi))
        offset = values.pop("session_offset_s")
        # only a fatiguing patient's effort depends on the session clock; others start their session at 0
        return self._profile(kind, values), (offset if kind is PatientKind.FATIGUE else 0.0)

    def _profile(self, kind: PatientKind, v: dict[str, float]) -> PatientProfile:
        start = v["arc_start_rad"]
        end = min(self.arc_end_max_rad, start + v["arc_width_rad"])
        if end <= start:
            raise ConfigError(f"config key 'arc_start_rad' reaches {start!r} rad, at or past 'arc_end_max_rad' = "
                              f"{self.arc_end_max_rad!r}: no resisted arc is left")
        fields: dict[str, Any] = {"kind": kind, "effort_nm": v["effort_nm"], "omega_max_rad_s": v["omega_max_rad_s"],
                                  "jitter": v["jitter"]}
        if kind is PatientKind.SINUSOIDAL:
            fields.update(amplitude_nm=v["amplitude_nm"], frequency_hz=v["frequency_hz"], phase_rad=v.get("phase_rad", 0.0))
        elif kind is PatientKind.FATIGUE:
            fields.update(fatigue_time_s=v["fatigue_time_s"], fatigue_floor=v["fatigue_floor"])
        elif kind is PatientKind.RESISTANCE:
            fields.update(resistance_nm=v["resistance_nm"], resistance_start_rad=start, resistance_end_rad=end)
        return load_config(PatientProfile, fields)


# the ranges drawn for every kind (one draw each, whichever kind: the stream of draws is the same for every kind)
_SHAPE_KEYS = ("effort_nm", "amplitude_nm", "frequency_hz", "fatigue_time_s", "fatigue_floor", "session_offset_s",
               "resistance_nm", "arc_start_rad", "arc_width_rad", "omega_max_rad_s", "jitter")


def shipped_populations() -> list[str]:
    """Names of the populations shipped with the package (``envs/populations/*.yaml``)."""
    return sorted(p.stem for p in POPULATION_DIR.glob("*.yaml"))


def load_population(source: PatientPopulation | str | Path | dict) -> PatientPopulation:
    """A population from an instance, a mapping, a shipped name (``clinic``) or a YAML path."""
    if isinstance(source, (PatientPopulation, dict)):
        return load_config(PatientPopulation, source)
    path = Path(source)
    if not path.suffix:
        path = POPULATION_DIR / f"{source}.yaml"
    return load_config(PatientPopulation, path)


def load_patients(source: PatientProfile | PatientPopulation | str | Path | dict | None) -> PatientProfile | PatientPopulation:
    """What an env's ``patient=`` names: one profile or a population.

    A shipped profile name (``constant`` …), a shipped population name (``clinic``), a YAML path (a population
    file says ``kind: population``), a mapping of either, an instance, or ``None`` (the ``constant`` profile).
    """
    from envs.config import read_yaml
    from envs.patients import PATIENT_DIR, load_patient, shipped_profiles

    if isinstance(source, (PatientProfile, PatientPopulation)):
        return source
    if isinstance(source, dict):
        return load_population(source) if source.get("kind") == POPULATION_KIND else load_patient(source)
    if source is None:
        return load_patient(None)
    path = Path(source)
    if not path.suffix:
        if (POPULATION_DIR / f"{source}.yaml").is_file():
            return load_population(str(source))
        if (PATIENT_DIR / f"{source}.yaml").is_file():
            return load_patient(str(source))
        raise ConfigError(
            f"unknown patient profile {str(source)!r}; shipped profiles: {', '.join(shipped_profiles())}; shipped populations: "
            f"{', '.join(shipped_populations())} (or give the path of a YAML file)"
        )
    if not path.is_file():
        raise ConfigError(f"patient file {str(path)!r} does not exist")
    doc = read_yaml(path)
    if isinstance(doc, dict) and doc.get("kind") == POPULATION_KIND:
        return load_population(path)
    return load_patient(path)
