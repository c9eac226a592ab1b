"""Pieces the two shoulder environments share: action checking, the patient state, the session clock."""

from __future__ import annotations

import math

import numpy as np

from envs.config import to_dict
from envs.patients import PatientProfile
from envs.population import PatientPopulation
from envs.render import HumanWindow, draw


class ActionError(ValueError):
    """An action is NaN, infinite or of the wrong shape; finite out-of-range values are clipped instead."""


def scalar_action(action: object, name: str, low: float, high: float) -> tuple[float, bool]:
    """The action as a float clipped to ``[low, high]`` and whether it was clipped.

    NaN, inf and wrong shapes raise :class:`ActionError` naming the value: a controller that emits them is
    broken, and silently replacing its output would hide that from the person running it.
    """
    arr = np.asarray(action, dtype=np.float64)
    if arr.size != 1:
        raise ActionError(f"{name} must be a single value (shape (1,)), got shape {arr.shape}: {action!r}")
    value = float(arr.reshape(-1)[0])
    if not math.isfinite(value):
        raise ActionError(f"{name} = {value!r} is not finite; the policy or controller produced an invalid output")
    if value < low:
        return low, True
    if value > high:
        return high, True
    return value, False


class PatientState:
    """The patient in front of the device and what it needs at run time: this repetition's effort scale and the
    session clock. Built from one profile (every reset is that patient) or a population (:mod:`envs.population`:
    a reset draws a new patient, unless it continues the session)."""

    __slots__ = ("profile", "population", "scale", "session_s")

    def __init__(self, source: PatientProfile | PatientPopulation) -> None:
        self.population = source if isinstance(source, PatientPopulation) else None
        self.profile = source if isinstance(source, PatientProfile) else source.draw(np.random.default_rng(0))[0]
        self.scale = 1.0
        self.session_s = 0.0

    def new_session(self, asked: object, seeded: bool) -> bool:
        """Whether a reset starts a new session: as ``options["new_session"]`` asks, else at a seeded reset — and
        at every reset of a population, where a new session is a new patient."""
        if asked is not None:
            return bool(asked)
        return seeded or self.population is not None

    def start_repetition(self, rng: np.random.Generator, new_session: bool, elapsed_s: float) -> None:
        """Draw this repetition's patient (a new session of a population draws a new one) and effort scale;
        carry the session clock on by the last repetition's time, or start a new session."""
        if self.population is not None and new_session:
            self.profile, self.session_s = self.population.draw(rng)
        else:
            self.session_s = 0.0 if new_session else self.session_s + elapsed_s
        j = self.profile.jitter
        self.scale = float(rng.uniform(1.0 - j, 1.0 + j)) if j > 0 else 1.0

    def describe(self) -> dict[str, object]:
        """This repetition's patient for ``info["patient"]``: the profile's fields, the effort scale and the session time."""
        return {**to_dict(self.profile), "scale": self.scale, "session_s": self.session_s}

    def torque(self, t: float, theta: float, omega: float) -> float:
        return self.profile.torque(t, self.session_s + t, theta, omega, self.scale)


def noisy_forces(rng: np.random.Generator, f_top: float, f_bottom: float, std_n: float) -> tuple[float, float]:
    """Cuff readings with Gaussian sensor noise (N); a load cell reads no negative force."""
    if std_n <= 0.0:
        return f_top, f_bottom
    noise = rng.normal(0.0, std_n, size=2)
    return max(0.0, f_top + float(noise[0])), max(0.0, f_bottom + float(noise[1]))


class RenderMixin:
    """``render``/``close`` shared by the shoulder envs; a subclass provides ``_scene()`` and ``_title``."""

    _title = "NeuRehab"
    _window = None

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            import gymnasium as gym

            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        frame = draw(self._scene())
        if self.render_mode == "human":
            if self._window is None:
                self._window = HumanWindow(self._title, self.metadata["render_fps"])
            self._window.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


class SessionMixin:
    """Cross-episode state of a shoulder env (the patient's session clock), for exact training resumes.

    Everything else an episode needs is drawn from ``np_random`` at ``reset``, so restoring the RNG, this
    session state and replaying the episode's actions reproduces the env exactly.
    """

    def session_state(self) -> dict[str, float]:
        return {"session_s": float(self.patient.session_s), "t": float(self.t)}

    def restore_session(self, state: dict[str, float]) -> None:
        self.patient.session_s = float(state["session_s"])
        self.t = float(state["t"])
