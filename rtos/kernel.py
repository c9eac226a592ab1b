"""The cooperative kernel: tasks, the scheduler, timers, notifications, the watchdog and fault handling.

Scheduling is FreeRTOS with ``configUSE_PREEMPTION = 0``: the highest-priority ready task runs until it
blocks or yields; tasks of equal priority take turns in FIFO order. Priorities are integers
``0..config.max_priority`` and a larger number is more urgent (FreeRTOS's convention).

There is one emulated core. A task occupies it for modelled execution time with ``yield Charge(us)``; all
other Python code of a task takes no kernel time. Hardware models (a plant integrator, an ADC, a bus) are
timer callbacks scheduled with :meth:`Kernel.call_at` / :meth:`Kernel.call_every`: they run beside the CPU
at their own instants without consuming it, also while a task is charging, and signal tasks the way
interrupt handlers do (``kernel.notify``, ``queue.put_nowait``, ``semaphore.give``, ``flags.set``). When
several things are due at the same instant, timer callbacks run before the CPU picks its next task, so an
"interrupt" at time t can make a task ready in time for the scheduling decision taken at t.

Time is integer microseconds read from an injected :class:`~rtos.clock.Clock`. With a ``VirtualClock`` the
kernel jumps from event to event and a run is deterministic; with a ``WallClock`` the same schedule is paced
to real time and the clock reports how late it woke.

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
import itertools
import sys
import time
import traceback
import types
from collections import deque
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any, NamedTuple

from rtos.clock import Clock, VirtualClock
from rtos.errors import ConfigError, RtosError, Timeout
from rtos.stats import Histogram, KernelStats, TaskStats
from rtos.syscalls import BLOCKED, YIELD, Charge, Delay, DelayUntil, Syscall, _check_us

if TYPE_CHECKING:  # pragma: no cover
    from rtos.analysis import TaskSpec
    from rtos.sync import EventFlags, Mutex, Queue, Semaphore

__all__ = [
    "TaskState",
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
    "Task",
    "Timer",
    "Watchdog",
    "Kernel",
    "TaskBody",
    "TaskFunction",
]

#: What a task function returns: a generator that yields system calls (or ``None`` for a plain yield).
#: Annotating task functions as returning ``Iterator[Any]`` is enough; the kernel checks for a generator.
TaskBody = Generator[Any, Any, Any]
TaskFunction = Callable[..., Iterator[Any]]


class TaskState(Enum):
    """Where a task is. ``CHARGING`` means it holds the CPU while its modelled execution time elapses."""

    READY = "ready"
    RUNNING = "running"
    CHARGING = "charging"
    BLOCKED = "blocked"
    DONE = "done"
    FAULTED = "faulted"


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
    """Why :meth:`Kernel.run` returned."""

    UNTIL = "until"  # the requested time was reached
    STOPPED = "stopped"  # Kernel.stop() was called
    NO_WORK = "no-work"  # nothing ready, nothing scheduled: nothing can ever happen again
    FAULT = "fault"  # a task or a timer callback raised and the policy says stop
    WATCHDOG = "watchdog"  # a watchdog expired and it has no reset handler
    LIVELOCK = "livelock"  # tasks kept the CPU at one instant without time ever advancing


class NotifyAction(Enum):
    """How :meth:`Kernel.notify` updates a task's notification value (``eNotifyAction``)."""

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


@dataclass(frozen=True)
class WatchdogReset:
    """A watchdog expired: nobody kicked it within ``window_us`` of ``last_kick_us``."""

    time_us: int
    watchdog: str
    last_kick_us: int
    window_us: int


@dataclass(frozen=True)
class RunReport:
    """What one call of :meth:`Kernel.run` did."""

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


class _WaitList:
    """Tasks blocked on one object; the highest priority is served first, FIFO among equals."""

    __slots__ = ("tasks",)

    def __init__(self) -> None:
        self.tasks: list[Task] = []

    def __len__(self) -> int:
        return len(self.tasks)

    def add(self, task: Task) -> None:
        self.tasks.append(task)

    def remove(self, task: Task) -> None:
        """Take ``task`` out because its wait ended otherwise (timeout, restart)."""
        self.tasks.remove(task)

    def pop_best(self) -> Task:
        tasks = self.tasks
        best = 0
        best_p = tasks[0].priority
        for i in range(1, len(tasks)):
            if tasks[i].priority > best_p:
                best, best_p = i, tasks[i].priority
        return tasks.pop(best)

    def by_priority(self) -> list[Task]:
        """The waiters in service order (a stable sort keeps FIFO among equal priorities)."""
        return sorted(self.tasks, key=lambda t: -t.priority)


