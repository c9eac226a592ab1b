"""``neurehab rtos demo``: the rtos kernel's statistics and analysis for the wheelchair's real firmware.

The task set is the one :class:`~firmware_sim.firmware.Firmware` spawns (safety 1 kHz, ``can_rx`` per frame,
``control`` per RL step, exercise 100 Hz, heartbeat 10 Hz, telemetry 10 Hz), running on a default
:class:`~firmware_sim.wheelchair.Wheelchair` (shipped KENV actor, default exercise and patient, RAM flash):
the start button is pressed and the kernel runs ``--seconds`` of kernel time. Printed (or ``--json``):

* the kernel's per-task statistics (:meth:`rtos.KernelStats.table`);
* the non-preemptive response-time analysis of the declared task set
  (:meth:`~firmware_sim.firmware.Firmware.task_specs`) with each task's predicted WCRT beside the largest
  response the run observed. ``can_rx`` and ``control`` are sporadic: the kernel counts no jobs for them, so
  their observed responses are the firmware's own (frame on the bus → read; RL-step release → command sent),
  and ``control``'s row is :meth:`~firmware_sim.firmware.Firmware.control_bound`'s suspension-aware one (its C
  is the CPU WCET plus the inference's worst-case suspension and one more blocking), so the verdict is
  schedulable only if that bound meets the control deadline (:meth:`~firmware_sim.firmware.Firmware.analysis`;
  ``--json`` adds the bound's terms as ``control_bound``).

``python -m rtos`` / :mod:`rtos.cli` keeps a standard-library-only sample task set for the kernel alone.
:func:`run_firmware` is also what ``benchmarks/rtos.py`` times.

Exit codes: 0 the run reached its end time, 1 it stopped otherwise, 2 usage error (argparse: usage and one
error line).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass

from envs.config import seed_arg
from firmware_sim.firmware import ControlBound
from firmware_sim.wheelchair import Wheelchair
from rtos import Clock, ClockKind, KernelStats, RunReport, VirtualClock, WallClock, compare
from rtos.analysis import AnalysisReport, ComparedTask
from rtos.cli import seconds_arg

__all__ = ["FirmwareRun", "firmware_report", "main", "run_firmware"]

PROG = "neurehab rtos"


@dataclass(frozen=True)
class FirmwareRun:
    """One demo run: the kernel's run report and statistics, the analysis next to them, and the firmware's
    counts (``rl_steps``, ``rx_frames``: frames the firmware read, ``control_misses``: RL steps past
    ``control_deadline_us``, ``frames``: frames on the bus, ``phase``: the exercise phase at the end,
    ``control``: the control task's suspension-aware bound)."""

    run: RunReport
    stats: KernelStats
    report: AnalysisReport
    rl_steps: int
    rx_frames: int
    control_misses: int
    frames: int
    phase: str
    control: ControlBound

    @property
    def jobs(self) -> int:
        """Jobs completed: the periodic tasks' (kernel) plus frames read and RL steps (firmware)."""
        own = {"can_rx", "control"}
        return sum(t.jobs for t in self.stats.tasks if t.name not in own) + self.rx_frames + self.rl_steps

    @property
    def misses(self) -> int:
        """Deadline misses: the periodic tasks' plus the control loop's."""
        return sum(t.deadline_misses for t in self.stats.tasks) + self.control_misses


def firmware_report(w: Wheelchair, stats: KernelStats) -> tuple[AnalysisReport, ControlBound]:
    """The analysis of ``w``'s declared task set beside what the run observed, and control's bound (module
    docstring)."""
    fw = w.firmware
    specs = fw.task_specs(w.bus, w.frame_time_us)
    analysis, bound = fw.analysis(specs)
    base = compare(analysis, stats)
    own = {"can_rx": fw.rx_response, "control": fw.control.stats.response}
    rows = []
    for r in base.rows:
        if r.name not in own:
            rows.append(r)
            continue
        seen = own[r.name].summary()
        predicted = r.predicted_wcrt_us  # control's: the suspension-aware bound
        observed = None if seen is None else seen.max_us
        holds = None if predicted is None or observed is None else observed <= predicted
        misses = fw.control.stats.deadline_misses if r.name == "control" else r.deadline_misses
        rows.append(ComparedTask(name=r.name, predicted_wcrt_us=predicted, observed_max_us=observed,
                                 jobs=0 if seen is None else seen.count, deadline_misses=misses, bound_holds=holds))
    return AnalysisReport(analysis=base.analysis, rows=tuple(rows)), bound


def run_firmware(clock: Clock | None = None, seconds: float = 2.0, seed: int = 0) -> FirmwareRun:
    """Boot a default wheelchair on ``clock`` (virtual by default), press start, run ``seconds`` of kernel time."""
    with Wheelchair(clock=clock if clock is not None else VirtualClock(), seed=seed) as w:
        w.firmware.start()
        run = w.kernel.run(for_us=round(seconds * 1e6))
        stats = w.kernel.stats()
        fw = w.firmware
        rx = fw.rx_response.summary()
        report, bound = firmware_report(w, stats)
        return FirmwareRun(run=run, stats=stats, report=report, rl_steps=fw.control.stats.rl_steps,
                           rx_frames=0 if rx is None else rx.count, control_misses=fw.control.stats.deadline_misses,
                           frames=w.bus.counters.frames, phase=fw.exercise.phase.name.lower(), control=bound)




def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="The rtos kernel running the wheelchair's firmware.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo", help="run the wheelchair firmware's task set; print the kernel's statistics and the analysis",
        description="Boot the emulated wheelchair (shipped actor, default exercise), press start, run its firmware's "
        "task set (safety, can_rx, control, exercise, heartbeat, telemetry) on the rtos kernel and print per-task "
        "statistics and the response-time analysis. 'python -m rtos demo' runs the kernel's own sample set instead.")
    demo.add_argument("--clock", choices=[k.value for k in ClockKind], default=ClockKind.VIRTUAL.value,
                      help="virtual: jump from event to event (default); wall: pace to real time")
    demo.add_argument("--seconds", type=seconds_arg, default=2.0, help="kernel time to run, in seconds (default 2, at most 3600)")
    demo.add_argument("--seed", type=seed_arg, default=0, help="seed of the patient and the sensor noise (default 0)")
    demo.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    return parser


