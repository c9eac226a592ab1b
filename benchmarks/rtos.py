"""Benchmark of the ``rtos`` kernel: task-switch rate against asyncio, and the real-time factor of the
wheelchair firmware's task set.

1. **Switch rate.** ``--tasks`` tasks of one priority each yield ``YIELD`` in a loop on a virtual clock; the
   rate is the kernel's dispatch count over wall time. The reference, measured in the same process and
   interleaved with our runs, is asyncio's event loop with the same number of tasks each doing
   ``await asyncio.sleep(0)`` (one task step per switch). Target: ours >= 0.5x asyncio's.
2. **Real-time factor.** The firmware's real task set (:mod:`firmware_sim.firmware`: safety 1 kHz, ``can_rx``
   per frame, ``control`` per RL step with the shipped actor on the coprocessor emulator, exercise 100 Hz,
   heartbeat and telemetry 10 Hz) on a default emulated wheelchair (:func:`firmware_sim.rtos_demo.run_firmware`,
   as ``neurehab rtos demo``: default exercise, start pressed), so the wall time includes what the kernel
   drives — coprocessor inferences, CAN encoding and arbitration, the plant. RTF = kernel seconds / wall
   seconds. Target: >= 5x (issue 11's goal for a wheelchair session, so wall-clock mode keeps up with margin).
Usage: ``python benchmarks/rtos.py [--seconds S] [--switches N] [--tasks N] [--repeats R] [--json]
[--results benchmarks/results/rtos.json]``. It uses the kernel's public API only (``Kernel``, ``spawn``,
``run``, ``stats``).
Each figure is the median of ``--repeats`` runs (all runs are printed and written to ``--results`` too).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import math
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

# Run as a script, this file's own folder comes first on sys.path, where this very file would shadow the
# ``rtos`` package; putting the repository root in front makes ``import rtos`` find the package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import add_results_argument, write_result  # noqa: E402
from rtos import YIELD, Kernel, KernelConfig, VirtualClock  # noqa: E402
from firmware_sim.rtos_demo import run_firmware  # noqa: E402


def rtos_switch_rate(
    n_tasks: int, per_task: int, kernel_class: type[Kernel] = Kernel, timer: Callable[[], float] = time.perf_counter
) -> tuple[float, int]:
    """Dispatches per second of ``timer`` (wall time by default) for ``n_tasks`` tasks yielding ``per_task`` times
    each."""
    kernel = kernel_class(VirtualClock(), KernelConfig(livelock_limit=None))  # pure switching never advances time

    def spinner(n: int) -> Iterator[Any]:
        for _ in range(n):
            yield YIELD

    for i in range(n_tasks):
        kernel.spawn(f"t{i}", 1, spinner, per_task)
    t0 = timer()
    kernel.run()
    dt = timer() - t0
    switches = kernel.stats().switches
    return switches / dt, switches


def asyncio_switch_rate(n_tasks: int, per_task: int) -> tuple[float, int]:
    """Task steps per wall second for ``n_tasks`` asyncio tasks each awaiting ``sleep(0)`` ``per_task`` times."""

    async def spinner(n: int) -> None:
        for _ in range(n):
            await asyncio.sleep(0)

    async def main() -> float:
        t0 = time.perf_counter()
        await asyncio.gather(*(spinner(per_task) for _ in range(n_tasks)))
        return time.perf_counter() - t0

    dt = asyncio.run(main())  # timed inside the loop so loop creation and teardown are not counted
    switches = n_tasks * per_task
    return switches / dt, switches


#: What ``firmware`` in the results measures (the renderer may name it).
TASK_SET = "wheelchair firmware (safety 1 kHz, can_rx, control per RL step, exercise 100 Hz, heartbeat 10 Hz, telemetry 10 Hz)"


def firmware_rtf(seconds: float) -> dict[str, Any]:
    """Run the wheelchair firmware's task set for ``seconds`` of virtual time; return RTF and counters.

    ``jobs``: the periodic tasks' completed jobs plus the frames ``can_rx`` read and the RL steps ``control``
    ran; ``misses``: deadline misses of the periodic tasks plus RL steps past the control deadline;
    ``timer_events``: the kernel's timer callbacks (the nodes' sampling and the bus's frame ends).
    """
    res = run_firmware(VirtualClock(), seconds)
    assert res.run.ok, res.run
    return {
        "sim_s": seconds,
        "wall_s": res.run.wall_s,
        "rtf": res.run.real_time_factor,
        "jobs": res.jobs,
        "switches": res.stats.switches,
        "timer_events": res.stats.timer_events,
        "utilisation": res.stats.utilisation,
        "misses": res.misses,
        "rl_steps": res.rl_steps,
        "bus_frames": res.frames,
        "schedulable": res.report.analysis.schedulable,
        "bounds_hold": all(r.bound_holds is not False for r in res.report.rows),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="virtual seconds of the firmware set (60)")
    parser.add_argument("--switches", type=int, default=1_000_000, help="switches per switch-rate run (1e6)")
    parser.add_argument("--tasks", type=int, default=10, help="tasks in the switch-rate runs (10)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure; the median is reported (3)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    add_results_argument(parser, "rtos.json")
    ns = parser.parse_args(argv)
    if not math.isfinite(ns.seconds) or ns.seconds <= 0 or min(ns.switches, ns.tasks, ns.repeats) < 1:
        parser.error(f"--seconds {ns.seconds} --switches {ns.switches} --tasks {ns.tasks} --repeats {ns.repeats}:"
                     " give a positive number of seconds and at least 1 of the others")
    per_task = max(1, ns.switches // ns.tasks)

    ours, ref, rtf_runs = [], [], []
    for _ in range(ns.repeats):
        # Interleave so that drifting machine load affects both sides alike; collect garbage between runs.
        gc.collect()
        ours.append(rtos_switch_rate(ns.tasks, per_task)[0])
        gc.collect()
        ref.append(asyncio_switch_rate(ns.tasks, per_task)[0])
        gc.collect()
        rtf_runs.append(firmware_rtf(ns.seconds))

    ours_med = statistics.median(ours)
    ref_med = statistics.median(ref)
    rtf_med = statistics.median(r["rtf"] for r in rtf_runs)
    result = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "tasks": ns.tasks,
        "switches_per_run": per_task * ns.tasks,
        "rtos_switches_per_s": ours_med,
        "asyncio_switches_per_s": ref_med,
        "ratio": ours_med / ref_med,
        "rtos_runs": ours,
        "asyncio_runs": ref,
        "firmware": {"task_set": TASK_SET, "median_rtf": rtf_med, "runs": rtf_runs},
        "targets": {"ratio >= 0.5": ours_med / ref_med >= 0.5, "rtf >= 5": rtf_med >= 5},
    }
    write_result(ns.results, "benchmarks/rtos.py", {**result, "seconds": ns.seconds, "repeats": ns.repeats}, argv)
    if ns.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"python {result['python']} on {result['machine']}; {ns.tasks} tasks, "
              f"{result['switches_per_run']} switches per run, median of {ns.repeats}")
        print(f"rtos task switches/s (virtual clock): {ours_med:,.0f}   runs: "
              + ", ".join(f"{x:,.0f}" for x in ours))
        print(f"asyncio sleep(0) switches/s:         {ref_med:,.0f}   runs: "
              + ", ".join(f"{x:,.0f}" for x in ref))
        print(f"ratio rtos/asyncio: {ours_med / ref_med:.2f}x (target >= 0.5x)")
        r0 = rtf_runs[0]
        print(f"{TASK_SET}, {ns.seconds:g} s simulated: {r0['jobs']} jobs ({r0['rl_steps']} RL steps), "
              f"{r0['switches']} switches, {r0['timer_events']} timer events, {r0['bus_frames']} CAN frames, "
              f"utilisation {100 * r0['utilisation']:.1f} %, {r0['misses']} misses")
        print(f"real-time factor: {rtf_med:,.1f}x (target >= 5x)   runs: "
              + ", ".join(f"{r['rtf']:,.1f}x" for r in rtf_runs))
    return 0 if all(result["targets"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
