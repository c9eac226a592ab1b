"""The stepper driver node in a process of its own, on a CAN bus served by python-can-remote.

``python -m firmware_sim.nodes.stepper_process --channel ws://HOST:PORT/ [--env kenv|denv] [--seconds S]``
runs the wheelchair's real driver (:class:`firmware_sim.nodes.stepper.StepperNode`, default
:class:`~firmware_sim.config.StepperNodeConfig`) on its own :class:`rtos.Kernel` paced by a
:class:`rtos.WallClock`, with :class:`firmware_sim.bus.CanBus` on the ``remote`` interface. Its rotor is a
:class:`firmware_sim.plant.Plant` of the given env kind in this process (the truth its encoder reads and its
StepperStatus ``Position`` reports); the wheelchair's process follows those reports with
:class:`firmware_sim.nodes.remote_stepper.RemoteStepper`.

It prints ``ready`` once the bus is open, runs until SIGTERM / SIGINT or ``--seconds`` of wall time, then prints
one JSON line: the rotor ``position``, the driver's ``state`` and ``fault`` names and its
:class:`~firmware_sim.nodes.stepper.StepperCounters`. Exit code 0; 2 for a bad argument; 1 when the bus cannot
be opened (one line saying why).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from dataclasses import asdict
from types import FrameType

import can

from firmware_sim.bus import BusConfig, CanBus
from firmware_sim.config import StepperNodeConfig
from firmware_sim.errors import BusError
from firmware_sim.nodes.stepper import StepperNode
from firmware_sim.plant import EnvKind, Plant
from rtos import Kernel, WallClock

#: The kernel runs in slices of this much time, so a stop signal is seen within it.
SLICE_US = 50_000
#: Poll period of the remote wire (the driver answers a command within about this of its arrival).
POLL_US = 500


def _seconds(value: str) -> float:
    try:
        s = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number of seconds") from None
    if not math.isfinite(s) or s <= 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be a finite number of seconds > 0")
    return s


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m firmware_sim.nodes.stepper_process",
                                description="The stepper driver node on a python-can-remote bus, in its own process.")
    p.add_argument("--channel", required=True, help="ws://HOST:PORT/ of the python-can-remote server")
    p.add_argument("--env", choices=[k.short for k in EnvKind], default=EnvKind.KINEMATIC.short,
                   help="the env the rotor's plant models (the wheelchair's actor's env; default kenv)")
    p.add_argument("--seconds", type=_seconds, default=600.0, help="stop after this much wall time (default 600)")
    return p


def run(channel: str, kind: EnvKind, seconds: float, cfg: StepperNodeConfig | None = None) -> dict[str, object]:
    """Run the driver on ``channel`` until a stop signal or ``seconds``; return the final report."""
    stop = {"requested": False}

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop["requested"] = True

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _on_signal)
    kernel = Kernel(WallClock())
    with CanBus(kernel, BusConfig(interface="remote", channel=channel, poll_us=POLL_US)) as bus:
        plant = Plant(kind)
        node = StepperNode(kernel, bus, plant, cfg if cfg is not None else StepperNodeConfig())
        print("ready", flush=True)
        end = kernel.now + round(seconds * 1e6)
        while not stop["requested"] and kernel.now < end:
            kernel.run(until_us=min(end, kernel.now + SLICE_US))
        return {"position": plant.position, "state": node.state.name.lower(), "fault": node.fault.name.lower(),
                **asdict(node.counters), "wire_errors": bus.counters.wire_errors, "malformed": bus.counters.malformed}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    kind = next(k for k in EnvKind if k.short == args.env)
    try:
        report = run(args.channel, kind, args.seconds)
    except (BusError, can.CanError, OSError, ValueError) as exc:
        print(f"stepper: cannot run on the bus {args.channel!r}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
