"""``neurehab`` — one command, many sub-commands, each owned by the package that implements it.

Every sub-command lives in its own package as ``main(argv: list[str]) -> int``. This module only maps names
to those entry points and imports them lazily, so ``neurehab rtos demo`` never pays for importing torch.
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
    "keygen": SubCommand("dock.cli", "keygen_main", "make an Ed25519 key pair for a docking station"),
    "export": SubCommand("dock.cli", "export_main", "export a spiking actor as a signed coprocessor image"),
    "coproc": SubCommand("neuromorphic_coproc.cli", "main", "inspect or run an actor image on the coprocessor emulator"),
    "rtos": SubCommand("rtos.cli", "main", "cooperative real-time kernel: demo task set, statistics, analysis"),
}


def _build_parser() -> argparse.ArgumentParser:
    lines = [f"  {name:<10} {sub.summary}" for name, sub in SUBCOMMANDS.items()]
    parser = argparse.ArgumentParser(
        prog="neurehab",
        description="NeuRehab: spiking-network control of a shoulder-rehabilitation robot.",
        epilog="sub-commands:\n" + "\n".join(lines) + "\n\nRun 'neurehab COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"neurehab {__version__}")
    parser.add_argument("command", nargs="?", help="one of: " + ", ".join(SUBCOMMANDS))
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``neurehab`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _build_parser()
    ns = parser.parse_args(argv)
    if ns.command is None:
        parser.print_help()
        return 0
    sub = SUBCOMMANDS.get(ns.command)
    if sub is None:
        parser.error(f"unknown command {ns.command!r}; choose one of: {', '.join(SUBCOMMANDS)}")
    module = importlib.import_module(sub.module)
    entry = getattr(module, sub.function)
    try:
        return int(entry(list(ns.args)) or 0)
    except BrokenPipeError:
        # `neurehab ... | head` closed our stdout: not an error of ours; keep Python from reporting it at exit.
        sys.stdout = None  # type: ignore[assignment]
        return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
