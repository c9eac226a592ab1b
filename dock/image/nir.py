"""A run's spiking actor as a NIR graph file — the dock side of ``neurehab export RUN --format nir``.

The graph's layout, the discretisation (β ↔ τ, R, reset timing) and the metadata keys are written once, with
their inverse, in :mod:`neuromorphic_coproc.nir_graph`; here the torch actor becomes the chip's
:class:`~neuromorphic_coproc.network.SpikingActorSpec` through the same :func:`dock.image.export.actor_to_spec` an
image export uses, so a ``.nir`` file and an image of one run hold the same numbers.
"""

from __future__ import annotations

from pathlib import Path

from dock.image.export import actor_to_spec
from dock.train.run_folder import load_actor
from neuromorphic_coproc.image import IMAGE_METADATA_ALGO, IMAGE_METADATA_ENV, IMAGE_METADATA_RUN
from neuromorphic_coproc.network import EarlyExit, NeuronKind
from neuromorphic_coproc.nir_graph import DEFAULT_DT, LAYOUT_VERSION, spec_to_graph, write_graph


def export_run_nir(run_dir: Path, out: Path, neuron: str | None = None, tau: int | None = None,
                   early_exit: EarlyExit | None = None, dt: float = DEFAULT_DT) -> dict:
    """Write a run's actor as a NIR graph at ``out`` (``nir.write``); returns a summary. ``neuron``, ``tau`` and
    ``early_exit`` as for an image (:func:`dock.image.export.export_run`): they go into the graph's metadata."""
    actor, meta, _env = load_actor(run_dir)
    kind = NeuronKind(neuron) if neuron is not None else None
    spec = actor_to_spec(actor, kind, tau, {IMAGE_METADATA_ENV: str(meta.get("env_id", meta["env"])), IMAGE_METADATA_ALGO: str(meta["algo"]),
                                            IMAGE_METADATA_RUN: Path(run_dir).name}, early_exit)
    path = write_graph(spec_to_graph(spec, dt), out)
    return {"nir": str(path), "bytes": path.stat().st_size, "layout": LAYOUT_VERSION, "dt": dt,
            "neuron": spec.neuron.value, "T": spec.T, "tau": spec.tau, "readout": spec.readout.value,
            "early_exit": None if early_exit is None else early_exit.as_json(), "hidden": list(spec.hidden)}
