"""``rtos`` — a cooperative real-time kernel with virtual and wall-clock time (standard library only).

Tasks are generators that ``yield`` system calls; one emulated core runs the highest-priority ready task until
it blocks or yields (FreeRTOS with ``configUSE_PREEMPTION = 0``). Execution time is modelled with
``Charge``; hardware models are timer callbacks beside the CPU. Time is integer microseconds on an injected
clock: :class:`VirtualClock` (deterministic, much faster than real time) or :class:`WallClock` (paced,
reports lateness).

The public API, in the order a firmware engineer needs it:

- clocks: :class:`VirtualClock`, :class:`WallClock`
- the kernel: :class:`Kernel`, :class:`KernelConfig`, ``Kernel.spawn`` / ``spawn_periodic`` / ``run`` /
  ``stats`` / ``call_at`` / ``call_every`` / ``notify`` / ``watchdog`` / ``queue`` / ``semaphore`` /
  ``mutex`` / ``event_flags``
- system calls to ``yield``: :class:`Charge`, :class:`Delay`, :class:`DelayUntil`, :data:`YIELD`,
  :class:`WaitNotify`, and the requests built by the synchronisation objects
- policies and results: :class:`FaultPolicy`, :class:`OverrunPolicy`, :class:`StopReason`,
  :class:`NotifyAction`, :class:`WaitMode`, :class:`RunReport`, :class:`KernelStats`, :class:`TaskStats`,
  :class:`FaultRecord`, :class:`WatchdogReset`, :class:`TraceEvent`
- analysis: :class:`TaskSpec`, :func:`analyse`, :func:`compare` (module :mod:`rtos.analysis`)
- errors: :class:`RtosError` and its subclasses
- writing a synchronisation object of your own: the wait-queue API :class:`WaitQueueAPI` and the
  :class:`WaitList` a task blocks on (modules :mod:`rtos.waitapi`, :mod:`rtos.waitlist`); :mod:`rtos.sync` is
  written against nothing else

The package imports only the standard library.
"""

from rtos.analysis import Analysis, AnalysisReport, TaskSpec, analyse, compare, liu_layland_bound, utilisation
from rtos.clock import Clock, VirtualClock, WallClock
from rtos.errors import ConfigError, MutexError, QueueEmpty, QueueFull, RtosError, Timeout
from rtos.kernel import (
    FaultPolicy,
    FaultRecord,
    Kernel,
    KernelConfig,
    NotifyAction,
    OverrunPolicy,
    RunReport,
    StopReason,
    Task,
    TaskState,
    Timer,
    TraceEvent,
    TraceKind,
    Watchdog,
    WatchdogReset,
)
from rtos.waitapi import WaitQueueAPI
from rtos.stats import ClockKind, KernelStats, LatenessStats, SampleStats, TaskStats
from rtos.sync import EventFlags, Mutex, Queue, Semaphore, WaitMode
from rtos.syscalls import YIELD, Charge, Delay, DelayUntil, Syscall, WaitNotify, Yield
from rtos.waitlist import WaitList

__all__ = [
    "Analysis",
    "AnalysisReport",
    "Charge",
    "Clock",
    "ClockKind",
    "ConfigError",
    "Delay",
    "DelayUntil",
    "EventFlags",
    "FaultPolicy",
    "FaultRecord",
    "Kernel",
    "KernelConfig",
    "WaitQueueAPI",
    "KernelStats",
    "LatenessStats",
    "Mutex",
    "MutexError",
    "NotifyAction",
    "OverrunPolicy",
    "Queue",
    "QueueEmpty",
    "QueueFull",
    "RtosError",
    "RunReport",
    "SampleStats",
    "Semaphore",
    "StopReason",
    "Syscall",
    "Task",
    "TaskSpec",
    "TaskState",
    "TaskStats",
    "Timeout",
    "Timer",
    "TraceEvent",
    "TraceKind",
    "VirtualClock",
    "WaitMode",
    "WaitList",
    "WaitNotify",
    "WallClock",
    "Watchdog",
    "WatchdogReset",
    "YIELD",
    "Yield",
    "analyse",
    "compare",
    "liu_layland_bound",
    "utilisation",
]
