"""System calls: the objects a task ``yield``s to the kernel.

A task is a generator. Each ``yield`` hands the kernel a request and gives up control until the kernel
resumes the task with the request's result::

    yield Charge(120)               # occupy the CPU for 120 us of modelled execution time
    yield Delay(5_000)              # block for 5 ms
    late = yield DelayUntil(t)      # block until absolute time t; late > 0 reports a missed release
    yield                           # (or ``yield YIELD``) let ready tasks of equal priority run first
    n = yield WaitNotify(1_000)     # wait for kernel.notify(task), at most 1 ms (else Timeout is raised)
    item = yield queue.get(2_000)   # the synchronisation objects build their requests the same way

Only these requests block or take time; everything else a task does (arithmetic, ``queue.put_nowait``,
``semaphore.give``, ``watchdog.kick``) is instantaneous in kernel time. Requests are small immutable-by-
convention objects with ``__slots__``; a task may create one once and yield it repeatedly.
"""

from __future__ import annotations

import operator
from typing import TYPE_CHECKING, Any

from rtos.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from rtos.task import Task
    from rtos.waitapi import WaitQueueAPI

__all__ = ["Syscall", "Yield", "YIELD", "Charge", "Delay", "DelayUntil", "WaitNotify", "BLOCKED", "check_us"]


class _Blocked:
    """Sentinel returned by ``Syscall._apply`` when the request blocked the calling task."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "BLOCKED"


BLOCKED: Any = _Blocked()


class Syscall:
    """Base of every request. Subclasses outside the kernel's fast path (``Charge``, ``Delay``, ``DelayUntil``,
    ``YIELD``, which the kernel carries out itself) implement :meth:`_apply`."""

    __slots__ = ()

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        """Carry the request out for ``task`` (the running task) through the wait-queue API.

        Return the value to resume the task with straight away, or what ``kernel.block(...)`` returned
        (``BLOCKED``) after blocking the task. Raising an :class:`~rtos.errors.RtosError` throws it into the
        task. See :class:`rtos.waitapi.WaitQueueAPI` for what a request may ask of the scheduler.
        """
        raise NotImplementedError(f"{type(self).__name__} is not a system call the kernel knows")


class Yield(Syscall):
    """Move to the back of the ready list of the task's priority (``taskYIELD()``); resumes with ``None``.

    Higher-priority tasks made ready meanwhile run first, so a yield is also a preemption point for a long
    computation split into sections. A bare ``yield`` (yielding ``None``) means the same.
    """

    __slots__ = ()

    def __repr__(self) -> str:
        return "YIELD"


YIELD = Yield()


def check_us(name: str, value: int) -> int:
    """``value`` as an int; floats and bools are refused (kernel time is integer microseconds, and silently
    truncating 0.5 ms would be a bug), integer-like objects such as numpy integers are accepted."""
    if type(value) is int:
        return value
    if not isinstance(value, bool):
        try:
            return operator.index(value)
        except TypeError:
            pass
    raise ConfigError(f"{name} must be an int number of microseconds, got {value!r}")


class Charge(Syscall):
    """Keep the CPU busy for ``us`` microseconds of modelled execution time; resumes with ``None``.

    The task keeps the core (no other task runs, whatever its priority: the kernel is cooperative) while
    hardware models and timers go on firing. ``Charge(0)`` is a no-op.
    """

    __slots__ = ("us",)

    def __init__(self, us: int) -> None:
        us = us if us.__class__ is int else check_us("Charge", us)  # check_us's fast case inline
        if us < 0:
            raise ConfigError("Charge needs a non-negative duration")
        self.us = us

    def __repr__(self) -> str:
        return f"Charge({self.us})"


class Delay(Syscall):
    """Block for ``us`` microseconds from now (``vTaskDelay``); resumes with ``None``.

    ``Delay(0)`` only yields. Repeating ``Delay(period)`` drifts by the task's own execution time; use
    :class:`DelayUntil` for periodic work.
    """

    __slots__ = ("us",)

    def __init__(self, us: int) -> None:
        us = us if us.__class__ is int else check_us("Delay", us)
        if us < 0:
            raise ConfigError("Delay needs a non-negative duration")
        self.us = us

    def __repr__(self) -> str:
        return f"Delay({self.us})"


class DelayUntil(Syscall):
    """Block until absolute kernel time ``t_us`` (``vTaskDelayUntil``); resumes with the release lateness.

    If ``t_us`` is still ahead the task blocks and resumes with ``0``. If ``t_us`` has already passed the
    release was missed: the task does not block, yields to the scheduler (other ready tasks of its priority
    or higher run first) and resumes with ``now - t_us`` at the call, a positive number. So
    ``if (yield DelayUntil(t)): ...`` tests for a missed release. Computing ``t`` as ``start + k * period`` in
    integers makes a periodic task drift-free.
    """

    __slots__ = ("t",)

    def __init__(self, t_us: int) -> None:
        self.t = t_us if t_us.__class__ is int else check_us("DelayUntil", t_us)

    def __repr__(self) -> str:
        return f"DelayUntil({self.t})"


class WaitNotify(Syscall):
    """Wait for a notification sent to this task with ``Kernel.notify`` (``ulTaskNotifyTake``).

    Resumes with the task's notification value, which the wait then resets to 0. Returns at once when a
    notification is already pending. ``timeout_us=None`` waits forever; otherwise :class:`~rtos.errors.Timeout`
    is raised in the task when the time runs out (``0`` only polls).
    """

    __slots__ = ("timeout_us",)

    def __init__(self, timeout_us: int | None = None) -> None:
        if timeout_us is not None:
            if timeout_us.__class__ is not int:
                timeout_us = check_us("timeout_us", timeout_us)
            if timeout_us < 0:
                raise ConfigError("timeout_us must be >= 0 or None")
        self.timeout_us = timeout_us

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        return kernel.wait_notify(task, self.timeout_us)

    def __repr__(self) -> str:
        return f"WaitNotify({self.timeout_us})"