def main(argv: list[str]) -> int:
    """Entry point of ``neurehab rtos``; see the module docstring for the exit codes."""
    ns = _parser().parse_args(argv)
    clock: Clock = WallClock() if ns.clock == ClockKind.WALL.value else VirtualClock()
    res = run_firmware(clock, ns.seconds, ns.seed)
    if ns.json:
        print(json.dumps({
            "task_set": "firmware",
            "clock": ns.clock,
            "seconds": ns.seconds,
            "run": {"reason": res.run.reason.value, "message": res.run.message, "start_us": res.run.start_us,
                    "end_us": res.run.end_us, "wall_s": res.run.wall_s, "real_time_factor": res.run.real_time_factor},
            "firmware": {"rl_steps": res.rl_steps, "rx_frames": res.rx_frames, "control_misses": res.control_misses,
                         "bus_frames": res.frames, "phase": res.phase},
            "stats": res.stats.to_dict(),
            "analysis": res.report.to_dict(),
            "control_bound": res.control.as_dict(),
        }, indent=2))
    else:
        print(f"rtos demo: the wheelchair firmware's task set, {ns.seconds:g} s of kernel time on a {ns.clock} clock; "
              f"stop reason {res.run.reason.value}; {res.rl_steps} RL steps, {res.rx_frames} frames read, "
              f"exercise phase {res.phase}")
        print()
        print(res.stats.table())
        print()
        print(res.report.table())
        print()
        c = res.control
        print("can_rx and control are sporadic: their observed responses are the firmware's own (frame → read, "
              "RL step → command sent). control's C is its CPU WCET plus the inference's worst-case suspension "
              f"({c.suspension_us} µs) and one more blocking ({c.blocking_us} µs): its CPU-only WCRT is "
              f"{c.cpu_wcrt_us if c.cpu_wcrt_us is not None else 'inf'} µs.")
        if c.reason:
            print(f"not schedulable: {c.reason}")
        if ns.clock == ClockKind.WALL.value:
            print("(wall clock: observed times include the host's lateness, which the analysis does not model)")
    return 0 if res.run.ok else 1
