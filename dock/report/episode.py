"""One exercise in simulation: the env's own state, reward terms and rendered frames, step by step.

The paper's kenvSimComps / denvSimComps (angle, velocity, forces, strain) and kenvRewComps / denvRewComps
(each reward term) come from an episode of the environment, whose ``info`` dict carries those quantities (see
:mod:`envs.kinematic`, :mod:`envs.dynamic`). Telemetry holds the wheelchair's angle and forces, not the reward
terms nor the arm's velocity, so the report runs one episode of the same actor in its env:

* an image (what the wheelchair ran): on the emulated coprocessor through
  :func:`dock.image.closed_loop.run_image_closed_loop`, exactly as ``neurehab coproc run`` does;
* else a training run's actor (torch), deterministic, as ``neurehab evaluate`` runs it.

A :class:`_Recorder` wrapper keeps every step's ``info`` and reward and, every ``frame_every`` steps, the
env's ``rgb_array`` frame (:mod:`envs.render`) for the animation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import envs
from dock.image.closed_loop import run_image_closed_loop
from envs.episode import run_episode
from neuromorphic_coproc.image import verify_image

#: frames kept for the animation of one repetition
ANIMATION_FRAMES = 60


@dataclass
class Trace:
    """What one simulated episode did: per step the env's ``info`` values (``info[key]`` as an array over steps),
    rewards, frames, and which actor ran (``what``) with which seed."""

    env_id: str
    what: str
    seed: int
    dt_s: float
    rewards: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)

    @property
    def kind(self) -> str:
        """``kenv`` or ``denv`` (the report's figure names), else the env id."""
        for alias, env_id in envs.ALIASES.items():
            if env_id == self.env_id:
                return alias
        return self.env_id.replace("/", "_")


class _Recorder(gym.Wrapper):
    def __init__(self, env: gym.Env, frame_every: int) -> None:
        super().__init__(env)
        self.frame_every = frame_every
        self.infos: list[dict[str, Any]] = []
        self.rewards: list[float] = []
        self.frames: list[np.ndarray] = []

    def reset(self, **kw: Any) -> Any:
        out = self.env.reset(**kw)
        self.frames.append(np.asarray(self.env.render()))
        return out

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.infos.append(info)
        self.rewards.append(float(reward))
        if len(self.infos) % self.frame_every == 0 or terminated or truncated:
            self.frames.append(np.asarray(self.env.render()))
        return obs, reward, terminated, truncated, info


def _steps_of(env_id: str) -> int:
    spec = gym.spec(env_id)
    return int(spec.max_episode_steps or 750)


def _trace(rec: _Recorder, env_id: str, what: str, seed: int) -> Trace:
    keys = [k for k, v in rec.infos[0].items() if isinstance(v, (int, float, bool, np.floating, np.integer))]
    info = {k: np.asarray([float(i.get(k, np.nan)) for i in rec.infos]) for k in keys}
    unwrapped = rec.env.unwrapped
    dt = float(getattr(getattr(unwrapped, "cfg", None), "dt_s", 0.0) or 0.0)
    return Trace(env_id, what, seed, dt, np.asarray(rec.rewards), info, rec.frames)


def _env(env_id: str) -> tuple[_Recorder, gym.Env]:
    base = gym.make(env_id, render_mode="rgb_array")
    cfg = getattr(base.unwrapped, "cfg", None)
    steps = _steps_of(env_id)
    if getattr(cfg, "dt_s", 0) and getattr(cfg, "exercise_duration_s", 0):  # DENV ends on arrival, near D / dt
        steps = min(steps, int(cfg.exercise_duration_s / cfg.dt_s))
    frame_every = max(1, steps // ANIMATION_FRAMES)
    return _Recorder(base, frame_every), base


def simulate_image(image: bytes, env: str, seed: int = 0) -> Trace:
    """One episode of the image on the emulated coprocessor in ``env`` (``kenv``, ``denv`` or an id)."""
    env_id = envs.resolve_env_id(env)
    _, _, own_key = verify_image(image, None)  # the report inspects; the wheelchair already checked trust
    rec, _ = _env(env_id)
    try:
        run = run_image_closed_loop(image, rec, episodes=1, seed=seed, trusted_keys=[own_key])
    finally:
        rec.close()
    return _trace(rec, env_id, f"image {run.image.sha256[:12]} ({run.image.quant.value}) on the emulated coprocessor", seed)


def simulate_run(run_dir: Path, seed: int = 0) -> Trace:
    """One deterministic episode of a training run's actor (Leaky, all T time steps, as evaluated)."""
    # lazy: torch, only when a training run's actor is simulated; a report of wheelchair files stays torch-free
    from dock.train.evaluation import DeterministicPolicy
    from dock.train.run_folder import load_actor

    actor, meta, env0 = load_actor(Path(run_dir))
    env0.close()
    env_id = envs.resolve_env_id(str(meta["env"]))
    policy = DeterministicPolicy(actor)
    rec, _ = _env(env_id)
    try:
        run_episode(rec, policy, seed)
    finally:
        rec.close()
    return _trace(rec, env_id, f"actor of {Path(run_dir).name} (torch)", seed)
