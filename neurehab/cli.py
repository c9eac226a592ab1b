"""``neurehab`` — one command, many sub-commands, each owned by the package that implements it.

Every sub-command lives in its own package as ``main(argv: list[str]) -> int``. This module only maps names
to those entry points and imports them lazily, so ``neurehab rtos demo`` never pays for importing torch.
``neurehab rtos`` is the kernel running the wheelchair firmware's real task set (``firmware_sim.rtos_demo``);
``python -m rtos`` keeps the standard-library kernel's own sample set.
A group (``coproc``) maps its own sub-commands the same way, to whichever package owns each: ``coproc info``
reads an image (the coprocessor package), ``coproc run`` runs one closed-loop in an environment (the dock,
which knows the task; the chip package imports no environment).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from dataclasses import dataclass

from neurehab import __version__


@dataclass(frozen=True)
class SubCommand:
    """A sub-command: where its ``main(argv)`` lives and a one-line summary for ``--help``."""

    module: str
    function: str
    summary: str


SUBCOMMANDS: dict[str, SubCommand] = {
    "demo": SubCommand("neurehab.demo", "main", "run the end-to-end demo on embedded defaults"),
    "env": SubCommand("envs.cli", "main", "roll out KENV/DENV with a reference controller; print returns"),
    "train": SubCommand("dock.cli", "train_main", "train SAC (asac | hsac | ssac) on kenv, denv or a Gymnasium id"),
    "evaluate": SubCommand("dock.cli", "evaluate_main", "evaluate a trained run's deterministic policy"),
    "select": SubCommand("dock.cli", "select_main", "make the best of a run's kept actors (validation episodes) its actor"),
    "keygen": SubCommand("dock.cli", "keygen_main", "make an Ed25519 key pair for a docking station"),
    "optimize": SubCommand("dock.spttq.cli", "main", "SPTTQ: sweep cut-offs, Leaky and SLeaky; choose τ and the neuron"),
    "export": SubCommand("dock.cli", "export_main", "export a spiking actor as a signed coprocessor image (or --format nir: a NIR graph)"),
    "coproc": SubCommand("neurehab.cli", "coproc_main", "actor images on the coprocessor emulator: info (inspect), run (closed loop), import-nir"),
    "rtos": SubCommand("firmware_sim.rtos_demo", "main", "real-time kernel running the wheelchair firmware's tasks: statistics, analysis"),
    "wheelchair": SubCommand("firmware_sim.cli", "main", "run a shoulder exercise on the emulated wheelchair (CAN, firmware, plant)"),
    "report": SubCommand("dock.report.cli", "main", "timing, spike-budget and behaviour report (md, html) of runs; --budget gates"),
    "sweep": SubCommand("dock.cluster.cli", "sweep_main", "train, evaluate and optimise a grid of runs (Ray, or --local)"),
    "tune": SubCommand("dock.cluster.cli", "tune_main", "search training or reward-weight fields with Ray Tune (ASHA)"),
    "dock": SubCommand("neurehab.cli", "dock_main", "docking station link: serve, add-device, devices, sessions, export-telemetry, flash"),
}


COPROC_SUBCOMMANDS: dict[str, SubCommand] = {
    "info": SubCommand("neuromorphic_coproc.cli", "info_main", "show an image's header, network, verification and fit"),
    "run": SubCommand("dock.cli", "coproc_run_main", "run an image closed-loop in an environment on the emulator"),
    "import-nir": SubCommand("neuromorphic_coproc.nir_cli", "import_nir_main", "build a signed image from a NIR graph (pip install 'neurehab[nir]')"),
}


def _build_parser(prog: str, description: str, table: dict[str, SubCommand], top: bool) -> argparse.ArgumentParser:
    lines = [f"  {name:<10} {sub.summary}" for name, sub in table.items()]
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description,
        epilog="sub-commands:\n" + "\n".join(lines) + f"\n\nRun '{prog} COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    if top:
        parser.add_argument("--version", action="version", version=f"neurehab {__version__}")
    parser.add_argument("command", nargs="?", help="one of: " + ", ".join(table))
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def _dispatch(prog: str, description: str, table: dict[str, SubCommand], argv: list[str], top: bool = False) -> int:
    """Parse ``COMMAND ARGS...`` against ``table`` and call that command's ``main(ARGS)``. Without a command the
    top level prints its help; a group refuses (exit 2) naming its sub-commands."""
    parser = _build_parser(prog, description, table, top)
    ns = parser.parse_args(argv)
    if ns.command is None:
        if top:
            parser.print_help()
            return 0
        parser.error(f"choose a sub-command: {', '.join(table)}")
    sub = table.get(ns.command)
    if sub is None:
        parser.error(f"unknown command {ns.command!r}; choose one of: {', '.join(table)}")
    entry = getattr(importlib.import_module(sub.module), sub.function)
    return int(entry(list(ns.args)) or 0)


DOCK_SUBCOMMANDS: dict[str, SubCommand] = {
    "serve": SubCommand("dock.station.cli", "serve_main", "serve wheelchair dockings (TCP, loopback by default)"),
    "add-device": SubCommand("dock.station.cli", "add_device_main", "register a wheelchair and provision its identity"),
    "set-patient": SubCommand("dock.station.cli", "set_patient_main", "set or clear a wheelchair's default patient"),
    "devices": SubCommand("dock.station.cli", "devices_main", "list wheelchairs, their images and flash jobs"),
    "sessions": SubCommand("dock.station.cli", "sessions_main", "list uploaded sessions"),
    "export-telemetry": SubCommand("dock.station.cli", "export_telemetry_main", "export per-step telemetry (csv, parquet)"),
    "flash": SubCommand("dock.station.cli", "flash_main", "queue a signed image for a wheelchair's next docking"),
    "finetune": SubCommand("dock.finetune.cli", "main", "fine-tune a device's actor from its telemetry; sign and queue it"),
    "fit-critics": SubCommand("dock.finetune.cli", "fit_critics_main", "fit critics to an actor shipped without them (for finetune)"),
}


def dock_main(argv: list[str]) -> int:
    """``neurehab dock serve|add-device|devices|sessions|export-telemetry|flash ...``."""
    return _dispatch("neurehab dock", "The docking station's link to the wheelchairs.", DOCK_SUBCOMMANDS, argv)


def coproc_main(argv: list[str]) -> int:
    """``neurehab coproc info|run|import-nir ...``."""
    return _dispatch("neurehab coproc", "Inspect or run an actor image on the coprocessor emulator.", COPROC_SUBCOMMANDS, argv)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``neurehab`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _dispatch("neurehab", "NeuRehab: spiking-network control of a shoulder-rehabilitation robot.", SUBCOMMANDS, argv, top=True)
    except BrokenPipeError:
        # `neurehab ... | head` closed our stdout: not an error of ours; keep Python from reporting it at exit.
        sys.stdout = None  # type: ignore[assignment]
        return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
