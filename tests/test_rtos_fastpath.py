"""The scheduler's charge fast path keeps the order of events of the general path.

A ``Charge`` with no timer due before its end completes inside the task's step (no timer-heap entry, no pass
through the run loop). These cases pin down what it must not change: a timer due exactly at the end of the
charge still fires before the task continues; one due inside it fires at its own time; a stop requested
before the charge, and a run that ends inside it, leave the charge in progress for the next run; a wall clock
that wakes late past a timer lets the timer fire first; statistics and the livelock guard see the same.
"""

from __future__ import annotations

from typing import Any

from rtos import Charge, Delay, Kernel, KernelConfig, StopReason, VirtualClock, WallClock
from tests.test_rtos_clock import FakeTime


def _worker(k: Kernel, log: list[tuple[str, int]], charges: list[int]) -> Any:
    for us in charges:
        log.append(("start", k.now))
        yield Charge(us)
        log.append(("end", k.now))


def test_a_timer_due_exactly_at_the_end_of_a_charge_fires_before_the_task_continues() -> None:
    k = Kernel(VirtualClock())
    log: list[tuple[str, int]] = []
    k.call_at(100, lambda: log.append(("timer", k.now)))
    k.spawn("w", 1, _worker, k, log, [100])
    k.run(until_us=1_000)
    assert log == [("start", 0), ("timer", 100), ("end", 100)]


def test_a_timer_inside_a_charge_fires_at_its_time_and_a_woken_task_waits_for_the_charge() -> None:
    k = Kernel(VirtualClock())
    log: list[tuple[str, int]] = []

    def urgent() -> Any:
        n = yield from _notified(k)
        log.append(("urgent", k.now, n))  # type: ignore[arg-type]

    u = k.spawn("urgent", 5, urgent)
    k.call_at(30, lambda: (log.append(("timer", k.now)), k.notify(u)))
    k.spawn("w", 1, _worker, k, log, [100, 10])
    k.run(until_us=1_000)
    # the cooperative core: the worker keeps the CPU from one charge to the next; the urgent task runs when
    # the worker ends, whatever its priority
    assert log == [("start", 0), ("timer", 30), ("end", 100), ("start", 100), ("end", 110), ("urgent", 110, 1)]


def _notified(k: Kernel) -> Any:
    from rtos import WaitNotify
    n = yield WaitNotify()
    return n


def test_back_to_back_charges_with_no_timer_take_the_same_time_and_statistics() -> None:
    k = Kernel(VirtualClock())
    log: list[tuple[str, int]] = []
    k.spawn("w", 1, _worker, k, log, [40, 60, 25])
    k.run(until_us=1_000)
    assert [t for what, t in log if what == "end"] == [40, 100, 125]
    s = k.stats()
    assert s.busy_us == 125 and s.task("w").run_time_us == 125 and s.elapsed_us == 1_000


def test_a_run_that_ends_inside_a_charge_leaves_it_in_progress() -> None:
    k = Kernel(VirtualClock())
    log: list[tuple[str, int]] = []
    k.spawn("w", 1, _worker, k, log, [300, 10])
    report = k.run(until_us=100)
    assert report.reason is StopReason.UNTIL and k.now == 100 and log == [("start", 0)]
    assert k.stats().busy_us == 100  # only the part of the charge that has happened
    k.run(until_us=1_000)
    assert log == [("start", 0), ("end", 300), ("start", 300), ("end", 310)]
    assert k.stats().busy_us == 310


def test_a_charge_ending_exactly_at_the_run_limit_completes_in_that_run() -> None:
    k = Kernel(VirtualClock())
    log: list[tuple[str, int]] = []
    k.spawn("w", 1, _worker, k, log, [100])
    k.run(until_us=100)
    assert log == [("start", 0), ("end", 100)]


def test_a_stop_requested_before_a_charge_leaves_the_charge_for_the_next_run() -> None:
    k = Kernel(VirtualClock())
    log: list[tuple[str, int]] = []

    def stopper() -> Any:
        k.stop("asked")
        log.append(("start", k.now))
        yield Charge(50)
        log.append(("end", k.now))

    k.spawn("s", 1, stopper)
    report = k.run(until_us=1_000)
    assert report.reason is StopReason.STOPPED and k.now == 0 and log == [("start", 0)]
    k.run(until_us=1_000)
    assert log == [("start", 0), ("end", 50)]


def test_a_wall_clock_late_past_a_timer_fires_the_timer_before_the_task_continues() -> None:
    fake = FakeTime(overshoot_ns=70_000)  # every sleep wakes 70 µs late
    k = Kernel(WallClock(time_ns=fake.time_ns, sleep=fake.sleep))
    log: list[tuple[str, int]] = []
    k.call_at(130, lambda: log.append(("timer", k.now)))  # after the charge's end, before the late wake-up
    k.spawn("w", 1, _worker, k, log, [100])
    k.run(until_us=1_000)
    assert log[0] == ("start", 0)
    assert [what for what, _ in log[1:3]] == ["timer", "end"]
    assert log[2][1] >= 170


def test_the_livelock_guard_counts_dispatches_per_instant_when_charges_move_time() -> None:
    # Two tasks alternate: each charges 1 µs then delays 0 (a yield). Time moves on with every charge, so the
    # dispatches never pile up at one instant and a small livelock limit is never reached.
    k = Kernel(VirtualClock(), KernelConfig(livelock_limit=5))

    def ping() -> Any:
        while True:
            yield Charge(1)
            yield Delay(0)

    k.spawn("a", 1, ping)
    k.spawn("b", 1, ping)
    report = k.run(until_us=200)
    assert report.reason is StopReason.UNTIL and k.stats().busy_us == 200


def test_post_fires_in_the_same_order_as_call_at() -> None:
    # posts and timers share one heap: at one instant they fire in the order they were scheduled
    k = Kernel(VirtualClock(), KernelConfig(trace=True))
    log: list[str] = []
    k.call_at(50, log.append, "timer-1")
    k.post(50, log.append, "post-1", name="p1")
    k.call_at(50, log.append, "timer-2")
    k.post(20, log.append, "post-early")
    k.run(until_us=100)
    assert log == ["post-early", "timer-1", "post-1", "timer-2"]
    assert k.stats().timer_events == 4
    names = [e.source for e in k.trace or () if e.kind.name == "TIMER"]
    assert names[0] == "list.append" and names[2] == "p1"  # unnamed posts are named after the callable


def test_a_raising_post_stops_the_run_like_a_raising_timer() -> None:
    from rtos import ConfigError

    k = Kernel(VirtualClock())

    def broken() -> None:
        raise ValueError("model bug")

    k.post(10, broken, name="adc")
    report = k.run(until_us=100)
    assert report.reason is StopReason.FAULT and k.now == 10
    assert report.faults[0].source == "timer:adc" and "model bug" in report.faults[0].message
    try:
        k.post(5, broken)
    except ConfigError as exc:
        assert "past" in str(exc)
    else:  # pragma: no cover - the assertion below reports it
        raise AssertionError("a post in the past was accepted")
