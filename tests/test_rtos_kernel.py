"""Kernel behaviour on the virtual clock: scheduling order, time, periodic statistics, faults, watchdog."""

from __future__ import annotations

from collections.abc import Generator, Iterator
from typing import Any

import pytest

from rtos import (
    YIELD,
    Charge,
    ConfigError,
    Delay,
    DelayUntil,
    FaultPolicy,
    Kernel,
    KernelConfig,
    NotifyAction,
    OverrunPolicy,
    StopReason,
    TaskState,
    Timeout,
    TraceKind,
    VirtualClock,
    WaitNotify,
)
from rtos.demo import build_demo


def make_kernel(**config: Any) -> Kernel:
    return Kernel(VirtualClock(), KernelConfig(**config))


# ---------------------------------------------------------------------------------------------- ordering


def test_highest_priority_ready_task_runs_first() -> None:
    k = make_kernel()
    log: list[str] = []

    def task(name: str) -> Iterator[Any]:
        log.append(name)
        yield Delay(10)

    for name, prio in [("low", 1), ("high", 9), ("mid", 5), ("mid2", 5), ("top", 10)]:
        k.spawn(name, prio, task, name)
    assert k.run().reason is StopReason.NO_WORK
    assert log == ["top", "high", "mid", "mid2", "low"]


def test_equal_priorities_round_robin_in_fifo_order() -> None:
    k = make_kernel()
    log: list[str] = []

    def task(name: str) -> Iterator[Any]:
        for i in range(3):
            log.append(f"{name}{i}")
            yield YIELD

    for name in "abc":
        k.spawn(name, 4, task, name)
    k.run()
    assert log == ["a0", "b0", "c0", "a1", "b1", "c1", "a2", "b2", "c2"]


def test_non_preemptive_higher_priority_waits_until_running_task_yields() -> None:
    k = make_kernel(trace=True)
    log: list[tuple[str, int]] = []

    def low() -> Iterator[Any]:
        log.append(("low-start", k.now))
        yield Charge(100)  # the high task becomes ready at 50 but must wait for this charge ...
        log.append(("low-after-charge", k.now))
        yield Charge(30)  # ... and for this one: the low task keeps the core until it yields or blocks
        log.append(("low-yield", k.now))
        yield YIELD
        log.append(("low-end", k.now))

    def high() -> Iterator[Any]:
        yield WaitNotify()
        log.append(("high", k.now))

    h = k.spawn("high", 5, high)
    k.spawn("low", 1, low)
    k.call_at(50, k.notify, h)
    k.run()
    assert log == [("low-start", 0), ("low-after-charge", 100), ("low-yield", 130), ("high", 130),
                   ("low-end", 130)]


def test_interrupt_at_same_instant_precedes_scheduling_decision() -> None:
    k = make_kernel()
    log: list[str] = []

    def high() -> Iterator[Any]:
        yield WaitNotify()
        log.append("high")

    def low() -> Iterator[Any]:
        yield Charge(100)
        yield YIELD
        log.append("low")

    h = k.spawn("high", 5, high)
    k.spawn("low", 1, low)
    k.call_at(100, k.notify, h)  # due at the very instant the charge ends
    k.run()
    assert log == ["high", "low"]


# -------------------------------------------------------------------------------------------------- time


def test_delay_until_is_drift_free_over_1e5_periods() -> None:
    k = make_kernel()
    period = 1_000
    n = 100_000
    wakes_off_grid = 0
    state = {"k": 0}

    def task() -> Iterator[Any]:
        nonlocal wakes_off_grid
        nxt = 0
        for i in range(n):
            yield Charge(100 + 37 * (i % 7))  # varying execution time must not shift the releases
            nxt += period
            late = yield DelayUntil(nxt)
            assert late == 0
            if k.now != (i + 1) * period:
                wakes_off_grid += 1
            state["k"] = i + 1

    k.spawn("periodic", 1, task)
    k.run()
    assert state["k"] == n
    assert wakes_off_grid == 0
    assert k.now == n * period


def test_relative_delay_drifts_by_execution_time() -> None:
    k = make_kernel()

    def task() -> Iterator[Any]:
        for _ in range(10):
            yield Charge(7)
            yield Delay(100)

    k.spawn("t", 1, task)
    k.run()
    assert k.now == 10 * 107  # the contrast with DelayUntil: each period grows by the work done


