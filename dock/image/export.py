"""From a trained spiking actor (torch) to a signed coprocessor image — the dock side of the image format.

The format itself (header, payload, TLV trailer with SHA-256 and Ed25519 signature) and int8 quantisation
live once, in :mod:`neuromorphic_coproc.image` and :mod:`neuromorphic_coproc.quant`; here we only turn the
torch actor into the device's :class:`~neuromorphic_coproc.network.SpikingActorSpec` and call the builder.
"""

from __future__ import annotations

import hashlib

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from dock.train.networks import SpikingActor
from dock.train.run_folder import load_actor
from dock.train.snn import NeuronKind as TorchNeuronKind
from envs.episode import run_episode
from neuromorphic_coproc.image import (IMAGE_METADATA_ALGO, IMAGE_METADATA_ENV, IMAGE_METADATA_RUN, ImageVersion, build_image,
                                        format_for)
from neuromorphic_coproc.keys import SigningKey, key_id_hex
from neuromorphic_coproc.network import EarlyExit, HiddenLayer, NeuronKind, Readout, SpikingActorSpec
from neuromorphic_coproc.quant import Quantisation


class ExportError(ValueError):
    """The run cannot be exported (an ANN actor, an invalid cut-off)."""


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().to(torch.float32).numpy()


def actor_to_spec(actor: SpikingActor, neuron: NeuronKind | None = None, tau: int | None = None,
                  metadata: dict[str, str] | None = None, early_exit: EarlyExit | None = None) -> SpikingActorSpec:
    """The device description of a torch spiking actor; ``neuron``/``tau`` default to the actor's own;
    ``early_exit`` (ε, m) makes a format-2 image (format 3 with the rate readout) whose RL steps stop once the
    output settles (bounded by τ).
    The readout is the actor's own (``actor.params.readout``; it is part of what was trained, so no override):
    ``Readout.RATE`` makes a format-3 image."""
    if not getattr(actor, "spiking", False):
        raise ExportError("only spiking actors (hsac, ssac runs) run on the neuromorphic coprocessor; this run's actor is an ANN")
    T = actor.params.time_steps
    kind = neuron if neuron is not None else NeuronKind(actor.neuron.value)
    cut = tau if tau is not None else actor.tau
    if not 1 <= cut <= T:
        raise ExportError(f"--tau {cut} is outside [1, T = {T}]")
    layers = tuple(
        HiddenLayer(weight=_np(fc.weight), bias=_np(fc.bias), beta=float(lif.beta.detach()), threshold=float(lif.threshold.detach()))
        for fc, lif in zip(actor.snn.fcs, actor.snn.lifs)
    )
    return SpikingActorSpec(
        obs_dim=actor.snn.fcs[0].in_features, act_dim=actor.dec_mean.out_features,
        hidden=tuple(fc.out_features for fc in actor.snn.fcs), neuron=kind, T=T, tau=cut, early_exit=early_exit,
        readout=Readout(getattr(actor.params, "readout", Readout.LAST)),  # a run loaded from JSON may hold the name
        layers=layers,
        mean_weight=_np(actor.dec_mean.weight), mean_bias=_np(actor.dec_mean.bias),
        log_std_weight=_np(actor.dec_logstd.weight), log_std_bias=_np(actor.dec_logstd.bias),
        action_scale=_np(actor.action_scale), action_bias=_np(actor.action_bias),
        obs_offset=_np(actor.obs_offset), obs_scale=_np(actor.obs_scale), metadata=dict(metadata or {}),
    )


def export_run(run_dir: Path, out: Path, key: Path, quant: Quantisation = Quantisation.INT8,
               neuron: str | None = None, tau: int | None = None, calibration_episodes: int = 2,
               early_exit: EarlyExit | None = None, version: ImageVersion = ImageVersion(),
               on_stage: Callable[[str], None] | None = None) -> dict:
    """Export a run's actor as a signed image at ``out`` with image ``version`` (what the wheelchair's
    anti-rollback compares); returns a summary (sizes, neuron, τ, early exit, readout, format version, image
    version, SHA-256 of the file, key id). ``on_stage(what)`` is told each stage as it starts (the CLI prints
    one line per stage: the int8 calibration runs whole episodes and takes seconds)."""
    stage = on_stage or (lambda _what: None)
    key = Path(key)
    if not key.is_file():
        raise ExportError(f"dock key {str(key)!r} does not exist; make one with 'neurehab keygen --out {key}'")
    signing_key = SigningKey.from_file(key)  # before any work: a bad key fails at once
    stage(f"loading the actor of {Path(run_dir).name}")
    actor, meta, env = load_actor(run_dir)
    kind = NeuronKind(neuron) if neuron is not None else None
    spec = actor_to_spec(actor, kind, tau, {IMAGE_METADATA_ENV: str(meta.get("env_id", meta["env"])), IMAGE_METADATA_ALGO: str(meta["algo"]),
                                            IMAGE_METADATA_RUN: Path(run_dir).name}, early_exit)
    calibration = None
    if quant is Quantisation.INT8:
        stage(f"calibrating int8 on {calibration_episodes} episode(s) of {meta.get('env_id', meta['env'])}")
        calibration = calibration_observations(actor, env, calibration_episodes)
    stage(f"building and signing the {quant.value} image")
    data = build_image(spec, quant, signing_key, calibration=calibration, version=version)
    stage(f"writing {out}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(data)
    return {"image": str(out), "bytes": len(data), "quant": quant.value, "neuron": spec.neuron.value, "T": spec.T,
            "tau": spec.tau, "early_exit": None if early_exit is None else early_exit.as_json(), "readout": spec.readout.value,
            "format_version": format_for(spec), "hidden": list(spec.hidden), "key_id": key_id_hex(signing_key.public_key),
            "version": str(version), "sha256": hashlib.sha256(data).hexdigest()}


def calibration_observations(actor: SpikingActor, env, episodes: int, max_steps: int = 2000) -> np.ndarray:
    """On-policy observations from a few deterministic Leaky episodes (seeds 50 000, 50 001, …; at most
    ``max_steps`` each): the input range int8 quantisation covers."""
    actor.set_neuron(TorchNeuronKind.LEAKY)

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor.deterministic(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()

    obs_all: list[np.ndarray] = []
    for ep in range(episodes):
        run_episode(env, act, 50_000 + ep, on_step=lambda step: obs_all.append(np.asarray(step.obs, np.float32)),
                    max_steps=max_steps)
    return np.stack(obs_all)
