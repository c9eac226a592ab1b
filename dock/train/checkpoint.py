"""Checkpoints in safetensors — tensors in the file, everything else as JSON in its metadata; no pickles.

A checkpoint is a flat ``name → tensor`` map plus one JSON document. Module and optimizer state dicts are
flattened into it (``actor.snn.fcs.0.weight``, ``opt.actor.state.3.exp_avg``) with the optimizer's
non-tensor parts (param groups, step counts stored as tensors) rebuilt from the JSON on load. Writes go to a
temporary file that is renamed into place, so a run killed mid-write keeps its previous checkpoint.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load, save_file

META_KEY = "neurehab"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt or from an incompatible run."""


def flatten_optimizer(prefix: str, opt_state: dict[str, Any], tensors: dict[str, torch.Tensor]) -> dict[str, Any]:
    """Put an optimizer state dict's tensors into ``tensors``; return the JSON-able remainder."""
    state_meta: dict[str, dict[str, Any]] = {}
    for idx, slots in opt_state["state"].items():
        entry: dict[str, Any] = {}
        for name, value in slots.items():
            if isinstance(value, torch.Tensor):
                key = f"{prefix}.state.{idx}.{name}"
                tensors[key] = value.detach().cpu().contiguous()
                entry[name] = {"tensor": key}
            else:
                entry[name] = {"value": value}
        state_meta[str(idx)] = entry
    return {"state": state_meta, "param_groups": opt_state["param_groups"]}


def unflatten_optimizer(meta: dict[str, Any], tensors: dict[str, torch.Tensor]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for idx, entry in meta["state"].items():
        state[int(idx)] = {name: (tensors[v["tensor"]] if "tensor" in v else v["value"]) for name, v in entry.items()}
    return {"state": state, "param_groups": meta["param_groups"]}


def save_checkpoint(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    clean = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    save_file(clean, str(tmp), metadata={META_KEY: json.dumps(meta)})
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {str(path)!r}; was the run started with 'neurehab train'?")
    return checkpoint_from_bytes(path.read_bytes(), repr(str(path)))


def checkpoint_from_bytes(data: bytes, name: str = "checkpoint bytes") -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Tensors and NeuRehab metadata of a checkpoint held in memory (e.g. a store's actor or critics blob)."""
    try:
        tensors = load(data)
        header_len = int.from_bytes(data[:8], "little")
        raw = (json.loads(data[8 : 8 + header_len]).get("__metadata__") or {}).get(META_KEY)
    except Exception as exc:  # safetensors raises several types for a damaged file
        raise CheckpointError(f"checkpoint {name} cannot be read ({exc}); it is corrupt or not a safetensors file") from exc
    if raw is None:
        raise CheckpointError(f"checkpoint {name} has no NeuRehab metadata; it was not written by 'neurehab train'")
    try:
        meta = json.loads(raw)
    except ValueError:
        meta = None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {name}: its NeuRehab metadata is not a JSON object; it is corrupt "
                              "(restore the file or train again)")
    for key, tensor in tensors.items():  # safetensors has no checksum: a damaged value must not reach an actor
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"checkpoint {name}: tensor {key!r} holds NaN or infinite values; the file is "
                                  "corrupt or its training diverged (restore the file or train again)")
    return tensors, meta


CRITIC_MODULES = ("qf", "qf_target")  # the tensors of ``critics.safetensors``: these modules' and log α
CRITIC_SCALARS = ("log_alpha",)


def critic_tensors(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The critics' part of a checkpoint's (or a trainer's) tensors: what ``critics.safetensors`` holds."""
    return {k: v.detach().contiguous() for k, v in tensors.items()
            if k.split(".", 1)[0] in CRITIC_MODULES or k in CRITIC_SCALARS}


def module_tensors(prefix: str, module: torch.nn.Module, tensors: dict[str, torch.Tensor]) -> None:
    for k, v in module.state_dict().items():
        tensors[f"{prefix}.{k}"] = v


def load_module(prefix: str, module: torch.nn.Module, tensors: dict[str, torch.Tensor]) -> None:
    own = {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
    try:
        missing, unexpected = module.load_state_dict(own, strict=False)
    except RuntimeError as exc:  # torch reports shape mismatches as one multi-line RuntimeError
        first = next((ln.strip() for ln in str(exc).splitlines() if "size mismatch" in ln), str(exc).splitlines()[0])
        raise CheckpointError(
            f"checkpoint does not fit the network '{prefix}' ({first}); was it trained with a different config "
            "or an earlier version of the environment?"
        ) from None
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint does not fit the network '{prefix}': missing {missing[:3]}, unexpected {unexpected[:3]}; "
            "was it trained with a different config?"
        )