def test_delay_until_reports_missed_release_and_yields() -> None:
    k = make_kernel()
    seen: list[int] = []
    log: list[str] = []

    def late_task() -> Generator[Any, int, None]:
        yield Charge(250)
        seen.append((yield DelayUntil(200)))  # 200 has passed: lateness 50, no blocking
        log.append("late")
        seen.append((yield DelayUntil(400)))  # on time: blocks, resumes with 0
        seen.append((yield DelayUntil(400)))  # exactly now: not missed
        log.append("done")

    def peer() -> Iterator[Any]:
        log.append("peer")
        yield Delay(1_000)

    k.spawn("late", 3, late_task)
    k.spawn("peer", 3, peer)
    k.run()
    assert seen == [50, 0, 0]
    assert log == ["peer", "late", "done"]  # the missed DelayUntil passed through the scheduler


def test_timer_callbacks_run_beside_a_charging_task() -> None:
    k = make_kernel()
    fired: list[int] = []

    def busy() -> Iterator[Any]:
        yield Charge(1_000)

    k.spawn("busy", 1, busy)
    timer = k.call_every(300, lambda: fired.append(k.now), start_us=100)
    k.call_at(800, timer.cancel)
    k.run(until_us=2_000)
    assert fired == [100, 400, 700]
    s = k.stats()
    assert s.busy_us == 1_000 and s.idle_us == 1_000 and s.utilisation == 0.5


def test_run_in_pieces_equals_one_run() -> None:
    def trace_of(cuts: list[int]) -> tuple[Any, ...]:
        k = make_kernel(trace=True)

        def job() -> Iterator[Any]:
            yield Charge(333)
            yield YIELD
            yield Charge(333)

        k.spawn_periodic("a", 1_000, 3, cost_us=150, offset_us=7)
        k.spawn_periodic("b", 2_500, 2, job)
        for t in cuts:
            assert k.run(until_us=t).reason is StopReason.UNTIL
        return k.trace  # type: ignore[return-value]

    assert trace_of([50_000]) == trace_of([1_234, 1_250, 7_777, 50_000])


def test_two_virtual_runs_produce_identical_traces() -> None:
    def run() -> tuple[Any, ...]:
        k = build_demo(VirtualClock(), kernel_config=KernelConfig(trace=True))
        k.run(until_us=500_000)
        return k.trace, k.stats()  # type: ignore[return-value]

    (trace1, stats1), (trace2, stats2) = run(), run()
    assert len(trace1) > 1_000
    assert trace1 == trace2
    assert stats1.tasks == stats2.tasks and stats1.busy_us == stats2.busy_us


def test_run_until_in_the_past_and_for_us() -> None:
    k = make_kernel()
    k.spawn_periodic("p", 100, 1, cost_us=10)
    assert k.run(for_us=1_000).end_us == 1_000
    assert k.run(until_us=500).reason is StopReason.UNTIL and k.now == 1_000
    with pytest.raises(ConfigError):
        k.run(until_us=2_000, for_us=5)


# ------------------------------------------------------------------------------------- periodic statistics


def test_deadline_miss_counted_exactly_when_job_finishes_after_deadline() -> None:
    k = make_kernel()
    costs = iter([499, 500, 501, 600, 500, 0, 1_000])

    def body() -> Iterator[Any]:
        yield Charge(next(costs))

    k.spawn_periodic("t", 2_000, 1, body, deadline_us=500)
    k.run(until_us=7 * 2_000 - 1)
    s = k.stats().task("t")
    assert s.jobs == 7
    assert s.deadline_misses == 3  # 501, 600 and 1000 finish after release + 500; 500 exactly does not
    assert s.response is not None
    assert (s.response.min_us, s.response.max_us) == (0, 1_000)
    assert s.overruns == 0


def test_periodic_statistics_hand_computed() -> None:
    k = make_kernel()
    k.spawn_periodic("hi", 1_000, 2, cost_us=200)
    k.spawn_periodic("lo", 4_000, 1, cost_us=1_000, offset_us=100)
    k.run(until_us=8_000)
    s = k.stats()
    hi, lo = s.task("hi"), s.task("lo")
    # hi is released every ms; lo (released at 100 and 4100) holds the core 200..1200 and 4200..5200, so
    # hi's jobs released at 1000 and 5000 start 200 late and respond in 400, the other six in 200. The job
    # released at 8000 has started (until is inclusive) but is still charging: released, not completed.
    assert hi.activations == 9 and hi.jobs == 8
    assert hi.response is not None and hi.start_latency is not None
    assert (hi.response.min_us, hi.response.max_us, hi.response.p99_us) == (200, 400, 400)
    assert hi.response.mean_us == (6 * 200 + 2 * 400) / 8
    assert hi.start_latency.count == 9 and hi.release_jitter_us == 200
    # lo starts 100 after each release (behind hi) and responds in 1100.
    assert lo.jobs == 2 and lo.response is not None
    assert lo.response.min_us == lo.response.max_us == 1_100
    assert lo.release_jitter_us == 0
    # CPU time counts only up to now: the charge of hi's job at 8000 has not begun to elapse.
    assert hi.run_time_us == 8 * 200 and lo.run_time_us == 2 * 1_000
    assert s.busy_us == 3_600 and s.idle_us == 4_400 and s.utilisation == 3_600 / 8_000
    assert hi.cpu_share == 1_600 / 8_000 and lo.cpu_share == 2_000 / 8_000


