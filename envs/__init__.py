"""NeuRehab's shoulder environments, registered with Gymnasium on import.

* ``NeuRehab/Kinematic-v0`` (KENV, :class:`envs.kinematic.KinematicEnv`): stepper delays, 750 steps.
* ``NeuRehab/Dynamic-v0`` (DENV, :class:`envs.dynamic.DynamicEnv`): system torque, pendulum dynamics.

``envs`` imports no other NeuRehab package; the firmware and the dock import it for the physics, for
the one sensor→observation mapping (:mod:`envs.observation`) and for the one closed-loop episode runner
(:func:`envs.episode.run_episode`). The short names ``kenv``/``denv`` live here once (:data:`ALIASES`).
"""

from __future__ import annotations

import gymnasium as gym

from envs.config import ConfigError
from envs.common import ActionError
from envs.dynamic import DynamicConfig, DynamicEnv
from envs.episode import EpisodeResult, EpisodeStep, run_episode
from envs.kinematic import KinematicConfig, KinematicEnv
from envs.observation import ReadingError, StepperCommand
from envs.patients import PatientKind, PatientProfile, load_patient, shipped_profiles

KINEMATIC_ID = "NeuRehab/Kinematic-v0"
DYNAMIC_ID = "NeuRehab/Dynamic-v0"
#: the short names every command accepts for ``--env``
ALIASES = {"kenv": KINEMATIC_ID, "denv": DYNAMIC_ID}


def resolve_env_id(name: str) -> str:
    """``kenv``/``denv`` → the registered id; anything else is taken as a Gymnasium id."""
    return ALIASES.get(name.lower(), name)


def _register() -> None:
    if KINEMATIC_ID not in gym.registry:
        gym.register(id=KINEMATIC_ID, entry_point="envs.kinematic:KinematicEnv")
    if DYNAMIC_ID not in gym.registry:
        gym.register(id=DYNAMIC_ID, entry_point="envs.dynamic:DynamicEnv")


_register()

__all__ = [
    "ALIASES", "ActionError", "ConfigError", "DYNAMIC_ID", "DynamicConfig", "DynamicEnv", "EpisodeResult",
    "EpisodeStep", "KINEMATIC_ID", "KinematicConfig", "KinematicEnv", "PatientKind", "PatientProfile",
    "ReadingError", "StepperCommand", "load_patient", "resolve_env_id", "run_episode", "shipped_profiles",
]
