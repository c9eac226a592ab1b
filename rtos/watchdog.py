"""The independent watchdog: a down-counter that tasks must restart (kick) before it reaches zero.

It is made by :meth:`~rtos.kernel.Kernel.watchdog` and checked by one timer of its own, re-armed lazily, so
a kick costs an assignment rather than a timer operation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from rtos.records import WatchdogReset

if TYPE_CHECKING:  # pragma: no cover
    from rtos.kernel import Kernel

__all__ = ["Watchdog"]


class Watchdog:
    """An independent watchdog: tasks call :meth:`kick`; if ``window_us`` passes without a kick it expires.

    A kick must come *less* than ``window_us`` after the previous one (or after creation): at exactly the
    window the watchdog has already fired, as a hardware down-counter reaching zero would. On expiry the
    kernel records a :class:`~rtos.records.WatchdogReset` and calls ``on_reset(kernel, watchdog)`` (at the
    expiry time, like an interrupt handler; it may restart tasks or stop the kernel), then re-arms from that
    instant. Without a handler the run stops with ``StopReason.WATCHDOG``.
    """

    __slots__ = ("kernel", "name", "window_us", "on_reset", "last_kick_us", "resets", "_timer")

    def __init__(
        self, kernel: Kernel, window_us: int, on_reset: Callable[[Kernel, Watchdog], None] | None, name: str
    ) -> None:
        self.kernel = kernel
        self.name = name
        self.window_us = window_us
        self.on_reset = on_reset
        self.last_kick_us = kernel.now
        self.resets = 0
        self._timer = kernel.call_at(kernel.now + window_us, self._check, name=f"{name}.check")

    def kick(self) -> None:
        """Restart the window from now."""
        self.last_kick_us = self.kernel.now

    def _check(self) -> None:
        k = self.kernel
        now = k.now
        due = self.last_kick_us + self.window_us
        if now < due:
            self._timer = k.call_at(due, self._check, name=f"{self.name}.check")
            return
        self.resets += 1
        record = WatchdogReset(time_us=now, watchdog=self.name, last_kick_us=self.last_kick_us,
                               window_us=self.window_us)
        k._watchdog_expired(self, record)  # recorded and traced; without a handler the run stops there
        if self.on_reset is not None:
            self.on_reset(k, self)  # sees last_kick_us as it was: the handler may want to report it
        # Re-arm from the reset, as a watchdog whose reset restarted the firmware would count again from 0.
        self.last_kick_us = now
        self._timer = k.call_at(now + self.window_us, self._check, name=f"{self.name}.check")
