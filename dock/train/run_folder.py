"""A training run on disk: where it lives, reading its ``config.yaml``, making and loading its actor.

Its files' names and paths are declared in :mod:`dock.train.layout` (standard library only).

Everything that follows a run after training — ``evaluate``, ``export``, the demo, the reports — enters
through here, so :mod:`dock.train.sac` stays the training loop.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import yaml
from safetensors.torch import save
from torch import nn

import envs
from dock.train.checkpoint import META_KEY, critic_tensors, load_checkpoint, load_module
from dock.train.config import DEVICES, Algo, TrainConfig, load_train_config
from dock.train.layout import (ACTOR_FILE, CHECKPOINT_FILE, CHOICE_FILE, CRITICS_FILE, METRICS_FILE, REQUIRED_KEYS,
                               RUN_CONFIG, spttq_dir)
from dock.train.networks import AnnActor, SpikingActor
from dock.train.snn import NeuronKind, SpikingParams
from dock.train.strict_json import json_safe
from envs.config import MAX_SEED, ConfigError, read_yaml, shown
from neuromorphic_coproc.errors import SpecError
from neuromorphic_coproc.network import EarlyExit


class ChoiceFileError(ValueError):
    """A ``choice.json`` that cannot be used (malformed, or for another T)."""


def write_choice(out: Path, doc: Mapping[str, Any]) -> Path:
    """Write the optimiser's ``choice.json`` document (:func:`dock.spttq.rules.choice_document`) into the folder
    ``out`` (NaN and infinities as null, :func:`json_safe`); its path."""
    path = Path(out) / CHOICE_FILE
    path.write_text(json.dumps(json_safe(doc), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def read_choice(run_dir: Path) -> dict[str, Any] | None:
    """``RUN_DIR/spttq/choice.json`` as ``{"neuron", "tau", "rule", "delta", "path", "early_exit"}``, or None when
    there is none. ``early_exit`` is ``{"eps", "m", "neuron", "tau"}`` when the sweep chose an early exit that
    takes fewer time steps per episode than the τ choice (``fewer_time_steps_than_tau``), else None.

    :class:`ChoiceFileError` (one line naming the file) when it is not valid JSON or lacks a valid neuron/tau, or
    when a τ is more than the run's T (its ``config.yaml``, where the folder has one).
    """
    path = spttq_dir(run_dir) / CHOICE_FILE
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ChoiceFileError(f"{str(path)!r} is not valid JSON ({exc}); rerun 'neurehab optimize' or delete it") from None
    neurons = [n.value for n in NeuronKind]
    if not isinstance(doc, dict) or doc.get("neuron") not in neurons or not isinstance(doc.get("tau"), int) \
            or isinstance(doc.get("tau"), bool) or doc["tau"] < 1:
        raise ChoiceFileError(f"{str(path)!r} lacks a valid neuron ({'/'.join(neurons)}) and tau (≥ 1); "
                              "rerun 'neurehab optimize' or delete it")
    exit_doc = doc.get("early_exit")
    early_exit = None
    if isinstance(exit_doc, dict) and exit_doc.get("fewer_time_steps_than_tau") is True:
        try:
            EarlyExit(eps=exit_doc.get("eps"), m=exit_doc.get("m"))
        except SpecError as exc:
            raise ChoiceFileError(f"{str(path)!r}: early_exit: {exc}; rerun 'neurehab optimize' or delete it") from None
        if exit_doc.get("neuron") not in neurons or not isinstance(exit_doc.get("tau"), int) \
                or isinstance(exit_doc["tau"], bool) or exit_doc["tau"] < 1:
            raise ChoiceFileError(f"{str(path)!r}: early_exit lacks a valid neuron and tau; rerun 'neurehab optimize' "
                                  "or delete it")
        early_exit = {k: exit_doc[k] for k in ("eps", "m", "neuron", "tau")}
    if (Path(run_dir) / RUN_CONFIG).is_file():  # a τ beyond the run's T is a choice made for another run
        T = run_train_config(read_run_config(run_dir)).time_steps
        for where, tau in (("tau", doc["tau"]), ("early_exit.tau", (early_exit or {}).get("tau", 1))):
            if tau > T:
                raise ChoiceFileError(f"{str(path)!r}: {where} = {shown(tau)} is more than this run's T = {T} (a choice "
                                      "made for another run?); rerun 'neurehab optimize' or delete it")
    return {"neuron": doc["neuron"], "tau": doc["tau"], "rule": doc.get("rule"), "delta": doc.get("delta"), "path": str(path),
            "early_exit": early_exit}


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
    not valid YAML, empty, or lacks a key of :data:`REQUIRED_KEYS`; or when a field a reader takes is bad: an
    unknown algorithm, an env that is not kenv, denv or a registered Gymnasium id, a seed outside
    [0, :data:`~envs.config.MAX_SEED`], an unknown device, or a ``train`` section :class:`TrainConfig` refuses."""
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
    # every field a reader takes is checked here, in this order, so no reader meets a bad one later
    where = f"run config {str(path)!r}"
    try:
        Algo(doc["algo"])
    except (ValueError, TypeError):
        raise ConfigError(f"{where}: algo {shown(doc['algo'])} is not one of {', '.join(a.value for a in Algo)}") from None
    env = doc["env"]
    try:
        gym.spec(envs.resolve_env_id(env))
    except (gym.error.Error, AttributeError, TypeError, ValueError, ModuleNotFoundError):
        raise ConfigError(f"{where}: env {shown(env)} is not kenv, denv or a registered Gymnasium id; "
                          f"a run's {RUN_CONFIG} is written by 'neurehab train'") from None
    seed = doc["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{where}: seed {shown(seed)} is not an integer in [0, {MAX_SEED}]")
    if "device" in doc and doc["device"] not in DEVICES:
        raise ConfigError(f"{where}: device {doc['device']!r} is not one of {', '.join(DEVICES)}")
    if not isinstance(doc["train"], Mapping):
        raise ConfigError(f"{where}: train must be a mapping of training config keys, got {shown(doc['train'])}")
    try:
        load_train_config(dict(doc["train"]))
    except ConfigError as exc:
        raise ConfigError(f"{where}, section train: {exc}") from None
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

    run_dir = Path(run_dir)
    if (run_dir / CRITICS_FILE).is_file():
        return (run_dir / CRITICS_FILE).read_bytes()
    if not (run_dir / CHECKPOINT_FILE).is_file():
        return None
    tensors, meta = load_checkpoint(run_dir / CHECKPOINT_FILE)
    return save(critic_tensors(tensors), metadata={META_KEY: json.dumps({"kind": "critics", "global_step": meta.get("global_step")})})


