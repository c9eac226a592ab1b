"""Synchronisation objects: bounded queues, counting semaphores, mutexes and event flags.

Each object belongs to one kernel (create it with ``kernel.queue(...)`` and friends or the constructor).
Blocking operations return a system call the task must ``yield``::

    item = yield q.get(timeout_us=2_000)    # Timeout is raised in the task if nothing came within 2 ms
    yield q.put(item)                       # waits while the queue is full
    yield sem.take()
    yield mtx.lock(); ...; mtx.unlock()
    bits = yield flags.wait(0b101, WaitMode.ALL)

Forgetting the ``yield`` builds the request and throws it away: nothing happens. Non-blocking operations are
plain calls, safe from timer callbacks (interrupt context) as well as tasks: ``q.put_nowait``,
``q.get_nowait``, ``sem.give``, ``flags.set`` / ``flags.clear``. ``mtx.unlock`` needs the owning task.

Waiting tasks are served highest priority first and FIFO among equal priorities (as FreeRTOS orders its
event lists). A timeout of ``None`` waits forever, ``0`` only polls (raising ``Timeout`` at once when the
operation cannot complete), and a positive timeout raises :class:`~rtos.errors.Timeout` in the task if the
operation has not completed that many microseconds later.

The objects touch the kernel only through its wait-queue API, :class:`rtos.waitapi.WaitQueueAPI` (block
the running task on a :class:`~rtos.waitlist.WaitList`, wake a waiter with a value, read ``now`` and
``current``, change and restore a task's effective priority, record what a task holds), so this module
imports nothing of the kernel itself; the kernel imports it to offer ``kernel.queue(...)`` and friends.
"""

from __future__ import annotations

from collections import deque
from enum import Enum
from typing import TYPE_CHECKING, Any, Generic, TypeVar, cast

from rtos.errors import ConfigError, MutexError, QueueEmpty, QueueFull, Timeout
from rtos.syscalls import Syscall, check_us
from rtos.waitlist import WaitList

if TYPE_CHECKING:  # pragma: no cover
    from rtos.waitapi import WaitQueueAPI
    from rtos.task import Task

__all__ = ["Queue", "Semaphore", "Mutex", "EventFlags", "WaitMode"]

T = TypeVar("T")


def _timeout(value: int | None) -> int | None:
    if value is None:
        return None
    value = check_us("timeout_us", value)
    if value < 0:
        raise ConfigError("timeout_us must be >= 0 or None")
    return value


class Queue(Generic[T]):
    """A bounded FIFO queue of at most ``capacity`` items (``xQueueCreate``).

    ``high_water`` is the most items it ever held; ``rejected`` counts ``put_nowait`` calls that found it
    full (an interrupt handler losing data is worth knowing about).
    """

    def __init__(self, kernel: WaitQueueAPI, capacity: int, name: str = "queue") -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ConfigError(f"capacity must be an int >= 1, got {capacity!r}")
        self.kernel = kernel
        self.name = name
        self.capacity = capacity
        self.high_water = 0
        self.rejected = 0
        self._items: deque[T] = deque()
        self._getters = WaitList()
        self._putters = WaitList()

    def __len__(self) -> int:
        return len(self._items)

    def empty(self) -> bool:
        return not self._items

    def full(self) -> bool:
        return len(self._items) >= self.capacity

    def get(self, timeout_us: int | None = None) -> Syscall:
        """Request: take the oldest item, waiting while the queue is empty; the task resumes with the item."""
        return _QueueGet(self, _timeout(timeout_us))

    def put(self, item: T, timeout_us: int | None = None) -> Syscall:
        """Request: append ``item``, waiting while the queue is full; the task resumes with ``None``."""
        return _QueuePut(self, item, _timeout(timeout_us))

    def get_nowait(self) -> T:
        """Take the oldest item now or raise :class:`~rtos.errors.QueueEmpty`."""
        ok, item = self._take()
        if not ok:
            raise QueueEmpty(f"queue {self.name!r} is empty")
        return cast(T, item)

    def put_nowait(self, item: T) -> None:
        """Append ``item`` now (handing it straight to a waiting task if there is one) or raise QueueFull."""
        if not self._offer(item):
            self.rejected += 1
            raise QueueFull(f"queue {self.name!r} is full ({self.capacity} items)")

    def _offer(self, item: T) -> bool:
        if self._getters:
            self.kernel.wake(self._getters, item)
            return True
        items = self._items
        if len(items) < self.capacity:
            items.append(item)
            if len(items) > self.high_water:
                self.high_water = len(items)
            return True
        return False

    def _take(self) -> tuple[bool, Any]:
        items = self._items
        if not items:
            return False, None
        item = items.popleft()
        if self._putters:
            _, waiting_item = self.kernel.wake(self._putters, None)
            items.append(waiting_item)
        return True, item

    def __repr__(self) -> str:
        return f"<Queue {self.name} {len(self._items)}/{self.capacity}>"