def test_overrun_policies() -> None:
    def run(policy: OverrunPolicy) -> Any:
        k = make_kernel()
        k.spawn_periodic("t", 1_000, 1, cost_us=1_500, overrun=policy)
        k.run(until_us=9_999)
        return k.stats().task("t")

    catch_up = run(OverrunPolicy.CATCH_UP)
    # every release kept: jobs end at 1500, 3000, ..., 9000 -> 6 jobs, all late, backlog growing
    assert catch_up.jobs == 6 and catch_up.overruns == 6 and catch_up.skipped == 0
    assert catch_up.response is not None and catch_up.response.max_us == 9_000 - 5_000
    skip = run(OverrunPolicy.SKIP)
    # job at 0 ends at 1500 (release 1000 dropped), next at 2000 ends 3500, ... : releases 0, 2000, 4000, ...
    assert skip.jobs == 5 and skip.overruns == 5 and skip.skipped == 5
    assert skip.response is not None and skip.response.max_us == 1_500


# ------------------------------------------------------------------------------------------ notifications


def test_notifications_count_set_bits_and_time_out() -> None:
    k = make_kernel()
    got: list[Any] = []

    def waiter() -> Iterator[Any]:
        got.append((yield WaitNotify()))
        got.append((yield WaitNotify()))
        got.append((yield WaitNotify(timeout_us=500)))
        try:
            yield WaitNotify(timeout_us=500)
        except Timeout:
            got.append(("timeout", k.now))

    w = k.spawn("w", 2, waiter)
    k.notify(w)  # two increments pending before the first wait: it returns 2 at once
    k.notify(w)
    k.call_at(100, k.notify, w, 0b100, NotifyAction.SET_BITS)  # wakes the second wait with 0b100 ...
    k.call_at(100, k.notify, w, 0b001, NotifyAction.SET_BITS)  # ... this one stays pending for the third
    k.run()
    assert got == [2, 0b100, 0b001, ("timeout", 600)]


# ------------------------------------------------------------------------------------------------ watchdog


def test_watchdog_reset_runs_handler_at_expiry() -> None:
    k = make_kernel()
    resets: list[tuple[int, int]] = []
    wd = k.watchdog(1_000, on_reset=lambda kern, w: resets.append((kern.now, w.last_kick_us)), name="iwdg")

    def kicker() -> Iterator[Any]:
        for _ in range(5):
            wd.kick()
            yield Delay(900)  # kicks at 0, 900, ..., 3600: always inside the window
        # then it stops kicking: the watchdog expires 1000 us after the last kick, at 4600, and again 1000 later

    k.spawn("kicker", 1, kicker)
    k.run(until_us=6_000)
    assert resets == [(4_600, 3_600), (5_600, 4_600)]
    assert [r.time_us for r in k.watchdog_resets] == [4_600, 5_600]
    assert k.stats().watchdog_resets == 2


def test_watchdog_kick_at_exactly_the_window_is_too_late() -> None:
    k = make_kernel()
    wd = k.watchdog(1_000, name="iwdg")

    def kicker() -> Iterator[Any]:
        while True:
            yield Delay(1_000)
            wd.kick()

    k.spawn("kicker", 1, kicker)
    report = k.run(until_us=10_000)
    assert report.reason is StopReason.WATCHDOG and k.now == 1_000
    assert "iwdg" in report.message


def test_watchdog_handler_can_restart_a_hung_task() -> None:
    k = make_kernel()
    hangs = {"left": 1}

    def worker() -> Iterator[Any]:
        while True:
            wd.kick()
            yield Delay(100)
            if hangs["left"]:
                hangs["left"] -= 1
                yield WaitNotify()  # "hangs": waits for something that never comes

    wd = k.watchdog(500, on_reset=lambda kern, w: kern.restart(kern.task("worker")))
    task = k.spawn("worker", 1, worker)
    report = k.run(until_us=5_000)
    assert report.reason is StopReason.UNTIL
    # the only kick before the hang was at 0, so the watchdog expires at 500; the restarted task kicks again
    assert len(k.watchdog_resets) == 1 and k.watchdog_resets[0].time_us == 500
    assert task.restarts == 1 and task.state is TaskState.BLOCKED