class _NotifyWait(_WaitList):
    """Marker a task waits on for its own notification: there is no shared list to leave."""

    __slots__ = ()

    def add(self, task: Task) -> None:
        pass

    def remove(self, task: Task) -> None:
        pass


_NOTIFY_WAIT = _NotifyWait()


class _Periodic:
    """Book-keeping of a periodic task (mutable; snapshots are taken by ``Kernel.stats``)."""

    __slots__ = (
        "period", "deadline", "cost", "wcet", "section", "offset", "body", "skip",
        "released", "jobs", "misses", "overruns", "skipped", "release", "response", "start",
    )

    def __init__(
        self, period: int, deadline: int, cost: int, wcet: int, section: int, offset: int,
        body: Callable[[], Any] | None, skip: bool,
    ) -> None:
        self.period = period
        self.deadline = deadline
        self.cost = cost
        self.wcet = wcet
        self.section = section
        self.offset = offset
        self.body = body
        self.skip = skip
        self.released = 0
        self.jobs = 0
        self.misses = 0
        self.overruns = 0
        self.skipped = 0
        self.release = offset
        self.response = Histogram()
        self.start = Histogram()


class Task:
    """A task's handle: read its name, priority and state; pass it to :meth:`Kernel.notify`.

    Created by :meth:`Kernel.spawn` / :meth:`Kernel.spawn_periodic`, never directly.
    """

    __slots__ = (
        "name", "priority", "base_priority", "fault_policy", "periodic",
        "state", "dispatches", "wakeups", "run_us", "faults", "restarts",
        "_factory", "_args", "_gen", "_token", "_resume", "_resume_exc", "_wait", "_held", "_payload",
        "_notify_value", "_notify_pending",
    )

    def __init__(
        self, name: str, priority: int, factory: TaskFunction, args: tuple[Any, ...],
        fault_policy: FaultPolicy, periodic: _Periodic | None,
    ) -> None:
        self.name = name
        self.priority = priority  # effective priority (raised by mutex priority inheritance)
        self.base_priority = priority
        self.fault_policy = fault_policy
        self.periodic = periodic
        self.state = TaskState.READY
        self.dispatches = 0
        self.wakeups = 0
        self.run_us = 0
        self.faults = 0
        self.restarts = 0
        self._factory = factory
        self._args = args
        self._gen: TaskBody | None = None
        self._token = 0  # bumped at every block/wake so stale timer entries are recognised and ignored
        self._resume: Any = None
        self._resume_exc: BaseException | None = None
        self._wait: _WaitList | None = None
        self._held: list[Mutex] = []
        self._payload: Any = None
        self._notify_value = 0
        self._notify_pending = False

    @property
    def release_us(self) -> int | None:
        """Nominal release time of a periodic task's current (or next) job; ``None`` for other tasks."""
        return None if self.periodic is None else self.periodic.release

    def __repr__(self) -> str:
        return f"<Task {self.name} prio={self.priority} {self.state.value}>"


class Timer:
    """A scheduled callback (a hardware model's event). Cancel it with :meth:`cancel`."""

    __slots__ = ("kernel", "fn", "args", "name", "when_us", "period_us", "cancelled")

    def __init__(
        self, kernel: Kernel, when_us: int, fn: Callable[..., Any], args: tuple[Any, ...], name: str,
        period_us: int,
    ) -> None:
        self.kernel = kernel
        self.fn = fn
        self.args = args
        self.name = name
        self.when_us = when_us
        self.period_us = period_us
        self.cancelled = False

    def cancel(self) -> None:
        """Do not run again (an entry already in the timer heap is skipped when it comes due)."""
        self.cancelled = True

    def _fire(self) -> None:
        if self.cancelled:
            return
        k = self.kernel
        k._timer_events += 1
        if k._trace is not None:
            k._trace.append(TraceEvent(k._now, TraceKind.TIMER, self.name, 0))
        try:
            self.fn(*self.args)
        except Exception as exc:  # a hardware model's bug must stop the run visibly, never kill it silently
            self.cancelled = True
            k._callback_fault(self.name, exc)
            return
        if self.period_us and not self.cancelled:
            # Drift-free: the n-th firing is due at start + n * period whatever the lateness of earlier ones.
            self.when_us += self.period_us
            k._push(self.when_us, self, -1)


