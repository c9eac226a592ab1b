"""Clocks the kernel is handed: virtual time that jumps, or wall time that paces.

The kernel owns time; a clock only answers two questions for it: *what time is it* and *wait until t*. Time is
integer microseconds. As in CPython's ``sched`` module the clock is injected, so nothing in the package sleeps
on the wall clock except :class:`WallClock`, and a test can hand ``WallClock`` a fake time source.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable

from rtos.stats import ClockKind, Histogram, LatenessStats

__all__ = ["Clock", "VirtualClock", "WallClock"]


class Clock(ABC):
    """What the kernel needs from a clock.

    ``advance_to(t)`` is called only with ``t`` not earlier than the time the kernel last saw; it returns the
    kernel's new time, which is ``t`` exactly for a virtual clock and ``t`` or later for a wall clock (later
    when the host could not keep up: that difference is the lateness a wall clock reports).
    """

    kind: ClockKind

    @abstractmethod
    def now(self) -> int:
        """Current time in microseconds."""

    @abstractmethod
    def anchor(self, t_us: int) -> None:
        """Make ``now()`` read ``t_us`` at this instant (the kernel calls this when a run starts or resumes)."""

    @abstractmethod
    def advance_to(self, t_us: int) -> int:
        """Return once time ``t_us`` has come, with the time it then is (never earlier than ``t_us``)."""

    def lateness(self) -> LatenessStats | None:
        """Lateness of the waits so far; ``None`` for a clock that cannot be late."""
        return None


class VirtualClock(Clock):
    """Deterministic simulated time: ``advance_to`` jumps straight to the requested instant.

    A run on a virtual clock does not depend on the host's speed or load, so two runs with the same inputs
    produce identical traces, and a run goes as fast as the Python code allows.
    """

    kind = ClockKind.VIRTUAL

    def __init__(self, start_us: int = 0) -> None:
        if start_us < 0:
            raise ValueError("start_us must be >= 0")
        self._t = int(start_us)

    def now(self) -> int:
        return self._t

    def anchor(self, t_us: int) -> None:
        self._t = int(t_us)

    def advance_to(self, t_us: int) -> int:
        # Virtual time never goes backwards; the kernel never asks for that, so keep this as cheap as possible.
        self._t = t_us
        return t_us


class WallClock(Clock):
    """Real time: ``advance_to`` sleeps until the host's monotonic clock reaches the event time.

    Between runs the clock does not advance: ``anchor`` re-bases it when a run starts, so a kernel paused in
    a debugger does not come back late for everything.

    ``spin_us`` trades CPU for precision: the last ``spin_us`` before an event are busy-waited instead of
    slept (``time.sleep`` usually wakes tens of microseconds late). The default 0 never spins, which is what a
    shared machine wants; lateness is measured and reported either way, never hidden.

    ``time_ns`` and ``sleep`` may be injected (a fake pair makes lateness accounting testable without real
    waiting); they default to ``time.monotonic_ns`` and ``time.sleep``.
    """

    kind = ClockKind.WALL

    def __init__(
        self,
        *,
        spin_us: int = 0,
        time_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if spin_us < 0:
            raise ValueError("spin_us must be >= 0")
        self._spin_ns = int(spin_us) * 1000
        self._time_ns = time_ns
        self._sleep = sleep
        self._origin_ns = time_ns()
        self._late = Histogram()

    def now(self) -> int:
        return (self._time_ns() - self._origin_ns) // 1000

    def anchor(self, t_us: int) -> None:
        self._origin_ns = self._time_ns() - int(t_us) * 1000

    def advance_to(self, t_us: int) -> int:
        target_ns = self._origin_ns + t_us * 1000
        time_ns = self._time_ns
        now_ns = time_ns()
        # Sleep in a loop: time.sleep may return early on some platforms and must not make us early.
        while target_ns - now_ns > self._spin_ns:
            self._sleep((target_ns - now_ns - self._spin_ns) / 1e9)
            now_ns = time_ns()
        while now_ns < target_ns:
            now_ns = time_ns()
        late_us = (now_ns - target_ns) // 1000
        self._late.add(late_us)
        return t_us + late_us

    def lateness(self) -> LatenessStats | None:
        s = self._late.summary()
        if s is None:
            return LatenessStats(count=0, mean_us=0.0, p99_us=0, max_us=0)
        return LatenessStats(count=s.count, mean_us=s.mean_us, p99_us=s.p99_us, max_us=s.max_us)
