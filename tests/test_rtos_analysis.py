"""Schedulability analysis against hand-computed textbook results, and against the kernel's own runs."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest

from rtos import (
    YIELD,
    Charge,
    Kernel,
    KernelConfig,
    TaskSpec,
    TraceKind,
    VirtualClock,
    analyse,
    compare,
    liu_layland_bound,
    utilisation,
)
from rtos.demo import run_demo


def test_liu_layland_bound_values() -> None:
    assert liu_layland_bound(1) == 1.0
    assert liu_layland_bound(2) == pytest.approx(2 * (math.sqrt(2) - 1))  # 0.8284
    assert liu_layland_bound(3) == pytest.approx(0.7798, abs=1e-4)
    assert liu_layland_bound(1000) == pytest.approx(math.log(2), abs=1e-3)


def test_preemptive_rta_textbook_set() -> None:
    # Burns & Wellings, "Real-Time Systems and Programming Languages", the classic three-task example:
    #   a: T=7,  C=3  -> R = 3
    #   b: T=12, C=3  -> R = 3 + ceil(R/7)*3: 6 -> 6
    #   c: T=20, C=5  -> R = 5 + ceil(R/7)*3 + ceil(R/12)*3: 11 -> 14 -> 17 -> 20 -> 20
    tasks = [TaskSpec("a", 3, 7, 3), TaskSpec("b", 3, 12, 2), TaskSpec("c", 5, 20, 1)]
    result = analyse(tasks, preemptive=True)
    assert [t.wcrt_us for t in result.tasks] == [3, 6, 20]
    assert result.schedulable
    assert result.utilisation == pytest.approx(3 / 7 + 3 / 12 + 5 / 20)
    assert not result.liu_layland_holds  # U = 0.929 > 0.780, yet schedulable: the bound is only sufficient


def test_non_preemptive_rta_with_blocking() -> None:
    # t1: C=2 T=10, t2: C=3 T=15, t3: C=5 T=30 (priorities 3 > 2 > 1), non-preemptive:
    #   t1: B = max(3, 5) = 5, hp = {} : w = 5,               R = 5 + 2 = 7
    #   t2: B = 5, hp = {t1}: w = 5 + (floor(w/10)+1)*2 = 7,  R = 7 + 3 = 10
    #   t3: B = 0, hp = {t1, t2}: w = (floor(w/10)+1)*2 + (floor(w/15)+1)*3 = 5, R = 5 + 5 = 10
    # Busy periods (7, 10, 10) are shorter than each period, so one job per task is examined.
    tasks = [TaskSpec("t1", 2, 10, 3), TaskSpec("t2", 3, 15, 2), TaskSpec("t3", 5, 30, 1)]
    result = analyse(tasks)
    assert [(t.name, t.blocking_us, t.wcrt_us, t.jobs_examined) for t in result.tasks] == [
        ("t1", 5, 7, 1), ("t2", 5, 10, 1), ("t3", 0, 10, 1)]
    assert [t.busy_period_us for t in result.tasks] == [7, 10, 10]
    assert result.schedulable


def test_non_preemptive_rta_needs_the_busy_period() -> None:
    # Davis, Burns, Bril & Lukkien (2007), "CAN schedulability analysis: refuted, revisited and revised",
    # their example with times x10: A, B, C all C=10; T_A=25, T_B=T_C=35; priorities A > B > C; D = T
    # except D_C = 30, which a first-job-only analysis wrongly declares met.
    # For C (no lower-priority blocking): first job w = (floor(w/25)+1)*10 + (floor(w/35)+1)*10 = 20 -> R = 30,
    # which the original analysis reported. The level-C busy period is
    #   L = ceil(L/25)*10 + 2*ceil(L/35)*10: 30 -> 40 -> 60 -> 70 -> 70, so Q = ceil(70/35) = 2 jobs;
    # job q=1: w = 10 + (floor(w/25)+1)*10 + (floor(w/35)+1)*10: 30 -> 40 -> 50 -> 60 -> 60,
    #   R = 60 + 10 - 35 = 35 > 30.
    # A: B = 10, R = 20.  B: B = 10, w = 10 + (floor(w/25)+1)*10 = 20, R = 30 (second job: 15).
    tasks = [TaskSpec("A", 10, 25, 3), TaskSpec("B", 10, 35, 2), TaskSpec("C", 10, 35, 1, deadline_us=30)]
    result = analyse(tasks)
    c = result.task("C")
    assert c.busy_period_us == 70 and c.jobs_examined == 2 and c.wcrt_us == 35
    assert not c.schedulable  # 35 > D = 30
    assert result.task("A").wcrt_us == 20 and result.task("B").wcrt_us == 30
    assert result.task("A").schedulable and result.task("B").schedulable


def test_limited_preemption_sections() -> None:
    # hi: C=1 T=5; lo: C=6 in sections of 2 (F = 2), T=20.
    #   hi: B = 2 (one section), R = 3.
    #   lo: w = (6 - 2) + (floor(w/5)+1)*1: 5 -> 6 -> 6, R = 6 + 2 = 8.
    tasks = [TaskSpec("hi", 1, 5, 2), TaskSpec("lo", 6, 20, 1, section_us=2)]
    result = analyse(tasks)
    assert result.task("hi").blocking_us == 2 and result.task("hi").wcrt_us == 3
    assert result.task("lo").wcrt_us == 8
    # Fully non-preemptive, lo would block hi for 6: R_hi = 7 > 5.
    np = analyse([TaskSpec("hi", 1, 5, 2), TaskSpec("lo", 6, 20, 1)])
    assert np.task("hi").wcrt_us == 7 and not np.task("hi").schedulable


def test_overloaded_level_is_unbounded() -> None:
    tasks = [TaskSpec("a", 6, 10, 2), TaskSpec("b", 5, 10, 1)]
    result = analyse(tasks)
    assert utilisation(tasks) == pytest.approx(1.1)
    assert result.task("a").wcrt_us is not None  # its own level (U = 0.6) is fine: B = 5, R = 11 > 10
    assert result.task("a").wcrt_us == 11 and not result.task("a").schedulable
    assert result.task("b").wcrt_us is None and result.task("b").busy_period_us is None
    assert not result.schedulable


# ------------------------------------------------------------------------------- analysis against the kernel


def _simulate(specs: list[TaskSpec], until: int, sections: dict[str, int] | None = None) -> Any:
    k = Kernel(VirtualClock(), KernelConfig(trace=True))
    for s in specs:
        n = (sections or {}).get(s.name)
        if n:
            def body(c: int = s.wcet_us, n: int = n) -> Iterator[Any]:
                for i in range(n):
                    yield Charge(c // n)
                    if i < n - 1:
                        yield YIELD
            k.spawn_periodic(s.name, s.period_us, s.priority, body, wcet_us=s.wcet_us,
                             section_us=s.wcet_us // n, deadline_us=s.deadline_us)
        else:
            k.spawn_periodic(s.name, s.period_us, s.priority, cost_us=s.wcet_us, deadline_us=s.deadline_us)
    k.run(until_us=until)
    return k


def test_kernel_reaches_the_davis_worst_case_exactly() -> None:
    specs = [TaskSpec("A", 10, 25, 3), TaskSpec("B", 10, 35, 2), TaskSpec("C", 10, 35, 1, deadline_us=30)]
    k = _simulate(specs, 25 * 35 * 4)
    report = compare(analyse(k.task_set()), k.stats())
    rows = {r.name: r for r in report.rows}
    # With synchronous release the second job of C is the one that waits longest: 35, as predicted
    # (C's first job responds in 30, which is all a first-job-only analysis would predict), and misses.
    assert rows["C"].observed_max_us == rows["C"].predicted_wcrt_us == 35
    assert rows["C"].deadline_misses > 0
    first_two = [e.value for e in k.trace if e.kind is TraceKind.JOB_END and e.source == "C"][:2]
    assert first_two == [30, 35]
    assert all(r.bound_holds for r in report.rows)


def test_kernel_reaches_limited_preemption_bound() -> None:
    specs = [TaskSpec("hi", 1, 5, 2), TaskSpec("lo", 6, 20, 1, section_us=2)]
    k = _simulate(specs, 1_000, sections={"lo": 3})
    report = compare(analyse(k.task_set()), k.stats())
    rows = {r.name: r for r in report.rows}
    assert rows["lo"].observed_max_us == rows["lo"].predicted_wcrt_us == 8
    assert all(r.bound_holds for r in report.rows)


def test_demo_observations_within_predictions() -> None:
    result = run_demo(VirtualClock(), seconds=1.0)
    rows = {r.name: r for r in result.report.rows}
    for name in ("sensor", "control", "telemetry"):
        assert rows[name].bound_holds, rows[name]
        assert rows[name].deadline_misses == 0
    assert rows["logger"].predicted_wcrt_us is None and rows["logger"].deadline_misses > 0
    assert not result.report.analysis.schedulable
    text = result.report.table()
    assert "logger" in text and "inf" in text
