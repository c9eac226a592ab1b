"""Clocks: virtual time, wall-clock pacing and lateness accounting (with a fake and with the real clock)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from rtos import Charge, ClockKind, Kernel, StopReason, VirtualClock, WallClock


class FakeTime:
    """A monotonic nanosecond clock whose ``sleep`` overshoots by a fixed amount, as a loaded host's does."""

    def __init__(self, overshoot_ns: int = 0, tick_ns: int = 0) -> None:
        self.t = 1_000_000_000
        self.overshoot_ns = overshoot_ns
        self.tick_ns = tick_ns  # advance per reading, so a spin loop terminates
        self.sleeps = 0

    def time_ns(self) -> int:
        self.t += self.tick_ns
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        self.t += round(seconds * 1e9) + self.overshoot_ns


def test_virtual_clock_jumps() -> None:
    c = VirtualClock(start_us=5)
    assert c.now() == 5 and c.advance_to(1_000) == 1_000 and c.now() == 1_000
    assert c.lateness() is None and c.kind is ClockKind.VIRTUAL


def test_kernel_starts_at_the_clock_time() -> None:
    k = Kernel(VirtualClock(start_us=10_000))
    k.spawn_periodic("p", 1_000, 1, cost_us=1)
    k.run(for_us=2_000)
    assert k.now == 12_000 and k.stats().elapsed_us == 2_000 and k.stats().task("p").jobs == 2


def test_wall_clock_reports_lateness_it_cannot_avoid() -> None:
    fake = FakeTime(overshoot_ns=70_000)  # every sleep wakes 70 us late
    k = Kernel(WallClock(time_ns=fake.time_ns, sleep=fake.sleep))
    k.spawn_periodic("p", 1_000, 1)
    report = k.run(until_us=10_000)
    assert report.reason is StopReason.UNTIL
    s = k.stats()
    assert s.lateness is not None
    # releases at 1000 .. 10000 each waited for and woken 70 us late (the final wait for until too)
    assert s.lateness.count == 10 and s.lateness.mean_us == 70.0 and s.lateness.max_us == 70
    p = s.task("p")
    # the lateness is visible in the job statistics, and releases stay on the nominal grid (no drift)
    assert p.response is not None and p.response.max_us == 70 and p.response.min_us == 0
    assert p.jobs == 11 and p.deadline_misses == 0


def test_wall_clock_spin_tightens_the_wake_up() -> None:
    fake = FakeTime(overshoot_ns=0, tick_ns=1_000)
    clock = WallClock(spin_us=200, time_ns=fake.time_ns, sleep=fake.sleep)
    clock.anchor(0)
    assert clock.advance_to(5_000) in (5_000, 5_001)
    lat = clock.lateness()
    assert lat is not None and lat.count == 1 and lat.max_us <= 1


def test_wall_clock_does_not_count_pauses_between_runs() -> None:
    fake = FakeTime(overshoot_ns=10_000)
    k = Kernel(WallClock(time_ns=fake.time_ns, sleep=fake.sleep))
    k.spawn_periodic("p", 1_000, 1, cost_us=100)
    k.run(until_us=5_000)
    fake.t += 3_000_000_000  # the host is busy elsewhere for 3 s between the runs
    k.run(until_us=10_000)
    s = k.stats()
    assert s.lateness is not None and s.lateness.max_us == 10
    assert s.task("p").deadline_misses == 0


def test_wall_clock_paces_a_1ms_task_with_bounded_lateness(capsys: Any) -> None:
    # Real time: 300 periods of a 1 ms task with 100 us of modelled work, about 0.3 s of wall time.
    k = Kernel(WallClock())

    def body() -> Iterator[Any]:
        yield Charge(100)

    k.spawn_periodic("tick", 1_000, 1, body)
    report = k.run(until_us=300_000)
    s = k.stats()
    assert report.reason is StopReason.UNTIL and s.lateness is not None
    with capsys.disabled():
        print(f"\n[wall clock, 1 ms task, {s.lateness.count} waits] lateness mean {s.lateness.mean_us:.1f} us, "
              f"p99 {s.lateness.p99_us} us, max {s.lateness.max_us} us; "
              f"start latency p99 {s.task('tick').start_latency.p99_us} us")  # type: ignore[union-attr]
    # The only timing assertion in the rtos tests, and a generous one: a shared 2-core machine under load
    # may wake late, but the mean lateness of a sleeping (non-spinning) clock stays well below a period x5.
    assert s.lateness.mean_us < 5_000


class StallingTime(FakeTime):
    """A fake clock that jumps by ``jump_ns`` (a stalled host: laptop sleep, a debugger, a swap storm; negative: the
    clock stepped back) once it has passed ``at_ns`` after its start."""

    def __init__(self, at_ns: int, jump_ns: int) -> None:
        super().__init__()
        self.start, self.at, self.jump, self.jumped = self.t, at_ns, jump_ns, False

    def time_ns(self) -> int:
        if not self.jumped and self.t - self.start >= self.at:
            self.jumped = True
            self.t += self.jump
        return self.t


def test_a_stalled_host_skips_a_periodic_timers_missed_firings_instead_of_replaying_them_at_once() -> None:
    fake = StallingTime(at_ns=10_000_000, jump_ns=3600 * 10**9)  # an hour's stall 10 ms into the run
    k = Kernel(WallClock(time_ns=fake.time_ns, sleep=fake.sleep))
    fired: list[int] = []
    adc = k.call_every(500, lambda: fired.append(k.now), start_us=0, name="adc")
    report = k.run(until_us=3_600_020_000)
    assert report.reason is StopReason.UNTIL and fake.jumped
    late = [t for t in fired if t > 10_000_000]
    # was: 7.2 million firings replayed at the instant the host came back
    assert len(late) < 100 and len(fired) < 200
    assert adc.skipped >= 7_199_900 and len(fired) + adc.skipped == 3_600_020_000 // 500 + 1
    assert k.stats().timer_firings_skipped == adc.skipped  # the kernel's sum over its timers (the summary shows it)
    assert len(set(late)) == len(late)  # at most one firing per instant
    assert all((t - fired[0]) % 500 == 0 for t in fired if t <= 10_000_000)  # the grid before the stall


def test_a_clock_stepping_back_or_jumping_a_little_loses_nothing() -> None:
    for jump_ns in (-50_000_000, 200_000):  # back 50 ms; 200 µs (less than a period): nothing skipped
        fake = StallingTime(at_ns=5_000_000, jump_ns=jump_ns)
        k = Kernel(WallClock(time_ns=fake.time_ns, sleep=fake.sleep))
        fired: list[int] = []
        adc = k.call_every(500, lambda: fired.append(k.now), start_us=0, name="adc")
        assert k.run(until_us=20_000).reason is StopReason.UNTIL
        assert adc.skipped == 0 and len(fired) == 20_000 // 500 + 1
        assert k.stats().timer_firings_skipped == 0
        assert fired == sorted(fired)
