"""Periodic tasks: the declaration, the book-keeping, and the body every periodic task runs.

Job k of a periodic task is released at ``first_release + k * period`` (integers: drift-free), where
``first_release`` is the spawn time plus the offset. A job waits for its release (``DelayUntil``), charges its
declared cost, then runs the user's body. Its *response time* is completion minus nominal release; it
*misses its deadline* when that exceeds the relative deadline. Its *start latency* is the instant it first
ran minus its nominal release (release jitter is the spread of start latencies). A job still running at its
successor's release is an *overrun*; :class:`~rtos.records.OverrunPolicy` says whether the passed releases
are kept (``CATCH_UP``) or dropped (``SKIP``, counted as ``skipped``).
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import TYPE_CHECKING, Any

from rtos.analysis import TaskSpec
from rtos.errors import ConfigError
from rtos.records import OverrunPolicy, TraceEvent, TraceKind
from rtos.stats import Histogram
from rtos.syscalls import Charge, DelayUntil, check_us

if TYPE_CHECKING:  # pragma: no cover
    from rtos.scheduler import Scheduler
    from rtos.task import Task

__all__ = ["Periodic", "periodic_main"]


class Periodic:
    """Book-keeping of a periodic task (mutable; ``Kernel.stats`` takes snapshots). Times in microseconds."""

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
        self.offset = offset  # the absolute time of the first release
        self.body = body
        self.skip = skip
        self.released = 0
        self.jobs = 0
        self.misses = 0
        self.overruns = 0
        self.skipped = 0
        self.release = offset  # nominal release of the current (or next) job
        self.response = Histogram()
        self.start = Histogram()

    @classmethod
    def declare(
        cls, now_us: int, period_us: int, body: Callable[[], Any] | None, deadline_us: int | None, cost_us: int,
        wcet_us: int | None, section_us: int | None, offset_us: int, overrun: OverrunPolicy,
    ) -> Periodic:
        """Check the arguments of ``Kernel.spawn_periodic`` (``ConfigError`` naming the bad one) and build it.

        Defaults: the deadline is the period, the WCET the cost, the section the WCET (a section longer than
        a non-zero WCET is cut to it).
        """
        period = check_us("period_us", period_us)
        if period <= 0:
            raise ConfigError("period_us must be > 0")
        deadline = period if deadline_us is None else check_us("deadline_us", deadline_us)
        if deadline <= 0:
            raise ConfigError("deadline_us must be > 0")
        cost = check_us("cost_us", cost_us)
        wcet = cost if wcet_us is None else check_us("wcet_us", wcet_us)
        section = wcet if section_us is None else check_us("section_us", section_us)
        offset = check_us("offset_us", offset_us)
        if cost < 0 or wcet < 0 or offset < 0 or section < 0:
            raise ConfigError("cost_us, wcet_us, section_us and offset_us must be >= 0")
        if body is not None and not callable(body):
            raise ConfigError("body must be callable")
        return cls(period, deadline, cost, wcet, min(section, wcet) if wcet else section, now_us + offset, body,
                   overrun is OverrunPolicy.SKIP)

    def spec(self, name: str, priority: int) -> TaskSpec:
        """The declaration of this task for :func:`rtos.analysis.analyse` (C is the declared WCET)."""
        return TaskSpec(name=name, wcet_us=self.wcet, period_us=self.period, deadline_us=self.deadline,
                        priority=priority, section_us=self.section)


def periodic_main(kernel: Scheduler, task: Task, trace: list[TraceEvent] | None) -> Generator[Any, Any, None]:
    """The generator behind every periodic task: release, charge, body, book-keeping, next release.

    ``trace`` is the kernel's trace list (``None`` when tracing is off); job ends and deadline misses go there.
    This is the kernel's own task body, so it reads kernel time from the scheduler's ``_now`` rather than
    through the ``now`` property, whose call at two reads a job is 3 % of all Python calls of the
    firmware-like set of ``benchmarks/rtos.py`` (counted with cProfile).
    """
    p = task.periodic
    assert p is not None
    period = p.period
    deadline = p.deadline
    charge = Charge(p.cost) if p.cost else None
    body = p.body
    release = p.release  # Kernel.restart moved it to the next period boundary if the task restarted
    response = p.response
    start = p.start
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
                if not isinstance(result, Generator):  # the ABC, as Scheduler._start_task: a compiled one too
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
