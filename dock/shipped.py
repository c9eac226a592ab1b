"""The dock's helpers for ``neurehab demo`` (``neurehab/demo.py`` runs the stages): the shipped actors and the
one-line summary of an image run on the emulated coprocessor."""

from __future__ import annotations

from pathlib import Path

from dock.train.layout import ACTOR_FILE

ARTIFACTS = Path(__file__).with_name("artifacts")


def shipped_runs() -> list[Path]:
    """Run folders shipped with the package (each has config.yaml and actor.safetensors)."""
    return sorted(p for p in ARTIFACTS.iterdir() if (p / ACTOR_FILE).is_file()) if ARTIFACTS.is_dir() else []


def shipped_run(name: str) -> Path:
    """The shipped run folder ``name`` (e.g. ``kenv-hsac-s1``); a missing one is a clear error."""
    path = ARTIFACTS / name
    if not (path / ACTOR_FILE).is_file():
        names = ", ".join(p.name for p in shipped_runs()) or "none"
        raise FileNotFoundError(f"no shipped actor {name!r} in {ARTIFACTS} (shipped: {names})")
    return path


def summary_line(doc: dict) -> str:
    """Return, spikes and time steps per RL step, latency and energy per inference of an image-run report."""
    per = doc["per_rl_step"]
    return (f"return {doc['return']['mean']:.1f} ± {doc['return']['std']:.1f} on {doc['env']}; per RL step "
            f"{per['spikes']['mean']:.0f} spikes, {per['time_steps']['mean']:.2f} time steps, latency "
            f"{per['latency_us']['mean']:.1f} µs, energy {per['energy_uj']['mean']:.3f} µJ")
