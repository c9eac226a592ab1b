"""A sample firmware-like task set: an ADC interrupt, a sensor filter, control, telemetry, and an overloaded
logger, with a watchdog. ``python -m rtos demo`` runs it and prints the statistics and the analysis (the
kernel on its own; ``neurehab rtos demo`` runs the wheelchair firmware's real task set).

The set is built so that the analysis has something to say: the three firmware tasks are schedulable under
non-preemptive scheduling because every lower-priority job holds the CPU for at most 800 us at a time (the
sensor's deadline is 1 ms), while the logger asks for a whole core on its own (25 sections of 800 us every
20 ms), so the level-1 utilisation exceeds 1, the analysis reports it unschedulable and the run shows its
deadline misses and skipped releases without disturbing the others beyond the predicted blocking.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from rtos.analysis import AnalysisReport, analyse, compare
from rtos.clock import Clock
from rtos.errors import QueueEmpty, QueueFull
from rtos.kernel import Kernel, KernelConfig, OverrunPolicy, RunReport
from rtos.stats import KernelStats
from rtos.syscalls import YIELD, Charge

__all__ = ["DemoConfig", "DemoResult", "build_demo", "run_demo"]


@dataclass(frozen=True)
class DemoConfig:
    """Timing of the demo task set (microseconds; priorities: larger is more urgent)."""

    adc_period_us: int = 1_000
    sensor_period_us: int = 1_000
    sensor_offset_us: int = 50  # read the sample after the ADC conversion that starts each millisecond
    sensor_cost_us: int = 100
    control_period_us: int = 10_000
    control_cost_us: int = 700
    telemetry_period_us: int = 100_000
    telemetry_cost_us: int = 600
    logger_period_us: int = 20_000
    logger_sections: int = 25
    logger_section_us: int = 800
    watchdog_window_us: int = 50_000


@dataclass(frozen=True)
class DemoResult:
    """What a demo run produced."""

    run: RunReport
    stats: KernelStats
    report: AnalysisReport


def build_demo(
    clock: Clock | None = None, config: DemoConfig = DemoConfig(), kernel_config: KernelConfig | None = None
) -> Kernel:
    """The demo task set on a fresh kernel (not yet run); ``kernel_config`` e.g. to switch tracing on."""
    cfg = config
    kernel = Kernel(clock, kernel_config)
    adc_fifo = kernel.queue(4, name="adc")
    samples = kernel.queue(32, name="samples")
    telemetry_fifo = kernel.queue(8, name="telemetry")
    state: dict[str, Any] = {"n": 0, "filtered": 0.0, "command": 0.0, "sent": 0}

    def adc_interrupt() -> None:
        # Hardware: a 50 Hz test signal sampled by a 12-bit converter; the ISR drops samples if nobody reads.
        state["n"] += 1
        value = round(2047 + 1500 * math.sin(2 * math.pi * 50 * kernel.now / 1e6))
        try:
            adc_fifo.put_nowait(value)
        except QueueFull:
            pass

    def sensor() -> None:
        try:
            raw = adc_fifo.get_nowait()
        except QueueEmpty:
            return
        state["filtered"] += 0.2 * (raw - state["filtered"])  # first-order low-pass
        try:
            samples.put_nowait(state["filtered"])
        except QueueFull:
            pass

    watchdog = kernel.watchdog(cfg.watchdog_window_us, name="iwdg")

    def control() -> None:
        total, n = 0.0, 0
        while not samples.empty():
            total += samples.get_nowait()
            n += 1
        if n:
            state["command"] = 0.01 * (2047 - total / n)  # proportional controller on the mean
        watchdog.kick()
        try:
            telemetry_fifo.put_nowait((kernel.now, state["command"]))
        except QueueFull:
            pass

    def telemetry() -> None:
        while not telemetry_fifo.empty():
            telemetry_fifo.get_nowait()
            state["sent"] += 1

    section = Charge(cfg.logger_section_us)

    def logger() -> Iterator[Any]:
        for _ in range(cfg.logger_sections):
            yield section
            yield YIELD  # a preemption point between sections keeps the blocking of others to one section

    kernel.call_every(cfg.adc_period_us, adc_interrupt, name="adc")
    kernel.spawn_periodic("sensor", cfg.sensor_period_us, 5, sensor, cost_us=cfg.sensor_cost_us,
                          offset_us=cfg.sensor_offset_us)
    kernel.spawn_periodic("control", cfg.control_period_us, 4, control, cost_us=cfg.control_cost_us)
    kernel.spawn_periodic("telemetry", cfg.telemetry_period_us, 3, telemetry, cost_us=cfg.telemetry_cost_us)
    if cfg.logger_sections:  # 0 leaves the overloaded logger out: the plain firmware-like set
        kernel.spawn_periodic("logger", cfg.logger_period_us, 1, logger,
                              wcet_us=cfg.logger_sections * cfg.logger_section_us, section_us=cfg.logger_section_us,
                              overrun=OverrunPolicy.SKIP)
    return kernel


def run_demo(clock: Clock | None = None, seconds: float = 2.0, config: DemoConfig = DemoConfig()) -> DemoResult:
    """Build the demo, run it for ``seconds`` of kernel time, and compare the analysis with the run."""
    kernel = build_demo(clock, config)
    run = kernel.run(for_us=round(seconds * 1e6))
    stats = kernel.stats()
    report = compare(analyse(kernel.task_set()), stats)
    return DemoResult(run=run, stats=stats, report=report)
