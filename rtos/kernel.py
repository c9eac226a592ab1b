"""The cooperative kernel: tasks, the scheduler, timers, notifications, the watchdog and fault handling.

Scheduling is FreeRTOS with ``configUSE_PREEMPTION = 0``: the highest-priority ready task runs until it
blocks or yields; tasks of equal priority take turns in FIFO order. Priorities are integers
``0..config.max_priority`` and a larger number is more urgent (FreeRTOS's convention). The rules in full,
including the order of events at one instant, are in :mod:`rtos.scheduler`.

There is one emulated core. A task occupies it for modelled execution time with ``yield Charge(us)``; all
other Python code of a task takes no kernel time. Hardware models (a plant integrator, an ADC, a bus) are
timer callbacks scheduled with :meth:`Kernel.call_at` / :meth:`Kernel.call_every`: they run beside the CPU
at their own instants without consuming it, also while a task is charging, and signal tasks the way
interrupt handlers do (``kernel.notify``, ``queue.put_nowait``, ``semaphore.give``, ``flags.set``). At one
instant things happen in this order: every timer due fires (in the order they were scheduled), then a task
whose charge just ended continues (it still holds the CPU), then the highest-priority ready task is
dispatched; so an "interrupt" at time t can make a task ready in time for the scheduling decision taken at t.

Time is integer microseconds read from an injected :class:`~rtos.clock.Clock`. With a ``VirtualClock`` the
kernel jumps from event to event and a run is deterministic; with a ``WallClock`` the same schedule is paced
to real time and the clock reports how late it woke.

Where the parts live (the public names are re-exported here and from :mod:`rtos`): this module holds the
API for building a system (:class:`Kernel`); the run loop, blocking and fault handling are its base class in
:mod:`rtos.scheduler`; enums, configuration and records in :mod:`rtos.records`; the task handle in
:mod:`rtos.task`; periodic tasks in :mod:`rtos.periodic`; timers in :mod:`rtos.timer`; the watchdog in
:mod:`rtos.watchdog`; what synchronisation objects may ask of the scheduler in :mod:`rtos.waitapi` (the
scheduler is that API's backend) and :mod:`rtos.waitlist`; the objects themselves in :mod:`rtos.sync`; the system
calls in :mod:`rtos.syscalls`.

Example::

    kernel = Kernel(VirtualClock())

    def blink():
        while True:
            yield Charge(50)           # 50 us of CPU work
            yield Delay(500_000)       # then sleep 0.5 s

    kernel.spawn("blink", 1, blink)
    kernel.spawn_periodic("sensor", period_us=1_000, priority=3, cost_us=120)
    report = kernel.run(until_us=2_000_000)
    print(kernel.stats().table())
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import Any

from rtos.analysis import TaskSpec
from rtos.clock import Clock
from rtos.errors import ConfigError
from rtos.periodic import Periodic, periodic_main
from rtos.records import __all__ as _RECORD_NAMES
from rtos.records import (
    FaultPolicy,
    FaultRecord,
    KernelConfig,
    NotifyAction,
    OverrunPolicy,
    RunReport,  # noqa: F401 (re-exported through __all__)
    StopReason,
    TraceEvent,
    TraceKind,
    WatchdogReset,
)
from rtos.scheduler import _NOTIFY_WAIT, _POSTED, Scheduler
from rtos.stats import KernelStats
from rtos.sync import EventFlags, Mutex, Queue, Semaphore
from rtos.syscalls import check_us
from rtos.task import Task, TaskBody, TaskFunction, TaskState
from rtos.timer import Timer, callable_name
from rtos.watchdog import Watchdog

# Names this module imported before it was split, still importable from here for code written against it.
from rtos.clock import VirtualClock  # noqa: F401
from rtos.errors import RtosError  # noqa: F401
from rtos.stats import Histogram, TaskStats  # noqa: F401
from rtos.syscalls import YIELD, Charge, Delay, DelayUntil, Syscall  # noqa: F401

__all__ = [  # the records are re-exported from here, where they were first defined
    *_RECORD_NAMES,
    "TaskState",
    "Task",
    "Timer",
    "Watchdog",
    "Kernel",
    "TaskBody",
    "TaskFunction",
]


class Kernel(Scheduler):
    """A cooperative real-time kernel on one emulated core.

    Create it on a clock (a :class:`~rtos.clock.VirtualClock` by default), spawn tasks, then :meth:`run` it
    until a time or until something stops it; :meth:`run` may be called again to continue. Read
    :meth:`stats` at any point. ``Kernel(clock=None, config=None)``: the clock, and a :class:`KernelConfig`.

    :meth:`run`, :meth:`stop` and :meth:`restart` come from :class:`~rtos.scheduler.Scheduler`; ``now``,
    ``current`` and the operations synchronisation objects use (``block``, ``wake``, ``wait_notify``...) from
    the wait-queue API :class:`~rtos.waitapi.WaitQueueAPI`, whose backend the scheduler is.
    """

    # ----------------------------------------------------------------------------------------- properties

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def config(self) -> KernelConfig:
        return self._config

    @property
    def tasks(self) -> tuple[Task, ...]:
        return tuple(self._tasks)

    @property
    def faults(self) -> tuple[FaultRecord, ...]:
        return tuple(self._faults)

    @property
    def watchdog_resets(self) -> tuple[WatchdogReset, ...]:
        return tuple(self._resets)

    @property
    def trace(self) -> tuple[TraceEvent, ...] | None:
        """The trace so far, or ``None`` when tracing is off."""
        return None if self._trace is None else tuple(self._trace)

    def task(self, name: str) -> Task:
        """The task called ``name`` (``KeyError`` if none)."""
        return self._names[name]

    # --------------------------------------------------------------------------------------------- spawning

    def _check_priority(self, priority: int) -> int:
        if isinstance(priority, bool) or not isinstance(priority, int):
            raise ConfigError(f"priority must be an int, got {priority!r}")
        if not 0 <= priority <= self._config.max_priority:
            raise ConfigError(f"priority {priority} outside 0..{self._config.max_priority}")
        return priority

    def _add_task(self, task: Task) -> Task:
        if task.name in self._names:
            raise ConfigError(f"a task called {task.name!r} already exists")
        self._start_task(task)  # first: a function that is not a generator function must not leave a ghost
        self._names[task.name] = task
        self._tasks.append(task)
        return task

    def spawn(
        self, name: str, priority: int, fn: TaskFunction, *args: Any,
        fault_policy: FaultPolicy | None = None,
    ) -> Task:
        """Create a task running ``fn(*args)``, a generator function, and make it ready.

        The kernel keeps ``fn`` and ``args`` so that ``FaultPolicy.RESTART`` can start the task afresh.
        """
        if not callable(fn):
            raise ConfigError("fn must be a generator function")
        task = Task(name, self._check_priority(priority), fn, args,
                    fault_policy or self._config.fault_policy, None)
        return self._add_task(task)

    def spawn_periodic(
        self,
        name: str,
        period_us: int,
        priority: int,
        body: Callable[[], Any] | None = None,
        *,
        deadline_us: int | None = None,
        cost_us: int = 0,
        wcet_us: int | None = None,
        section_us: int | None = None,
        offset_us: int = 0,
        overrun: OverrunPolicy = OverrunPolicy.CATCH_UP,
        fault_policy: FaultPolicy | None = None,
    ) -> Task:
        """Create a periodic task: job k is released at ``offset_us + k * period_us`` after the spawn time.

        Each job charges ``cost_us`` of CPU time and then calls ``body()``; if ``body`` returns a generator the
        job runs it to completion (it may yield any system call, e.g. further ``Charge``\\ s, or a ``YIELD``
        between sections of a long computation). Whatever the body does happens at the end of the declared
        cost, as the outputs of a computation do. The job completes when the body returns; its response time
        is completion minus nominal release, and it misses its deadline when that exceeds ``deadline_us``
        (default: the period).

        ``wcet_us`` (default ``cost_us``) and ``section_us`` (the longest stretch the job holds the CPU without
        yielding; default the whole WCET) are declarations for :meth:`task_set` and the schedulability
        analysis; the kernel does not enforce them.
        """
        info = Periodic.declare(self._now, period_us, body, deadline_us, cost_us, wcet_us, section_us, offset_us,
                                overrun)
        task = Task(name, self._check_priority(priority), periodic_main, (), fault_policy or
                    self._config.fault_policy, info)
        task._args = (self, task, self._trace)  # the wrapper needs its own handle, which exists only now
        return self._add_task(task)

    # ------------------------------------------------------------------------------ timers and hardware

    def call_at(self, t_us: int, fn: Callable[..., Any], *args: Any, name: str | None = None) -> Timer:
        """Run ``fn(*args)`` at kernel time ``t_us`` (not in the past), beside the CPU and consuming none of it."""
        t = t_us if t_us.__class__ is int else check_us("t_us", t_us)  # check_us's own fast case, inline
        if t < self._now:
            raise ConfigError(f"call_at({t}) is in the past (now {self._now})")
        timer = Timer(t, fn, args, name or callable_name(fn), 0)
        heapq.heappush(self._heap, (t, next(self._seq), timer, -1))  # _push, inline: hardware posts one per event
        return timer

    def post(self, t_us: int, fn: Callable[..., Any], *args: Any, name: str | None = None) -> None:
        """Run ``fn(*args)`` at kernel time ``t_us`` exactly as :meth:`call_at` would (the same timer heap, the
        same order among everything due at one instant, the same fault handling and trace), but without a
        :class:`Timer` handle, so it cannot be cancelled. For hardware models that post an event per frame or
        sample and never cancel one (the CAN bus's arbitrations and frame ends): no handle to allocate."""
        t = t_us if t_us.__class__ is int else check_us("t_us", t_us)
        if t < self._now:
            raise ConfigError(f"post({t}) is in the past (now {self._now})")
        heapq.heappush(self._heap, (t, next(self._seq), (fn, args, name), _POSTED))

    def call_every(
        self, period_us: int, fn: Callable[..., Any], *args: Any, start_us: int | None = None,
        name: str | None = None,
    ) -> Timer:
        """Run ``fn(*args)`` at ``start_us`` (default: now) and every ``period_us`` after it, drift-free."""
        period = check_us("period_us", period_us)
        if period <= 0:
            raise ConfigError("period_us must be > 0")
        start = self._now if start_us is None else check_us("start_us", start_us)
        if start < self._now:
            raise ConfigError(f"start_us {start} is in the past (now {self._now})")
        timer = Timer(start, fn, args, name or callable_name(fn), period)
        self._push(start, timer, -1)
        return timer

    def notify(self, task: Task, value: int = 1, action: NotifyAction = NotifyAction.INCREMENT) -> None:
        """Send ``task`` a notification (safe from timer callbacks, i.e. interrupts, and from tasks).

        Updates the task's notification value as ``action`` says and wakes the task if it waits in
        :class:`~rtos.syscalls.WaitNotify`; otherwise the notification stays pending for its next wait.
        """
        if action is NotifyAction.INCREMENT:
            task._notify_value += value
        elif action is NotifyAction.SET_BITS:
            task._notify_value |= value
        else:
            task._notify_value = value
        task._notify_pending = True
        if task._wait is _NOTIFY_WAIT:
            value_now = task._notify_value
            task._notify_value = 0
            task._notify_pending = False
            self._wake(task, value_now)

    # ---------------------------------------------------------------------------------------- objects

    def queue(self, capacity: int, name: str = "queue") -> Queue[Any]:
        """A bounded FIFO queue of ``capacity`` items (see :class:`rtos.sync.Queue`)."""
        return Queue(self, capacity, name)

    def semaphore(self, initial: int = 0, max_count: int = 1, name: str = "semaphore") -> Semaphore:
        """A counting semaphore; ``max_count=1`` makes it binary (see :class:`rtos.sync.Semaphore`)."""
        return Semaphore(self, initial, max_count, name)

    def mutex(self, name: str = "mutex") -> Mutex:
        """A mutex with priority inheritance (see :class:`rtos.sync.Mutex`)."""
        return Mutex(self, name)

    def event_flags(self, name: str = "flags") -> EventFlags:
        """A group of event bits (see :class:`rtos.sync.EventFlags`)."""
        return EventFlags(self, name)

    def watchdog(
        self, window_us: int, on_reset: Callable[[Kernel, Watchdog], None] | None = None, name: str = "watchdog"
    ) -> Watchdog:
        """A watchdog that must be kicked at intervals shorter than ``window_us`` (see :class:`Watchdog`)."""
        window = check_us("window_us", window_us)
        if window <= 0:
            raise ConfigError("window_us must be > 0")
        wd = Watchdog(self, window, on_reset, name)
        self._watchdogs.append(wd)
        return wd

    def on_fault(self, handler: Callable[[FaultRecord], None]) -> None:
        """Call ``handler(record)`` whenever a task or a timer callback raises, at that instant, after the fault
        is recorded and whatever its policy (a HardFault handler's place: put the outputs in their safe state
        here, so that they are safe whoever runs the kernel and whether or not it is run on). Handlers run in
        the order added; one that raises is recorded as a fault of its own and stops the run."""
        self._fault_handlers.append(handler)

    def _watchdog_expired(self, wd: Watchdog, record: WatchdogReset) -> None:
        """Record ``wd``'s expiry; without a reset handler the run stops (the watchdog re-arms itself)."""
        self._resets.append(record)
        now = record.time_us
        if self._trace is not None:
            self._trace.append(TraceEvent(now, TraceKind.WATCHDOG, wd.name, now - record.last_kick_us))
        if wd.on_reset is None:
            self._request_stop(StopReason.WATCHDOG, f"watchdog {wd.name!r} expired at {now} us "
                                                    f"(last kick {record.last_kick_us} us, window {wd.window_us} us)")

    # ------------------------------------------------------------------------------------------ results

    def stats(self) -> KernelStats:
        """A snapshot of the statistics (charges in progress count only up to now)."""
        now = self._now
        elapsed = now - self._start_us
        remaining = self._busy_end - now if self._busy else 0
        busy = self._busy_us - remaining
        tasks = [t._snapshot(t.run_us - (remaining if t is self._busy_task else 0), elapsed) for t in self._tasks]
        wall = self._wall_s
        return KernelStats(
            clock=self._clock.kind, elapsed_us=elapsed, busy_us=busy, idle_us=elapsed - busy,
            utilisation=busy / elapsed if elapsed else 0.0, switches=self._switches,
            timer_events=self._timer_events, watchdog_resets=len(self._resets), faults=len(self._faults),
            wall_s=wall, real_time_factor=(elapsed / 1e6 / wall) if wall > 0 else None,
            lateness=self._clock.lateness(), tasks=tuple(tasks), timer_firings_skipped=self._skipped_firings,
        )

    def task_set(self) -> tuple[TaskSpec, ...]:
        """The periodic tasks as declarations for :func:`rtos.analysis.analyse` (C is the declared WCET)."""
        return tuple(t.periodic.spec(t.name, t.base_priority) for t in self._tasks if t.periodic is not None)