# -------------------------------------------------------------------------------------------------- faults


def _raiser() -> Iterator[Any]:
    yield Charge(10)
    raise ValueError("sensor out of range")


def test_raising_task_stops_kernel_with_fault_report() -> None:
    k = make_kernel()
    k.spawn("bad", 2, _raiser)
    k.spawn_periodic("good", 100, 1, cost_us=10)
    report = k.run(until_us=10_000)
    assert report.reason is StopReason.FAULT and not report.ok
    assert k.now == 10
    (fault,) = report.faults
    assert fault.source == "bad" and fault.exception == "ValueError" and fault.time_us == 10
    assert "sensor out of range" in fault.traceback and "_raiser" in fault.traceback
    assert fault.action is FaultPolicy.STOP_KERNEL
    assert k.task("bad").state is TaskState.FAULTED


def test_raising_task_restarts_until_limit_then_stops() -> None:
    k = make_kernel(max_restarts=2)
    k.spawn("bad", 2, _raiser, fault_policy=FaultPolicy.RESTART)
    report = k.run(until_us=10_000)
    assert report.reason is StopReason.FAULT
    assert [f.action for f in k.faults] == [FaultPolicy.RESTART, FaultPolicy.RESTART, FaultPolicy.STOP_KERNEL]
    assert [f.time_us for f in k.faults] == [10, 20, 30]
    assert k.task("bad").restarts == 2


def test_fault_handlers_run_at_the_faults_instant_for_tasks_timers_and_restarts() -> None:
    k = make_kernel(max_restarts=1)
    seen: list[tuple[int, str, str, bool]] = []
    k.on_fault(lambda rec: seen.append((k.now, rec.source, rec.what, k.task("bad").state is TaskState.FAULTED)))
    k.spawn("bad", 2, _raiser, fault_policy=FaultPolicy.RESTART)
    report = k.run(until_us=10_000)
    assert report.reason is StopReason.FAULT and report.message == seen[-1][2]
    assert [(t, src, faulted) for t, src, _, faulted in seen] == [(10, "bad", False), (20, "bad", True)]
    assert seen[0][2] == "task 'bad' raised ValueError: sensor out of range"

    k2 = make_kernel()
    seen.clear()
    k2.on_fault(lambda rec: seen.append((k2.now, rec.source, rec.what, False)))
    k2.call_at(50, lambda: 1 / 0, name="adc")
    assert k2.run(until_us=1_000).reason is StopReason.FAULT
    assert seen == [(50, "timer:adc", "timer callback 'adc' raised ZeroDivisionError: division by zero", False)]


def test_a_fault_handler_that_raises_is_recorded_and_not_handed_the_fault_again() -> None:
    k = make_kernel()
    calls: list[str] = []

    def broken(rec: Any) -> None:
        calls.append(rec.source)
        raise RuntimeError("handler bug")

    k.on_fault(broken)
    k.spawn("bad", 2, _raiser)
    report = k.run(until_us=1_000)
    assert report.reason is StopReason.FAULT and calls == ["bad"]
    assert [f.source for f in k.faults][0] == "bad" and k.faults[1].source.startswith("fault-handler:") and k.faults[1].source.endswith("broken")
    assert report.message == "task 'bad' raised ValueError: sensor out of range"  # the first reason is the cause


def test_restarted_periodic_task_keeps_its_phase() -> None:
    k = make_kernel()
    jobs = {"n": 0}

    def body() -> Iterator[Any]:
        jobs["n"] += 1
        yield Charge(100)
        if jobs["n"] == 3:
            raise RuntimeError("glitch")

    k.spawn_periodic("p", 1_000, 1, body, fault_policy=FaultPolicy.RESTART)
    k.run(until_us=5_500)
    s = k.stats().task("p")
    assert s.restarts == 1 and s.faults == 1
    # releases 0, 1000, 2000 (faults at 2100, job lost), then 3000, 4000, 5000 after the restart
    assert s.jobs == 5 and s.activations == 6


