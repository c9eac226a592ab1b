"""Timers: callbacks the kernel runs at given instants, beside the CPU — the events of hardware models.

A timer made by :meth:`~rtos.kernel.Kernel.call_at` fires once; one made by
:meth:`~rtos.kernel.Kernel.call_every` fires at ``when_us``, ``when_us + period_us``, ... (drift-free: the
n-th firing is due at start + n * period whatever the lateness of earlier ones). Firings whose whole period
passed while the clock was late — a wall clock coming back from a stalled host (a laptop's sleep, a debugger) —
are skipped, not replayed at one instant: a hardware model's events are for time it ran in (an hour's stall would
otherwise replay 7.2 million samples of a 0.5 ms ADC at once), counted in ``skipped``; the grid is kept. A virtual
clock is never late, so nothing is ever skipped on it. A callback takes no CPU
time, runs also while a task is charging, and runs before the CPU picks its next task at the same instant.
A callback that raises stops the run (``StopReason.FAULT``) and is cancelled: a hardware model's bug must
stop the run visibly, never kill it silently.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["Timer", "callable_name"]


class Timer:
    """A scheduled callback (a hardware model's event). Cancel it with :meth:`cancel`.

    ``when_us`` is the instant it is (next) due; ``period_us`` is 0 for a one-shot timer; ``skipped``: firings
    not run because the clock came back later than their whole period (module docstring). The kernel fires it.
    """

    __slots__ = ("fn", "args", "name", "when_us", "period_us", "cancelled", "skipped")

    def __init__(self, when_us: int, fn: Callable[..., Any], args: tuple[Any, ...], name: str, period_us: int) -> None:
        self.fn = fn
        self.args = args
        self.name = name
        self.when_us = when_us
        self.period_us = period_us
        self.cancelled = False
        self.skipped = 0

    def rearm(self, now_us: int) -> int:
        """Re-arm a periodic timer that fired at ``now_us`` to the next instant of its grid (``when_us``), skipping
        (and counting) those already past (a late clock); returns how many it skipped."""
        t = self.when_us + self.period_us
        missed = 0
        if t <= now_us:  # the clock came back more than a period late: the missed firings are not replayed
            missed = (now_us - t) // self.period_us + 1
            self.skipped += missed
            t += missed * self.period_us
        self.when_us = t
        return missed

    def cancel(self) -> None:
        """Do not run again (an entry already in the timer heap is skipped when it comes due)."""
        self.cancelled = True

    def __repr__(self) -> str:
        every = f" every {self.period_us} us" if self.period_us else ""
        return f"<Timer {self.name} at {self.when_us} us{every}{' cancelled' if self.cancelled else ''}>"


def callable_name(fn: Callable[..., Any]) -> str:
    """The name a timer gets when none is given: the callable's qualified name, else its repr."""
    return str(getattr(fn, "__qualname__", None) or repr(fn))
