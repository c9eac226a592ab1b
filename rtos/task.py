"""Tasks: the handle a caller gets from ``Kernel.spawn``, and the states a task goes through.

A task is a generator (its *body*, :data:`TaskBody`) made by calling a generator function (its *function*,
:data:`TaskFunction`) with the arguments given at spawn time; the kernel keeps both so that
``FaultPolicy.RESTART`` can start it afresh. State changes::

    READY --dispatch--> RUNNING --yield Charge(us > 0)--> CHARGING --us later--> RUNNING
    RUNNING --yield YIELD / Delay(0) / DelayUntil(passed)--> READY
    RUNNING --yield Delay / DelayUntil / a blocking request--> BLOCKED --wake or timeout--> READY
    RUNNING --return--> DONE        RUNNING --raise--> FAULTED (or READY again under FaultPolicy.RESTART)
    any state --Kernel.restart--> READY (afresh)

``priority`` is the *effective* priority the scheduler uses; ``base_priority`` the one given at spawn.
They differ only while the task owns a mutex that a more urgent task waits for (priority inheritance).
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator
from enum import Enum
from typing import TYPE_CHECKING, Any

from rtos.stats import TaskStats

if TYPE_CHECKING:  # pragma: no cover
    from rtos.periodic import Periodic
    from rtos.waitapi import Holdable
    from rtos.records import FaultPolicy
    from rtos.waitlist import WaitList

__all__ = ["TaskState", "Task", "TaskBody", "TaskFunction"]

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


class Task:
    """A task's handle: read its name, priority and state; pass it to :meth:`~rtos.kernel.Kernel.notify`.

    Created by :meth:`~rtos.kernel.Kernel.spawn` / :meth:`~rtos.kernel.Kernel.spawn_periodic`, never
    directly. The underscored slots belong to the kernel and its wait-queue API.
    """

    __slots__ = (
        "name", "priority", "base_priority", "fault_policy", "periodic",
        "state", "dispatches", "wakeups", "run_us", "faults", "restarts",
        "_factory", "_args", "_gen", "_token", "_resume", "_resume_exc", "_wait", "_held",
        "_notify_value", "_notify_pending",
    )

    def __init__(
        self, name: str, priority: int, factory: TaskFunction, args: tuple[Any, ...],
        fault_policy: FaultPolicy, periodic: Periodic | None,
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
        self._wait: WaitList | None = None  # what it is blocked on; None when not blocked or in a pure delay
        self._held: list[Holdable] = []  # what it must give back if it ends, faults or restarts (mutexes)
        self._notify_value = 0
        self._notify_pending = False

    @property
    def release_us(self) -> int | None:
        """Nominal release time of a periodic task's current (or next) job; ``None`` for other tasks."""
        return None if self.periodic is None else self.periodic.release

    def _snapshot(self, run_us: int, elapsed_us: int) -> TaskStats:
        """This task's statistics, given its CPU time up to now (``run_us``) and the kernel's elapsed time."""
        share = run_us / elapsed_us if elapsed_us else 0.0
        p = self.periodic
        if p is None:
            return TaskStats(
                name=self.name, priority=self.base_priority, period_us=None, deadline_us=None,
                state=self.state.value, activations=self.wakeups, dispatches=self.dispatches, run_time_us=run_us,
                cpu_share=share, jobs=0, response=None, start_latency=None, release_jitter_us=None,
                deadline_misses=0, overruns=0, skipped=0, faults=self.faults, restarts=self.restarts,
            )
        response = p.response.summary()
        start = p.start.summary()
        jitter = None if start is None else start.max_us - start.min_us
        return TaskStats(
            name=self.name, priority=self.base_priority, period_us=p.period, deadline_us=p.deadline,
            state=self.state.value, activations=p.released, dispatches=self.dispatches, run_time_us=run_us,
            cpu_share=share, jobs=p.jobs, response=response, start_latency=start, release_jitter_us=jitter,
            deadline_misses=p.misses, overruns=p.overruns, skipped=p.skipped, faults=self.faults,
            restarts=self.restarts,
        )

    def __repr__(self) -> str:
        return f"<Task {self.name} prio={self.priority} {self.state.value}>"
