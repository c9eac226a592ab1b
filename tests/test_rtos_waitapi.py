"""The wait-queue API (rtos.waitapi): its invariants, a synchronisation object written against it alone, the
sync objects and the notification wait on a backend that is not the kernel, and transitive priority inheritance
through it."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from rtos import (
    ConfigError,
    Delay,
    FaultPolicy,
    Kernel,
    KernelConfig,
    WaitQueueAPI,
    Mutex,
    Queue,
    RtosError,
    Syscall,
    Task,
    TaskState,
    Timeout,
    VirtualClock,
    WaitList,
    WaitNotify,
)
from rtos.syscalls import BLOCKED


def kernel() -> Kernel:
    return Kernel(VirtualClock(), KernelConfig(fault_policy=FaultPolicy.KILL_TASK))


def idle() -> Iterator[Any]:
    yield Delay(1_000)


# ------------------------------------------------------------------------------------------- invariants


def test_only_the_running_task_can_block() -> None:
    k = kernel()
    t = k.spawn("t", 1, idle)
    with pytest.raises(RtosError, match="not the running task"):
        k.block(t, WaitList())  # outside a run nobody is running
    assert t.state is TaskState.READY


class _Request(Syscall):
    """A request that calls the API with whatever arguments a test gives it."""

    __slots__ = ("waitlist", "timeout_us")

    def __init__(self, waitlist: Any, timeout_us: Any) -> None:
        self.waitlist = waitlist
        self.timeout_us = timeout_us

    def _apply(self, kernel: WaitQueueAPI, task: Task) -> Any:
        return kernel.block(task, self.waitlist, self.timeout_us)


@pytest.mark.parametrize(("waitlist", "timeout", "error"), [
    ("a list", None, RtosError),
    (WaitList(), -1, ConfigError),
    (WaitList(), 1.5, ConfigError),
    (WaitList(), True, ConfigError),
])
def test_block_refuses_a_bad_wait_list_or_timeout(waitlist: Any, timeout: Any, error: type[Exception]) -> None:
    k = kernel()
    caught: list[type[BaseException]] = []

    def task() -> Iterator[Any]:
        try:
            yield _Request(waitlist, timeout)
        except RtosError as e:
            caught.append(type(e))

    k.spawn("t", 1, task)
    assert k.run().ok
    assert caught == [error]


def test_wake_needs_a_waiter_on_that_list() -> None:
    k = kernel()
    t = k.spawn("t", 1, idle)
    with pytest.raises(RtosError, match="no task waits"):
        k.wake(WaitList(), 1)
    with pytest.raises(RtosError, match="does not wait on this list"):
        k.wake(WaitList(), 1, task=t)


def test_priority_and_holding_invariants() -> None:
    k = kernel()
    t = k.spawn("t", 3, idle)
    with pytest.raises(RtosError, match="below its base priority"):
        k.set_effective_priority(t, 2)
    k.set_effective_priority(t, 7)
    assert (t.priority, t.base_priority) == (7, 3)
    k.restore_priority(t)
    assert t.priority == 3
    m = k.mutex()
    k.hold(t, m)
    with pytest.raises(RtosError, match="already holds"):
        k.hold(t, m)
    assert k.held(t) == (m,)
    k.drop(t, m)
    with pytest.raises(RtosError, match="does not hold"):
        k.drop(t, m)
    assert k.held(t) == ()


# -------------------------------------------------------------------- an object written against the API


class _GateList(WaitList):
    __slots__ = ("left",)

    def __init__(self) -> None:
        super().__init__()
        self.left: list[str] = []

    def abandoned(self, task: Task) -> None:
        self.left.append(task.name)


class Gate:
    """Tasks wait until the gate opens; ``open(value)`` releases every waiter, highest priority first."""

    def __init__(self, api: WaitQueueAPI) -> None:
        self.api = api
        self.waiters = _GateList()

    def wait(self, timeout_us: int | None = None) -> Syscall:
        return _Request(self.waiters, timeout_us)

    def open(self, value: int) -> list[str]:
        order = []
        while self.waiters:
            task, _ = self.api.wake(self.waiters, value)
            order.append(task.name)
        return order


def test_an_object_built_on_the_api_alone_blocks_wakes_and_times_out() -> None:
    k = kernel()
    gate = Gate(k)
    got: list[tuple[str, Any, int]] = []

    def waiter(name: str, timeout: int | None) -> Iterator[Any]:
        try:
            got.append((name, (yield gate.wait(timeout)), k.now))
        except Timeout:
            got.append((name, "timeout", k.now))

    for name, prio, timeout in [("a", 1, None), ("b", 3, None), ("c", 2, 50), ("d", 3, None)]:
        k.spawn(name, prio, waiter, name, timeout)
    opened: list[list[str]] = []
    k.call_at(100, lambda: opened.append(gate.open(42)))
    assert k.run().ok
    assert opened == [["b", "d", "a"]]  # priority order, FIFO among equals; c had left
    assert gate.waiters.left == ["c"]
    assert got == [("c", "timeout", 50), ("b", 42, 100), ("d", 42, 100), ("a", 42, 100)]


# ------------------------------------------------------------------ the sync objects on another backend


class RecordingBackend(WaitQueueAPI):
    """A backend that is not the kernel: it keeps a log of the hooks the base class calls."""

    def __init__(self) -> None:
        self._now = 0
        self._current: Task | None = None
        self.log: list[tuple[Any, ...]] = []
        self.pending: list[int] = []  # notification values this backend hands out, oldest first

    def _hook_block(self, task: Task, waitlist: WaitList, timeout_us: int | None) -> None:
        task.state = TaskState.BLOCKED
        task._wait = waitlist  # what _hook_waiting_on answers
        self.log.append(("block", task.name, timeout_us))

    def _hook_wake(self, task: Task, value: Any) -> None:
        task.state = TaskState.READY
        task._wait = None
        self.log.append(("wake", task.name, value))

    def _hook_wait_notify(self, task: Task, timeout_us: int | None) -> Any:
        self.log.append(("wait_notify", task.name, timeout_us))
        if self.pending:
            return self.pending.pop(0)
        if timeout_us == 0:
            raise Timeout("nothing pending")
        task.state = TaskState.BLOCKED
        return BLOCKED

    def _hook_waiting_on(self, task: Task) -> WaitList | None:
        return task._wait

    def _hook_set_priority(self, task: Task, priority: int) -> None:
        task.priority = priority
        self.log.append(("priority", task.name, priority))

    def run(self, task: Task, request: Syscall) -> Any:
        """Carry out ``request`` for ``task`` as a scheduler would: ``task`` is the running one meanwhile."""
        task.state = TaskState.RUNNING
        self._current = task
        try:
            return request._apply(self, task)
        finally:
            self._current = None


def _task(name: str, priority: int) -> Task:
    return Task(name, priority, idle, (), FaultPolicy.STOP_KERNEL, None)


def test_queue_runs_on_any_backend_of_the_api() -> None:
    api = RecordingBackend()
    q: Queue[int] = Queue(api, 1, "q")
    getter = _task("getter", 2)
    assert api.run(getter, q.get(timeout_us=30)) is BLOCKED
    q.put_nowait(7)  # handed straight to the waiting getter
    putter = _task("putter", 1)
    api.run(putter, q.put(8))  # room: completes at once
    api.run(putter, q.put(9))  # full: blocks with its item
    assert q.get_nowait() == 8 and q.get_nowait() == 9  # the blocked putter's item moved in on the first take
    assert api.log == [("block", "getter", 30), ("wake", "getter", 7), ("block", "putter", None),
                        ("wake", "putter", None)]


def test_mutex_inheritance_runs_on_any_backend_of_the_api() -> None:
    api = RecordingBackend()
    m = Mutex(api, "m")
    low, high = _task("low", 1), _task("high", 4)
    assert api.run(low, m.lock()) is None
    assert api.run(high, m.lock()) is BLOCKED
    api._current = low
    m.unlock()
    assert m.owner is high and api.held(high) == (m,) and api.held(low) == ()
    assert api.log == [("block", "high", None), ("priority", "low", 4), ("wake", "high", None),
                        ("priority", "low", 1)]


# --------------------------------------------------------------------------- inheritance on the kernel


def test_inheritance_is_transitive_and_drops_when_the_top_waiter_times_out() -> None:
    k = kernel()
    m1, m2 = k.mutex("m1"), k.mutex("m2")
    log: list[Any] = []

    def low() -> Iterator[Any]:
        yield m1.lock()
        yield Delay(1_000)  # blocked while holding m1
        m1.unlock()

    def mid() -> Iterator[Any]:
        yield Delay(100)
        yield m2.lock()
        yield m1.lock()  # waits for low, which inherits 2
        log.append(("mid has both", k.now))
        m1.unlock()
        m2.unlock()

    def high() -> Iterator[Any]:
        yield Delay(200)
        try:
            yield m2.lock(timeout_us=300)  # waits for mid, which waits for low: both inherit 5
        except Timeout:
            log.append(("high timed out", k.now))

    tasks = [k.spawn("low", 1, low), k.spawn("mid", 2, mid), k.spawn("high", 5, high)]
    for t in (150, 250, 600, 1_100):
        k.call_at(t, lambda: log.append((k.now, [x.priority for x in tasks])))
    assert k.run().ok
    assert log == [
        (150, [2, 2, 5]),
        (250, [5, 5, 5]),
        ("high timed out", 500),
        (600, [2, 2, 5]),
        ("mid has both", 1_000),
        (1_100, [1, 2, 5]),
    ]


def test_a_deadlock_is_broken_by_a_timeout() -> None:
    k = kernel()
    m1, m2 = k.mutex("m1"), k.mutex("m2")
    log: list[Any] = []

    def a() -> Iterator[Any]:
        yield m1.lock()
        yield Delay(10)
        yield m2.lock(timeout_us=1_000)
        log.append(("a has both", k.now))
        m2.unlock()
        m1.unlock()

    def b() -> Iterator[Any]:
        yield m2.lock()
        yield Delay(10)
        try:
            yield m1.lock(timeout_us=50)  # a holds m1 and waits for m2: a cycle
        except Timeout:
            log.append(("b gave up", k.now))
        m2.unlock()

    ta, tb = k.spawn("a", 1, a), k.spawn("b", 2, b)
    k.call_at(30, lambda: log.append((k.now, ta.priority, tb.priority)))
    assert k.run().ok
    assert log == [(30, 2, 2), ("b gave up", 60), ("a has both", 60)]
    assert ta.priority == 1 and tb.priority == 2


def test_wait_notify_goes_through_the_api_on_any_backend() -> None:
    # The request asks the API (no cast to Kernel, no private kernel method): on a backend that is not the
    # kernel it gets that backend's notifications, and the base class checks the caller and the timeout.
    api = RecordingBackend()
    t = _task("t", 1)
    api.pending.append(5)
    assert api.run(t, WaitNotify(100)) == 5
    assert api.run(t, WaitNotify()) is BLOCKED
    with pytest.raises(Timeout):
        api.run(t, WaitNotify(0))
    assert api.log == [("wait_notify", "t", 100), ("wait_notify", "t", None), ("wait_notify", "t", 0)]
    with pytest.raises(RtosError, match="not the running task"):
        api.wait_notify(t, 10)  # outside a run nobody is running
    api._current = t
    t.state = TaskState.RUNNING
    with pytest.raises(ConfigError, match="timeout_us"):
        api.wait_notify(t, -1)


def test_wait_notify_on_the_kernel_takes_a_pending_notification_or_blocks() -> None:
    k = kernel()
    got: list[tuple[str, int]] = []

    def waiter() -> Iterator[Any]:
        got.append(("first", (yield WaitNotify())))
        got.append(("second", (yield WaitNotify())))

    w = k.spawn("w", 1, waiter)
    k.notify(w, 3)  # pending before the first wait: returned at once
    k.call_at(50, lambda: k.notify(w, 4))
    assert k.run().ok
    assert got == [("first", 3), ("second", 4)] and w.state is TaskState.DONE
