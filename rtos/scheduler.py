"""The scheduler: how one emulated core runs tasks, moves time on, and handles faults (the kernel's engine).

:class:`Scheduler` is the half of :class:`~rtos.kernel.Kernel` that runs; the kernel adds the API for
building a system (spawning tasks, timers, notifications, objects, statistics). Everything here is a
``Kernel`` method; only :meth:`Scheduler.run`, :meth:`Scheduler.stop` and :meth:`Scheduler.restart` are
public. The scheduler is also the backend of the wait-queue API (:mod:`rtos.waitapi`): the ``_hook_*``
methods.

Rules (FreeRTOS with ``configUSE_PREEMPTION = 0``; priorities ``0..max_priority``, larger is more urgent):

- The highest-priority ready task runs until it blocks, yields, charges time, ends or raises; equal
  priorities take turns in FIFO order (ready lists per priority, a bit mask of the non-empty ones).
- ``yield Charge(us)`` keeps the core for ``us`` of kernel time: no task is dispatched meanwhile, while timer
  callbacks go on firing; when the charge ends the same task continues at once.
- At one instant: every timer due fires (in the order they were scheduled), then a task whose charge just
  ended continues, then the highest-priority ready task is dispatched. Only when nothing can run does time
  move on, to the next timer or timeout (with a ``VirtualClock`` a jump, with a ``WallClock`` a paced wait).
- A wait ends by a wake (the task resumes with the value) or by its timeout (``Timeout`` is thrown into the
  task). Every block and wake bumps the task's token, so a timer-heap entry of an older wait is ignored.
- A raising task is handled as its :class:`~rtos.records.FaultPolicy` says; a raising timer callback stops
  the run. Either way the fault handlers (``Kernel.on_fault``) run at once, at the fault's instant, as a
  HardFault handler does before anything else: a system puts its outputs in their safe state there, whoever
  runs the kernel and whether or not it is run on. Leaving a task (end, fault, restart) takes it out of every structure, gives back its CPU time in
  progress and what it holds (mutexes), and restores its base priority.
- The livelock guard (``KernelConfig.livelock_limit``) stops a run in which tasks keep the core at one instant
  without time ever advancing, either by dispatches or by requests that complete at once.
"""

from __future__ import annotations

import heapq
import collections.abc
import itertools
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from rtos.clock import Clock, VirtualClock
from rtos.errors import ConfigError, RtosError, Timeout
from rtos.records import FaultPolicy, FaultRecord, KernelConfig, RunReport, StopReason, TraceEvent, TraceKind
from rtos.syscalls import BLOCKED, YIELD, Charge, Delay, DelayUntil, Syscall, check_us
from rtos.task import Task, TaskState
from rtos.timer import Timer, callable_name
from rtos.waitapi import WaitQueueAPI
from rtos.waitlist import WaitList

if TYPE_CHECKING:  # pragma: no cover
    from rtos.records import WatchdogReset
    from rtos.watchdog import Watchdog

__all__ = ["Scheduler"]


class _NotifyWait(WaitList):
    """Marker a task waits on for its own notification: there is no shared list to join or leave."""

    __slots__ = ()

    def _add(self, task: Task, payload: Any) -> None:
        pass

    def _leave(self, task: Task) -> None:
        pass


_NOTIFY_WAIT = _NotifyWait()

#: The token of a timer-heap entry made by ``Kernel.post``: its target is ``(fn, args, name)``, not a Timer.
#: Tasks' entries carry their token (>= 0), call_at/call_every's Timers -1.
_POSTED = -2


