"""Wait lists: the tasks blocked on one object, in the order they will be served.

A :class:`WaitList` is what a task blocks *on* through the wait-queue API (:class:`rtos.waitapi.WaitQueueAPI`): a
queue has one for its getters and one for its putters, a semaphore, a mutex and an event-flag group one
each. Every waiter carries the *payload* it blocked with (the item a putter wants to append, the bits an
event-flags waiter wants), handed back when the wait ends.

Service order is the FreeRTOS event-list order: the waiter with the highest *effective* priority (the one
mutex priority inheritance may have raised) first, FIFO among equal priorities. The order is decided when
a waiter is taken, not when it is added, so a waiter whose priority changed while it waited is served at
its new priority.

Who may change a list:

- the API only: :meth:`WaitQueueAPI.block` adds the running task, :meth:`WaitQueueAPI.wake` takes a waiter out
  and makes it ready;
- the kernel, when a wait ends without a wake (its timeout expired, the task was restarted): it calls
  :meth:`_leave`, which takes the task out and then calls the :meth:`abandoned` hook.

Synchronisation objects read a list (``len``, iteration, :meth:`in_service_order`, :meth:`payload`) and may
override :meth:`abandoned` (a mutex lowers its owner's inherited priority there).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from rtos.errors import RtosError

if TYPE_CHECKING:  # pragma: no cover
    from rtos.task import Task

__all__ = ["WaitList"]


class WaitList:
    """Tasks blocked on one object, each with its payload; highest priority served first, FIFO among equals."""

    __slots__ = ("_tasks", "_payloads")

    def __init__(self) -> None:
        # Two parallel lists in arrival order (index i of one belongs to index i of the other): a waiter is
        # taken by index, so finding the best one is a single scan and no per-waiter record is allocated.
        self._tasks: list[Task] = []
        self._payloads: list[Any] = []

    def __len__(self) -> int:
        return len(self._tasks)

    def __iter__(self) -> Iterator[Task]:
        """The waiters in arrival order (cheap: no sorting)."""
        return iter(self._tasks)

    def __contains__(self, task: object) -> bool:
        return any(t is task for t in self._tasks)

    def in_service_order(self) -> list[Task]:
        """The waiters in the order they would be served (a stable sort keeps FIFO among equal priorities)."""
        return sorted(self._tasks, key=lambda t: -t.priority)

    def payload(self, task: Task) -> Any:
        """What ``task`` blocked with (``RtosError`` if it does not wait here)."""
        return self._payloads[self._index(task)]

    def abandoned(self, task: Task) -> None:
        """Hook: ``task`` left the list without being woken (timeout, restart). The default does nothing."""

    # ------------------------------------------------------------ changed by the wait-queue API and the kernel

    def _add(self, task: Task, payload: Any) -> None:
        self._tasks.append(task)
        self._payloads.append(payload)

    def _take(self, task: Task | None = None) -> tuple[Task, Any]:
        """Take out ``task``, or the waiter served first when ``task`` is ``None``; return it and its payload."""
        tasks = self._tasks
        if task is None:
            if len(tasks) == 1:  # the common case (one RX task on its queue): nothing to choose between
                return tasks.pop(), self._payloads.pop()
            if not tasks:
                raise RtosError("no task waits on this list")
            i = 0
            best_p = tasks[0].priority
            for j in range(1, len(tasks)):
                if tasks[j].priority > best_p:
                    i, best_p = j, tasks[j].priority
        else:
            i = self._index(task)
        return tasks.pop(i), self._payloads.pop(i)

    def _leave(self, task: Task) -> None:
        """``task``'s wait ended otherwise (timeout, restart): take it out, then tell :meth:`abandoned`."""
        self._take(task)
        self.abandoned(task)

    def _index(self, task: Task) -> int:
        for i, t in enumerate(self._tasks):
            if t is task:
                return i
        raise RtosError(f"task {task.name!r} does not wait on this list")

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {[t.name for t in self._tasks]}>"
