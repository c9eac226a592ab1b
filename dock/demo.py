"""The dock's part of ``neurehab demo``: shipped actors → signed int8 images → the emulated coprocessor.

For each spiking actor shipped in ``dock/artifacts`` (each folder's ``COMMAND.txt`` says how it was trained),
the demo evaluates the torch actor, exports it as signed int8 images — Leaky running all T time steps (the
baseline every figure is measured against), and SLeaky with the paper's cut-off τ = 6 — and runs each
closed-loop on the coprocessor emulator, which reports return, spikes, latency and energy per inference.
Each step is the command a user would type; the first that fails ends the demo with its exit code. Every file
(the key pair, the images, each run's JSON report) is kept in the output folder.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from dock.config import Algo

ARTIFACTS = Path(__file__).with_name("artifacts")


def shipped_runs() -> list[Path]:
    """Run folders shipped with the package (each has config.yaml and actor.safetensors)."""
    return sorted(p for p in ARTIFACTS.iterdir() if (p / "actor.safetensors").is_file()) if ARTIFACTS.is_dir() else []


@dataclass
class DockDemo:
    """What the dock's stages produced: the exit code, the key pair and, per run, its images and reports."""

    rc: int = 0
    key: Path | None = None
    images: dict[str, dict[str, Path]] = field(default_factory=dict)  # run name → {"leaky"|"sleaky": image}
    reports: dict[str, dict[str, Path]] = field(default_factory=dict)  # run name → {"leaky"|"sleaky": JSON report}
    envs: dict[str, str] = field(default_factory=dict)  # run name → env name


def run(args: argparse.Namespace, out: Path, stage: Callable[[str], None]) -> DockDemo:
    """The dock's stages of the demo; ``stage(title)`` prints each stage's numbered heading."""
    import contextlib
    import io

    import envs
    from dock.cli import coproc_run_main, evaluate_main, export_main, keygen_main
    from dock.runs import read_run_config

    result = DockDemo()
    configs = {r: read_run_config(r) for r in shipped_runs()}
    runs = [r for r, c in configs.items() if Algo(c["algo"]).spiking_actor and c["env"] in envs.ALIASES]
    if not runs:
        print("(no shipped spiking actors in dock/artifacts; train one with 'neurehab train')")
        return result
    result.key = out / "dock.key"
    stage(f"a throw-away dock signing key: {result.key} (+ .pub)")
    if (rc := keygen_main(["--out", str(result.key)])) != 0:
        result.rc = rc
        return result
    for run_dir in runs:
        name, env = run_dir.name, configs[run_dir]["env"]
        result.envs[name] = env
        stage(f"{name}: the trained torch actor (Leaky, T time steps), {args.episodes} episode(s)")
        if (rc := evaluate_main([str(run_dir), "--episodes", str(args.episodes)])) != 0:
            result.rc = rc
            return result
        for neuron, label, extra in (("leaky", "Leaky, all T time steps: the baseline", []),
                                     ("sleaky", "SLeaky, cut-off τ = 6", ["--neuron", "sleaky", "--tau", "6"])):
            image = out / f"{name}-{neuron}.img"
            report = out / f"{name}-{neuron}.json"
            stage(f"{name}: signed int8 image ({label}) → emulated coprocessor (Loihi profile)")
            if (rc := export_main([str(run_dir), "--out", str(image), "--key", str(result.key), "--quant", "int8", *extra])) != 0:
                result.rc = rc
                return result
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                rc = coproc_run_main([str(image), "--env", env, "--episodes", str(args.episodes),
                                      "--trusted-key", str(result.key) + ".pub", "--json"])
            report.write_text(buf.getvalue())
            if rc != 0:
                result.rc = rc
                return result
            _print_run(report)
            result.images.setdefault(name, {})[neuron] = image
            result.reports.setdefault(name, {})[neuron] = report
    return result


def _print_run(report: Path) -> None:
    """One line per episode and a summary line per image run, from its JSON report."""
    doc = json.loads(report.read_text())
    for e in doc["episodes"]:
        print(f"  episode {e['episode']}: return {e['return']:.2f} over {e['rl_steps']} RL steps "
              f"({e['time_steps']} time steps, {e['energy_uj']:.1f} µJ)")
    print("  " + summary_line(doc))


def summary_line(doc: dict) -> str:
    """Return, spikes and time steps per RL step, latency and energy per inference of an image-run report."""
    per = doc["per_rl_step"]
    return (f"return {doc['return']['mean']:.1f} ± {doc['return']['std']:.1f} on {doc['env']}; per RL step "
            f"{per['spikes']['mean']:.0f} spikes, {per['time_steps']['mean']:.2f} time steps, latency "
            f"{per['latency_us']['mean']:.1f} µs, energy {per['energy_uj']['mean']:.3f} µJ")
