"""``neurehab demo`` — the end-to-end run on embedded defaults.

It grows with the project: today it rolls out both shoulder environments with their reference
controllers, and — when the dock and the coprocessor emulator are installed and a shipped actor exists —
exports that actor as a signed image and runs it on the emulated coprocessor. Every step is a sub-command;
the first that fails ends the demo with its exit code.
"""

from __future__ import annotations

import argparse
import importlib.util


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="neurehab demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=2, help="episodes per environment (default 2)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    from envs import ALIASES
    from envs import cli as env_cli

    print("== 1. shoulder environments with their reference controllers")
    for env_name in ALIASES:  # kenv, denv
        for ctrl in ("random", "tracking"):
            rc = env_cli.main(["--env", env_name, "--controller", ctrl, "--episodes", str(args.episodes)])
            if rc != 0:
                return rc
    if importlib.util.find_spec("dock.demo") is not None:
        from dock import demo as dock_demo

        return dock_demo.run(args)
    return 0