class _QueueGet(Syscall):
    __slots__ = ("queue", "timeout_us")

    def __init__(self, queue: Queue[Any], timeout_us: int | None) -> None:
        self.queue = queue
        self.timeout_us = timeout_us

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        q = self.queue
        if q._items:  # _take's case of a non-empty queue, without the (ok, item) pair
            return q._take()[1]
        if self.timeout_us == 0:
            raise Timeout(f"queue {q.name!r} is empty")
        return kernel.block(task, q._getters, self.timeout_us)


class _QueuePut(Syscall):
    __slots__ = ("queue", "item", "timeout_us")

    def __init__(self, queue: Queue[Any], item: Any, timeout_us: int | None) -> None:
        self.queue = queue
        self.item = item
        self.timeout_us = timeout_us

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        q = self.queue
        if q._offer(self.item):
            return None
        if self.timeout_us == 0:
            raise Timeout(f"queue {q.name!r} is full")
        return kernel.block(task, q._putters, self.timeout_us, payload=self.item)


class Semaphore:
    """A counting semaphore holding ``0..max_count`` tokens; ``max_count=1`` is a binary semaphore."""

    def __init__(self, kernel: WaitQueueAPI, initial: int = 0, max_count: int = 1, name: str = "semaphore") -> None:
        if not (isinstance(max_count, int) and isinstance(initial, int)) or max_count < 1 \
                or not 0 <= initial <= max_count:
            raise ConfigError("need max_count >= 1 and 0 <= initial <= max_count")
        self.kernel = kernel
        self.name = name
        self.max_count = max_count
        self._count = initial
        self._waiters = WaitList()

    @property
    def count(self) -> int:
        return self._count

    def take(self, timeout_us: int | None = None) -> Syscall:
        """Request: take a token, waiting while there is none; the task resumes with ``None``."""
        return _SemTake(self, _timeout(timeout_us))

    def give(self) -> bool:
        """Return a token (or hand it to the best waiting task). False if the count was already at max."""
        if self._waiters:
            self.kernel.wake(self._waiters, None)
            return True
        if self._count < self.max_count:
            self._count += 1
            return True
        return False


class _SemTake(Syscall):
    __slots__ = ("sem", "timeout_us")

    def __init__(self, sem: Semaphore, timeout_us: int | None) -> None:
        self.sem = sem
        self.timeout_us = timeout_us

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        s = self.sem
        if s._count > 0:
            s._count -= 1
            return None
        if self.timeout_us == 0:
            raise Timeout(f"semaphore {s.name!r} has no token")
        return kernel.block(task, s._waiters, self.timeout_us)


class _MutexWaitList(WaitList):
    """The waiters of one mutex; leaving it (timeout, restart) may lower the owner's inherited priority."""

    __slots__ = ("mutex",)

    def __init__(self, mutex: Mutex) -> None:
        super().__init__()
        self.mutex = mutex

    def abandoned(self, task: Task) -> None:
        self.mutex._update_owner_priority()


def _effective_priority(sched: WaitQueueAPI, task: Task) -> int:
    """Base priority raised to the highest priority of any task waiting for a mutex ``task`` holds."""
    p = task.base_priority
    for m in sched.held(task):
        if isinstance(m, Mutex):
            for w in m._waiters:
                if w.priority > p:
                    p = w.priority
    return p


