"""A training run on disk: where it lives, reading its ``config.yaml``, making and loading its actor.

A run directory (written by :class:`dock.train.sac.Trainer`) holds::

    config.yaml              the resolved run config: env, env_id, algo, seed, device, train (a TrainConfig)
    metrics.csv              one row per finished episode
    checkpoint.safetensors   everything a resume needs
    actor.safetensors        the trained actor alone (written at the end of training; ``neurehab select``
                             may replace it with the best of the kept actors)
    critics.safetensors      the final critics, or the chosen actor's (fine-tuning continues them)
    actors/step-N.safetensors  the actor at each periodic checkpoint and at the end (dock.train.selection)
    critics/step-N.safetensors the critics at the same steps (``neurehab select`` copies the chosen one's)
    selection.json           which kept actor ``neurehab select`` chose, and every candidate's validation

Everything that follows a run after training — ``evaluate``, ``export``, the demo, the reports — enters
through here, so :mod:`dock.train.sac` stays the training loop.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
from torch import nn

import envs
from dock.train.checkpoint import critic_tensors, load_checkpoint, load_module
from dock.train.config import Algo, TrainConfig, load_train_config
from dock.train.networks import AnnActor, SpikingActor
from dock.train.snn import SpikingParams
from envs.config import ConfigError, read_yaml

RUN_CONFIG = "config.yaml"
ACTOR_FILE = "actor.safetensors"
CHECKPOINT_FILE = "checkpoint.safetensors"
#: the critics (both Q networks, their targets and log α) a finished run ends with; fine-tuning continues from them
CRITICS_FILE = "critics.safetensors"
#: keys every run config has (written by ``Trainer.write_run_config``)
REQUIRED_KEYS = ("env", "algo", "seed", "train")


def default_run_dir(env_name: str, algo: Algo, seed: int) -> Path:
    """``runs/ENV-ALGO-sSEED`` (a Gymnasium id's ``/`` becomes ``_``): where ``neurehab train`` writes by default."""
    return Path("runs") / f"{env_name.replace('/', '_')}-{algo.value}-s{seed}"


def spiking_params(cfg: TrainConfig) -> SpikingParams:
    """The spiking networks' parameters of a training config."""
    return SpikingParams(
        time_steps=cfg.time_steps, beta_init=cfg.beta_init, threshold_init=cfg.threshold_init,
        surrogate_slope=cfg.surrogate_slope, init_gain=cfg.init_gain, readout=cfg.readout,
    )


def make_actor(algo: Algo, cfg: TrainConfig, obs_space: gym.spaces.Box, act_space: gym.spaces.Box) -> nn.Module:
    """A freshly initialised actor for ``algo``: spiking (HSAC, SSAC) or ReLU (ASAC), widths ``cfg.hidden``."""
    if algo.spiking_actor:
        return SpikingActor(obs_space, act_space, cfg.hidden, spiking_params(cfg))
    return AnnActor(obs_space, act_space, cfg.hidden)


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """The parsed ``RUN_DIR/config.yaml``; :class:`ConfigError` (one line naming the file) when it is missing,
    not valid YAML, empty, or lacks a key of :data:`REQUIRED_KEYS`, or names an unknown algorithm."""
    path = Path(run_dir) / RUN_CONFIG
    if not path.is_file():
        raise ConfigError(f"{str(run_dir)!r} is not a training run: it has no {RUN_CONFIG} (train one with 'neurehab train')")
    doc = read_yaml(path)
    if not isinstance(doc, Mapping):
        what = "is empty" if doc is None else f"holds a {type(doc).__name__}, not a mapping"
        raise ConfigError(f"run config {str(path)!r} {what}; a run's {RUN_CONFIG} is written by 'neurehab train'")
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise ConfigError(f"run config {str(path)!r} lacks the key(s) {', '.join(missing)}; "
                          f"a run's {RUN_CONFIG} is written by 'neurehab train'")
    try:
        Algo(doc["algo"])
    except ValueError:
        raise ConfigError(f"run config {str(path)!r}: algo {doc['algo']!r} is not one of "
                          f"{', '.join(a.value for a in Algo)}") from None
    return dict(doc)


def run_train_config(meta: Mapping[str, Any]) -> TrainConfig:
    """The :class:`TrainConfig` recorded in a run config (as :func:`read_run_config` returns it)."""
    return load_train_config(meta["train"])


def make_env(name: str, patient: str = "") -> gym.Env:
    """``gym.make`` of ``kenv``/``denv`` or a Gymnasium id, with ``patient`` (a profile or population name or
    path, :func:`envs.population.load_patients`; ``''``: the env's default) for the shoulder envs. A task whose
    optional dependency is missing (the MuJoCo tasks without ``mujoco``) is a :class:`ConfigError` naming the
    extra to install, not gymnasium's own advice; an unknown id stays ``gymnasium.error.Error``."""
    env_id = envs.resolve_env_id(name)
    kwargs = {}
    if patient:
        if env_id not in envs.ALIASES.values():
            raise ConfigError(f"config key 'patient' = {patient!r} applies to kenv and denv only, not {name!r}; remove it")
        kwargs["patient"] = patient
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.DependencyNotInstalled as exc:
        if "mujoco" in str(exc).lower():
            raise ConfigError(f"{name} is a MuJoCo task and MuJoCo is not installed: pip install 'neurehab[mujoco]'") from None
        raise ConfigError(f"{name} needs a package that is not installed: {exc}") from None


def make_run_env(meta: Mapping[str, Any]) -> gym.Env:
    """A fresh environment of the run's kind (``kenv``/``denv`` or the Gymnasium id it was trained on) with the
    patients it was trained on (``train.patient``; runs from before the key: the env's default), so that a
    selection's validation episodes and an optimiser's episodes meet the run's own patients."""
    train = meta.get("train") or {}
    return make_env(str(meta["env"]), str(train.get("patient", "") or ""))


def load_actor(run_dir: Path, device: str = "cpu") -> tuple[nn.Module, dict[str, Any], gym.Env]:
    """The trained actor of a run (eval mode, on ``device``), its run config, and a fresh env of the run's kind.

    The weights come from ``actor.safetensors``, or from the checkpoint of a run that has not finished.
    """
    path = Path(run_dir) / ACTOR_FILE
    if not path.is_file():
        path = Path(run_dir) / CHECKPOINT_FILE
    return load_actor_file(run_dir, path, device)


def load_actor_file(run_dir: Path, path: Path, device: str = "cpu") -> tuple[nn.Module, dict[str, Any], gym.Env]:
    """As :func:`load_actor`, with the weights from ``path`` (an actor file or checkpoint of this run's config:
    one of the actors it kept while training, :mod:`dock.train.selection`)."""
    meta = read_run_config(run_dir)
    env = make_run_env(meta)
    return actor_from_file(meta, env, path, device), meta, env


def actor_from_file(meta: Mapping[str, Any], env: gym.Env, path: Path, device: str = "cpu") -> nn.Module:
    """The actor of a run config ``meta`` for ``env``'s spaces, weights from ``path``, in eval mode on ``device``."""
    actor = make_actor(Algo(meta["algo"]), run_train_config(meta), env.observation_space, env.action_space)
    tensors, _ = load_checkpoint(path)
    load_module("actor", actor, tensors)
    actor.eval()
    return actor.to(device)


def critics_bytes(run_dir: Path) -> bytes | None:
    """The run's critics as ``critics.safetensors`` bytes (Q networks, targets, log α), or ``None``.

    From ``critics.safetensors`` where the run wrote one, else cut out of ``checkpoint.safetensors`` (runs trained
    before the critics file existed; the replay buffer is left behind), else ``None`` (a shipped actor without
    its critics)."""
    import json

    from safetensors.torch import save

    from dock.train.checkpoint import META_KEY

    run_dir = Path(run_dir)
    if (run_dir / CRITICS_FILE).is_file():
        return (run_dir / CRITICS_FILE).read_bytes()
    if not (run_dir / CHECKPOINT_FILE).is_file():
        return None
    tensors, meta = load_checkpoint(run_dir / CHECKPOINT_FILE)
    return save(critic_tensors(tensors), metadata={META_KEY: json.dumps({"kind": "critics", "global_step": meta.get("global_step")})})