def test_restart_of_a_charging_task_gives_the_cpu_back() -> None:
    k = make_kernel()
    starts: list[int] = []

    def long_job() -> Iterator[Any]:
        starts.append(k.now)
        yield Charge(1_000)
        yield Delay(10_000)

    task = k.spawn("long", 1, long_job)
    k.call_at(300, lambda: k.restart(task))  # e.g. a reset handler; 700 us of the first charge never happen
    k.run(until_us=1_000)
    s = k.stats()
    assert starts == [0, 300] and task.restarts == 1
    assert s.busy_us == 300 + 700 and s.task("long").run_time_us == 1_000 and s.idle_us == 0


def test_kill_task_policy_keeps_others_running() -> None:
    k = make_kernel()
    k.spawn("bad", 2, _raiser, fault_policy=FaultPolicy.KILL_TASK)
    good = k.spawn_periodic("good", 100, 1, cost_us=10)
    report = k.run(until_us=1_000)
    assert report.reason is StopReason.UNTIL and len(report.faults) == 1
    assert k.stats().task(good.name).jobs == 10


def test_raising_timer_callback_stops_kernel() -> None:
    k = make_kernel()

    def broken_adc() -> None:
        raise OSError("bus error")

    k.spawn_periodic("p", 100, 1, cost_us=10)
    k.call_at(250, broken_adc, name="adc")
    report = k.run(until_us=1_000)
    assert report.reason is StopReason.FAULT and k.now == 250
    assert report.faults[0].source == "timer:adc" and "bus error" in report.faults[0].traceback


def test_yielding_a_non_syscall_is_a_fault_not_a_silent_hang() -> None:
    k = make_kernel()

    def confused() -> Iterator[Any]:
        yield 5

    k.spawn("confused", 1, confused)
    report = k.run()
    assert report.reason is StopReason.FAULT and report.faults[0].exception == "TypeError"


def test_livelock_guard_stops_a_run_that_never_advances_time() -> None:
    k = make_kernel(livelock_limit=10_000)

    def spinner() -> Iterator[Any]:
        while True:
            yield YIELD

    k.spawn("a", 1, spinner)
    k.spawn("b", 1, spinner)
    report = k.run(until_us=1_000)
    assert report.reason is StopReason.LIVELOCK and k.now == 0


def test_livelock_guard_stops_a_task_spinning_on_immediate_requests() -> None:
    k = make_kernel(livelock_limit=10_000)
    sem = k.semaphore(initial=1)

    def spinner() -> Iterator[Any]:
        while True:
            yield sem.take()  # always succeeds at once: the task never gives up the core
            sem.give()
            yield Charge(0)

    k.spawn("spin", 1, spinner)
    report = k.run(until_us=1_000)
    assert report.reason is StopReason.LIVELOCK and "spin" in report.message and k.now == 0


def test_no_work_names_the_tasks_blocked_forever() -> None:
    k = make_kernel()
    q = k.queue(1, name="never")

    def waiter() -> Iterator[Any]:
        yield q.get()

    k.spawn("stuck", 1, waiter)
    report = k.run()
    assert report.reason is StopReason.NO_WORK and "stuck" in report.message


def test_configuration_errors() -> None:
    k = make_kernel(max_priority=7)
    with pytest.raises(ConfigError):
        k.spawn("x", 8, _raiser)
    with pytest.raises(ConfigError):
        k.spawn("x", 1, lambda: None)  # type: ignore[arg-type,return-value]  # not a generator function
    k.spawn("x", 1, _raiser)
    with pytest.raises(ConfigError):
        k.spawn("x", 1, _raiser)  # duplicate name
    with pytest.raises(ConfigError):
        k.spawn_periodic("p", 0, 1)
    with pytest.raises(ConfigError):
        Charge(1.5)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        k.call_at(-1, print)


def test_trace_records_jobs_and_misses() -> None:
    k = make_kernel(trace=True)
    k.spawn_periodic("t", 1_000, 1, cost_us=600, deadline_us=500)
    k.run(until_us=1_500)
    assert k.trace is not None
    kinds = [(e.kind, e.time_us, e.value) for e in k.trace if e.kind is not TraceKind.DISPATCH]
    # the second job (released at 1000) is still charging at 1500
    assert kinds == [(TraceKind.JOB_END, 600, 600), (TraceKind.DEADLINE_MISS, 600, 600)]
    # dispatched at 0 (start; the release at exactly now passes through the scheduler), again at 0 for the
    # job, and at 1000; continuing after the charge at 600 and blocking until 1000 is not a new dispatch
    assert [(e.time_us, e.source) for e in k.trace if e.kind is TraceKind.DISPATCH] == [
        (0, "t"), (0, "t"), (1_000, "t")]
