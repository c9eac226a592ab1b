"""A signed actor image, run closed-loop in an environment on the emulated coprocessor.

The coprocessor package knows the chip, not the task; this is where the two meet (the dock imports both).
Each RL step drives the :class:`~neuromorphic_coproc.interface.Coprocessor` command interface exactly as the
ARM firmware will, in virtual time (integer µs, starting at 0)::

    write_observation(obs, now) → done_at = start(now) → read_counters(done_at) → env.step(action); now = done_at

and every episode starts with ``reset_state`` (membranes to zero; the first inference runs all T time steps).
The episode loop is the one runner, :func:`envs.episode.run_episode`; episode i resets with ``seed + i``.

Python API::

    run = run_image_closed_loop(image_bytes, "kenv", episodes=5, seed=0, trusted_keys=[dock_pub])
    run.returns                      # per-episode returns
    run.spikes, run.latency_us       # per RL step (all episodes in order): spikes, time steps, µs, µJ
    run.to_dict()                    # the report ``neurehab coproc run --json`` prints

No torch is imported here: ``neurehab coproc run`` stays as light as the chip it emulates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

import envs
from envs.episode import run_episode
from neuromorphic_coproc.emulator import Accumulation, InferenceResult
from neuromorphic_coproc.image import IMAGE_METADATA_ENV
from neuromorphic_coproc.interface import Coprocessor, ImageSummary
from neuromorphic_coproc.profiles import ChipProfile

class ImageRunError(ValueError):
    """The image cannot run as asked: an unknown environment, mismatched shapes, an image exported for
    another environment (without ``force_env``), or a bad episode count / step cap. A usage error (exit 2)."""


@dataclass(frozen=True)
class Inference:
    """One RL step on the device: the observation written, the finished inference (action, counters, latency
    µs, energy µJ), and when it was started and became readable (virtual µs)."""

    episode: int
    step: int
    obs: npt.NDArray[np.float32]
    result: InferenceResult
    started_us: int
    done_us: int


@dataclass(frozen=True)
class EpisodeSummary:
    """One episode: its reset seed, return, RL steps, time steps and energy (µJ) summed over its RL steps."""

    episode: int
    seed: int
    episode_return: float
    rl_steps: int
    time_steps: int
    energy_uj: float
    terminated: bool
    truncated: bool


@dataclass(frozen=True)
class ImageRun:
    """The result of :func:`run_image_closed_loop`. The per-step arrays hold every RL step of every episode,
    in order: ``spikes`` (int64, summed over layers and time steps), ``time_steps`` (int64), ``latency_us`` and
    ``energy_uj`` (float64, modelled by the chip profile)."""

    image: ImageSummary
    env_id: str
    episodes: tuple[EpisodeSummary, ...]
    spikes: npt.NDArray[np.int64]
    time_steps: npt.NDArray[np.int64]
    latency_us: npt.NDArray[np.float64]
    energy_uj: npt.NDArray[np.float64]
    virtual_time_us: int

    @property
    def returns(self) -> list[float]:
        return [e.episode_return for e in self.episodes]

    def to_dict(self, file: str | None = None) -> dict[str, Any]:
        """The JSON-able report: image, env, per-episode rows, return statistics and per-RL-step statistics
        (mean, std, min, max) of spikes, time steps, latency (µs) and energy (µJ)."""
        img = self.image
        return {
            "image": {
                **({"file": file} if file is not None else {}),
                "key_id": img.key_id, "version": str(img.version), "quant": img.quant.value, "neuron": img.neuron,
                "T": img.T, "tau": img.tau, "hidden": list(img.hidden), "profile": img.profile,
            },
            "env": self.env_id,
            "episodes": [{"episode": e.episode, "seed": e.seed, "return": e.episode_return, "rl_steps": e.rl_steps,
                          "time_steps": e.time_steps, "energy_uj": e.energy_uj} for e in self.episodes],
            "return": _stats(self.returns),
            "per_rl_step": {"spikes": _stats(self.spikes), "time_steps": _stats(self.time_steps),
                            "latency_us": _stats(self.latency_us), "energy_uj": _stats(self.energy_uj)},
            "virtual_time_us": self.virtual_time_us,
        }


def _stats(xs: Sequence[float] | np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(xs)), "std": float(np.std(xs)), "min": float(np.min(xs)), "max": float(np.max(xs))}


class _DeviceActor:
    """``act(obs)`` for the runner: one command sequence on the device; ``reset()`` is the episode reset."""

    def __init__(self, device: Coprocessor, on_inference: Callable[[Inference], None] | None) -> None:
        self.device, self.on_inference = device, on_inference
        self.now = 0
        self.episode, self.step = -1, 0
        self.records: list[InferenceResult] = []

    def reset(self) -> None:
        self.device.reset_state(self.now)
        self.episode, self.step = self.episode + 1, 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        started = self.now
        self.device.write_observation(obs, started)
        self.now = self.device.start(started)
        res = self.device.read_counters(self.now)
        self.records.append(res)
        if self.on_inference is not None:
            self.on_inference(Inference(self.episode, self.step, np.asarray(obs, np.float32), res, started, self.now))
        self.step += 1
        return res.action


def make_env(name: str) -> tuple[gym.Env, str]:
    """``kenv``/``denv`` (:func:`envs.resolve_env_id`) or a Gymnasium id → (env, its id); ImageRunError if unknown."""
    env_id = envs.resolve_env_id(name)
    try:
        return gym.make(env_id), env_id
    except gym.error.Error as exc:
        raise ImageRunError(f"cannot make the environment {name!r}: {exc} "
                            f"(use {', '.join(envs.ALIASES)} or a registered Gymnasium id)") from None


def check_env(image_env: str | None, env_id: str, force_env: bool = False) -> None:
    """Refuse to run an image exported for ``image_env`` on another ``env_id`` unless ``force_env``."""
    if image_env is None or force_env or envs.resolve_env_id(image_env) == env_id:
        return
    alias = next((a for a, i in envs.ALIASES.items() if i == envs.resolve_env_id(image_env)), image_env)
    raise ImageRunError(f"the image was exported for {image_env}, not {env_id}: run it with --env {alias}, "
                        "or pass --force to run it on another environment anyway")


def run_image_closed_loop(
    image: bytes,
    env: str | gym.Env,
    episodes: int = 1,
    seed: int = 0,
    *,
    trusted_keys: Sequence[bytes],
    profile: ChipProfile | None = None,
    accumulation: Accumulation = Accumulation.AUTO,
    max_steps: int | None = None,
    force_env: bool = False,
    on_inference: Callable[[Inference], None] | None = None,
) -> ImageRun:
    """Verify and load ``image`` on a fresh emulated coprocessor, and run ``episodes`` episodes of ``env``.

    * ``image``: the signed image's bytes (``neurehab export``); verified against ``trusted_keys`` (raw 32-byte
      Ed25519 keys) and ``profile`` (``None``: the default profile for the image's quantisation).
    * ``env``: ``kenv``, ``denv``, a Gymnasium id (made here and closed at the end), or an env object (used as
      is, not closed). An image that records the env it was exported for (metadata ``env``) refuses another
      one unless ``force_env``.
    * ``seed``: episode i resets with ``seed + i``. ``max_steps``: cap on RL steps per episode (≥ 1).
    * ``on_inference``: called after every inference with an :class:`Inference` (e.g. to run shadow emulators
      on the same observations).

    Raises :class:`~neuromorphic_coproc.errors.ImageError` for a refused image and :class:`ImageRunError` for a
    usage error; the device's own errors (``ObservationError`` for a NaN observation) pass through.
    """
    if episodes < 1:
        raise ImageRunError(f"episodes = {episodes} must be at least 1")
    if max_steps is not None and max_steps < 1:
        raise ImageRunError(f"max_steps = {max_steps} must be at least 1 (or None: episodes end as the env says)")
    device = Coprocessor(trusted_keys, profile, accumulation=accumulation)
    summary = device.load_image(image, 0)
    own_env = isinstance(env, str)
    if isinstance(env, str):
        env, env_id = make_env(env)
    else:
        env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    try:
        assert device.image is not None
        # the recorded env first: "exported for kenv, not denv" says more than the shapes that follow from it
        check_env(device.image.description.get("metadata", {}).get(IMAGE_METADATA_ENV), env_id, force_env)
        obs_shape, act_shape = env.observation_space.shape, env.action_space.shape
        if obs_shape != (summary.obs_dim,) or act_shape != (summary.act_dim,):
            raise ImageRunError(f"the image expects observations ({summary.obs_dim},) and actions ({summary.act_dim},); "
                                f"{env_id} has {obs_shape} and {act_shape}")
        actor = _DeviceActor(device, on_inference)
        rows = []
        for ep in range(episodes):
            first = len(actor.records)
            res = run_episode(env, actor, seed + ep, max_steps=max_steps)
            steps = actor.records[first:]
            rows.append(EpisodeSummary(ep, seed + ep, res.episode_return, res.length,
                                       sum(r.counters.time_steps for r in steps), sum(r.energy_uj for r in steps),
                                       res.terminated, res.truncated))
    finally:
        if own_env:
            env.close()
    recs = actor.records
    return ImageRun(
        image=summary, env_id=env_id, episodes=tuple(rows),
        spikes=np.array([r.counters.total_spikes for r in recs], np.int64),
        time_steps=np.array([r.counters.time_steps for r in recs], np.int64),
        latency_us=np.array([r.latency_us for r in recs], np.float64),
        energy_uj=np.array([r.energy_uj for r in recs], np.float64),
        virtual_time_us=actor.now,
    )
