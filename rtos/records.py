"""Kernel-wide enums, the kernel's configuration, and the frozen records a run leaves behind.

Nothing here runs: these are the words :class:`~rtos.kernel.Kernel` and its callers share — how a fault or an
overrun is handled (:class:`FaultPolicy`, :class:`OverrunPolicy`), why a run ended (:class:`StopReason`), how a
notification updates its value (:class:`NotifyAction`), what a trace records (:class:`TraceKind`,
:class:`TraceEvent`), the settings (:class:`KernelConfig`) and the results (:class:`FaultRecord`,
:class:`WatchdogReset`, :class:`RunReport`). Times are integer microseconds of kernel time.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from rtos.errors import ConfigError

__all__ = [
    "FaultPolicy",
    "OverrunPolicy",
    "StopReason",
    "NotifyAction",
    "TraceKind",
    "TraceEvent",
    "KernelConfig",
    "FaultRecord",
    "WatchdogReset",
    "RunReport",
]


class FaultPolicy(Enum):
    """What the kernel does when a task raises.

    - ``RESTART``: record the fault and start the task afresh (its function is called again; a periodic task
      keeps its phase and resumes at its next release), at most ``KernelConfig.max_restarts`` times per task,
      after which the kernel stops as for ``STOP_KERNEL``.
    - ``STOP_KERNEL``: record the fault and stop the run with ``StopReason.FAULT``.
    - ``KILL_TASK``: record the fault, leave the task ``FAULTED`` and keep the other tasks running.
    """

    RESTART = "restart"
    STOP_KERNEL = "stop-kernel"
    KILL_TASK = "kill-task"


class OverrunPolicy(Enum):
    """What a periodic task does with releases that pass while its previous job is still running.

    - ``CATCH_UP``: keep every release (as ``vTaskDelayUntil`` does); late jobs run back to back.
    - ``SKIP``: drop the releases that passed; the next job is released at the first period boundary not
      before the overrunning job's completion. Dropped releases are counted as ``skipped``.
    """

    CATCH_UP = "catch-up"
    SKIP = "skip"


class StopReason(Enum):
    """Why :meth:`~rtos.kernel.Kernel.run` returned."""

    UNTIL = "until"  # the requested time was reached
    STOPPED = "stopped"  # Kernel.stop() was called
    NO_WORK = "no-work"  # nothing ready, nothing scheduled: nothing can ever happen again
    FAULT = "fault"  # a task or a timer callback raised and the policy says stop
    WATCHDOG = "watchdog"  # a watchdog expired and it has no reset handler
    LIVELOCK = "livelock"  # tasks kept the CPU at one instant without time ever advancing


class NotifyAction(Enum):
    """How :meth:`~rtos.kernel.Kernel.notify` updates a task's notification value (``eNotifyAction``)."""

    INCREMENT = "increment"  # value += n (a counting semaphore; xTaskNotifyGive)
    SET_BITS = "set-bits"  # value |= n (event bits)
    OVERWRITE = "overwrite"  # value = n (a mailbox)


class TraceKind(Enum):
    """Kinds of trace records."""

    DISPATCH = "dispatch"  # value: the priority it ran at
    JOB_END = "job-end"  # value: response time
    DEADLINE_MISS = "deadline-miss"  # value: response time
    TIMER = "timer"  # a timer callback ran; source: its name
    EXIT = "exit"
    FAULT = "fault"
    RESTART = "restart"
    WATCHDOG = "watchdog"  # value: time since the last kick


class TraceEvent(NamedTuple):
    """One record of a kernel trace (enabled with ``KernelConfig(trace=True)``)."""

    time_us: int
    kind: TraceKind
    source: str
    value: int


@dataclass(frozen=True)
class KernelConfig:
    """Kernel-wide settings.

    - ``max_priority``: priorities run ``0..max_priority`` (``configMAX_PRIORITIES - 1``).
    - ``fault_policy``: default for tasks spawned without one.
    - ``max_restarts``: restarts allowed per task under ``FaultPolicy.RESTART``.
    - ``livelock_limit``: dispatches allowed at one instant of kernel time, and requests one task step may
      complete at once (``Charge(0)``, a successful ``take``...), before the run stops with
      ``StopReason.LIVELOCK`` (a task set that only yields never lets time advance, and a run until a time
      would otherwise hang); ``None`` disables the guard (benchmarks of pure switching do that).
    - ``trace``: record a :class:`TraceEvent` list (costs time; off by default).
    """

    max_priority: int = 31
    fault_policy: FaultPolicy = FaultPolicy.STOP_KERNEL
    max_restarts: int = 3
    livelock_limit: int | None = 1_000_000
    trace: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.max_priority <= 255:
            raise ConfigError("max_priority must be in 0..255")
        if self.max_restarts < 0:
            raise ConfigError("max_restarts must be >= 0")
        if self.livelock_limit is not None and self.livelock_limit < 1:
            raise ConfigError("livelock_limit must be >= 1 or None")


@dataclass(frozen=True)
class FaultRecord:
    """A task or timer callback raised. ``action`` is what the kernel then did."""

    time_us: int
    source: str  # task name, or "timer:<name>" for a callback
    exception: str  # exception type name
    message: str
    traceback: str
    action: FaultPolicy

    @property
    def message_line(self) -> str:
        """The exception's message on one line (its lines joined by " / "; a report line must stay one line)."""
        return " / ".join(part.strip() for part in self.message.splitlines() if part.strip())

    @property
    def what(self) -> str:
        """One line: what raised what (the run's stop message when the kernel stops on it)."""
        kind, _, name = self.source.partition(":") if self.source.startswith("timer:") else ("task", "", self.source)
        who = f"timer callback {name!r}" if kind == "timer" else f"task {name!r}"
        message = self.message_line
        return f"{who} raised {self.exception}" + (f": {message}" if message else "")


@dataclass(frozen=True)
class WatchdogReset:
    """A watchdog expired: nobody kicked it within ``window_us`` of ``last_kick_us``."""

    time_us: int
    watchdog: str
    last_kick_us: int
    window_us: int


@dataclass(frozen=True)
class RunReport:
    """What one call of :meth:`~rtos.kernel.Kernel.run` did."""

    reason: StopReason
    start_us: int
    end_us: int
    wall_s: float
    message: str
    faults: tuple[FaultRecord, ...]

    @property
    def ok(self) -> bool:
        """True unless the run ended in a fault, a watchdog stop or a livelock."""
        return self.reason in (StopReason.UNTIL, StopReason.STOPPED, StopReason.NO_WORK)

    @property
    def real_time_factor(self) -> float | None:
        """Kernel time run per real second (``None`` for a run that took no measurable time)."""
        if self.wall_s <= 0:
            return None
        return (self.end_us - self.start_us) / 1e6 / self.wall_s

