"""The wait-queue API: everything a synchronisation object may ask of the scheduler, and nothing more.

Queues, semaphores, mutexes and event flags (:mod:`rtos.sync`), the notification wait
(:class:`rtos.syscalls.WaitNotify`), and any object written like them, reach the scheduler only through this
class and the :class:`~rtos.waitlist.WaitList`\\ s they own: block the running task on a wait queue, wake a
waiter, raise and restore a priority, record a held resource. (In FreeRTOS the *port* is the CPU layer; this
is the other side, what the kernel's event lists offer the objects built on them.) The model is python-can's
``BusABC``: the base class below owns the public methods and the invariants they keep; a *backend* (here the
scheduler of :class:`rtos.kernel.Kernel`, the only one) subclasses it and provides the named hooks below,
which do only the scheduler's part and may assume their arguments were checked.

Public methods (called by synchronisation objects; times are integer microseconds of kernel time):

===============================================  ============================================================
``now``                                          kernel time of the work in progress (property)
``current``                                      the task whose code runs, or ``None`` in a timer callback
                                                 (interrupt context) or outside a run (property)
``block(task, waitlist, timeout_us, payload)``   block the running ``task`` on ``waitlist`` with ``payload``
                                                 for at most ``timeout_us`` (``None``: for ever); returns the
                                                 value a request's ``_apply`` must return (``BLOCKED``)
``wake(waitlist, value, task=None)``             end the wait of ``task`` (default: the waiter served first)
                                                 successfully: it resumes with ``value``; returns the woken
                                                 task and the payload it blocked with
``wait_notify(task, timeout_us)``                the running ``task``'s pending notification value (cleared),
                                                 or block it until ``Kernel.notify`` sends one; ``Timeout``
                                                 at once when ``timeout_us`` is 0 and none is pending
``waiting_on(task)``                             the wait list ``task`` is blocked on, or ``None``
``set_effective_priority(task, priority)``       run ``task`` at ``priority`` (>= its base priority) while
                                                 it owns a mutex a more urgent task waits for
``restore_priority(task)``                       back to its base priority
``hold(task, resource)`` / ``drop(...)``         ``task`` now owns / no longer owns ``resource``: a task that
``held(task)``                                   ends, faults or is restarted gives back what it holds (the
                                                 kernel calls ``resource.reclaim(task)``)
===============================================  ============================================================

Invariants the base class keeps (violations raise :class:`~rtos.errors.RtosError`, or
:class:`~rtos.errors.ConfigError` for a bad timeout): only the running task blocks, on a real wait list (or
for its own notification), with a timeout ``None`` or ``>= 0``; only a task that is on the given wait list is
woken from it, and it leaves the list before it becomes ready; an effective priority is never below the base
priority; a resource is held at most once and dropped only by its holder. How a wait ends decides what the
task sees: a wake resumes it with the value, an expired timeout throws :class:`~rtos.errors.Timeout` into it
(the backend takes it off the list and calls :meth:`WaitList.abandoned`), and a restart abandons the wait the
same way. All of these are safe from timer callbacks except ``block`` and ``wait_notify``, which need a
running task.

Hooks a backend provides (each used only by the public method of the same purpose):

- the attributes ``_now`` (kernel time, an int) and ``_current`` (the running task or ``None``): fields
  rather than methods, because reading the time is the commonest request and should cost no call beyond
  the property's own;
- ``_hook_block(task, waitlist, timeout_us)``: ``task`` (running, already added to ``waitlist``) gives up
  the CPU as blocked; arm its timeout;
- ``_hook_wake(task, value)``: ``task`` (already off its wait list) becomes ready and will resume with
  ``value``; cancel its timeout;
- ``_hook_wait_notify(task, timeout_us) -> value or BLOCKED``: the notification wait of the running ``task``
  (notifications live in the task and are sent by the backend's ``notify``);
- ``_hook_waiting_on(task) -> WaitList | None``;
- ``_hook_set_priority(task, priority)``: move ``task`` to ``priority`` (it differs from the current one).

A backend calls :meth:`_reclaim_held` when a task leaves for good or restarts.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from operator import attrgetter
from typing import TYPE_CHECKING, Any, Protocol

from rtos.errors import ConfigError, RtosError
from rtos.syscalls import BLOCKED
from rtos.task import TaskState
from rtos.waitlist import WaitList

if TYPE_CHECKING:  # pragma: no cover
    from rtos.task import Task

__all__ = ["WaitQueueAPI", "Holdable"]


class Holdable(Protocol):
    """Something a task owns (a mutex) that must be given back if the task ends, faults or is restarted."""

    def reclaim(self, holder: Task) -> None:
        """Called by the kernel: ``holder`` is gone or restarting; release the resource on its behalf."""


class WaitQueueAPI(ABC):
    """What a synchronisation object may ask of the scheduler: see the module docstring for the contract."""

    __slots__ = ()

    # ---------------------------------------------------------------------------------- public methods

    # The backend's attribute hooks (see the module docstring).
    _now: int
    _current: Task | None

    # Read-only properties whose getter is a C-level attrgetter: the hardware models read the time several
    # times per event (7 reads a CAN frame in the wheelchair), and this reads it without a Python frame.
    now = property(attrgetter("_now"), doc="Kernel time in microseconds: the instant the current work (task "
                   "step or callback) takes place.")
    current = property(attrgetter("_current"), doc="The task whose code is executing, or ``None`` (in a timer "
                       "callback or outside ``run``).")

    def block(self, task: Task, waitlist: WaitList, timeout_us: int | None = None, payload: Any = None) -> Any:
        """Block the running ``task`` on ``waitlist`` with ``payload`` for at most ``timeout_us``; return BLOCKED.

        A request's ``_apply`` returns the result at once. The task resumes later with the value of the
        :meth:`wake` that ends its wait, or has :class:`~rtos.errors.Timeout` thrown into it.
        """
        if task is not self._current or task.state is not TaskState.RUNNING:
            raise RtosError(f"task {task.name!r} is not the running task: only the running task can block")
        if not isinstance(waitlist, WaitList):
            raise RtosError(f"a task blocks on a WaitList, not on {waitlist!r}")
        if timeout_us is not None:  # None (wait for ever) is the common case: no call for it
            _check_timeout(timeout_us)
        waitlist._add(task, payload)
        self._hook_block(task, waitlist, timeout_us)
        return BLOCKED

    def wake(self, waitlist: WaitList, value: Any = None, task: Task | None = None) -> tuple[Task, Any]:
        """End a wait on ``waitlist`` successfully: ``task`` (default: the waiter served first) resumes with
        ``value``. Returns the woken task and its payload (``RtosError`` if the list is empty or ``task`` does
        not wait on it)."""
        woken, payload = waitlist._take(task)
        self._hook_wake(woken, value)
        return woken, payload

    def wait_notify(self, task: Task, timeout_us: int | None = None) -> Any:
        """The running ``task``'s pending notification value (which the wait resets to 0), or BLOCKED after
        blocking it until a notification comes (it resumes with the value) or ``timeout_us`` runs out
        (:class:`~rtos.errors.Timeout` is thrown into it). With nothing pending and ``timeout_us`` 0,
        ``Timeout`` is raised at once (a poll)."""
        if task is not self._current or task.state is not TaskState.RUNNING:
            raise RtosError(f"task {task.name!r} is not the running task: only the running task can wait")
        _check_timeout(timeout_us)
        return self._hook_wait_notify(task, timeout_us)

    def waiting_on(self, task: Task) -> WaitList | None:
        """The wait list ``task`` is blocked on; ``None`` if it is not blocked on one (ready, delayed...)."""
        return self._hook_waiting_on(task)

    def set_effective_priority(self, task: Task, priority: int) -> None:
        """Run ``task`` at ``priority`` from now on (priority inheritance); never below its base priority."""
        if isinstance(priority, bool) or not isinstance(priority, int) or priority < task.base_priority:
            raise RtosError(f"effective priority {priority!r} of task {task.name!r} is below its base priority "
                            f"{task.base_priority}")
        if priority != task.priority:
            self._hook_set_priority(task, priority)

    def restore_priority(self, task: Task) -> None:
        """Run ``task`` at its base priority again."""
        if task.priority != task.base_priority:
            self._hook_set_priority(task, task.base_priority)

    def hold(self, task: Task, resource: Holdable) -> None:
        """``task`` now owns ``resource``; if the task ends, faults or restarts, ``resource.reclaim(task)`` runs."""
        if any(r is resource for r in task._held):
            raise RtosError(f"task {task.name!r} already holds {resource!r}")
        task._held.append(resource)

    def drop(self, task: Task, resource: Holdable) -> None:
        """``task`` gave ``resource`` back (``RtosError`` if it did not hold it)."""
        for i, r in enumerate(task._held):
            if r is resource:
                del task._held[i]
                return
        raise RtosError(f"task {task.name!r} does not hold {resource!r}")

    def held(self, task: Task) -> tuple[Holdable, ...]:
        """What ``task`` owns, oldest first."""
        return tuple(task._held)

    # ------------------------------------------------------------------------------- for the backend

    def _reclaim_held(self, task: Task) -> None:
        """Give back everything ``task`` holds (newest last, as acquired); whatever a resource's ``reclaim``
        did not drop is dropped here, so the task holds nothing afterwards."""
        for resource in list(task._held):
            resource.reclaim(task)
        task._held.clear()

    # ---------------------------------------------------------------------------------------- hooks

    @abstractmethod
    def _hook_block(self, task: Task, waitlist: WaitList, timeout_us: int | None) -> None: ...

    @abstractmethod
    def _hook_wake(self, task: Task, value: Any) -> None: ...

    @abstractmethod
    def _hook_wait_notify(self, task: Task, timeout_us: int | None) -> Any: ...

    @abstractmethod
    def _hook_waiting_on(self, task: Task) -> WaitList | None: ...

    @abstractmethod
    def _hook_set_priority(self, task: Task, priority: int) -> None: ...


def _check_timeout(timeout_us: int | None) -> None:
    """A wait's timeout is ``None`` or an int >= 0 (``ConfigError`` naming the value otherwise)."""
    if timeout_us is not None and (type(timeout_us) is not int or timeout_us < 0):
        if isinstance(timeout_us, bool) or not isinstance(timeout_us, int) or timeout_us < 0:
            raise ConfigError(f"timeout_us must be an int >= 0 or None, got {timeout_us!r}")
