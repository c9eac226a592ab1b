"""The exceptions of the ``rtos`` package.

Everything the kernel raises derives from :class:`RtosError`, so a caller can catch the package's errors in
one clause without also catching bugs of its own (``TypeError`` and friends are left alone).
"""

from __future__ import annotations

__all__ = [
    "RtosError",
    "ConfigError",
    "Timeout",
    "QueueEmpty",
    "QueueFull",
    "MutexError",
]


class RtosError(Exception):
    """Base class of every error raised by the ``rtos`` package."""


class ConfigError(RtosError, ValueError):
    """A kernel object was created or called with arguments that cannot describe a real system.

    Examples: a negative period, a priority outside ``0..max_priority``, two tasks with one name, an event
    scheduled in the past.
    """


class Timeout(RtosError, TimeoutError):
    """A blocking wait (queue, semaphore, mutex, event flags, notification) ran out of time.

    It is raised *inside the waiting task*, at the ``yield`` that started the wait, so the task decides what a
    timeout means; a task that does not catch it faults and its fault policy applies.
    """


class QueueEmpty(RtosError):
    """``Queue.get_nowait`` found the queue empty."""


class QueueFull(RtosError):
    """``Queue.put_nowait`` found the queue full."""


class MutexError(RtosError):
    """A mutex was unlocked by a task that does not own it, or locked again by its owner."""
