"""Statistics the kernel measures, as frozen dataclasses with a plain-text table and a JSON-ready dict.

All times are integer microseconds of kernel time; ratios are floats in ``[0, 1]``. Percentiles use the
nearest-rank definition: ``p99`` is the smallest observed value that at least 99 % of the samples do not
exceed, so it is always a value that really occurred.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

__all__ = [
    "ClockKind",
    "Histogram",
    "SampleStats",
    "LatenessStats",
    "TaskStats",
    "KernelStats",
    "format_table",
]


class ClockKind(Enum):
    """Which kind of clock drove a run."""

    VIRTUAL = "virtual"
    WALL = "wall"


class Histogram:
    """Exact distribution of integer samples, stored as value → count.

    Response times of a virtual-time run take few distinct values, so this stays small however long the run,
    while still giving exact percentiles (a list of every sample would grow without bound).
    """

    __slots__ = ("counts", "n", "total")

    def __init__(self) -> None:
        self.counts: dict[int, int] = {}
        self.n = 0
        self.total = 0

    def add(self, value: int) -> None:
        """Record one sample (several per CAN frame and per job: the extremes are read from ``counts`` when
        asked for, not kept up to date here)."""
        counts = self.counts
        counts[value] = counts.get(value, 0) + 1
        self.n += 1
        self.total += value

    @property
    def lo(self) -> int:
        """The smallest sample (0 when there is none)."""
        return min(self.counts) if self.counts else 0

    @property
    def hi(self) -> int:
        """The largest sample (0 when there is none)."""
        return max(self.counts) if self.counts else 0

    def percentile(self, q: float) -> int:
        """Nearest-rank percentile ``q`` in ``(0, 100]`` of the samples; the histogram must not be empty."""
        if self.n == 0:
            raise ValueError("percentile of an empty histogram")
        rank = max(1, math.ceil(q / 100.0 * self.n))
        seen = 0
        for value in sorted(self.counts):
            seen += self.counts[value]
            if seen >= rank:
                return value
        return self.hi  # pragma: no cover - unreachable: the ranks add up to n

    def summary(self) -> SampleStats | None:
        """The sample statistics, or ``None`` when nothing was recorded."""
        if self.n == 0:
            return None
        return SampleStats(
            count=self.n, min_us=self.lo, mean_us=self.total / self.n, p99_us=self.percentile(99.0), max_us=self.hi
        )


@dataclass(frozen=True)
class SampleStats:
    """Summary of a set of durations (response times, start latencies)."""

    count: int
    min_us: int
    mean_us: float
    p99_us: int
    max_us: int


@dataclass(frozen=True)
class LatenessStats:
    """How late a wall clock woke the kernel: actual wake-up time minus the scheduled event time.

    ``count`` is the number of waits (one per advance of kernel time). Virtual clocks are never late and
    report no lateness at all.
    """

    count: int
    mean_us: float
    p99_us: int
    max_us: int


@dataclass(frozen=True)
class TaskStats:
    """What one task did during the kernel's life so far.

    - ``activations``: for a periodic task the jobs released (releases dropped by ``OverrunPolicy.SKIP`` are
      counted in ``skipped`` instead); for any other task the times it was made ready (start and wake-ups).
    - ``dispatches``: the times the scheduler chose this task (a task that charges CPU time keeps the core;
      continuing after the charge is not a new dispatch).
    - ``run_time_us``: modelled CPU time charged; ``cpu_share`` is that over the kernel's elapsed time.
    - ``response``: per job, completion minus nominal release (periodic tasks only).
    - ``start_latency``: per job, first dispatch minus nominal release; ``release_jitter_us`` is its spread
      (max − min), the jitter with which the job's work really begins.
    - ``deadline_misses``: jobs that completed strictly after release + relative deadline.
    - ``overruns``: jobs still running at their task's next release (response time > period).
    - ``skipped``: releases dropped by ``OverrunPolicy.SKIP`` because the previous job overran them.
    """

    name: str
    priority: int
    period_us: int | None
    deadline_us: int | None
    state: str
    activations: int
    dispatches: int
    run_time_us: int
    cpu_share: float
    jobs: int
    response: SampleStats | None
    start_latency: SampleStats | None
    release_jitter_us: int | None
    deadline_misses: int
    overruns: int
    skipped: int
    faults: int
    restarts: int


@dataclass(frozen=True)
class KernelStats:
    """Kernel-wide statistics plus one :class:`TaskStats` per task, in spawn order.

    ``elapsed_us`` is kernel time since the kernel was created; ``busy_us`` the modelled CPU time charged by
    all tasks within it and ``idle_us`` the rest, so ``utilisation = busy_us / elapsed_us``. ``switches``
    counts the scheduler's dispatches of tasks, ``timer_events`` the timer callbacks (hardware-model events)
    that ran, ``watchdog_resets`` and ``faults`` the records of those kinds, ``timer_firings_skipped`` the
    periodic firings a late (wall) clock had already passed when their timer re-armed: skipped, not replayed
    (always 0 on a virtual clock). ``wall_s`` is
    real time spent inside ``Kernel.run`` and ``real_time_factor`` kernel time run per real second (how much
    faster than real time a virtual clock went; about 1 for a wall clock).
    """

    clock: ClockKind
    elapsed_us: int
    busy_us: int
    idle_us: int
    utilisation: float
    switches: int
    timer_events: int
    watchdog_resets: int
    faults: int
    wall_s: float
    real_time_factor: float | None
    lateness: LatenessStats | None
    tasks: tuple[TaskStats, ...]
    timer_firings_skipped: int = 0

    def task(self, name: str) -> TaskStats:
        """The statistics of the task called ``name`` (``KeyError`` if there is none)."""
        for t in self.tasks:
            if t.name == name:
                return t
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (enums as their values)."""
        result: dict[str, Any] = _jsonable(dataclasses.asdict(self))
        return result

    def table(self) -> str:
        """The statistics as a fixed-width text table followed by a kernel summary line."""
        headers = (
            "task", "prio", "period", "D", "acts", "jobs", "cpu ms", "cpu %", "resp min", "mean", "p99", "max",
            "jitter", "miss", "ovr", "skip", "flt",
        )
        rows = []
        for t in self.tasks:
            r = t.response
            rows.append(
                (
                    t.name, str(t.priority), _us(t.period_us), _us(t.deadline_us), str(t.activations), str(t.jobs),
                    f"{t.run_time_us / 1000:.1f}", f"{100 * t.cpu_share:.1f}",
                    _us(r.min_us if r else None), f"{r.mean_us:.0f}" if r else "-", _us(r.p99_us if r else None),
                    _us(r.max_us if r else None), _us(t.release_jitter_us), str(t.deadline_misses), str(t.overruns),
                    str(t.skipped), str(t.faults),
                )
            )
        lines = [format_table(headers, rows), ""]
        lines.append(
            f"clock {self.clock.value}: {self.elapsed_us / 1e6:.3f} s kernel time, utilisation "
            f"{100 * self.utilisation:.1f} %, idle {self.idle_us / 1000:.1f} ms, {self.switches} switches, "
            f"{self.timer_events} timer events, {self.watchdog_resets} watchdog resets, {self.faults} faults"
        )
        if self.real_time_factor is not None:
            lines.append(f"wall {self.wall_s:.3f} s, real-time factor {self.real_time_factor:.1f}x")
        if self.lateness is not None:
            lat = self.lateness
            lines.append(
                f"wall-clock lateness over {lat.count} waits: mean {lat.mean_us:.1f} us, p99 {lat.p99_us} us, "
                f"max {lat.max_us} us"
            )
        return "\n".join(lines)


def _us(value: int | None) -> str:
    return "-" if value is None else str(value)


def format_table(headers: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> str:
    """Right-align every column but the first; all cells are already strings."""
    widths = [len(h) for h in headers]
    for row in rows:
        for i, cell in enumerate(row):
            widths[i] = max(widths[i], len(cell))

    def line(cells: tuple[str, ...]) -> str:
        out = [cells[0].ljust(widths[0])]
        out += [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        return "  ".join(out).rstrip()

    sep = "  ".join("-" * w for w in widths)
    return "\n".join([line(headers), sep] + [line(r) for r in rows])


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Enum):
        return obj.value
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