class RunActor(NamedTuple):
    """What the dock's store keeps of a training run: its config text, actor bytes and (if kept) critics bytes."""

    run_config: str
    weights: bytes
    critics: bytes | None


def actor_from_run(run_dir: Path) -> RunActor:
    """A finished run's ``config.yaml`` text (with the run's last α added as ``final_alpha``), actor bytes, and
    critics bytes (:func:`critics_bytes`: ``None`` for a run shipped without them). :class:`ConfigError` (one
    line naming the folder) when it is not a run or has no actor yet."""
    run_dir = Path(run_dir)
    meta = read_run_config(run_dir)  # ConfigError naming the file if it is not a run
    weights_path = run_dir / ACTOR_FILE
    if not weights_path.is_file():
        raise ConfigError(f"{str(run_dir)!r} has no {ACTOR_FILE}: finish its training first "
                          f"('neurehab train --resume {run_dir}')")
    alpha = last_alpha(run_dir)
    if alpha is not None:
        meta["final_alpha"] = alpha
    return RunActor(yaml.safe_dump(meta, sort_keys=False), weights_path.read_bytes(), critics_bytes(run_dir))


def last_alpha(run_dir: Path) -> float | None:
    """The entropy weight α of the run's last ``metrics.csv`` row, or None (no metrics, no row, not a positive
    finite number)."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return None
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    try:
        a = float(rows[-1]["alpha"]) if rows else math.nan
    except (KeyError, ValueError):
        return None
    return a if math.isfinite(a) and a > 0 else None
