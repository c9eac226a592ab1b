"""Queues, semaphores, mutexes and event flags: blocking, timeouts, wake order, priority inheritance."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from rtos import (
    YIELD,
    Charge,
    Delay,
    Kernel,
    MutexError,
    QueueEmpty,
    QueueFull,
    StopReason,
    Timeout,
    VirtualClock,
    WaitMode,
)


def kernel() -> Kernel:
    return Kernel(VirtualClock())


# --------------------------------------------------------------------------------------------------- queue


def test_queue_get_times_out_at_exactly_the_timeout() -> None:
    k = kernel()
    q = k.queue(2)
    log: list[Any] = []

    def consumer() -> Iterator[Any]:
        yield Delay(100)
        try:
            yield q.get(timeout_us=300)
        except Timeout:
            log.append(("timeout", k.now))

    k.spawn("c", 1, consumer)
    assert k.run().reason is StopReason.NO_WORK
    assert log == [("timeout", 400)]


def test_queue_get_before_timeout_gets_item_and_no_late_timeout() -> None:
    k = kernel()
    q = k.queue(2)
    log: list[Any] = []

    def consumer() -> Iterator[Any]:
        item = yield q.get(timeout_us=1_000)
        log.append((item, k.now))
        yield Delay(5_000)  # the stale timeout entry at 1000 must not wake or interrupt this delay
        log.append(("after", k.now))

    k.spawn("c", 1, consumer)
    k.call_at(250, q.put_nowait, "sample")
    k.run()
    assert log == [("sample", 250), ("after", 5_250)]


def test_queue_put_blocks_while_full_and_times_out() -> None:
    k = kernel()
    q = k.queue(1, name="tx")
    log: list[Any] = []

    def producer() -> Iterator[Any]:
        yield q.put("a")
        try:
            yield q.put("b", timeout_us=200)  # full, nobody reads: times out
        except Timeout:
            log.append(("timeout", k.now))
        yield q.put("c")  # blocks until the consumer below takes "a" at 1000
        log.append(("put c", k.now))

    def consumer() -> Iterator[Any]:
        yield Delay(1_000)
        log.append((q.get_nowait(), k.now))
        log.append(((yield q.get()), k.now))

    k.spawn("p", 2, producer)
    k.spawn("c", 1, consumer)
    k.run()
    # Taking "a" moves the blocked "c" into the queue and readies the producer, but the consumer keeps the
    # core (cooperative) and its get() finds "c" at once; only then does the producer run.
    assert log == [("timeout", 200), ("a", 1_000), ("c", 1_000), ("put c", 1_000)]
    assert q.high_water == 1


def test_queue_zero_timeout_polls() -> None:
    k = kernel()
    q = k.queue(1)
    raised: list[str] = []

    def poller() -> Iterator[Any]:
        try:
            yield q.get(timeout_us=0)
        except Timeout:
            raised.append("get")
        yield q.put(1, timeout_us=0)
        try:
            yield q.put(2, timeout_us=0)
        except Timeout:
            raised.append("put")

    k.spawn("p", 1, poller)
    k.run()
    assert raised == ["get", "put"] and k.now == 0


def test_queue_serves_highest_priority_waiter_then_fifo() -> None:
    k = kernel()
    q = k.queue(4)
    got: list[tuple[str, Any]] = []

    def getter(name: str) -> Iterator[Any]:
        got.append((name, (yield q.get())))

    for name, prio in [("low", 1), ("mid-a", 2), ("high", 3), ("mid-b", 2)]:
        k.spawn(name, prio, getter, name)

    def isr() -> None:
        for item in range(4):
            q.put_nowait(item)

    k.call_at(10, isr)
    k.run()
    assert got == [("high", 0), ("mid-a", 1), ("mid-b", 2), ("low", 3)]


def test_queue_nowait_errors_and_rejected_count() -> None:
    k = kernel()
    q = k.queue(2)
    with pytest.raises(QueueEmpty):
        q.get_nowait()
    q.put_nowait(1)
    q.put_nowait(2)
    with pytest.raises(QueueFull):
        q.put_nowait(3)
    assert q.rejected == 1 and len(q) == 2 and q.full()
    assert [q.get_nowait(), q.get_nowait()] == [1, 2] and q.empty()


# ----------------------------------------------------------------------------------------------- semaphore


def test_semaphore_signalled_from_interrupt() -> None:
    k = kernel()
    sem = k.semaphore(initial=0, max_count=1)
    log: list[Any] = []
    gives: list[bool] = []

    def handler() -> Iterator[Any]:
        for _ in range(3):
            yield sem.take()
            log.append(k.now)
        try:
            yield sem.take(timeout_us=100)
        except Timeout:
            log.append(("timeout", k.now))

    k.spawn("h", 1, handler)
    k.call_at(50, sem.give)
    # At 70: the first give wakes the waiting handler directly, the second raises the count to 1 (the handler
    # is ready, no longer waiting), the third finds the binary semaphore full.
    k.call_at(70, lambda: gives.extend([sem.give(), sem.give(), sem.give()]))
    k.run()
    assert gives == [True, True, False]
    # the third take finds the token given at 70; the fourth waits 100 us in vain
    assert log == [50, 70, 70, ("timeout", 170)]
    assert sem.count == 0


def test_semaphore_counting_and_overflow() -> None:
    k = kernel()
    sem = k.semaphore(initial=2, max_count=3)
    assert sem.give() and sem.count == 3
    assert not sem.give()


# ---------------------------------------------------------------------------------------------------- mutex


def test_mutex_priority_inheritance_lets_owner_run_before_medium() -> None:
    k = kernel()
    m = k.mutex("bus")
    log: list[tuple[str, int]] = []
    low_task: list[Any] = []

    def low() -> Iterator[Any]:
        yield m.lock()
        yield Delay(100)  # blocks while holding the mutex
        log.append(("low prio while holding", low_task[0].priority))
        m.unlock()
        log.append(("low prio after unlock", low_task[0].priority))
        yield YIELD

    def high() -> Iterator[Any]:
        yield Delay(10)
        yield m.lock()  # owner is low: low inherits priority 3
        log.append(("high got mutex", k.now))
        m.unlock()

    def medium() -> Iterator[Any]:
        yield Delay(100)  # ready at the same instant as low
        log.append(("medium runs", k.now))
        yield Charge(1_000)

    low_task.append(k.spawn("low", 1, low))
    k.spawn("high", 3, high)
    k.spawn("medium", 2, medium)
    k.run()
    assert log == [
        ("low prio while holding", 3),
        ("low prio after unlock", 1),
        ("high got mutex", 100),
        ("medium runs", 100),
    ]


def test_mutex_timeout_drops_inherited_priority() -> None:
    k = kernel()
    m = k.mutex()
    seen: list[Any] = []

    def owner() -> Iterator[Any]:
        yield m.lock()
        yield Delay(1_000)
        m.unlock()

    def waiter() -> Iterator[Any]:
        yield Delay(10)
        try:
            yield m.lock(timeout_us=50)
        except Timeout:
            seen.append(("timeout", k.now))

    owner_task = k.spawn("owner", 1, owner)
    k.spawn("waiter", 5, waiter)
    for t in (5, 30, 100):
        k.call_at(t, lambda: seen.append((k.now, owner_task.priority)))
    k.run()
    assert seen == [(5, 1), (30, 5), ("timeout", 60), (100, 1)]


def test_mutex_misuse_raises() -> None:
    k = kernel()
    m = k.mutex()
    errors: list[str] = []

    def twice() -> Iterator[Any]:
        yield m.lock()
        try:
            yield m.lock()
        except MutexError:
            errors.append("relock")
        # ends while holding the mutex: the kernel releases it

    def other() -> Iterator[Any]:
        try:
            m.unlock()
        except MutexError:
            errors.append("not owner")
        yield m.lock(timeout_us=0)  # free again once 'twice' has ended
        errors.append("locked")

    k.spawn("twice", 2, twice)
    k.spawn("other", 1, other)
    k.run()
    assert errors == ["relock", "not owner", "locked"]
    with pytest.raises(MutexError):
        m.unlock()  # outside any task


# ---------------------------------------------------------------------------------------------- event flags


def test_event_flags_all_any_and_clear() -> None:
    k = kernel()
    flags = k.event_flags()
    log: list[Any] = []

    def all_waiter() -> Iterator[Any]:
        value = yield flags.wait(0b011, WaitMode.ALL)
        log.append(("all", k.now, value))

    def any_waiter() -> Iterator[Any]:
        value = yield flags.wait(0b110, WaitMode.ANY, clear=False)
        log.append(("any", k.now, value))

    k.spawn("all", 2, all_waiter)
    k.spawn("any", 1, any_waiter)
    k.call_at(10, flags.set, 0b001)  # neither satisfied
    k.call_at(20, flags.set, 0b010)  # both satisfied by the same set
    k.run()
    assert log == [("all", 20, 0b011), ("any", 20, 0b011)]
    assert flags.bits == 0b000  # the ALL waiter cleared 0b011 after both were examined


def test_event_flags_timeout() -> None:
    k = kernel()
    flags = k.event_flags()
    log: list[Any] = []

    def waiter() -> Iterator[Any]:
        try:
            yield flags.wait(0b1, timeout_us=75)
        except Timeout:
            log.append(k.now)

    k.spawn("w", 1, waiter)
    k.run()
    assert log == [75]