class Watchdog:
    """An independent watchdog: tasks call :meth:`kick`; if ``window_us`` passes without a kick it expires.

    A kick must come *less* than ``window_us`` after the previous one (or after creation): at exactly the
    window the watchdog has already fired, as a hardware down-counter reaching zero would. On expiry the
    kernel records a :class:`WatchdogReset` and calls ``on_reset(kernel, watchdog)`` (at the expiry time,
    like an interrupt handler; it may restart tasks or stop the kernel), then re-arms from that instant.
    Without a handler the run stops with ``StopReason.WATCHDOG``.
    """

    __slots__ = ("kernel", "name", "window_us", "on_reset", "last_kick_us", "resets", "_timer")

    def __init__(
        self, kernel: Kernel, window_us: int, on_reset: Callable[[Kernel, Watchdog], None] | None, name: str
    ) -> None:
        self.kernel = kernel
        self.name = name
        self.window_us = window_us
        self.on_reset = on_reset
        self.last_kick_us = kernel._now
        self.resets = 0
        # One pending check at a time, re-armed lazily: kicking costs an assignment, not a timer.
        self._timer = kernel.call_at(kernel._now + window_us, self._check, name=f"{name}.check")

    def kick(self) -> None:
        """Restart the window from now."""
        self.last_kick_us = self.kernel._now

    def _check(self) -> None:
        k = self.kernel
        now = k._now
        due = self.last_kick_us + self.window_us
        if now < due:
            self._timer = k.call_at(due, self._check, name=f"{self.name}.check")
            return
        self.resets += 1
        record = WatchdogReset(time_us=now, watchdog=self.name, last_kick_us=self.last_kick_us,
                               window_us=self.window_us)
        k._resets.append(record)
        if k._trace is not None:
            k._trace.append(TraceEvent(now, TraceKind.WATCHDOG, self.name, now - self.last_kick_us))
        if self.on_reset is None:
            k._request_stop(StopReason.WATCHDOG, f"watchdog {self.name!r} expired at {now} us "
                                                 f"(last kick {record.last_kick_us} us, window {self.window_us} us)")
        else:
            self.on_reset(k, self)  # sees last_kick_us as it was: the handler may want to report it
        # Re-arm from the reset, as a watchdog whose reset restarted the firmware would count again from 0.
        self.last_kick_us = now
        self._timer = k.call_at(now + self.window_us, self._check, name=f"{self.name}.check")