class Mutex:
    """A non-recursive mutex with priority inheritance.

    While a higher-priority task waits for the mutex, the owner runs at that priority (transitively, when
    the owner itself waits for another mutex), so a medium-priority task cannot keep the owner, and through
    it the waiter, off the CPU. A task that ends or faults while holding a mutex releases it.
    """

    def __init__(self, kernel: WaitQueueAPI, name: str = "mutex") -> None:
        self.kernel = kernel
        self.name = name
        self.owner: Task | None = None
        self._waiters = _MutexWaitList(self)

    def lock(self, timeout_us: int | None = None) -> Syscall:
        """Request: take ownership, waiting while another task owns it (``MutexError`` if the caller does)."""
        return _MutexLock(self, _timeout(timeout_us))

    def unlock(self) -> None:
        """Release ownership; only the owning task may call this (else :class:`~rtos.errors.MutexError`)."""
        task = self.kernel.current
        if self.owner is None or task is not self.owner:
            who = "no task" if task is None else f"task {task.name!r}"
            raise MutexError(f"{who} does not own mutex {self.name!r}")
        self._release(task)

    def reclaim(self, holder: Task) -> None:
        """Called by the kernel when ``holder`` ends, faults or restarts while owning this mutex: release it."""
        self._release(holder)

    def _release(self, owner: Task) -> None:
        sched = self.kernel
        sched.drop(owner, self)
        self.owner = None
        if self._waiters:
            nxt, _ = sched.wake(self._waiters, None)
            self.owner = nxt
            sched.hold(nxt, self)
            sched.set_effective_priority(nxt, _effective_priority(sched, nxt))
        sched.set_effective_priority(owner, _effective_priority(sched, owner))

    def _update_owner_priority(self) -> None:
        # Walk the chain owner -> mutex it waits for -> that mutex's owner ... while priorities change. A
        # task met twice means a cycle, i.e. a deadlock: its tasks cannot run until a timeout or a restart
        # breaks it (which walks the chain again from there), so the walk stops there.
        sched = self.kernel
        owner = self.owner
        seen: set[Task] = set()
        while owner is not None and owner not in seen:
            seen.add(owner)
            p = _effective_priority(sched, owner)
            if p == owner.priority:
                return
            sched.set_effective_priority(owner, p)
            wait = sched.waiting_on(owner)
            owner = wait.mutex.owner if isinstance(wait, _MutexWaitList) else None


class _MutexLock(Syscall):
    __slots__ = ("mutex", "timeout_us")

    def __init__(self, mutex: Mutex, timeout_us: int | None) -> None:
        self.mutex = mutex
        self.timeout_us = timeout_us

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        m = self.mutex
        if m.owner is None:
            m.owner = task
            kernel.hold(task, m)
            return None
        if m.owner is task:
            raise MutexError(f"task {task.name!r} already owns mutex {m.name!r}")
        if self.timeout_us == 0:
            raise Timeout(f"mutex {m.name!r} is owned by {m.owner.name!r}")
        blocked = kernel.block(task, m._waiters, self.timeout_us)
        m._update_owner_priority()
        return blocked


class WaitMode(Enum):
    """Whether :meth:`EventFlags.wait` needs any or all of the requested bits."""

    ANY = "any"
    ALL = "all"


class EventFlags:
    """A group of event bits (``xEventGroup``): tasks wait for any or all of a set of bits.

    ``set`` wakes every waiter it satisfies (in priority order); the bits those waiters asked to clear are
    cleared only after all waiters were examined, so one ``set`` can release several tasks.
    """

    def __init__(self, kernel: WaitQueueAPI, name: str = "flags") -> None:
        self.kernel = kernel
        self.name = name
        self._bits = 0
        self._waiters = WaitList()

    @property
    def bits(self) -> int:
        return self._bits

    def wait(
        self, bits: int, mode: WaitMode = WaitMode.ANY, clear: bool = True, timeout_us: int | None = None
    ) -> Syscall:
        """Request: wait until any/all of ``bits`` are set; resumes with the flags as they were then.

        With ``clear`` the requested bits are cleared when the wait is satisfied.
        """
        if bits <= 0:
            raise ConfigError("wait for at least one bit")
        return _FlagsWait(self, bits, mode, clear, _timeout(timeout_us))

    def set(self, bits: int) -> None:
        """Set ``bits`` and wake the waiters that are now satisfied."""
        self._bits |= bits
        if not self._waiters:
            return
        to_clear = 0
        value = self._bits
        for task in self._waiters.in_service_order():
            want, mode, clear = self._waiters.payload(task)
            if _satisfied(value, want, mode):
                if clear:
                    to_clear |= want
                self.kernel.wake(self._waiters, value, task)
        self._bits &= ~to_clear

    def clear(self, bits: int) -> None:
        """Clear ``bits``."""
        self._bits &= ~bits


def _satisfied(value: int, want: int, mode: WaitMode) -> bool:
    return (value & want) == want if mode is WaitMode.ALL else bool(value & want)


class _FlagsWait(Syscall):
    __slots__ = ("flags", "want", "mode", "clear", "timeout_us")

    def __init__(self, flags: EventFlags, want: int, mode: WaitMode, clear: bool, timeout_us: int | None) -> None:
        self.flags = flags
        self.want = want
        self.mode = mode
        self.clear = clear
        self.timeout_us = timeout_us

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        f = self.flags
        value = f._bits
        if _satisfied(value, self.want, self.mode):
            if self.clear:
                f._bits &= ~self.want
            return value
        if self.timeout_us == 0:
            raise Timeout(f"event flags {f.name!r}: {self.want:#x} not set")
        return kernel.block(task, f._waiters, self.timeout_us, payload=(self.want, self.mode, self.clear))