class Scheduler(WaitQueueAPI):
    """Ready lists, the timer heap, kernel time, the run loop and fault handling of one emulated core."""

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
        # The kernel's records (tasks by name, faults, watchdogs) live here too: fault handling fills them.
        self._tasks: list[Task] = []
        self._names: dict[str, Task] = {}
        self._stop: StopReason | None = None
        self._stop_message = ""
        self._faults: list[FaultRecord] = []
        self._fault_handlers: list[Callable[[FaultRecord], None]] = []
        self._resets: list[WatchdogReset] = []
        self._watchdogs: list[Watchdog] = []
        self._switches = 0
        self._timer_events = 0
        self._skipped_firings = 0  # periodic firings a late clock passed (Timer.rearm), summed over timers
        self._trace: list[TraceEvent] | None = [] if self._config.trace else None
        self._wall_s = 0.0
        self._running = False
        self._immediate_limit = self._config.livelock_limit or sys.maxsize
        self._until = sys.maxsize  # the end of the run in progress (sys.maxsize: none)

    def _start_task(self, task: Task) -> None:
        gen = task._factory(*task._args)
        # The ABC, not types.GeneratorType: a generator compiled by Cython (benchmarks/wheelchair_compiled.py) is one
        if not isinstance(gen, collections.abc.Generator):
            raise ConfigError(f"task {task.name!r}: {task._factory!r} did not return a generator "
                              "(a task function must contain 'yield')")
        task._gen = gen
        task._resume = None
        task._resume_exc = None
        task.wakeups += 1
        self._make_ready(task)

    def _push(self, t: int, target: Any, token: int) -> None:
        heapq.heappush(self._heap, (t, next(self._seq), target, token))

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
            task._wait._leave(task)
        if self._busy_task is task:
            remaining = self._busy_end - self._now
            self._busy_us -= remaining
            task.run_us -= remaining
            self._busy = False
            self._busy_task = None
        if self._cont is task:
            self._cont = None
        task._wait = None
        self._reclaim_held(task)
        self.restore_priority(task)

    # ------------------------------------------------------------- the wait-queue API's hooks (rtos.waitapi)

    # _now and _current (set in __init__ and by the run loop) are the API's attribute hooks.

    def _hook_waiting_on(self, task: Task) -> WaitList | None:
        wait = task._wait
        return None if wait is _NOTIFY_WAIT else wait

    def _hook_wait_notify(self, task: Task, timeout_us: int | None) -> Any:
        # Notifications live in the task (Kernel.notify sets them); a waiting task blocks on the marker list.
        if task._notify_pending:
            value = task._notify_value
            task._notify_value = 0
            task._notify_pending = False
            return value
        if timeout_us == 0:
            raise Timeout(f"task {task.name!r}: no notification pending")
        self._block(task, _NOTIFY_WAIT, timeout_us)
        return BLOCKED

    # _hook_block, _hook_wake and _hook_set_priority are the scheduler's own helpers below, bound under the
    # API's names after them (a wrapper would cost a call on every blocking operation of a sync object).

    # ------------------------------------------------------------------------------- scheduler internals

    def _make_ready(self, task: Task) -> None:
        task.state = TaskState.READY
        p = task.priority
        self._ready[p].append(task)
        self._mask |= 1 << p

    def _block(self, task: Task, waitlist: WaitList | None, timeout_us: int | None) -> None:
        """Block the running ``task`` on ``waitlist`` (``None``: a pure delay) for at most ``timeout_us``.

        The caller already put it on the list (``WaitQueueAPI.block`` does; the notification marker needs none).
        """
        task.state = TaskState.BLOCKED
        task._wait = waitlist
        task._resume = None
        token = task._token = task._token + 1
        if timeout_us is not None:
            heapq.heappush(self._heap, (self._now + timeout_us, next(self._seq), task, token))

    def _wake(self, task: Task, value: Any = None) -> None:
        """End ``task``'s wait successfully with ``value`` (the caller already took it off the wait list)."""
        task._token += 1
        task._wait = None
        task._resume = value
        task.wakeups += 1
        task.state = TaskState.READY  # _make_ready, inline: every wake of a waiting task comes through here
        p = task.priority
        self._ready[p].append(task)
        self._mask |= 1 << p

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

    _hook_block = _block
    _hook_wake = _wake
    _hook_set_priority = _set_priority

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
            waitlist._leave(task)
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
            until = self._now + check_us("for_us", for_us)
        elif until_us is not None:
            until = check_us("until_us", until_us)
        start = self._now
        self._until = sys.maxsize if until is None else until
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
        heappush = heapq.heappush
        seq = self._seq
        step = self._step
        fire = self._fire_timer
        trace = self._trace
        limit = self._config.livelock_limit or sys.maxsize
        spin = 0
        spin_at = self._now  # the instant the dispatches in `spin` were made at (a task's charge moves time too)
        while self._stop is None:
            now = self._now
            if heap and heap[0][0] <= now:
                # Fire everything due. A callback may stop the kernel; the rest then waits for the next run.
                while heap and heap[0][0] <= now:
                    _, _, target, token = heappop(heap)
                    if token == _POSTED:  # Kernel.post: (fn, args, name), fired as a Timer would be
                        self._timer_events += 1
                        if trace is not None:
                            trace.append(TraceEvent(now, TraceKind.TIMER, target[2] or callable_name(target[0]), 0))
                        try:
                            target[0](*target[1])
                        except Exception as exc:  # as _fire_timer: the model's bug stops the run visibly
                            self._callback_fault(target[2] or callable_name(target[0]), exc)
                        if self._stop is not None:
                            break
                    elif token < 0:
                        # _fire_timer's common case inline (a live timer, no trace): one call less per event
                        if target.cancelled:
                            continue
                        if trace is not None:
                            fire(target)
                        else:
                            self._timer_events += 1
                            try:
                                target.fn(*target.args)
                            except Exception as exc:  # as _fire_timer: the model's bug stops the run visibly
                                target.cancelled = True
                                self._callback_fault(target.name, exc)
                            else:
                                if target.period_us and not target.cancelled:
                                    t = target.when_us + target.period_us
                                    if t > now:  # the common case of Timer.rearm, inline
                                        target.when_us = t
                                    else:
                                        self._skipped_firings += target.rearm(now)
                                        t = target.when_us
                                    heappush(heap, (t, next(seq), target, -1))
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
                if now != spin_at:
                    spin_at = now
                    spin = 0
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
            elif until is None:
                self._request_stop(StopReason.NO_WORK, self._no_work_message())
                break
            else:
                if until > now:
                    self._now = advance(until)
                self._stop = StopReason.UNTIL
                break

    def _fire_timer(self, timer: Timer) -> None:
        # The run loop carries the common case of this out inline; keep the two the same.
        if timer.cancelled:
            return
        self._timer_events += 1
        if self._trace is not None:
            self._trace.append(TraceEvent(self._now, TraceKind.TIMER, timer.name, 0))
        try:
            timer.fn(*timer.args)
        except Exception as exc:  # a hardware model's bug must stop the run visibly, never kill it silently
            timer.cancelled = True
            self._callback_fault(timer.name, exc)
            return
        if timer.period_us and not timer.cancelled:
            # Drift-free: the n-th firing is due at start + n * period whatever the lateness of earlier ones;
            # firings a late clock already passed are skipped (Timer.rearm), not replayed at one instant.
            self._skipped_firings += timer.rearm(self._now)
            self._push(timer.when_us, timer, -1)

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
                # _make_ready, copied inline: task switching is this branch, and calling it costs about 5 % of
                # the switch rate (``python benchmarks/rtos.py --fast-path --switches 100000 --repeats 25``,
                # 10 tasks: 1.45 M inline vs 1.36 M through the helper dispatches per CPU second, ratio 0.94).
                # DelayUntil had such a copy too; with the helpers instead a DelayUntil-only run and the
                # firmware-like set's real-time factor moved by less than the 2-4 % between identical runs.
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
                    heap = self._heap
                    if (not heap or heap[0][0] > end) and end <= self._until and self._stop is None:
                        # The charge fast path: no timer falls due before the charge ends (one due exactly at
                        # its end must still fire first), so nothing can happen meanwhile and the loop would
                        # only jump to `end` and hand the CPU straight back to this task. Do that here, without
                        # a heap entry: same time, same statistics, same order of events.
                        now = self._now = self._clock.advance_to(end)
                        if heap and heap[0][0] <= now:
                            # A wall clock woke late, past a timer: the timers due fire first, as they would.
                            task.state = TaskState.RUNNING
                            self._cont = task
                            break
                        value = None
                        immediate = 0
                        continue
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
                    self._block(task, None, t - now)
                    task._resume = 0
                    break
                # Missed (or exactly now): do not block, but pass through the scheduler at this job boundary.
                task._resume = now - t
                self._make_ready(task)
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
        record = FaultRecord(
            time_us=self._now, source=task.name, exception=type(exc).__name__, message=str(exc),
            traceback="".join(traceback.format_exception(exc)), action=policy,
        )
        self._faults.append(record)
        task.faults += 1
        if self._trace is not None:
            self._trace.append(TraceEvent(self._now, TraceKind.FAULT, task.name, task.faults))
        if policy is FaultPolicy.RESTART:
            task._gen = None  # the generator finished by raising; there is nothing to close
            self.restart(task)
            self._handle_fault(record)
            return
        self._detach(task)
        task.state = TaskState.FAULTED
        task._gen = None
        if policy is FaultPolicy.STOP_KERNEL:
            self._request_stop(StopReason.FAULT, record.what)
        self._handle_fault(record)

    def _callback_fault(self, name: str, exc: Exception) -> None:
        record = FaultRecord(
            time_us=self._now, source=f"timer:{name}", exception=type(exc).__name__, message=str(exc),
            traceback="".join(traceback.format_exception(exc)), action=FaultPolicy.STOP_KERNEL,
        )
        self._faults.append(record)
        if self._trace is not None:
            self._trace.append(TraceEvent(self._now, TraceKind.FAULT, f"timer:{name}", 0))
        self._request_stop(StopReason.FAULT, record.what)
        self._handle_fault(record)

    def _handle_fault(self, record: FaultRecord) -> None:
        """Run the fault handlers on ``record`` (at the fault's instant). A handler that raises is itself
        recorded (source ``fault-handler:<name>``) and stops the run; it is not handed to the handlers again."""
        for handler in tuple(self._fault_handlers):
            try:
                handler(record)
            except Exception as exc:  # noqa: BLE001 - a broken handler must not hide the fault it handles
                name = callable_name(handler)
                self._faults.append(FaultRecord(
                    time_us=self._now, source=f"fault-handler:{name}", exception=type(exc).__name__,
                    message=str(exc), traceback="".join(traceback.format_exception(exc)),
                    action=FaultPolicy.STOP_KERNEL,
                ))
                self._request_stop(StopReason.FAULT, f"fault handler {name!r} raised {type(exc).__name__}: {exc}")