class Kernel:
    """A cooperative real-time kernel on one emulated core.

    Create it on a clock (a :class:`~rtos.clock.VirtualClock` by default), spawn tasks, then :meth:`run` it
    until a time or until something stops it; :meth:`run` may be called again to continue. Read
    :meth:`stats` at any point.
    """

    def __init__(self, clock: Clock | None = None, config: KernelConfig | None = None) -> None:
        self._clock: Clock = clock if clock is not None else VirtualClock()
        self._config = config if config is not None else KernelConfig()
        self._now: int = self._clock.now()
        self._start_us = self._now
        self._heap: list[tuple[int, int, Any, int]] = []
        self._seq = itertools.count()
        self._ready: list[deque[Task]] = [deque() for _ in range(self._config.max_priority + 1)]
        self._mask = 0  # bit p set <=> ready[p] is non-empty; the highest set bit is the next priority to run
        self._cont: Task | None = None  # task whose charge just ended: it still holds the CPU
        self._busy = False
        self._busy_task: Task | None = None
        self._busy_end = 0
        self._busy_us = 0
        self._current: Task | None = None
        self._tasks: list[Task] = []
        self._names: dict[str, Task] = {}
        self._stop: StopReason | None = None
        self._stop_message = ""
        self._faults: list[FaultRecord] = []
        self._resets: list[WatchdogReset] = []
        self._watchdogs: list[Watchdog] = []
        self._switches = 0
        self._timer_events = 0
        self._trace: list[TraceEvent] | None = [] if self._config.trace else None
        self._wall_s = 0.0
        self._running = False
        self._immediate_limit = self._config.livelock_limit or sys.maxsize

    # ----------------------------------------------------------------------------------------- properties

    @property
    def now(self) -> int:
        """Kernel time in microseconds: the instant the current work (task step or callback) takes place."""
        return self._now

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def config(self) -> KernelConfig:
        return self._config

    @property
    def current(self) -> Task | None:
        """The task whose code is executing, or ``None`` (in a timer callback or outside ``run``)."""
        return self._current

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
        period = _check_us("period_us", period_us)
        if period <= 0:
            raise ConfigError("period_us must be > 0")
        deadline = period if deadline_us is None else _check_us("deadline_us", deadline_us)
        if deadline <= 0:
            raise ConfigError("deadline_us must be > 0")
        cost = _check_us("cost_us", cost_us)
        wcet = cost if wcet_us is None else _check_us("wcet_us", wcet_us)
        section = wcet if section_us is None else _check_us("section_us", section_us)
        offset = _check_us("offset_us", offset_us)
        if cost < 0 or wcet < 0 or offset < 0 or section < 0:
            raise ConfigError("cost_us, wcet_us, section_us and offset_us must be >= 0")
        if body is not None and not callable(body):
            raise ConfigError("body must be callable")
        info = _Periodic(period, deadline, cost, wcet, min(section, wcet) if wcet else section,
                         self._now + offset, body, overrun is OverrunPolicy.SKIP)
        task = Task(name, self._check_priority(priority), _periodic_main, (), fault_policy or
                    self._config.fault_policy, info)
        task._args = (self, task)  # the wrapper needs its own handle, which exists only now
        return self._add_task(task)

    def _start_task(self, task: Task) -> None:
        gen = task._factory(*task._args)
        if not isinstance(gen, types.GeneratorType):
            raise ConfigError(f"task {task.name!r}: {task._factory!r} did not return a generator "
                              "(a task function must contain 'yield')")
        task._gen = gen
        task._resume = None
        task._resume_exc = None
        task.wakeups += 1
        self._make_ready(task)

    # ------------------------------------------------------------------------------ timers and hardware

    def _push(self, t: int, target: Any, token: int) -> None:
        heapq.heappush(self._heap, (t, next(self._seq), target, token))

    def call_at(self, t_us: int, fn: Callable[..., Any], *args: Any, name: str | None = None) -> Timer:
        """Run ``fn(*args)`` at kernel time ``t_us`` (not in the past), beside the CPU and consuming none of it."""
        t = _check_us("t_us", t_us)
        if t < self._now:
            raise ConfigError(f"call_at({t}) is in the past (now {self._now})")
        timer = Timer(self, t, fn, args, name or _callable_name(fn), 0)
        self._push(t, timer, -1)
        return timer

    def call_after(self, delay_us: int, fn: Callable[..., Any], *args: Any, name: str | None = None) -> Timer:
        """Run ``fn(*args)`` ``delay_us`` from now."""
        delay = _check_us("delay_us", delay_us)
        if delay < 0:
            raise ConfigError("delay_us must be >= 0")
        return self.call_at(self._now + delay, fn, *args, name=name)

    def call_every(
        self, period_us: int, fn: Callable[..., Any], *args: Any, start_us: int | None = None,
        name: str | None = None,
    ) -> Timer:
        """Run ``fn(*args)`` at ``start_us`` (default: now) and every ``period_us`` after it, drift-free."""
        period = _check_us("period_us", period_us)
        if period <= 0:
            raise ConfigError("period_us must be > 0")
        start = self._now if start_us is None else _check_us("start_us", start_us)
        if start < self._now:
            raise ConfigError(f"start_us {start} is in the past (now {self._now})")
        timer = Timer(self, start, fn, args, name or _callable_name(fn), period)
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

    def _wait_notify(self, task: Task, timeout_us: int | None) -> Any:
        if task._notify_pending:
            value = task._notify_value
            task._notify_value = 0
            task._notify_pending = False
            return value
        if timeout_us == 0:
            raise Timeout(f"task {task.name!r}: no notification pending")
        self._block(task, _NOTIFY_WAIT, timeout_us)
        return BLOCKED

    # ---------------------------------------------------------------------------------------- objects

    def queue(self, capacity: int, name: str = "queue") -> Queue[Any]:
        """A bounded FIFO queue of ``capacity`` items (see :class:`rtos.sync.Queue`)."""
        from rtos.sync import Queue

        return Queue(self, capacity, name)

    def semaphore(self, initial: int = 0, max_count: int = 1, name: str = "semaphore") -> Semaphore:
        """A counting semaphore; ``max_count=1`` makes it binary (see :class:`rtos.sync.Semaphore`)."""
        from rtos.sync import Semaphore

        return Semaphore(self, initial, max_count, name)

    def mutex(self, name: str = "mutex") -> Mutex:
        """A mutex with priority inheritance (see :class:`rtos.sync.Mutex`)."""
        from rtos.sync import Mutex

        return Mutex(self, name)

    def event_flags(self, name: str = "flags") -> EventFlags:
        """A group of event bits (see :class:`rtos.sync.EventFlags`)."""
        from rtos.sync import EventFlags

        return EventFlags(self, name)

    def watchdog(
        self, window_us: int, on_reset: Callable[[Kernel, Watchdog], None] | None = None, name: str = "watchdog"
    ) -> Watchdog:
        """A watchdog that must be kicked at intervals shorter than ``window_us`` (see :class:`Watchdog`)."""
        window = _check_us("window_us", window_us)
        if window <= 0:
            raise ConfigError("window_us must be > 0")
        wd = Watchdog(self, window, on_reset, name)
        self._watchdogs.append(wd)
        return wd

    # -------------------------------------------------------------------------------- task management

    def stop(self, message: str = "") -> None:
        """Stop the run once the current task step or callback returns control (``StopReason.STOPPED``)."""
        self._request_stop(StopReason.STOPPED, message)

    def _request_stop(self, reason: StopReason, message: str) -> None:
        if self._stop is None:  # the first reason wins: it is the cause, later ones are consequences
            self._stop = reason
            self._stop_message = message

    def restart(self, task: Task) -> None:
        """Abandon whatever ``task`` is doing and start it afresh (from a reset handler or another task).

        Its blocking waits and held mutexes are released and its CPU time in progress is given back. A task
        cannot restart itself: raise instead and let ``FaultPolicy.RESTART`` do it.
        """
        if task is self._current:
            raise RtosError(f"task {task.name!r} cannot restart itself; raise and use FaultPolicy.RESTART")
        self._detach(task)
        if task._gen is not None:
            try:
                task._gen.close()
            except Exception:  # a broken finally-clause must not prevent the restart
                pass
        task.restarts += 1
        p = task.periodic
        if p is not None and p.release < self._now:
            # A restarted periodic task keeps its phase: it resumes at the first release not before now.
            p.release += -(-(self._now - p.release) // p.period) * p.period
        if self._trace is not None:
            self._trace.append(TraceEvent(self._now, TraceKind.RESTART, task.name, task.restarts))
        self._start_task(task)

    def _detach(self, task: Task) -> None:
        """Take ``task`` out of every kernel structure it is in (ready list, wait list, CPU, mutexes)."""
        task._token += 1  # invalidates its pending timer entries
        if task.state is TaskState.READY:
            dq = self._ready[task.priority]
            try:
                dq.remove(task)
            except ValueError:
                pass
            if not dq:
                self._mask &= ~(1 << task.priority)
        elif task.state is TaskState.BLOCKED and task._wait is not None:
            task._wait.remove(task)
        if self._busy_task is task:
            remaining = self._busy_end - self._now
            self._busy_us -= remaining
            task.run_us -= remaining
            self._busy = False
            self._busy_task = None
        if self._cont is task:
            self._cont = None
        task._wait = None
        task._payload = None
        for m in list(task._held):
            m._release(task)
        if task.priority != task.base_priority:
            self._set_priority(task, task.base_priority)

    # --------------------------------------------------------------------- internals used by rtos.sync

    def _make_ready(self, task: Task) -> None:
        task.state = TaskState.READY
        p = task.priority
        self._ready[p].append(task)
        self._mask |= 1 << p

    def _block(self, task: Task, waitlist: _WaitList | None, timeout_us: int | None, resume: Any = None) -> None:
        """Block the running ``task`` on ``waitlist`` (``None``: a pure delay) for at most ``timeout_us``."""
        task.state = TaskState.BLOCKED
        task._wait = waitlist
        task._resume = resume
        token = task._token = task._token + 1
        if waitlist is not None:
            waitlist.add(task)
        if timeout_us is not None:
            heapq.heappush(self._heap, (self._now + timeout_us, next(self._seq), task, token))

    def _wake(self, task: Task, value: Any = None) -> None:
        """End ``task``'s wait successfully with ``value`` (the caller already took it off the wait list)."""
        task._token += 1
        task._wait = None
        task._resume = value
        task.wakeups += 1
        self._make_ready(task)

    def _set_priority(self, task: Task, priority: int) -> None:
        old = task.priority
        if priority == old:
            return
        if task.state is TaskState.READY:
            dq = self._ready[old]
            dq.remove(task)
            if not dq:
                self._mask &= ~(1 << old)
            task.priority = priority
            self._make_ready(task)
        else:
            task.priority = priority

    def _timer_wake(self, task: Task) -> None:
        """A timer entry for ``task`` came due and is still current."""
        if task.state is TaskState.CHARGING:
            # Its modelled execution time is over; it still holds the CPU and continues before anyone else.
            self._busy = False
            self._busy_task = None
            task.state = TaskState.RUNNING
            self._cont = task
            return
        waitlist = task._wait
        task._token += 1
        task._wait = None
        task.wakeups += 1
        if waitlist is not None:
            waitlist.remove(task)
            task._payload = None
            task._resume = None
            task._resume_exc = Timeout(f"task {task.name!r} timed out")
        self._make_ready(task)

    # ------------------------------------------------------------------------------------------ running

    def run(self, until_us: int | None = None, *, for_us: int | None = None) -> RunReport:
        """Run until kernel time ``until_us`` (or ``for_us`` from now), a stop, a fault, or no work is left.

        Everything due at exactly ``until_us`` still happens; a charge in progress at the end is resumed by
        the next call. Without a time limit the run ends only by ``stop()``, a fault, a watchdog, a livelock,
        or when nothing is ready and nothing is scheduled.
        """
        if self._running:
            raise RtosError("Kernel.run is not re-entrant")
        if until_us is not None and for_us is not None:
            raise ConfigError("give until_us or for_us, not both")
        until = None
        if for_us is not None:
            until = self._now + _check_us("for_us", for_us)
        elif until_us is not None:
            until = _check_us("until_us", until_us)
        start = self._now
        faults_before = len(self._faults)
        self._stop = None
        self._stop_message = ""
        self._running = True
        self._clock.anchor(self._now)
        wall0 = time.perf_counter()
        try:
            if until is not None and until < self._now:
                self._stop = StopReason.UNTIL
            else:
                self._loop(until)
        finally:
            self._running = False
            self._current = None
            wall = time.perf_counter() - wall0
            self._wall_s += wall
        reason = self._stop if self._stop is not None else StopReason.STOPPED
        return RunReport(reason=reason, start_us=start, end_us=self._now, wall_s=wall,
                         message=self._stop_message, faults=tuple(self._faults[faults_before:]))

    def _loop(self, until: int | None) -> None:
        # The hot loop: locals instead of attribute look-ups where it pays; see the module docstring for
        # the order of events at one instant (due timers, then a task finishing its charge, then the
        # highest-priority ready task).
        heap = self._heap
        ready = self._ready
        advance = self._clock.advance_to
        heappop = heapq.heappop
        step = self._step
        trace = self._trace
        limit = self._config.livelock_limit or sys.maxsize
        spin = 0
        while self._stop is None:
            now = self._now
            if heap and heap[0][0] <= now:
                # Fire everything due. A callback may stop the kernel; the rest then waits for the next run.
                while heap and heap[0][0] <= now:
                    _, _, target, token = heappop(heap)
                    if token < 0:
                        target._fire()
                        if self._stop is not None:
                            break
                    elif target._token == token:
                        self._timer_wake(target)
                continue
            task = self._cont
            if task is not None:
                self._cont = None
                step(task)
                continue
            mask = self._mask
            if mask and not self._busy:
                p = mask.bit_length() - 1
                dq = ready[p]
                task = dq.popleft()
                if not dq:
                    self._mask = mask ^ (1 << p)
                spin += 1
                if spin > limit:
                    self._make_ready_front(task)
                    self._request_stop(StopReason.LIVELOCK, f"{spin - 1} dispatches at {now} us without time "
                                       f"advancing (last: task {task.name!r}); a task must block or charge time")
                    break
                task.dispatches += 1
                self._switches += 1
                if trace is not None:
                    trace.append(TraceEvent(now, TraceKind.DISPATCH, task.name, p))
                step(task)
                continue
            # Nothing can run at `now`: move time on to the next event (or the end of the run).
            if heap:
                t = heap[0][0]
                if until is not None and t > until:
                    if until > now:
                        self._now = advance(until)
                    self._stop = StopReason.UNTIL
                    break
                self._now = advance(t)
                spin = 0
            elif until is None:
                self._request_stop(StopReason.NO_WORK, self._no_work_message())
                break
            else:
                if until > now:
                    self._now = advance(until)
                self._stop = StopReason.UNTIL
                break

    def _make_ready_front(self, task: Task) -> None:
        task.state = TaskState.READY
        self._ready[task.priority].appendleft(task)
        self._mask |= 1 << task.priority

    def _no_work_message(self) -> str:
        blocked = [t.name for t in self._tasks if t.state is TaskState.BLOCKED]
        if blocked:
            return "nothing ready and nothing scheduled; blocked forever: " + ", ".join(blocked)
        return "all tasks finished"

    def _step(self, task: Task) -> None:
        """Run ``task`` until it blocks, yields, charges CPU time, ends or raises."""
        self._current = task
        task.state = TaskState.RUNNING
        gen = task._gen
        send = gen.send  # type: ignore[union-attr]
        value = task._resume
        task._resume = None
        exc = task._resume_exc
        if exc is not None:
            task._resume_exc = None
        # Requests that complete at once keep the task on the CPU at the same instant; count them so that a
        # task spinning on them (``while True: yield Charge(0)``) stops the run instead of hanging it.
        immediate = 0
        limit = self._immediate_limit
        while True:
            if immediate > limit:
                task._resume = value
                task._resume_exc = exc
                self._make_ready_front(task)
                self._request_stop(StopReason.LIVELOCK, f"task {task.name!r} made {immediate - 1} requests at "
                                   f"{self._now} us that completed at once, without blocking or charging time")
                break
            try:
                if exc is None:
                    req = send(value)
                else:
                    req = gen.throw(exc)  # type: ignore[union-attr]
                    exc = None
            except StopIteration:
                self._current = None
                self._exit(task)
                return
            except Exception as e:
                self._current = None
                self._fault(task, e)
                return
            if req is None or req is YIELD:
                task.state = TaskState.READY
                p = task.priority
                self._ready[p].append(task)
                self._mask |= 1 << p
                break
            tp = type(req)
            if tp is Charge:
                us = req.us
                if us:
                    end = self._now + us
                    task.run_us += us
                    self._busy_us += us
                    self._busy = True
                    self._busy_task = task
                    self._busy_end = end
                    task.state = TaskState.CHARGING
                    token = task._token = task._token + 1
                    heapq.heappush(self._heap, (end, next(self._seq), task, token))
                    break
                value = None
                immediate += 1
                continue
            if tp is DelayUntil:
                t = req.t
                now = self._now
                if t > now:
                    task.state = TaskState.BLOCKED
                    task._wait = None
                    task._resume = 0
                    token = task._token = task._token + 1
                    heapq.heappush(self._heap, (t, next(self._seq), task, token))
                    break
                # Missed (or exactly now): do not block, but pass through the scheduler at this job boundary.
                task._resume = now - t
                task.state = TaskState.READY
                p = task.priority
                self._ready[p].append(task)
                self._mask |= 1 << p
                break
            if tp is Delay:
                if req.us:
                    self._block(task, None, req.us)
                else:
                    self._make_ready(task)
                break
            if not isinstance(req, Syscall):
                exc = TypeError(f"task {task.name!r} yielded {req!r}, which is not a system call")
                value = None
                immediate += 1
                continue
            try:
                value = req._apply(self, task)
            except RtosError as e:
                exc = e
                value = None
            if value is BLOCKED:
                break
            immediate += 1
        self._current = None

    def _exit(self, task: Task) -> None:
        self._detach(task)
        task.state = TaskState.DONE
        task._gen = None
        if self._trace is not None:
            self._trace.append(TraceEvent(self._now, TraceKind.EXIT, task.name, 0))

    def _fault(self, task: Task, exc: Exception) -> None:
        policy = task.fault_policy
        if policy is FaultPolicy.RESTART and task.restarts >= self._config.max_restarts:
            policy = FaultPolicy.STOP_KERNEL
        self._faults.append(FaultRecord(
            time_us=self._now, source=task.name, exception=type(exc).__name__, message=str(exc),
            traceback="".join(traceback.format_exception(exc)), action=policy,
        ))
        task.faults += 1
        if self._trace is not None:
            self._trace.append(TraceEvent(self._now, TraceKind.FAULT, task.name, task.faults))
        if policy is FaultPolicy.RESTART:
            task._gen = None  # the generator finished by raising; there is nothing to close
            self.restart(task)
            return
        self._detach(task)
        task.state = TaskState.FAULTED
        task._gen = None
        if policy is FaultPolicy.STOP_KERNEL:
            self._request_stop(StopReason.FAULT, f"task {task.name!r} raised {type(exc).__name__}: {exc}")

    def _callback_fault(self, name: str, exc: Exception) -> None:
        self._faults.append(FaultRecord(
            time_us=self._now, source=f"timer:{name}", exception=type(exc).__name__, message=str(exc),
            traceback="".join(traceback.format_exception(exc)), action=FaultPolicy.STOP_KERNEL,
        ))
        if self._trace is not None:
            self._trace.append(TraceEvent(self._now, TraceKind.FAULT, f"timer:{name}", 0))
        self._request_stop(StopReason.FAULT, f"timer callback {name!r} raised {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------------------------------ results

    def stats(self) -> KernelStats:
        """A snapshot of the statistics (charges in progress count only up to now)."""
        now = self._now
        elapsed = now - self._start_us
        remaining = self._busy_end - now if self._busy else 0
        busy = self._busy_us - remaining
        tasks = []
        for t in self._tasks:
            run_us = t.run_us - (remaining if t is self._busy_task else 0)
            p = t.periodic
            if p is not None:
                response = p.response.summary()
                start = p.start.summary()
                jitter = None if start is None else start.max_us - start.min_us
                tasks.append(TaskStats(
                    name=t.name, priority=t.base_priority, period_us=p.period, deadline_us=p.deadline,
                    state=t.state.value, activations=p.released, dispatches=t.dispatches, run_time_us=run_us,
                    cpu_share=run_us / elapsed if elapsed else 0.0, jobs=p.jobs, response=response,
                    start_latency=start, release_jitter_us=jitter, deadline_misses=p.misses,
                    overruns=p.overruns, skipped=p.skipped, faults=t.faults, restarts=t.restarts,
                ))
            else:
                tasks.append(TaskStats(
                    name=t.name, priority=t.base_priority, period_us=None, deadline_us=None, state=t.state.value,
                    activations=t.wakeups, dispatches=t.dispatches, run_time_us=run_us,
                    cpu_share=run_us / elapsed if elapsed else 0.0, jobs=0, response=None, start_latency=None,
                    release_jitter_us=None, deadline_misses=0, overruns=0, skipped=0, faults=t.faults,
                    restarts=t.restarts,
                ))
        wall = self._wall_s
        return KernelStats(
            clock=self._clock.kind, elapsed_us=elapsed, busy_us=busy, idle_us=elapsed - busy,
            utilisation=busy / elapsed if elapsed else 0.0, switches=self._switches,
            timer_events=self._timer_events, watchdog_resets=len(self._resets), faults=len(self._faults),
            wall_s=wall, real_time_factor=(elapsed / 1e6 / wall) if wall > 0 else None,
            lateness=self._clock.lateness(), tasks=tuple(tasks),
        )

    def task_set(self) -> tuple[TaskSpec, ...]:
        """The periodic tasks as declarations for :func:`rtos.analysis.analyse` (C is the declared WCET)."""
        from rtos.analysis import TaskSpec

        specs = []
        for t in self._tasks:
            p = t.periodic
            if p is not None:
                specs.append(TaskSpec(name=t.name, wcet_us=p.wcet, period_us=p.period, deadline_us=p.deadline,
                                      priority=t.base_priority, section_us=p.section))
        return tuple(specs)


def _callable_name(fn: Callable[..., Any]) -> str:
    return str(getattr(fn, "__qualname__", None) or repr(fn))


def _periodic_main(kernel: Kernel, task: Task) -> Generator[Any, Any, None]:
    """The generator behind every periodic task: release, charge, body, book-keeping, next release."""
    p = task.periodic
    assert p is not None
    period = p.period
    deadline = p.deadline
    charge = Charge(p.cost) if p.cost else None
    body = p.body
    release = p.release  # Kernel.restart moved it to the next period boundary if the task restarted
    response = p.response
    start = p.start
    trace = kernel._trace
    name = task.name
    while True:
        p.release = release
        yield DelayUntil(release)
        p.released += 1
        start.add(kernel._now - release)
        if charge is not None:
            yield charge
        if body is not None:
            result = body()
            if result is not None:
                if not isinstance(result, types.GeneratorType):
                    raise TypeError(f"periodic body of {name!r} returned {result!r}; return None or a generator")
                yield from result
        finish = kernel._now
        r = finish - release
        response.add(r)
        p.jobs += 1
        if trace is not None:
            trace.append(TraceEvent(finish, TraceKind.JOB_END, name, r))
        if r > deadline:
            p.misses += 1
            if trace is not None:
                trace.append(TraceEvent(finish, TraceKind.DEADLINE_MISS, name, r))
        release += period
        if finish > release:
            p.overruns += 1
            if p.skip:
                dropped = -(-(finish - release) // period)
                p.skipped += dropped
                release += dropped * period
