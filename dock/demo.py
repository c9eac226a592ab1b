"""The dock's part of ``neurehab demo``: shipped actors → signed int8 images → the emulated coprocessor.

For each spiking actor shipped in ``dock/artifacts`` (trained with the ``cpu`` config; each folder's
``COMMAND.txt`` says how), the demo evaluates the torch actor, makes a throw-away dock key, exports the
actor as signed int8 images — Leaky running all T time steps, and SLeaky with the paper's cut-off τ = 6 —
and runs each closed-loop on the coprocessor emulator, which reports return, spikes, latency and energy
per inference. Each step is the command a user would type; the first that fails ends the demo with its
exit code.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from dock.config import Algo

ARTIFACTS = Path(__file__).with_name("artifacts")


def shipped_runs() -> list[Path]:
    """Run folders shipped with the package (each has config.yaml and actor.safetensors)."""
    return sorted(p for p in ARTIFACTS.iterdir() if (p / "actor.safetensors").is_file()) if ARTIFACTS.is_dir() else []


def run(args: argparse.Namespace) -> int:
    """Steps 2 and 3 of the demo; 0 when every step succeeded, else the failing step's exit code."""
    import envs
    from dock.cli import coproc_run_main, evaluate_main, export_main, keygen_main
    from dock.runs import read_run_config

    configs = {r: read_run_config(r) for r in shipped_runs()}
    runs = [r for r, c in configs.items() if Algo(c["algo"]).spiking_actor and c["env"] in envs.ALIASES]
    if not runs:
        print("(no shipped spiking actors in dock/artifacts; train one with 'neurehab train')")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        key = Path(tmp) / "dock.key"
        if (rc := keygen_main(["--out", str(key)])) != 0:
            return rc
        for run_dir in runs:
            env = configs[run_dir]["env"]
            print(f"\n== 2. {run_dir.name}: the trained torch actor, {args.episodes} episode(s)")
            if (rc := evaluate_main([str(run_dir), "--episodes", str(args.episodes)])) != 0:
                return rc
            for label, extra in (("Leaky, all T time steps", []), ("SLeaky, cut-off τ = 6", ["--neuron", "sleaky", "--tau", "6"])):
                image = Path(tmp) / f"{run_dir.name}-{extra[1] if extra else 'leaky'}.img"
                print(f"== 3. {run_dir.name}: signed int8 image ({label}) → emulated coprocessor (Loihi profile)")
                if (rc := export_main([str(run_dir), "--out", str(image), "--key", str(key), "--quant", "int8", *extra])) != 0:
                    return rc
                rc = coproc_run_main([str(image), "--env", env, "--episodes", str(args.episodes), "--trusted-key", str(key) + ".pub"])
                if rc != 0:
                    return rc
    return 0
