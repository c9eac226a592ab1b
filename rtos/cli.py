"""``python -m rtos demo``: run the kernel's own sample task set and print its statistics and schedulability
analysis (standard library only).

``neurehab rtos demo`` runs the wheelchair firmware's real task set instead (``firmware_sim.rtos_demo``, which
the ``neurehab`` dispatcher routes to; this package imports nothing of it).
"""

from __future__ import annotations

import argparse
import json
import math

from rtos.clock import Clock, VirtualClock, WallClock
from rtos.demo import run_demo
from rtos.stats import ClockKind

__all__ = ["main"]


#: Longest demo run (kernel time): an hour is hundreds of thousands of jobs; beyond it a run would not end.
MAX_SECONDS = 3600.0


def seconds_arg(text: str) -> float:
    """``--seconds``: a number of seconds in (0, MAX_SECONDS] (nan, inf, 0, negatives and longer runs are usage
    errors)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= MAX_SECONDS):
        raise argparse.ArgumentTypeError(f"must be a number of seconds in (0, {MAX_SECONDS:g}], got {text!r}")
    return value


def _parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Cooperative real-time kernel tools.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="run a sample task set (with one overloaded task); print statistics and analysis",
        description="Run the kernel's sample task set (ADC interrupt, sensor 1 kHz, control 100 Hz, telemetry "
        "10 Hz, an overloaded logger) and print per-task statistics and the response-time analysis. "
        "'neurehab rtos demo' runs the wheelchair firmware's real task set instead.",
    )
    demo.add_argument("--clock", choices=[k.value for k in ClockKind], default=ClockKind.VIRTUAL.value,
                      help="virtual: jump from event to event (default); wall: pace to real time")
    demo.add_argument("--seconds", type=seconds_arg, default=2.0, help="kernel time to run, in seconds (default 2, at most 3600)")
    demo.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    return parser


def main(argv: list[str], prog: str = "python -m rtos") -> int:
    """Entry point; returns 0 when the run reached its end time, 1 when it stopped otherwise.

    Bad arguments (an unknown clock, ``--seconds`` not a finite number > 0) print the usage and one error line
    and raise ``SystemExit(2)``, as argparse does.
    """
    ns = _parser(prog).parse_args(argv)  # a bad value ends here: usage and one error line, exit code 2
    clock: Clock = WallClock() if ns.clock == ClockKind.WALL.value else VirtualClock()
    result = run_demo(clock, ns.seconds)
    if ns.json:
        print(json.dumps({
            "clock": ns.clock,
            "seconds": ns.seconds,
            "run": {"reason": result.run.reason.value, "message": result.run.message,
                    "start_us": result.run.start_us, "end_us": result.run.end_us, "wall_s": result.run.wall_s,
                    "real_time_factor": result.run.real_time_factor},
            "stats": result.stats.to_dict(),
            "analysis": result.report.to_dict(),
        }, indent=2))
    else:
        print(f"rtos demo: {ns.seconds:g} s of kernel time on a {ns.clock} clock; stop reason "
              f"{result.run.reason.value}")
        print()
        print(result.stats.table())
        print()
        print(result.report.table())
        if ns.clock == ClockKind.WALL.value:
            print()
            print("(wall clock: observed times include the host's lateness, which the analysis does not model)")
    return 0 if result.run.ok else 1
