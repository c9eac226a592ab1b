"""Per-layer spikes and synaptic operations of recorded RL steps, by replaying them on the emulator.

The wheelchair's telemetry records per RL step the observation the coprocessor was given and its total
spikes and time steps, not the spikes of each layer nor the synaptic operations. The coprocessor emulator is
deterministic: the same image, the same sequence of observations and the same resets (membranes to zero at
the start of each repetition, i.e. at ``step == 0``) give the same counters. :func:`replay` runs the recorded
observations through the image again and keeps the counters only if every RL step's total spikes and time
steps equal the recorded ones — so the per-layer figures are those of the run, checked, or none at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from neuromorphic_coproc import CoprocError, load_image, load_profile
from neuromorphic_coproc.emulator import Emulator

#: the chip profile the wheelchair prices inferences with (``firmware_sim.wheelchair.DEFAULT_PROFILE``)
WHEELCHAIR_PROFILE = "loihi"


@dataclass(frozen=True)
class Replay:
    """``spikes_per_layer`` (RL steps × hidden layers) and ``synops`` (RL steps), or why there are none."""

    spikes_per_layer: np.ndarray | None
    synops: np.ndarray | None
    reason: str = ""


def replay(records: list[dict[str, Any]], image: bytes | None, profile: str = WHEELCHAIR_PROFILE) -> Replay:
    """Replay ``records`` (telemetry, in order) on ``image``; see the module docstring."""
    if image is None:
        return Replay(None, None, "the input holds no image file for these records, so they cannot be replayed")
    try:
        loaded = load_image(image, None)  # integrity and signature by the image's own key: inspection only
        emu = Emulator(loaded.network, load_profile(profile))
    except CoprocError as exc:
        return Replay(None, None, f"the image cannot be loaded for the replay: {exc}")
    layers, synops = [], []
    for i, rec in enumerate(records):
        obs = rec.get("obs")
        if not isinstance(obs, list):
            return Replay(None, None, f"record {rec.get('seq', i)} has no observation")
        if not rec.get("step"):  # step 0 (or none recorded) starts an episode
            emu.reset()
        try:
            c = emu.step(np.asarray(obs, np.float32)).counters
        except CoprocError as exc:
            return Replay(None, None, f"record {rec.get('seq', i)} does not replay: {exc}")
        if c.total_spikes != rec.get("spikes") or c.time_steps != rec.get("time_steps"):
            return Replay(None, None, f"the replay disagrees with record {rec.get('seq', i)} ({c.total_spikes} spikes "
                                      f"in {c.time_steps} time steps, recorded {rec.get('spikes')} in "
                                      f"{rec.get('time_steps')}): not the image that ran, so no per-layer figures")
        layers.append(c.spikes_per_layer)
        synops.append(c.synops)
    return Replay(np.asarray(layers, np.int64), np.asarray(synops, np.int64))
